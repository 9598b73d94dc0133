"""``suturekit calibrate`` on rendered chessboards (framework/synth/chessboard.py)."""
from __future__ import annotations

import cv2
import numpy as np
import pytest
from helpers.stereo_rig import make_calibration
from suturekit.framework import cli
from suturekit.framework.calibration import load_calibration
from suturekit.framework.commands.calibrate import find_corners, parse_board
from suturekit.framework.errors import UsageError
from suturekit.framework.synth.chessboard import Board, random_poses, render_pair

TRUTH = make_calibration(size=(800, 600), focal=900.0)
BOARD = Board(9, 6, 12.0)
POSES = 12


@pytest.fixture(scope="module")
def board_images(tmp_path_factory):
    folder = tmp_path_factory.mktemp("boards")
    for i, (rvec, tvec) in enumerate(random_poses(TRUTH, BOARD, POSES, seed=3)):
        left, right = render_pair(TRUTH, BOARD, rvec, tvec, seed=i)
        cv2.imwrite(str(folder / f"left_{i:02d}.png"), left)
        cv2.imwrite(str(folder / f"right_{i:02d}.png"), right)
    return folder


def test_rendered_boards_show_their_corners_where_the_camera_model_puts_them(board_images):
    poses = random_poses(TRUTH, BOARD, POSES, seed=3)
    for i in (0, 5):
        rvec, tvec = poses[i]
        image = cv2.imread(str(board_images / f"left_{i:02d}.png"), cv2.IMREAD_GRAYSCALE)
        found = find_corners(image, (BOARD.cols, BOARD.rows))
        truth, _ = cv2.projectPoints(BOARD.object_points(), rvec, tvec, TRUTH.K1, TRUTH.D1)
        assert found is not None
        assert np.linalg.norm(found - truth.reshape(-1, 2), axis=1).mean() < 0.15


def test_calibrate_recovers_focal_length_and_baseline_within_half_a_percent(board_images, tmp_path, capsys):
    out = tmp_path / "stereo.yml"
    status = cli.main([
        "calibrate", "--left", str(board_images / "left_*.png"), "--right", str(board_images / "right_*.png"),
        "--board", "9x6", "--square-mm", "12", "--out", str(out),
    ])
    printed = capsys.readouterr().out
    assert status == 0
    assert f"pairs used: {POSES} of {POSES}" in printed
    assert "left:   RMS" in printed and "right:  RMS" in printed and "stereo: RMS" in printed
    calib = load_calibration(out)
    assert calib.image_size == TRUTH.image_size
    for got, want in ((calib.K1, TRUTH.K1), (calib.K2, TRUTH.K2)):
        assert abs(got[0, 0] / want[0, 0] - 1) < 0.005
        assert abs(got[1, 1] / want[1, 1] - 1) < 0.005
    assert abs(calib.baseline_mm / TRUTH.baseline_mm - 1) < 0.005
    rotation_error = np.degrees(np.linalg.norm(cv2.Rodrigues(calib.R @ TRUTH.R.T)[0]))
    assert rotation_error < 0.1
    stereo_rms = float(printed.split("stereo: RMS reprojection error ")[1].split()[0])
    assert stereo_rms < 0.3


def run_cli(args, capsys) -> tuple[int, str]:
    status = cli.main(["calibrate", *args])
    return status, capsys.readouterr().err.strip()


def test_calibrate_usage_errors_are_one_line(board_images, tmp_path, capsys):
    left, right = str(board_images / "left_*.png"), str(board_images / "right_*.png")
    common = ["--board", "9x6", "--square-mm", "12", "--out", str(tmp_path / "c.yml")]
    status, err = run_cli(["--left", str(tmp_path / "none_*.png"), "--right", right, *common], capsys)
    assert status == 2 and "no files match" in err and "\n" not in err
    status, err = run_cli(["--left", left, "--right", str(board_images / "right_0*.png"), *common], capsys)
    assert status == 2 and "12 images" in err and "10" in err
    blank = tmp_path / "blank"
    blank.mkdir()
    for i in range(6):
        for side in ("l", "r"):
            cv2.imwrite(str(blank / f"{side}{i}.png"), np.full((120, 160), 128, np.uint8))
    status, err = run_cli(["--left", str(blank / "l*.png"), "--right", str(blank / "r*.png"), *common], capsys)
    assert status == 2 and "found in both views of only 0 of 6 pairs" in err
    status, err = run_cli(["--left", left, "--right", right, "--board", "nine", "--square-mm", "12"], capsys)
    assert status == 2 and "--board" in err
    status, err = run_cli(["--left", left, "--right", right, "--board", "9x6", "--square-mm", "12", "--out", str(tmp_path / "c.txt")], capsys)
    assert status == 2 and ".yml" in err
    status, err = run_cli(["--left", left, "--right", right, "--board", "9x6", "--square-mm", "-1"], capsys)
    assert status == 2 and "--square-mm" in err
    assert not (tmp_path / "c.yml").exists()


def test_parse_board():
    assert parse_board("9x6") == (9, 6) and parse_board(" 7 X 5 ") == (7, 5)
    for bad in ("9", "1x6", "axb", ""):
        with pytest.raises(UsageError):
            parse_board(bad)
