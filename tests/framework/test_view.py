"""``suturekit view``: finding the recording, and a clear error without a display."""
from __future__ import annotations

import sys

import pytest
from suturekit.framework.cli import main
from suturekit.framework.commands.view import recording_path, viewer_command
from suturekit.framework.errors import UsageError


def test_recording_path(tmp_path):
    (tmp_path / "run.rrd").write_bytes(b"x")
    assert recording_path(str(tmp_path)) == tmp_path / "run.rrd"
    assert recording_path(str(tmp_path / "run.rrd")) == tmp_path / "run.rrd"
    with pytest.raises(UsageError, match="no such run folder or recording"):
        recording_path(str(tmp_path / "missing"))
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(UsageError, match="no .rrd recording in this folder"):
        recording_path(str(empty))
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(UsageError, match=r"not a Rerun recording \(.rrd\)"):
        recording_path(str(tmp_path / "notes.txt"))


def test_viewer_command(tmp_path):
    cmd = viewer_command(tmp_path / "run.rrd", web=True)
    assert cmd[-2:] == ["--web-viewer", str(tmp_path / "run.rrd")]
    assert cmd[0].endswith("rerun") or cmd[:3] == [sys.executable, "-m", "rerun"]


def test_no_display_is_a_one_line_error(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    (tmp_path / "run.rrd").write_bytes(b"x")
    code = main(["view", str(tmp_path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "no display to open the viewer on; use --web" in err[0]
