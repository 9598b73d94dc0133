"""`suturekit synth`: argument handling and a small run."""
from __future__ import annotations

import argparse
import json

import pytest
from suturekit.framework.commands import synth
from suturekit.framework.errors import UsageError


def _parse(argv):
    parser = argparse.ArgumentParser(prog="suturekit")
    sub = parser.add_subparsers(dest="command")
    synth.add_parser(sub)
    return parser.parse_args(argv)


def test_run_writes_scenes(tmp_path, capsys):
    args = _parse(["synth", "--out", str(tmp_path), "--count", "2", "--seed", "3", "--scenario", "light", "tissue",
                   "--length-mm", "60", "--size", "256x144"])
    assert args.func is synth.main
    assert args.func(args) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["0000-light", "0001-tissue"]
    truth = json.loads((tmp_path / "0001-tissue" / "truth.json").read_text())
    assert truth["length_mm"] == 60.0 and truth["image_size"] == [256, 144]
    assert "wrote 2 scenes" in capsys.readouterr().out


@pytest.mark.parametrize("argv, message", [
    (["--scenario", "porcine-dark"], "unknown scenario 'porcine-dark' (scenarios: light, dark, noise, tissue, porcine, porcine-dim, porcine-bright)"),
    (["--size", "1280*720"], "expected WIDTHxHEIGHT"),
    (["--size", "12x7"], "out of range"),
    (["--count", "0"], "at least 1"),
    (["--seed", "-1"], "non-negative"),
    (["--length-mm", "0.5"], "between 5 and 400"),
])
def test_bad_arguments_are_one_line_usage_errors(tmp_path, argv, message):
    args = _parse(["synth", "--out", str(tmp_path / "out")] + argv)
    with pytest.raises(UsageError) as info:
        args.func(args)
    assert message in str(info.value) and "\n" not in str(info.value)
    assert not (tmp_path / "out").exists()


def test_parse_size():
    assert synth.parse_size("1920x1080") == (1920, 1080)
    assert synth.parse_size(" 640 X 480 ") == (640, 480)
