"""Draw docs/run.png from a real run: both views with the traced centreline, tip, end and the
matched key points, and the 3D curve against the truth.

    .venv/bin/python docs/figure.py [--pipeline paper] [--out docs/run.png]

Runs the pipeline on the bundled sample pair (its labelled tips when the detector is manual).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from suturekit.framework.api import run_pipeline, sample_pair  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pipeline", default="paper")
    ap.add_argument("--out", default=str(Path(__file__).with_name("run.png")))
    args = ap.parse_args()
    sample = sample_pair()
    output = run_pipeline(args.pipeline, rerun=False)
    result = output.result
    truth = json.loads(sample["truth"].read_text())
    matched = output.output(output.pipeline.stage_of_kind("matcher").name)
    keypoints = {v: output.rectification.to_original(np.asarray(matched[v]), v) for v in ("left", "right")}

    fig = plt.figure(figsize=(15, 4.6), dpi=110)
    for i, view in enumerate(("left", "right")):
        ax = fig.add_subplot(1, 3, i + 1)
        img = cv2.imread(str(sample[view]), cv2.IMREAD_COLOR)[..., ::-1]
        ax.imshow(img)
        line = np.asarray(result[view]["centerline_px"])
        ax.plot(line[:, 0], line[:, 1], "-", color="cyan", lw=1.2, label="traced centreline")
        kp = keypoints[view]
        ax.plot(kp[:, 0], kp[:, 1], "o", ms=2.5, mfc="none", color="magenta", label="key points")
        ax.plot(*result[view]["tip_px"], "o", color="lime", ms=6, label="tip")
        ax.plot(*result[view]["end_px"], "s", color="red", ms=6, label="end")
        pad = 60
        x0, y0 = np.floor(line.min(axis=0)) - pad
        x1, y1 = np.ceil(line.max(axis=0)) + pad
        ax.set_xlim(max(x0, 0), min(x1, img.shape[1])), ax.set_ylim(min(y1, img.shape[0]), max(y0, 0))
        ax.set_title(f"{view} (crop)")
        ax.axis("off")
        if i == 0:
            ax.legend(loc="upper right", fontsize=7)
    ax = fig.add_subplot(1, 3, 3, projection="3d")
    pts = np.asarray(result["points_mm"])
    tp = np.asarray(truth["points_mm"])
    ax.plot(tp[:, 0], tp[:, 1], tp[:, 2], "-", color="0.6", lw=3, label=f"truth {truth['length_mm']:.1f} mm")
    ax.plot(pts[:, 0], pts[:, 1], pts[:, 2], "-", color="red", lw=1.2, label=f"reconstructed {result['length_mm']:.1f} mm")
    ax.set_xlabel("X mm"), ax.set_ylabel("Y mm"), ax.set_zlabel("Z mm")
    ax.invert_zaxis()
    span = np.ptp(np.vstack([pts, tp]), axis=0)
    ax.set_box_aspect(np.maximum(span, 0.25 * span.max()))  # true proportions, depth kept visible
    ax.legend(fontsize=7)
    ax.set_title("3D centreline, left camera frame")
    fig.tight_layout()
    fig.savefig(args.out)
    print(f"wrote {args.out}: length {result['length_mm']:.2f} mm (truth {truth['length_mm']:.2f} mm)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
