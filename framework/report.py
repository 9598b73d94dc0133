"""Tables and plots for ``suturekit eval`` and ``suturekit ablate`` (markdown, CSV, PNG box plots).

Rows are the per-scene dicts of `suturekit.framework.scoring.score` (plus ``scene``,
``scenario``, ``exit_status``, ``time_s``, ``timings_s``, and ``variant`` in ablations).
"""
from __future__ import annotations

import csv
import io
import math
import os
import statistics
from collections.abc import Sequence
from pathlib import Path
from typing import Any

#: (row key, column label, how to aggregate) in the order the tables show them
COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("length_error_pct", "length err % mean", "mean_abs"),
    ("length_error_pct", "length err % max", "max_abs"),
    ("length_error_mm", "length err mm mean", "mean_abs"),
    ("centerline_error_px", "2D err px mean", "mean"),
    ("centerline_error_max_px", "2D err px max", "max"),
    ("end_error_px", "end err px median", "median"),
    ("tip_error_px", "tip err px median", "median"),
    ("shape_error_mm", "shape err mm mean", "mean"),
    ("time_s", "s / pair median", "median"),
)


def _values(rows: Sequence[dict[str, Any]], key: str, ok_only: bool = True) -> list[float]:
    out = []
    for r in rows:
        if ok_only and r.get("exit_status", 1) != 0:
            continue
        v = r.get(key)
        if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
            out.append(float(v))
    return out


def aggregate(rows: Sequence[dict[str, Any]], key: str, how: str) -> float | None:
    vals = _values(rows, key, ok_only=key != "time_s")
    if not vals:
        return None
    if how == "mean_abs":
        return statistics.fmean(abs(v) for v in vals)
    if how == "max_abs":
        return max(abs(v) for v in vals)
    if how == "max":
        return max(vals)
    if how == "median":
        return statistics.median(vals)
    return statistics.fmean(vals)


def success_rate(rows: Sequence[dict[str, Any]]) -> float:
    return sum(1 for r in rows if r.get("success")) / len(rows) if rows else 0.0


def group_stats(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    stats: dict[str, Any] = {"scenes": len(rows), "success_rate": success_rate(rows)}
    for key, label, how in COLUMNS:
        stats[label] = aggregate(rows, key, how)
    return stats


def _fmt(v: Any) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}"
    return str(v)


def markdown_table(groups: dict[str, dict[str, Any]], first: str) -> str:
    labels = [label for _, label, _ in COLUMNS if any(g.get(label) is not None for g in groups.values())]
    head = [first, "scenes", "success %"] + labels
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, g in groups.items():
        cells = [name, str(g["scenes"]), f"{100 * g['success_rate']:.1f}"] + [_fmt(g.get(lb)) for lb in labels]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def by_scenario(rows: Sequence[dict[str, Any]]) -> dict[str, list[dict[str, Any]]]:
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(str(r.get("scenario", "unknown")), []).append(r)
    return dict(sorted(groups.items()))


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def boxplot(path: Path, series: dict[str, list[float]], title: str, ylabel: str) -> None:
    """A box plot per series (like the paper's Fig. 10 and 13), written atomically as PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [n for n, v in series.items() if v]
    fig, ax = plt.subplots(figsize=(max(4.0, 0.9 * len(names) + 2), 3.6), dpi=110)
    if names:
        ax.boxplot([series[n] for n in names], showmeans=True)
        ax.set_xticks(range(1, len(names) + 1), names, rotation=30, ha="right", fontsize=8)
    ax.set_title(title, fontsize=10)
    ax.set_ylabel(ylabel)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    tmp = path.with_name(f".{path.stem}.tmp{os.getpid()}.png")
    fig.savefig(tmp)
    plt.close(fig)
    os.replace(tmp, path)


def write_eval_report(out: Path, rows: Sequence[dict[str, Any]], summary: dict[str, Any], title: str) -> str:
    """eval.md (tables per scenario and overall) and box plots; returns the overall table."""
    out.mkdir(parents=True, exist_ok=True)
    groups = {name: group_stats(rs) for name, rs in by_scenario(rows).items()}
    groups["overall"] = group_stats(rows)
    table = markdown_table(groups, "scenario")
    failures = [f"- {r['scene']}: {r.get('error', '')}" for r in rows if r.get("exit_status", 1) != 0]
    text = f"# {title}\n\n{table}\n"
    detection = summary.get("detection")
    if detection:
        text += "\n## Tip detection (IoU >= 0.5, 32 px boxes at 640x480; Table II)\n\n" + detection_table(detection) + "\n"
    if failures:
        text += "\n## Failures\n\n" + "\n".join(failures) + "\n"
    text += "\n![length error](length_error.png)\n![2D error](centerline_error.png)\n"
    _atomic_write(out / "eval.md", text)
    scen = by_scenario(rows)
    boxplot(out / "length_error.png", {k: [abs(v) for v in _values(v_, "length_error_pct")] for k, v_ in scen.items()},
            "3D length error per scenario", "|error| % of length")
    boxplot(out / "centerline_error.png", {k: _values(v_, "centerline_error_px") for k, v_ in scen.items()},
            "2D centreline error per scenario", "mean error px")
    return table


def detection_table(detection: dict[str, Any]) -> str:
    lines = ["| scenario | images | precision % | recall % | F1 % | median tip error px |", "|---|---|---|---|---|---|"]
    groups = {**detection.get("scenarios", {}), "overall": detection.get("overall", {})}
    for name, d in groups.items():
        if not d:
            continue
        lines.append(
            f"| {name} | {d['images']} | {100 * d['precision']:.2f} | {100 * d['recall']:.2f} | {100 * d['f1']:.2f} | {_fmt(d['median_tip_error_px'])} |"
        )
    return "\n".join(lines)


def write_ablation_report(out: Path, ablation: Any, rows: Sequence[dict[str, Any]]) -> str:
    """report.md, report.csv and box plots per variant; returns the one-line ranking."""
    out.mkdir(parents=True, exist_ok=True)
    names = [v.name for v in ablation.variants]
    per_variant = {n: [r for r in rows if r.get("variant") == n] for n in names}
    groups = {n: group_stats(rs) for n, rs in per_variant.items()}
    stage_names = sorted({k for r in rows for k in (r.get("timings_s") or {}) if k != "total"})
    for n, rs in per_variant.items():
        for stage in stage_names:
            vals = [r["timings_s"][stage] for r in rs if r.get("timings_s") and stage in r["timings_s"]]
            groups[n][f"t {stage} ms"] = 1000 * statistics.median(vals) if vals else None

    def rank_key(n: str) -> tuple[float, float]:
        err = groups[n].get("length err % mean")
        return (-groups[n]["success_rate"], err if err is not None else math.inf)

    ranked = sorted(names, key=rank_key)
    ranking = "ranking (success, then mean length error): " + " > ".join(ranked)

    text = [f"# Ablation: {ablation.name}", "", ranking, "", markdown_table(groups, "variant"), ""]
    if stage_names:
        head = ["variant"] + [f"{s} ms" for s in stage_names]
        text += ["## Time per stage (median per pair)", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for n in names:
            text.append("| " + " | ".join([n] + [_fmt(groups[n].get(f"t {s} ms")) for s in stage_names]) + " |")
        text.append("")
    text += ["## Per scenario", ""]
    for scen, rs in by_scenario(rows).items():
        text += [f"### {scen}", "", markdown_table({n: group_stats([r for r in rs if r.get("variant") == n]) for n in names}, "variant"), ""]
    failures = [f"- {r['variant']} / {r['scene']}: {r.get('error', '')}" for r in rows if r.get("exit_status", 1) != 0]
    if failures:
        text += ["## Failures", ""] + failures + [""]
    text += ["![length error](length_error.png)", "![2D error](centerline_error.png)", ""]
    _atomic_write(out / "report.md", "\n".join(text))

    buf = io.StringIO()
    columns = ["variant", "scenes", "success_rate"] + [lb for _, lb, _ in COLUMNS] + [f"t {s} ms" for s in stage_names]
    writer = csv.writer(buf)
    writer.writerow(columns)
    for n in names:
        writer.writerow([n] + [groups[n].get(c) if groups[n].get(c) is not None else "" for c in columns[1:]])
    _atomic_write(out / "report.csv", buf.getvalue())
    boxplot(out / "length_error.png", {n: [abs(v) for v in _values(rs, "length_error_pct")] for n, rs in per_variant.items()},
            "3D length error per variant", "|error| % of length")
    boxplot(out / "centerline_error.png", {n: _values(rs, "centerline_error_px") for n, rs in per_variant.items()},
            "2D centreline error per variant", "mean error px")
    return ranking
