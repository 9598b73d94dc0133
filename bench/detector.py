"""Benchmark: the LSTM tip detector on a held-out synthetic set, and its inference time.

    .venv/bin/python bench/detector.py --data DIR [--model FILE] [--threads 1] [--repeats 20]
    .venv/bin/python bench/detector.py --generate 140 --seed 20240602 --data /tmp/heldout

``--generate N`` first renders N scenes (all scenarios in turn) into DIR with the given generator
seed (the shipped model's held-out set is seed 20240602, 140 scenes, 20 per scenario; it trained
on seed 20240601). Prints precision, recall, F1 (IoU >= 0.5 of the paper's 32 px boxes at
640x480), the median and 95th-percentile error of the chosen tip (full-resolution pixels, after
the stereo reconciliation) per scenario, then the time per image of onnxruntime alone and of the
whole ``detect`` (resize, standardise, run, decode, NMS) on a 1280x720 image.
"""
from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np
from suturekit.framework.detection import evaluate_detector
from suturekit.framework.io import load_image
from suturekit.plugins.detectors.lstm import LSTMDetector, prepare_image


def timing(detector: LSTMDetector, image: np.ndarray, repeats: int) -> tuple[float, float]:
    """Median seconds of the session alone and of ``detect``."""
    x = prepare_image(image, detector.channels)
    detector.session.run(None, {detector.input_name: x})  # warm-up
    session_times, detect_times = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        detector.session.run(None, {detector.input_name: x})
        session_times.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        detector.detect(image)
        detect_times.append(time.perf_counter() - t0)
    return statistics.median(session_times), statistics.median(detect_times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, help="held-out scene folders")
    parser.add_argument("--model", help="an ONNX model (default: the bundled one)")
    parser.add_argument("--generate", type=int, metavar="N", help="render N scenes into --data first")
    parser.add_argument("--seed", type=int, default=20240602, help="generator seed for --generate")
    parser.add_argument("--threads", type=int, default=1, help="onnxruntime intra-op threads")
    parser.add_argument("--repeats", type=int, default=20)
    args = parser.parse_args()
    if args.generate:
        from suturekit.framework.synth import generate_dataset

        generate_dataset(args.data, args.generate, args.seed, progress=True)
    params = LSTMDetector.Params(model=args.model, threads=args.threads)
    detector = LSTMDetector(params)
    result = evaluate_detector(args.data, detector, progress=True)
    print(f"\nmodel {detector.model_path} ({detector.model_path.stat().st_size / 1e6:.2f} MB), data {args.data}")
    print(f"{'scenario':<16}{'images':>7}{'precision':>11}{'recall':>9}{'F1':>9}{'median px':>11}{'p95 px':>9}")
    for name, s in list(result["scenarios"].items()) + [("overall", result["overall"])]:
        print(f"{name:<16}{s['images']:>7}{100 * s['precision']:>10.2f}%{100 * s['recall']:>8.2f}%{100 * s['f1']:>8.2f}%"
              f"{s['median_tip_error_px']:>11.2f}{s['p95_tip_error_px']:>9.2f}")
    first = min(Path(args.data).glob("*/left.png"))
    session_s, detect_s = timing(detector, load_image(first), args.repeats)
    print(f"\ninference on {first} ({args.threads} thread(s)): onnxruntime {1000 * session_s:.1f} ms, "
          f"detect() {1000 * detect_s:.1f} ms per image (median of {args.repeats})")


if __name__ == "__main__":
    main()
