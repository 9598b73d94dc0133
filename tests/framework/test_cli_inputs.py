"""Every bad input: exit status 2, one line on stderr naming the problem, and no result.json."""
from __future__ import annotations

import cv2
import numpy as np
import pytest
from helpers.scenes import write_pair
from suturekit.framework import io
from suturekit.framework.cli import main


@pytest.fixture
def pair(tmp_path):
    return write_pair(tmp_path / "in")


def _run(args, capsys):
    code = main(args)
    captured = capsys.readouterr()
    return code, captured.err.strip().splitlines()


def _args(pair, pipeline, out, **replace):
    paths = {**{k: str(v) for k, v in pair.items()}, **replace}
    return ["run", "--left", paths["left"], "--right", paths["right"], "--calib", paths["calib"],
            "--pipeline", str(pipeline), "--out", str(out), "--no-rerun"]


def _expect_usage_error(args, capsys, out, needle):
    code, err = _run(args, capsys)
    assert code == 2, err
    assert len(err) == 1 and needle in err[0], err
    assert not (out / "result.json").exists()


def test_missing_image(pair, fake_plugins, fake_pipeline, tmp_path, capsys):
    out = tmp_path / "out"
    _expect_usage_error(_args(pair, fake_pipeline, out, left=str(tmp_path / "nope.png")), capsys, out, "nope.png: left image not found")


def test_unreadable_image(pair, fake_plugins, fake_pipeline, tmp_path, capsys):
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"this is not a png")
    out = tmp_path / "out"
    _expect_usage_error(_args(pair, fake_pipeline, out, right=str(bad)), capsys, out, "bad.png: right image is not an image OpenCV can read")


def test_empty_image_file(pair, fake_plugins, fake_pipeline, tmp_path, capsys):
    empty = tmp_path / "empty.png"
    empty.write_bytes(b"")
    out = tmp_path / "out"
    _expect_usage_error(_args(pair, fake_pipeline, out, left=str(empty)), capsys, out, "empty.png: left image is an empty file")


def test_size_mismatch(pair, fake_plugins, fake_pipeline, tmp_path, capsys):
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), np.zeros((100, 100), np.uint8))
    out = tmp_path / "out"
    _expect_usage_error(_args(pair, fake_pipeline, out, right=str(small)), capsys, out, "right image is 100x100 but the left image")


def test_size_not_the_calibrations(pair, fake_plugins, fake_pipeline, tmp_path, capsys):
    for view in ("left", "right"):
        cv2.imwrite(str(tmp_path / f"{view}.png"), np.zeros((200, 300), np.uint8))
    out = tmp_path / "out"
    args = _args(pair, fake_pipeline, out, left=str(tmp_path / "left.png"), right=str(tmp_path / "right.png"))
    _expect_usage_error(args, capsys, out, "image is 300x200 but the calibration")


def _calib_text(pair):
    return pair["calib"].read_text()


def test_calibration_node_missing(pair, fake_plugins, fake_pipeline, tmp_path, capsys):
    text = _calib_text(pair)
    start = text.index("K2:")
    end = text.index("D2:")
    bad = tmp_path / "bad.yml"
    bad.write_text(text[:start] + text[end:])
    out = tmp_path / "out"
    _expect_usage_error(_args(pair, fake_pipeline, out, calib=str(bad)), capsys, out, "calibration node 'K2' is missing")


def test_calibration_not_finite(pair, fake_plugins, fake_pipeline, tmp_path, capsys):
    from suturekit.framework.calibration import load_calibration, save_calibration

    calib = load_calibration(pair["calib"])
    bad = tmp_path / "nan.yml"
    D1 = calib.D1.copy()
    D1[0, 0] = np.nan
    save_calibration(type(calib)(**{**calib.__dict__, "D1": D1}), bad)
    out = tmp_path / "out"
    _expect_usage_error(_args(pair, fake_pipeline, out, calib=str(bad)), capsys, out, "calibration node 'D1' has values that are not finite")


def test_zero_baseline(pair, fake_plugins, fake_pipeline, tmp_path, capsys):
    from suturekit.framework.calibration import load_calibration, save_calibration

    calib = load_calibration(pair["calib"])
    bad = tmp_path / "zero.yml"
    save_calibration(type(calib)(**{**calib.__dict__, "T": np.zeros((3, 1))}), bad)
    out = tmp_path / "out"
    _expect_usage_error(_args(pair, fake_pipeline, out, calib=str(bad)), capsys, out, "the cameras have no baseline")


def test_calibration_not_readable(pair, fake_plugins, fake_pipeline, tmp_path, capsys):
    bad = tmp_path / "garbage.yml"
    bad.write_text("%YAML:1.0\n: : : [\n")
    out = tmp_path / "out"
    _expect_usage_error(_args(pair, fake_pipeline, out, calib=str(bad)), capsys, out, "garbage.yml: ")


def test_too_many_pixels(pair, fake_plugins, fake_pipeline, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(io, "MAX_PIXELS", 320 * 240 - 1)  # the same check a 50 MP image trips
    out = tmp_path / "out"
    _expect_usage_error(_args(pair, fake_pipeline, out), capsys, out, "more than 0 megapixels")


def test_fifty_megapixels_limit_is_real(tmp_path):
    big = tmp_path / "big.png"
    cv2.imwrite(str(big), np.zeros((7100, 7100), np.uint8))  # 50.4 MP, compresses to a few kB
    with pytest.raises(io.UsageError, match=r"7100x7100 pixels, more than 50 megapixels"):
        io.load_image(big, "left")


def test_malformed_toml(pair, fake_plugins, tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("name = \n")
    out = tmp_path / "out"
    _expect_usage_error(_args(pair, bad, out), capsys, out, "bad.toml: malformed TOML")


def test_non_utf8_toml(pair, fake_plugins, tmp_path, capsys):
    bad = tmp_path / "latin.toml"
    bad.write_bytes(b'name = "\xe9"\n')
    out = tmp_path / "out"
    _expect_usage_error(_args(pair, bad, out), capsys, out, "latin.toml: not UTF-8 text")


def test_bad_set_override(pair, fake_plugins, fake_pipeline, tmp_path, capsys):
    out = tmp_path / "out"
    args = _args(pair, fake_pipeline, out) + ["--set", "trace.length_px=-1"]
    _expect_usage_error(args, capsys, out, "stages.trace.params.length_px: Input should be greater than 1 (got -1)")


def test_partial_inputs_and_bad_tip(pair, fake_plugins, fake_pipeline, tmp_path, capsys):
    out = tmp_path / "out"
    _expect_usage_error(["run", "--left", str(pair["left"]), "--out", str(out)], capsys, out, "--left, --right and --calib go together")
    args = _args(pair, fake_pipeline, out) + ["--tip-left", "10", "--tip-right", "1,2"]
    _expect_usage_error(args, capsys, out, "--tip-left '10': expected X,Y")


def test_unknown_option_is_one_line(capsys):
    code, err = _run(["run", "--frobnicate"], capsys)
    assert code == 2 and len(err) == 1 and "unrecognized arguments: --frobnicate" in err[0]


def test_check_reports_every_error_one_per_line(fake_plugins, fake_pipeline, capsys):
    text = fake_pipeline.read_text().replace('plugin = "invert"', 'plugin = "invrt"').replace('plugin = "straight"', 'plugin = "straight"\nparams = { length_px = 0 }')
    fake_pipeline.write_text(text)
    code, err = _run(["check", str(fake_pipeline)], capsys)
    assert code == 2 and len(err) == 2
    assert "unknown plugin 'invrt'; did you mean 'invert'?" in err[0]
    assert "stages.trace.params.length_px: Input should be greater than 1 (got 0)" in err[1]
