"""``suturekit calibrate``: a stereo calibration file from chessboard image pairs.

    suturekit calibrate --left 'L*.png' --right 'R*.png' --board 9x6 --square-mm 10 --out stereo.yml

``--board`` counts the board's INNER corners (columns x rows). Left and right images pair up in
sorted name order. In each image the corners are found (``cv2.findChessboardCorners`` refined by
``cv2.cornerSubPix``; ``cv2.findChessboardCornersSB`` where that fails); each camera is calibrated
on its own (``cv2.calibrateCamera``), then both together (``cv2.stereoCalibrate``, starting from
the single-camera intrinsics and refining them with the pose between the cameras: with both
views' corners in one fit the intrinsics come out at least as accurate as from one view alone).
The RMS reprojection error of each step is printed; the result is written in the contract's
form (`suturekit.framework.calibration.save_calibration`), ``T`` in the units of ``--square-mm``.
"""
from __future__ import annotations

import argparse
import glob
import os
import re
from pathlib import Path

import cv2
import numpy as np

from ..calibration import _SUFFIXES, Calibration, save_calibration
from ..errors import UsageError
from ..io import load_image

MIN_PAIRS_DEFAULT = 6
_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 1e-4)
_CALIB_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 200, 1e-12)


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "calibrate",
        help="make a stereo calibration file from chessboard image pairs",
        description="Calibrate a stereo rig from pairs of chessboard images and write the calibration file the other commands read.",
    )
    p.add_argument("--left", metavar="GLOB", nargs="+", required=True, help="left images: files or glob patterns (quote them), sorted by name")
    p.add_argument("--right", metavar="GLOB", nargs="+", required=True, help="right images, paired with the left ones in sorted order")
    p.add_argument("--board", metavar="COLSxROWS", required=True, help="inner corners of the chessboard, e.g. 9x6")
    p.add_argument("--square-mm", metavar="S", type=float, required=True, help="side of one square, millimetres")
    p.add_argument("--out", metavar="FILE", default="stereo.yml", help="calibration file to write (.yml/.yaml/.json/.xml; default stereo.yml)")
    p.add_argument("--min-pairs", metavar="N", type=int, default=MIN_PAIRS_DEFAULT, help=f"fewest pairs with the board found in both views (default {MIN_PAIRS_DEFAULT})")
    p.add_argument("--fix-k3", action="store_true", help="fit only k1, k2, p1, p2 (k3 = 0): steadier with few or fronto-parallel views")
    p.add_argument("--fix-intrinsics", action="store_true", help="keep each camera's own intrinsics in the stereo step (only R, T are fitted)")
    p.set_defaults(func=main)


# ----------------------------------------------------------------------------------- arguments
def parse_board(text: str) -> tuple[int, int]:
    """'9x6' -> (9, 6): inner corners, columns x rows."""
    m = re.fullmatch(r"\s*(\d+)\s*[xX*,]\s*(\d+)\s*", text or "")
    if not m:
        raise UsageError(f"--board: expected inner corners as COLSxROWS, e.g. 9x6 (got {text!r})")
    cols, rows = int(m.group(1)), int(m.group(2))
    if cols < 2 or rows < 2:
        raise UsageError(f"--board: a chessboard needs at least 2x2 inner corners (got {cols}x{rows})")
    return cols, rows


def expand_images(patterns: list[str], option: str) -> list[str]:
    """Files named by ``patterns`` (each a path or a glob), sorted, duplicates removed."""
    found: set[str] = set()
    for pattern in patterns:
        if glob.has_magic(pattern):
            found.update(p for p in glob.glob(pattern) if os.path.isfile(p))
        elif os.path.isfile(pattern):
            found.add(pattern)
        else:
            raise UsageError(f"{option}: {pattern}: no such file")
    if not found:
        raise UsageError(f"{option}: no files match {' '.join(repr(p) for p in patterns)}")
    return sorted(found)


# ------------------------------------------------------------------------------------- corners
def _gray8(image: np.ndarray) -> np.ndarray:
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if image.dtype == np.uint16:
        image = cv2.convertScaleAbs(image, alpha=255.0 / max(int(image.max()), 1))
    return image


def find_corners(gray: np.ndarray, board: tuple[int, int]) -> np.ndarray | None:
    """The board's inner corners (cols * rows, 2) float64, row by row, or None if not found."""
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    ok, corners = cv2.findChessboardCorners(gray, board, flags=flags)
    if ok:
        pts = corners.reshape(-1, 2)
        # A refinement window of about a third of a square: big enough to average noise, small
        # enough never to reach the next corner.
        grid = pts.reshape(board[1], board[0], 2)
        spacing = min(np.linalg.norm(np.diff(grid, axis=0), axis=2).min(), np.linalg.norm(np.diff(grid, axis=1), axis=2).min())
        half = int(np.clip(spacing / 3.0, 2, 15))
        corners = cv2.cornerSubPix(gray, corners, (half, half), (-1, -1), _SUBPIX_CRITERIA)
        return corners.reshape(-1, 2).astype(np.float64)
    ok, corners = cv2.findChessboardCornersSB(gray, board, flags=cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY)
    if ok:
        return corners.reshape(-1, 2).astype(np.float64)
    return None


def _same_order(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """``right``'s corners in the order of ``left``'s. Detectors may start from the opposite
    corner of the board; in a stereo rig both views see the board the same way up, so the
    first-to-last corner direction must agree."""
    if np.dot(left[-1] - left[0], right[-1] - right[0]) < 0:
        return right[::-1].copy()
    return right


def object_points(board: tuple[int, int], square_mm: float) -> np.ndarray:
    cols, rows = board
    xs, ys = np.meshgrid(np.arange(cols), np.arange(rows))
    return (np.column_stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)]) * square_mm).astype(np.float32)


# --------------------------------------------------------------------------------- calibration
def calibrate_stereo(
    left_corners: list[np.ndarray],
    right_corners: list[np.ndarray],
    board: tuple[int, int],
    square_mm: float,
    image_size: tuple[int, int],
    *,
    fix_k3: bool = False,
    fix_intrinsics: bool = False,
) -> tuple[Calibration, dict[str, float]]:
    """Calibrate from matched corner lists; returns the calibration and the RMS errors (px)."""
    obj = [object_points(board, square_mm)] * len(left_corners)
    imgs_l = [c.astype(np.float32).reshape(-1, 1, 2) for c in left_corners]
    imgs_r = [c.astype(np.float32).reshape(-1, 1, 2) for c in right_corners]
    flags = cv2.CALIB_FIX_K3 if fix_k3 else 0
    rms_l, K1, D1, _, _ = cv2.calibrateCamera(obj, imgs_l, image_size, None, None, flags=flags, criteria=_CALIB_CRITERIA)
    rms_r, K2, D2, _, _ = cv2.calibrateCamera(obj, imgs_r, image_size, None, None, flags=flags, criteria=_CALIB_CRITERIA)
    stereo_flags = flags | (cv2.CALIB_FIX_INTRINSIC if fix_intrinsics else cv2.CALIB_USE_INTRINSIC_GUESS)
    rms, K1, D1, K2, D2, R, T, _, _ = cv2.stereoCalibrate(
        obj, imgs_l, imgs_r, K1, D1, K2, D2, image_size, flags=stereo_flags, criteria=_CALIB_CRITERIA
    )
    calib = Calibration(
        image_size=tuple(int(v) for v in image_size),
        K1=np.asarray(K1, np.float64), D1=np.asarray(D1, np.float64).reshape(1, -1),
        K2=np.asarray(K2, np.float64), D2=np.asarray(D2, np.float64).reshape(1, -1),
        R=np.asarray(R, np.float64), T=np.asarray(T, np.float64).reshape(3, 1),
    )
    return calib, {"left": float(rms_l), "right": float(rms_r), "stereo": float(rms)}


def main(args: argparse.Namespace) -> int:
    board = parse_board(args.board)
    if not (args.square_mm > 0 and np.isfinite(args.square_mm)):
        raise UsageError(f"--square-mm must be a positive number of millimetres (got {args.square_mm})")
    if args.min_pairs < 3:
        raise UsageError(f"--min-pairs must be at least 3 (got {args.min_pairs})")
    out = Path(args.out)
    if out.suffix.lower() not in _SUFFIXES:
        raise UsageError(f"--out: {out}: calibration must be one of {', '.join(_SUFFIXES)}")
    if not out.parent.is_dir():
        raise UsageError(f"--out: {out.parent}: no such folder")
    lefts = expand_images(args.left, "--left")
    rights = expand_images(args.right, "--right")
    if len(lefts) != len(rights):
        raise UsageError(f"--left matches {len(lefts)} images but --right matches {len(rights)}; they must pair up")

    size = None
    used_l, used_r, missing = [], [], []
    for left_path, right_path in zip(lefts, rights):
        grays = []
        for path, role in ((left_path, "left"), (right_path, "right")):
            gray = _gray8(load_image(path, role))
            this = (gray.shape[1], gray.shape[0])
            if size is None:
                size, first = this, path
            elif this != size:
                raise UsageError(f"{path}: image is {this[0]}x{this[1]} but {first} is {size[0]}x{size[1]}")
            grays.append(gray)
        cl, cr = find_corners(grays[0], board), find_corners(grays[1], board)
        if cl is None or cr is None:
            missing.append(left_path if cl is None else right_path)
            continue
        used_l.append(cl)
        used_r.append(_same_order(cl, cr))
    if len(used_l) < args.min_pairs:
        shown = ", ".join(missing[:5]) + (" ..." if len(missing) > 5 else "")
        raise UsageError(
            f"the {board[0]}x{board[1]} board was found in both views of only {len(used_l)} of {len(lefts)} pairs "
            f"(need {args.min_pairs}); not found in: {shown}"
        )

    calib, rms = calibrate_stereo(
        used_l, used_r, board, args.square_mm, size, fix_k3=args.fix_k3, fix_intrinsics=args.fix_intrinsics
    )
    print(f"pairs used: {len(used_l)} of {len(lefts)}" + (f" (board not found in {len(missing)})" if missing else ""))
    print(f"left:   RMS reprojection error {rms['left']:.3f} px, focal {calib.K1[0, 0]:.1f} px")
    print(f"right:  RMS reprojection error {rms['right']:.3f} px, focal {calib.K2[0, 0]:.1f} px")
    print(f"stereo: RMS reprojection error {rms['stereo']:.3f} px, baseline {calib.baseline_mm:.2f} mm")
    save_calibration(calib, out)
    print(f"wrote {out}")
    return 0
