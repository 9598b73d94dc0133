"""Benchmark: the LSTM tip detector on a held-out synthetic set, and its inference time.

    .venv/bin/python bench/detector.py --data DIR [--model FILE] [--threads 1] [--repeats 20]
    .venv/bin/python bench/detector.py --generate 140 --seed 20240602 --data /tmp/heldout
    .venv/bin/python bench/detector.py --data DIR --proposal-recall [--model FILE]
    .venv/bin/python bench/detector.py --data DIR --failures [--model FILE] [--param NAME=VALUE]

``--generate N`` first renders N scenes (all scenarios in turn) into DIR with the given generator
seed (the shipped model's held-out set is seed 20240602, 140 scenes, 20 per scenario; it trained
on seed 20240601). Prints precision, recall, F1 (IoU >= 0.5 of the paper's 32 px boxes at
640x480), the median and 95th-percentile error of the chosen tip (full-resolution pixels, after
the stereo reconciliation) per scenario, then the time per image of onnxruntime alone (the CNN +
LSTM) and of the whole ``detect`` on a rectified 1280x720 view (crop to the valid pixels, resize,
standardise, run, decode, NMS and, unless ``--no-refine``, the refiner's two looks at each
candidate).

``--proposal-recall`` measures the LSTM alone as the refiner's proposer: per scenario, in how many
views the tip (IoU >= 0.5 of the 32 px boxes) is among the candidates the refiner would be given
(decoding down to ``proposal_threshold``, NMS, at most ``proposals``; each view on its own, no
stereo step), and the median distance of the nearest proposal.

``--failures`` runs the detector as for the F1 and classifies each view
(`suturekit.plugins.detectors.diagnosis.classify_view`: ok, the tip not proposed, the other end or
clutter reported, the tip proposed but below the threshold): the counts per scenario, then one line
per failing view.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
from suturekit.framework.calibration import load_calibration
from suturekit.framework.detection import evaluate_detector
from suturekit.framework.errors import UsageError
from suturekit.framework.io import load_image, read_json
from suturekit.framework.pipeline import parse_assignments
from suturekit.framework.plugin import StageContext
from suturekit.framework.stereo import Rectification
from suturekit.plugins.detectors.lstm import LSTMDetector, prepare_image


def timing(detector: LSTMDetector, image: np.ndarray, ctx: StageContext | None, repeats: int) -> tuple[float, float]:
    """Median seconds of the session alone and of ``detect``."""
    x = prepare_image(image, detector.channels, detector.squashed)
    detector.session.run(None, {detector.input_name: x})  # warm-up
    session_times, detect_times = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        detector.session.run(None, {detector.input_name: x})
        session_times.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        detector.detect(image, ctx)
        detect_times.append(time.perf_counter() - t0)
    return statistics.median(session_times), statistics.median(detect_times)



def view_proposals(data: str | Path, detector: LSTMDetector):
    """Per view of each scene in ``data``: (scene folder, view, truth dict, the view's original
    image size, the detector's candidates (N, 3) in original pixels), each view on its own (no
    stereo step). ``detector`` is run without the refiner for the LSTM's proposals."""
    for scene in sorted(p for p in Path(data).iterdir() if (p / "truth.json").is_file()):
        truth = read_json(scene / "truth.json", "truth.json")
        rect = Rectification.from_calibration(load_calibration(scene / "stereo.yml"))
        for view in ("left", "right"):
            original = load_image(scene / f"{view}.png", view)
            image = rect.rectify_image(original, view)
            ctx = StageContext(stage="detect", view=view, rng=np.random.default_rng(0), rectification=rect, image_shape=image.shape[:2])
            cand = np.asarray(detector.detect(image, ctx), np.float64).reshape(-1, 3)
            if len(cand):
                cand[:, :2] = rect.to_original(cand[:, :2], view)
            yield scene, view, truth, (original.shape[1], original.shape[0]), cand


def proposal_recall(data: str | Path, detector: LSTMDetector) -> dict[str, dict[str, float]]:
    """Per scenario (and overall): views, views with the tip among the proposals, the median
    distance (original pixels) from the tip to its nearest proposal. ``detector`` must run
    without the refiner, its threshold and candidate limit set to the proposal settings."""
    from suturekit.framework.detection import match_tips

    found: dict[str, list[tuple[bool, float]]] = {}
    for _, view, truth, size, cand in view_proposals(data, detector):
        tip = np.asarray(truth[view]["tip_px"], np.float64).reshape(1, 2)
        hit = bool(match_tips(cand[:, :2], tip, size)) if len(cand) else False
        nearest = float(np.hypot(*(cand[:, :2] - tip).T).min()) if len(cand) else float("inf")
        found.setdefault(truth.get("scenario", "unknown"), []).append((hit, nearest))
    found["overall"] = [v for name in sorted(found) for v in found[name]]
    return {name: {"views": len(v), "found": sum(h for h, _ in v), "median_nearest_px": float(np.median([d for _, d in v]))}
            for name, v in found.items()}


def proposer(detector: LSTMDetector) -> LSTMDetector:
    """The LSTM of ``detector`` alone, decoding as it does for its refiner (``proposal_threshold``,
    ``proposals``, NMS): the candidates the refiner is given."""
    p = detector.params
    return LSTMDetector(LSTMDetector.Params(model=p.model, threads=p.threads, refine=False, crop_to_valid=p.crop_to_valid,
                                            threshold=p.proposal_threshold, max_candidates=p.proposals, nms_radius_px=p.nms_radius_px))


def failures(data: str | Path, detector: LSTMDetector) -> tuple[dict[str, dict[str, int]], list[str]]:
    """Each view's `classify_view` class: the counts per scenario (and overall) and a line per
    failing view (scene, view, class, the chosen tip's error)."""
    from suturekit.plugins.detectors.diagnosis import FAILURE_CLASSES, classify_view

    rows = evaluate_detector(data, detector)["rows"]
    proposals = {(scene.name, view): cand for scene, view, _, _, cand in view_proposals(data, proposer(detector))}
    counts: dict[str, dict[str, int]] = {}
    lines = []
    for row in rows:
        truth = read_json(Path(data) / row["scene"] / "truth.json", "truth.json")[row["view"]]
        kind = classify_view(proposals[(row["scene"], row["view"])], np.asarray(row["candidates"]).reshape(-1, 3), truth["tip_px"],
                             truth["end_px"], tuple(row["image_size"]), detector.threshold)
        for name in (row["scenario"], "overall"):
            counts.setdefault(name, dict.fromkeys(FAILURE_CLASSES, 0))[kind] += 1
        if kind != "ok":
            lines.append(f"{row['scene']} {row['view']}: {kind} (chosen tip {row['chosen_error_px']:.1f} px off)")
    return {name: counts[name] for name in sorted(counts, key=lambda n: (n == "overall", n))}, lines


def _params(parser: argparse.ArgumentParser, pairs: list[str]) -> dict:
    try:
        return parse_assignments(pairs, "--param")
    except UsageError as exc:
        parser.error(str(exc))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, help="held-out scene folders")
    parser.add_argument("--model", help="an ONNX model (default: the bundled one)")
    parser.add_argument("--generate", type=int, metavar="N", help="render N scenes into --data first")
    parser.add_argument("--seed", type=int, default=20240602, help="generator seed for --generate")
    parser.add_argument("--threads", type=int, default=1, help="onnxruntime intra-op threads")
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--no-refine", action="store_true", help="the LSTM's candidates as they are (no refiner)")
    parser.add_argument("--no-crop", action="store_true", help="look at the whole rectified frame, not the box of its valid pixels")
    parser.add_argument("--proposal-recall", action="store_true",
                        help="only count the views whose tip is among the LSTM's proposals to the refiner (see the module's doc)")
    parser.add_argument("--failures", action="store_true", help="classify each view's failure (see the module's doc), no timing")
    parser.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                        help="a detector parameter (LSTMParams), e.g. --param proposals=12 --param stereo_search=false; repeatable")
    args = parser.parse_args()
    if args.generate:
        from suturekit.framework.synth import generate_dataset

        generate_dataset(args.data, args.generate, args.seed, progress=True)
    if args.proposal_recall:
        given = LSTMDetector.Params(model=args.model, threads=args.threads, crop_to_valid=not args.no_crop, **_params(parser, args.param))
        detector = proposer(LSTMDetector(given))
        print(f"proposals of {detector.model_path}: decoded down to {given.proposal_threshold}, at most {given.proposals}, data {args.data}")
        print(f"{'scenario':<16}{'views':>7}{'tip proposed':>14}{'median nearest px':>19}")
        for name, s in proposal_recall(args.data, detector).items():
            print(f"{name:<16}{s['views']:>7}{s['found']:>14}{s['median_nearest_px']:>19.2f}")
        return
    params = LSTMDetector.Params(model=args.model, threads=args.threads, refine=not args.no_refine, crop_to_valid=not args.no_crop,
                                 **_params(parser, args.param))
    detector = LSTMDetector(params)
    if args.failures:
        from suturekit.plugins.detectors.diagnosis import FAILURE_CLASSES

        counts, lines = failures(args.data, detector)
        print(f"failures of {detector.model_path} + refiner {detector.refiner.path if detector.refiner else None}, threshold {detector.threshold}, data {args.data}")
        print(f"{'scenario':<16}" + "".join(f"{c:>17}" for c in FAILURE_CLASSES))
        for name, c in counts.items():
            print(f"{name:<16}" + "".join(f"{c[k]:>17}" for k in FAILURE_CLASSES))
        print("\n".join(lines))
        return
    result = evaluate_detector(args.data, detector, progress=True)
    refiner = f" + refiner {detector.refiner.path} ({detector.refiner.path.stat().st_size / 1e6:.2f} MB)" if detector.refiner else ""
    print(f"\nmodel {detector.model_path} ({detector.model_path.stat().st_size / 1e6:.2f} MB){refiner}, threshold {detector.threshold}, data {args.data}")
    print(f"{'scenario':<16}{'images':>7}{'precision':>11}{'recall':>9}{'F1':>9}{'median px':>11}{'p95 px':>9}")
    for name, s in list(result["scenarios"].items()) + [("overall", result["overall"])]:
        print(f"{name:<16}{s['images']:>7}{100 * s['precision']:>10.2f}%{100 * s['recall']:>8.2f}%{100 * s['f1']:>8.2f}%"
              f"{s['median_tip_error_px']:>11.2f}{s['p95_tip_error_px']:>9.2f}")
    first = min(Path(args.data).glob("*/left.png"))
    rect = Rectification.from_calibration(load_calibration(first.with_name("stereo.yml")))
    image = rect.rectify_image(load_image(first), "left")
    ctx = StageContext(stage="detect", view="left", rng=np.random.default_rng(0), rectification=rect, image_shape=image.shape[:2])
    session_s, detect_s = timing(detector, image, ctx, args.repeats)
    print(f"\ninference on {first}, rectified ({args.threads} thread(s)): onnxruntime (CNN + LSTM) {1000 * session_s:.1f} ms, "
          f"detect() {1000 * detect_s:.1f} ms per image (median of {args.repeats})")


if __name__ == "__main__":
    try:
        main()
    except UsageError as exc:  # a bad --data folder, a model that will not load: one line, status 2
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
