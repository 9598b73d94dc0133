"""Benchmark the fast-marching solvers against scikit-fmm (paper Section IV-A and IV-B).

    .venv/bin/python bench/solvers.py [--size 1920x1080] [--repeat 5] [--no-scene]

Prints four tables, all from one process:

1. time: wall and CPU time (best of --repeat, runs interleaved) of ``fmm`` vs scikit-fmm
   order 1 and of ``mfmm`` (order 2, default combine) vs scikit-fmm order 2 from one point
   source, on unit and linear-gradient speed; Mpx/s.
2. memory per pixel: the peak resident-set growth during one call (Linux VmHWM after resetting it
   through /proc/self/clear_refs; it sees C++ allocations, unlike tracemalloc), output included;
   and for ours the bytes computed from what the C++ core allocates (output 8, state 4, heap 12
   per band pixel at its peak).
3. accuracy: mean / max absolute error against the exact times (Euclidean for 1 + 1e-9 noise,
   the closed form for 1 + k x), every scheme and combine mode, with and without source seeding.
4. early stopping: a full map vs stopping on the mask component holding the tip (what the
   plugins do), on a thin curved fast line, on the bundled sample (data/sample/left.png) and,
   unless --no-scene, on a synthetic suture image, both filtered with Frangi (the paper's
   pipeline).
"""

from __future__ import annotations

import argparse
import ctypes
import gc
import json
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path

import numpy as np
import skfmm
from suturekit.plugins.solvers import _fmm, arrival_time
from suturekit.plugins.solvers.early_stop import source_component

STATUS = Path("/proc/self/status")
CLEAR_REFS = Path("/proc/self/clear_refs")


# --------------------------------------------------------------------------------- helpers
def skfmm_point_source(speed: np.ndarray, source: tuple[int, int], order: int) -> np.ndarray:
    phi = np.ones(speed.shape)
    phi[source[1], source[0]] = -1e-9
    return np.abs(np.asarray(skfmm.travel_time(phi, speed, dx=1.0, order=order)))


def gradient_exact(shape: tuple[int, int], source: tuple[int, int], k: float) -> np.ndarray:
    y, x = np.mgrid[0 : shape[0], 0 : shape[1]].astype(np.float64)
    r2 = (x - source[0]) ** 2 + (y - source[1]) ** 2
    return np.arccosh(1.0 + k * k * r2 / (2.0 * (1.0 + k * source[0]) * (1.0 + k * x))) / k


def best_times(
    runs: dict[str, Callable[[], object]], repeat: int
) -> dict[str, tuple[float, float]]:
    """Per run: (best wall time, best CPU time of this process) over ``repeat`` rounds."""
    wall = {name: np.inf for name in runs}
    cpu = {name: np.inf for name in runs}
    for _ in range(repeat):
        for name, run in runs.items():  # interleaved, so that load changes hit every solver
            start, start_cpu = time.perf_counter(), time.process_time()
            run()
            wall[name] = min(wall[name], time.perf_counter() - start)
            cpu[name] = min(cpu[name], time.process_time() - start_cpu)
    return {name: (wall[name], cpu[name]) for name in runs}


def fix_malloc_mmap_threshold() -> None:
    """Make glibc return every large block to the system on free (no dynamic mmap threshold), so
    that each measurement starts from the same resident set."""
    try:
        ctypes.CDLL("libc.so.6").mallopt(-3, 128 * 1024)  # M_MMAP_THRESHOLD
    except (OSError, AttributeError):
        pass


def _status_kib(key: str) -> int:
    for line in STATUS.read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1])
    raise KeyError(key)


def peak_rss_growth(run: Callable[[], object]) -> float | None:
    """Bytes the resident set grew by at its peak during ``run`` (None where unsupported)."""
    try:
        gc.collect()
        CLEAR_REFS.write_text("5")  # reset VmHWM to the current RSS
        before = _status_kib("VmRSS")
        result = run()
        peak = _status_kib("VmHWM")
        del result
        return (peak - before) * 1024.0
    except (OSError, KeyError):
        return None


def table(title: str, header: list[str], rows: list[list[str]]) -> None:
    widths = [max(len(str(c)) for c in col) for col in zip(header, *rows)]
    print(f"\n{title}")
    print("  ".join(h.ljust(w) for h, w in zip(header, widths)))
    print("  ".join("-" * w for w in widths))
    for row in rows:
        print("  ".join(str(c).ljust(w) for c, w in zip(row, widths)))


# ------------------------------------------------------------------------------- sections
def timing_and_memory(shape: tuple[int, int], repeat: int) -> None:
    height, width = shape
    source = (width // 3, height // 2 + 7)
    pixels = height * width
    x = np.arange(width, dtype=np.float64)[None, :]
    cases = {
        "unit": np.ones(shape),
        "gradient": np.broadcast_to(1.0 + 2.0 / width * x, shape).copy(),
    }
    rows, memory_rows = [], []
    for case, speed in cases.items():
        phi = np.ones(shape)
        phi[source[1], source[0]] = -1e-9
        runs = {
            "scikit-fmm o1": partial(skfmm.travel_time, phi, speed, order=1),
            "fmm o1": partial(arrival_time, speed, source, scheme="fmm", order=1),
            "scikit-fmm o2": partial(skfmm.travel_time, phi, speed, order=2),
            "mfmm o2": partial(arrival_time, speed, source),
            "mfmm o2 quadratic": partial(arrival_time, speed, source, combine="quadratic"),
            "mfmm o2 min": partial(arrival_time, speed, source, combine="min"),
        }
        best = best_times(runs, repeat)
        reference = {
            "fmm o1": "scikit-fmm o1",
            "mfmm o2": "scikit-fmm o2",
            "mfmm o2 quadratic": "scikit-fmm o2",
            "mfmm o2 min": "scikit-fmm o2",
        }
        for name, (wall, cpu) in best.items():
            ratios = ["", ""]
            if name in reference:
                ref_wall, ref_cpu = best[reference[name]]
                ratios = [f"{wall / ref_wall:.2f}x", f"{cpu / ref_cpu:.2f}x"]
            rows.append(
                [
                    case,
                    name,
                    f"{wall * 1e3:.0f} ms",
                    ratios[0],
                    f"{cpu * 1e3:.0f} ms",
                    ratios[1],
                    f"{pixels / wall / 1e6:.1f}",
                ]
            )
        for name, run in runs.items():
            growth = peak_rss_growth(run)
            measured = "n/a" if growth is None else f"{growth / pixels:.1f}"
            computed = ""
            if name.startswith(("fmm", "mfmm")):
                scheme = "fmm" if name.startswith("fmm") else "mfmm"
                combine = {"mfmm o2 quadratic": 1, "mfmm o2 min": 0}.get(name, 2)
                order = 1 if name == "fmm o1" else 2
                radius = 0 if scheme == "fmm" else 2
                _, _, heap_peak = _fmm.march(
                    speed,
                    np.array([source]),
                    int(scheme == "mfmm"),
                    order,
                    combine,
                    radius,
                    None,
                    np.inf,
                )
                computed = f"{8 + 4 + 12 * heap_peak / pixels:.2f}"
            memory_rows.append([case, name, measured, computed])
    table(
        f"time, {width}x{height}, one point source (best of {repeat}; CPU: this process's)",
        ["speed", "solver", "wall", "vs scikit-fmm", "CPU", "vs scikit-fmm", "Mpx/s (wall)"],
        rows,
    )
    table(
        "memory per pixel (bytes; RSS: peak resident growth during the call, output included)",
        ["speed", "solver", "RSS", "computed"],
        memory_rows,
    )


def accuracy(shape: tuple[int, int]) -> None:
    height, width = shape
    source = (width // 3, height // 2 + 7)
    y, x = np.mgrid[0:height, 0:width].astype(np.float64)
    k = 2.0 / width
    cases = {
        "perturbed": (
            1.0 + 1e-9 * np.random.default_rng(0).standard_normal(shape),
            np.hypot(x - source[0], y - source[1]),
        ),
        "gradient": (1.0 + k * x, gradient_exact(shape, source, k)),
    }
    solvers: dict[str, Callable[[np.ndarray], np.ndarray]] = {
        "scikit-fmm o1": lambda s: skfmm_point_source(s, source, 1),
        "scikit-fmm o2": lambda s: skfmm_point_source(s, source, 2),
        "fmm o1": lambda s: arrival_time(s, source, scheme="fmm", order=1),
        "fmm o2": lambda s: arrival_time(s, source, scheme="fmm", order=2),
    }
    for combine in ("min", "quadratic", "aligned"):
        for radius in (0, 2):
            solvers[f"mfmm o2 {combine} r={radius}"] = lambda s, c=combine, r=radius: arrival_time(
                s, source, combine=c, source_radius=r
            )
    solvers["mfmm o1 min r=0"] = lambda s: arrival_time(
        s, source, order=1, combine="min", source_radius=0
    )
    errors = {name: {} for name in solvers}
    for case, (speed, exact) in cases.items():
        for name, solve in solvers.items():
            e = np.abs(solve(speed) - exact)
            errors[name][case] = (e.mean(), e.max())
    ref = errors["scikit-fmm o2"]
    rows = []
    for name, by_case in errors.items():
        row = [name]
        for case in cases:
            l1, linf = by_case[case]
            row += [
                f"{l1:.4f} / {linf:.4f}",
                f"{l1 / ref[case][0]:.2f} / {linf / ref[case][1]:.2f}",
            ]
        rows.append(row)
    table(
        f"accuracy, {width}x{height} (L1 / Linf px vs exact; ratio to scikit-fmm order 2)",
        ["solver", "perturbed", "ratio", "gradient", "ratio"],
        rows,
    )


def _thin_line(shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A 5 px wide sine-shaped band, 100 times faster than the background, over 1/4 of the width."""
    height, width = shape
    y, x = np.mgrid[0:height, 0:width]
    centre = height * 0.4 + height * 0.08 * np.sin(x / (width / 12))
    mask = (np.abs(y - centre) <= 2.5) & (x >= width // 10) & (x < width // 10 + width // 4)
    speed = np.where(mask, 100.0, 1.0)
    tip = np.array([float(width // 10), float(np.round(centre[0, width // 10]))])
    return speed, mask, tip


def _suture_scene(shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    try:
        from suturekit.framework.imageops import auto_polarity, to_gray
        from suturekit.framework.potential import potential_image
        from suturekit.framework.synth import generate_scene
        from suturekit.plugins.filters import frangi
    except ImportError:
        return None
    height, width = shape
    scene = generate_scene(7, "porcine", size=(width, height))
    gray = to_gray(scene.left)
    tip = np.asarray(scene.truth["left"]["centerline_px"], np.float64)[0]
    response = frangi(gray, (1.0, 2.0, 3.0, 4.0), polarity=auto_polarity(gray, tip))
    speed = 1.0 / potential_image(response, form="ridge")
    return speed, response > 0.05, tip


def stopped_on_component(speed, mask, tip, scheme) -> np.ndarray:
    """What the plugins do: build the tip's mask component, march until it is frozen."""
    return arrival_time(speed, tip, scheme=scheme, stop_mask=source_component(mask, tip))


def _bundled_sample() -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """data/sample/left.png (1280x720) filtered with Frangi, the tip from its truth.json."""
    folder = Path(__file__).resolve().parents[1] / "data" / "sample"
    if not (folder / "left.png").exists():
        return None
    try:
        import cv2
        from suturekit.framework.imageops import auto_polarity, to_gray
        from suturekit.framework.potential import potential_image
        from suturekit.plugins.filters import frangi
    except ImportError:
        return None
    gray = to_gray(cv2.imread(str(folder / "left.png"), cv2.IMREAD_COLOR))
    tip = np.asarray(json.loads((folder / "truth.json").read_text())["left"]["tip_px"], np.float64)
    response = frangi(gray, (1.0, 2.0, 3.0, 4.0), polarity=auto_polarity(gray, tip))
    speed = 1.0 / potential_image(response, form="ridge")
    return speed, response > 0.05, tip


def early_stopping(shape: tuple[int, int], repeat: int, scene: bool) -> None:
    cases = {f"thin fast line {shape[1]}x{shape[0]}": _thin_line(shape)}
    sample = _bundled_sample()
    if sample is not None:
        cases["data/sample/left.png 1280x720 + Frangi"] = sample
    if scene:
        prepared = _suture_scene(shape)
        if prepared is not None:
            cases[f"synthetic suture {shape[1]}x{shape[0]} + Frangi"] = prepared
    rows = []
    for case, (speed, mask, tip) in cases.items():
        for scheme in ("fmm", "mfmm"):
            runs = {
                "full": partial(arrival_time, speed, tip, scheme=scheme),
                "stop": partial(stopped_on_component, speed, mask, tip, scheme),
            }
            best = best_times(runs, repeat)
            reached = np.isfinite(runs["stop"]()).mean()
            (full_wall, full_cpu), (stop_wall, stop_cpu) = best["full"], best["stop"]
            rows.append(
                [
                    case,
                    scheme,
                    f"{full_wall * 1e3:.0f} ms",
                    f"{stop_wall * 1e3:.1f} ms",
                    f"{stop_wall / full_wall:.3f}x",
                    f"{stop_cpu / max(full_cpu, 1e-9):.3f}x",
                    f"{reached:.1%}",
                ]
            )
    table(
        "early stopping on the tip's mask component (stop includes building the component)",
        ["image", "scheme", "full map", "early stop", "ratio (wall)", "ratio (CPU)", "reached"],
        rows,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", default="1920x1080", help="WIDTHxHEIGHT")
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--no-scene", action="store_true", help="skip the synthetic suture image")
    args = parser.parse_args()
    width, height = (int(v) for v in args.size.split("x"))
    fix_malloc_mmap_threshold()
    shape = (height, width)
    timing_and_memory(shape, args.repeat)
    accuracy(shape)
    early_stopping(shape, args.repeat, scene=not args.no_scene)


if __name__ == "__main__":
    main()
