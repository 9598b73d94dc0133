"""Benchmark the tracers on synthetic scenes (paper Tables III-IV): end error, 2D centreline
error, success rate and time per trace, for front-back and geodesic.

    .venv/bin/python bench/tracers.py [--per-scenario 3] [--size 1280x720] [--seed 100]
        [--cache DIR] [--timing-runs 3] [--no-stereo] [--filter KEY=VALUE] [--tracer KEY=VALUE]

Each scene is rendered, rectified, filtered (the Frangi plugin, polarity from the tip; its other
parameters the defaults unless given) and marched (MFMM, early stop on the tip's mask component as the solver plugins do, or with --stop mask
on the whole mask) once per view; both tracers then run on the same arrival map from the truth
tip, and the two views' traces of each scene are checked against each other as the tracer
plugins do (`stereo_check`: a view whose end is off the other's end row is traced again from
it; --no-stereo: each view alone, the pure functions' result). With --cache DIR the prepared views (filter response, mask, arrival map) are stored there
and read back on the next run with the same size, filter parameters and stop, so a tracer change
is measured in seconds (--tracer sets a parameter of both tracers, as `suturekit run --set
trace.KEY=VALUE` would). A trace succeeds when it returns and its end lies within 10 px of the truth. Medians and
means are over the successful traces; time is the tracer alone, best of 3.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path

import numpy as np
from pydantic import ValidationError

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from helpers.tracer_scenes import STOPS, OutOfFrame, View, prepare_view, scores
from suturekit.framework.errors import ReconstructionError, UsageError
from suturekit.framework.pipeline import parse_assignments
from suturekit.framework.synth import SCENARIOS, generate_scene
from suturekit.plugins.tracers import (
    FrontBackParams,
    GeodesicParams,
    trace_front_back,
    trace_geodesic,
)
from suturekit.plugins.tracers._plugin import PreparedView, check_stereo

TRACERS = {"front-back": trace_front_back, "geodesic": trace_geodesic}
TRACER_PARAMS = {"front-back": FrontBackParams, "geodesic": GeodesicParams}
SUCCESS_END_PX = 10.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--per-scenario", type=int, default=3)
    parser.add_argument("--size", default="1280x720")
    parser.add_argument("--seed", type=int, default=100)
    parser.add_argument("--scenario", action="append", help="only these scenarios")
    parser.add_argument("--potential", choices=("ridge", "boundary"), help="potential form (default: the filter's)")
    parser.add_argument("--s", type=float, help="potential gain s (default: the filter's)")
    parser.add_argument("--xi", type=float, help="potential offset ξ (default: the filter's)")
    parser.add_argument("--w", type=float, help="potential constant w (default: the filter's)")
    parser.add_argument("--threshold", type=float, help="mask threshold on the response (default: the filter's)")
    parser.add_argument("--grey", choices=("luma", "contrast"), help="grey conversion (default: the filter's)")
    parser.add_argument("--filter", action="append", default=[], metavar="KEY=VALUE",
                        help="any other Frangi parameter, e.g. --filter c=10 (a TOML value, as --set reads it; repeatable)")
    parser.add_argument("--tracer", action="append", default=[], metavar="KEY=VALUE",
                        help="a parameter of both tracers, e.g. --tracer on_level=0.3 (a TOML value; repeatable)")
    parser.add_argument("--stop", choices=STOPS, default="component", help="solver early stop: the mask component holding the tip, as the solver plugins do (default), or the whole mask")
    parser.add_argument("--verbose", "-v", action="store_true", help="one line per trace")
    parser.add_argument("--cache", type=Path, help="store the prepared views in this folder and read them back on later runs")
    parser.add_argument("--no-stereo", dest="stereo", action="store_false",
                        help="trace each view alone: no check of the pair's two traces against each other (the plugins' stereo_check)")
    parser.add_argument("--timing-runs", type=int, default=3, help="time each tracer as the best of this many runs (0: no timing)")
    args = parser.parse_args()
    size = tuple(int(v) for v in args.size.split("x"))
    results: dict[str, list[dict]] = {name: [] for name in TRACERS}
    skipped: list[str] = []
    filter_params = {
        k: v
        for k, v in (("potential", args.potential), ("s", args.s), ("xi", args.xi), ("w", args.w),
                     ("threshold", args.threshold), ("grey", args.grey))
        if v is not None
    }
    try:
        filter_params.update(parse_assignments(args.filter, "--filter"))
        tracer_params = {name: cls(**parse_assignments(args.tracer, "--tracer")) for name, cls in TRACER_PARAMS.items()}
    except UsageError as exc:
        parser.error(str(exc))
    except ValidationError as exc:
        parser.error(f"--tracer: {exc.errors()[0]['loc'][0]}: {exc.errors()[0]['msg']}")
    for scenario in args.scenario or SCENARIOS:
        for k in range(args.per_scenario):
            seed = args.seed + 1000 * SCENARIOS.index(scenario) + k
            scene = None
            views: dict[str, View] = {}
            for view_name in ("left", "right"):
                try:
                    cached = _cache_path(args.cache, size, filter_params, args.stop, seed, scenario, view_name)
                    view = _load_view(cached) if cached is not None and cached.exists() else None
                    if view is None:
                        scene = scene or generate_scene(seed, scenario, size=size)
                        view = _prepare_cached(scene, view_name, filter_params, args.stop, cached)
                    views[view_name] = view
                except OutOfFrame as exc:
                    skipped.append(f"{scenario} seed {seed} {view_name}: {exc}")
            for name, fn in TRACERS.items():
                rows, traces = {}, {}
                for view_name, view in views.items():
                    row = rows[view_name] = {"scenario": scenario, "seed": seed, "view": view_name}
                    try:
                        traces[view_name] = fn(view.time, view.response, view.mask, view.tip, tracer_params[name], valid=view.valid)
                        best = np.nan
                        for _ in range(args.timing_runs):
                            t0 = time.perf_counter()
                            fn(view.time, view.response, view.mask, view.tip, tracer_params[name], valid=view.valid)
                            best = np.fmin(best, time.perf_counter() - t0)
                        row["time_ms"] = 1e3 * best
                    except ReconstructionError as exc:
                        row.update(ok=False, error=str(exc))
                if args.stereo and len(traces) == 2:
                    # both views of the pair checked against each other, as the tracer plugins do
                    prepared = {v: _prepared(views[v], tracer_params[name]) for v in traces}
                    _, again = check_stereo(prepared, {v: t.centerline for v, t in traces.items()}, fn, tracer_params[name])
                    for view_name, trace in again.items():
                        traces[view_name] = trace
                        rows[view_name]["stereo"] = True
                for view_name, trace in traces.items():
                    row = rows[view_name]
                    row.update(scores(trace, views[view_name]))
                    row["ok"] = row["end_px"] <= SUCCESS_END_PX
                for row in rows.values():
                    results[name].append(row)
                    if args.verbose:
                        print(name, _line(row), flush=True)
    print(f"{len(results['geodesic'])} traces per tracer ({args.per_scenario} scenes x 2 views per scenario, {size[0]}x{size[1]}, Frangi polarity auto, filter params {filter_params or 'defaults'}, tracer params {dict(parse_assignments(args.tracer, '--tracer')) or 'defaults'}, MFMM, stop {args.stop})")
    print(f"{'tracer':12s} {'success':>8s} {'end med':>8s} {'end p90':>8s} {'2D mean':>8s} {'2D max':>8s} {'ms/trace':>9s}")
    for name, rows in results.items():
        ok = [r for r in rows if r["ok"]]
        end = np.array([r["end_px"] for r in ok]) if ok else np.array([np.nan])
        mean2d = np.array([r["mean2d_px"] for r in ok]) if ok else np.array([np.nan])
        max2d = np.array([r["max2d_px"] for r in ok]) if ok else np.array([np.nan])
        ms = np.array([r["time_ms"] for r in rows if "time_ms" in r] or [np.nan])
        print(
            f"{name:12s} {len(ok) / len(rows):8.1%} {np.median(end):8.2f} {np.percentile(end, 90):8.2f} "
            f"{mean2d.mean():8.3f} {max2d.mean():8.2f} {np.median(ms):9.1f}"
        )
        for r in rows:
            if not r["ok"]:
                print("   failed:", _line(r))
    for line in skipped:
        print("skipped (not a tracer failure):", line)


def _cache_path(folder: Path | None, size, filter_params: dict, stop: str, seed: int, scenario: str, view: str) -> Path | None:
    """Where one prepared view is cached: a folder per (size, filter parameters, stop)."""
    if folder is None:
        return None
    key = json.dumps({"size": list(size), "filter": filter_params, "stop": stop}, sort_keys=True, default=str)
    return folder / hashlib.sha1(key.encode()).hexdigest()[:12] / f"{seed}_{scenario}_{view}.npz"


def _prepare_cached(scene, view_name: str, filter_params: dict, stop: str, path: Path | None) -> View:
    try:
        view = prepare_view(scene, view_name, filter_params=filter_params, stop=stop)
    except OutOfFrame as exc:
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            np.savez_compressed(path, out_of_frame=str(exc))
        raise
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        valid = view.valid if view.valid is not None else np.zeros(0, bool)
        np.savez_compressed(path, name=view.name, time=view.time, response=view.response, mask=view.mask, tip=view.tip,
                            end=view.end, centerline=view.centerline, shape=np.array(view.shape), valid=valid)
    return view


def _load_view(path: Path) -> View:
    with np.load(path) as data:
        if "out_of_frame" in data:
            raise OutOfFrame(str(data["out_of_frame"]))
        valid = data["valid"]
        return View(str(data["name"]), data["time"], data["response"], data["mask"], data["tip"], data["end"],
                    data["centerline"], tuple(int(v) for v in data["shape"]), valid if valid.size else None)


def _prepared(view: View, params) -> PreparedView:
    """A bench view as a tracer plugin's prepared view (the whole map, the bench's params)."""
    return PreparedView(view.time, view.response, view.mask, np.asarray(view.tip, np.float64), view.valid,
                        np.zeros(2), params)


def _line(row: dict) -> str:
    head = f"{row['scenario']:14s} seed {row['seed']} {row['view']:5s}"
    if "error" in row:
        return f"{head} ERROR {row['error']}"
    return (
        f"{head} end {row['end_px']:6.2f} turn {row['turning_px']:6.1f} 2D mean {row['mean2d_px']:.3f} "
        f"max {row['max2d_px']:.2f} {row.get('time_ms', float('nan')):.1f} ms{' (traced again: stereo)' if row.get('stereo') else ''}"
    )


if __name__ == "__main__":
    main()
