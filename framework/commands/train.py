"""``suturekit train``: train the learned tip detector (paper Section II) and export it to ONNX.

Needs the ``[train]`` extra (torch, onnx). The data folder holds scene folders (as ``suturekit
synth`` writes them; both views are used) or the user's own labelled images (``labels.json``,
see `suturekit.plugins.detectors.labels`).
"""
from __future__ import annotations

import argparse
import importlib.util
import math
from pathlib import Path

from ..errors import UsageError


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "train",
        help="train the LSTM tip detector and export it to ONNX",
        description="Train the CNN + LSTM tip detector (Hungarian loss, RMSprop) on scene folders or labelled images "
        "(labels.json: [{\"image\": \"img.png\", \"boxes\": [[x0, y0, x1, y1], ...]}, ...], one box centred on each tip), "
        "checkpoint every epoch and export the model to ONNX for the 'lstm' detector (--set detect.model=FILE).",
    )
    p.add_argument("--data", required=True, metavar="DIR", help="scene folders (truth.json) or labelled images (labels.json)")
    p.add_argument("--out", default="model.onnx", metavar="FILE", help="the ONNX model to write (default: model.onnx)")
    p.add_argument("--epochs", type=int, default=14, metavar="E", help="epochs to train (default: 14)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="seed of the weights, data order and augmentation (default: 0)")
    p.add_argument("--resume", metavar="CKPT", help="continue from a checkpoint (its settings win; --epochs may extend)")
    p.add_argument("--init", metavar="CKPT", help="start from the weights of this checkpoint (fine-tuning; a new schedule)")
    p.add_argument("--checkpoint", metavar="FILE", help="where the per-epoch checkpoint goes (default: OUT with suffix .ckpt)")
    p.add_argument("--batch-size", type=int, default=8, metavar="B", help="images per step (default: 8)")
    p.add_argument("--lr", type=float, default=None, metavar="LR", help="RMSprop learning rate (default: 1e-3, the paper's; the refiner's Adam: 2e-3)")
    p.add_argument("--grey", action="store_true", help="train on grey images instead of BGR colour")
    p.add_argument("--no-rectified", action="store_true",
                   help="use scene views only as stored (by default each view is also used rectified, as a pipeline's detector sees it)")
    p.add_argument("--val", metavar="DIR", help="held-out scenes or labelled images scored after each epoch")
    p.add_argument("--threads", type=int, default=1, metavar="N", help="torch CPU threads (default: 1)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--refiner", action="store_true",
                   help="train the full-resolution tip refiner instead (patches around the tips, the threads' other ends and the "
                        "candidates of --proposals); with --val, its threshold is chosen there by the whole detector's F1")
    p.add_argument("--proposals", metavar="MODEL", help="with --refiner: the LSTM model whose candidates it learns from (default: the bundled one)")
    p.add_argument("--patches", type=int, default=12000, metavar="N", help="with --refiner: patches per epoch (default: 12000)")
    p.add_argument("--negative-weight", type=float, default=None, metavar="W",
                   help="with --refiner: the share of the threads' other ends (where they enter the tissue) among the non-tip "
                        "patches, against proposals 2, random points 1 (default: 2)")
    p.add_argument("--line-ends", action="store_true",
                   help="with --refiner: the ends of each view's longest lines (what the detector's ridge_fallback proposes) are learnt from too")
    p.add_argument("--line-end-weight", type=float, default=1.0, metavar="W",
                   help="with --line-ends: their share of the non-tip patches against other ends (--negative-weight), proposals 2, random points 1 (default: 1)")
    p.add_argument("--max-line-ends", type=int, default=12, metavar="N",
                   help="with --line-ends: at most N line ends per image, drawn at random (default: 12; 0: all)")
    p.add_argument("--thread-points", action="store_true",
                   help="with --refiner: the points along both ends of each view's longest line (what the detector's thread_points propose) are learnt from too")
    p.add_argument("--thread-point-weight", type=float, default=1.0, metavar="W",
                   help="with --thread-points: their share of the non-tip patches against other ends (--negative-weight), proposals 2, random points 1 (default: 1)")
    p.add_argument("--context-scale", type=float, default=None, metavar="F",
                   help="with --refiner: how much the second look's image is shrunk, so that its 64 px patch shows 64 x F px of the "
                        "surroundings (default: 3)")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    if importlib.util.find_spec("torch") is None or importlib.util.find_spec("onnx") is None:
        raise UsageError("suturekit train needs torch and onnx: pip install 'suturekit[train]'")
    for name, low in (("--epochs", 1), ("--batch-size", 1), ("--threads", 1)):
        value = getattr(args, name[2:].replace("-", "_"))
        if value < low:
            raise UsageError(f"{name} must be at least {low} (got {value})")
    if args.lr is not None and not args.lr > 0:
        raise UsageError(f"--lr must be positive (got {args.lr})")
    if not Path(args.data).is_dir():
        raise UsageError(f"--data {args.data}: no such folder")
    if args.val is not None and not Path(args.val).is_dir():
        raise UsageError(f"--val {args.val}: no such folder")
    if args.resume is not None and not Path(args.resume).is_file():
        raise UsageError(f"--resume {args.resume}: checkpoint not found")
    if args.init is not None and not Path(args.init).is_file():
        raise UsageError(f"--init {args.init}: checkpoint not found")
    if args.init is not None and args.resume is not None:
        raise UsageError("--init and --resume exclude each other (a resumed run keeps its own start)")
    out = Path(args.out)
    if out.suffix.lower() != ".onnx":
        raise UsageError(f"--out {out}: the model file must end in .onnx")
    if out.exists() and out.is_dir():
        raise UsageError(f"--out {out}: is a folder")

    if args.line_ends and not args.refiner:
        raise UsageError("--line-ends goes with --refiner (the LSTM learns from the labelled boxes only)")
    if args.thread_points and not args.refiner:
        raise UsageError("--thread-points goes with --refiner (the LSTM learns from the labelled boxes only)")
    if args.negative_weight is not None and not args.refiner:
        raise UsageError("--negative-weight goes with --refiner (the LSTM learns from the labelled boxes only)")
    for name in ("--line-end-weight", "--negative-weight", "--thread-point-weight"):
        value = getattr(args, name[2:].replace("-", "_"))
        if value is not None and not (value >= 0 and math.isfinite(value)):
            raise UsageError(f"{name} must be a finite number >= 0 (got {value})")
    if args.context_scale is not None:
        if not args.refiner:
            raise UsageError("--context-scale goes with --refiner (the LSTM sees the whole image)")
        if not (math.isfinite(args.context_scale) and 1 < args.context_scale <= 16):
            raise UsageError(f"--context-scale must be a number above 1 and at most 16 (got {args.context_scale})")
    if args.max_line_ends < 0:
        raise UsageError(f"--max-line-ends must be >= 0 (got {args.max_line_ends})")
    if args.refiner:
        return _train_refiner(args, out)
    from suturekit.plugins.detectors.training import TrainConfig, train_from_folder

    config = TrainConfig(epochs=args.epochs, seed=args.seed, batch_size=args.batch_size, lr=args.lr or 1e-3, channels=1 if args.grey else 3,
                         init=str(Path(args.init).resolve()) if args.init is not None else None)
    train_from_folder(
        args.data, out, config, resume=args.resume, checkpoint=args.checkpoint, val_dir=args.val,
        threads=args.threads, rectified=not args.no_rectified, progress=not args.no_progress,
    )
    return 0


def _train_refiner(args: argparse.Namespace, out: Path) -> int:
    if args.proposals is not None and not Path(args.proposals).is_file():
        raise UsageError(f"--proposals {args.proposals}: model not found")
    if args.patches < 128:
        raise UsageError(f"--patches must be at least 128 (got {args.patches})")
    from suturekit.plugins.detectors.refiner_training import (
        RefinerConfig,
        train_refiner_from_folder,
    )

    config = RefinerConfig(epochs=args.epochs, seed=args.seed, samples_per_epoch=args.patches, channels=1 if args.grey else 3,
                           line_ends=args.line_ends, line_end_weight=args.line_end_weight,
                           other_weights=RefinerConfig.other_weights if args.negative_weight is None
                           else (args.negative_weight, *RefinerConfig.other_weights[1:]),
                           max_line_ends=args.max_line_ends or None, thread_points=args.thread_points,
                           thread_point_weight=args.thread_point_weight)
    if args.context_scale is not None:
        config.context_scale = args.context_scale
    if args.lr is not None:
        config.lr = args.lr
    train_refiner_from_folder(args.data, out, args.proposals, config, val_dir=args.val, threads=args.threads, progress=not args.no_progress)
    return 0
