"""The two views' traces checked against each other: the thread's other end lies on one rectified
row in both views (the rows of rectified views are epipolar lines, Section IV-C).

Traced alone, a view can go astray: from the tip onto a short clutter line beside it (a highlight
or fat edge where the thread is faint), or past the end onto a crease. The other view usually
does not make the same mistake, and the rows tell: the two ends lie tens or hundreds of rows
apart, where two sound traces differ by a few (their end errors along the thread). Then each
view is traced again from ends on the other view's end row (`ends_on_row`, `stereo_retrace`),
and one new trace may be kept: one that shares the most rows with the other view
(`row_agreement`), no fewer than before, and ends on that row (the tracer's own cuts did not
move it away) — preferably one longer than before (the view had taken a wrong, short line),
else, where the two traces mostly agreed, a shorter one (the view ran past the end). A longer one
must also answer the filter along what it adds: past the end both views can show the same crease
on the same rows. The pure functions take numpy arrays and points (x, y) in rectified pixels.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ._centerline import _arc_length, polyline_length


def row_agreement(a: np.ndarray, b: np.ndarray) -> float:
    """How well two centrelines (N, 2) of rectified views cover the same rows: the rows (rounded
    y) either passes through, intersection over union, in [0, 1]. Two traces of one thread pass
    through the same rows; a trace that went astray covers rows the other does not."""
    rows_a = _rows(a)
    rows_b = _rows(b)
    union = np.union1d(rows_a, rows_b)
    return float(len(np.intersect1d(rows_a, rows_b)) / len(union)) if len(union) else 0.0


def _rows(line: np.ndarray) -> np.ndarray:
    """The integer rows a polyline passes through (its segments filled in, however long)."""
    y = np.asarray(line, dtype=np.float64).reshape(-1, 2)[:, 1]
    if len(y) == 0:
        return np.zeros(0, np.int64)
    lo, hi = np.minimum(y[:-1], y[1:]), np.maximum(y[:-1], y[1:])
    spans = [np.arange(np.round(a), np.round(b) + 1) for a, b in zip(lo, hi)] or [np.round(y)]
    return np.unique(np.concatenate(spans).astype(np.int64))


def ends_on_row(
    time: np.ndarray, response: np.ndarray, mask: np.ndarray, row: float, x_range: tuple[float, float],
    *, row_tolerance: int = 2, count: int = 6, long_run_px: int = 12,
) -> list[tuple[int, int]]:
    """Candidate ends on a rectified ``row``: the mask pixels the front reached (finite
    ``time``) within ``row_tolerance`` rows of it and within ``x_range`` (x0, x1), one per run
    of such pixels along each row — the one with the strongest response, where the thread
    crosses; of the band's rows one per crossing (a few columns apart), the nearest the row of
    equals — the ``count`` strongest first. A run longer than ``long_run_px`` (the thread runs
    along the row there, and its end can lie anywhere along the run) also gives its two end
    pixels, ranked with its strongest."""
    height, width = time.shape
    y0, y1 = max(int(np.floor(row)) - row_tolerance, 0), min(int(np.ceil(row)) + row_tolerance + 1, height)
    x0, x1 = max(int(np.floor(x_range[0])), 0), min(int(np.ceil(x_range[1])) + 1, width)
    if y0 >= y1 or x0 >= x1:
        return []
    usable = mask[y0:y1, x0:x1] & np.isfinite(time[y0:y1, x0:x1])
    found: list[tuple[float, int, int]] = []
    for dy, line in enumerate(usable):
        xs = np.flatnonzero(line)
        if len(xs) == 0:
            continue
        for run in np.split(xs, np.flatnonzero(np.diff(xs) > 1) + 1):
            values = response[y0 + dy, x0 + run]
            best = int(run[int(np.argmax(values))])
            found.append((float(values.max()), abs(y0 + dy - row), x0 + best, y0 + dy))
            if len(run) > long_run_px:  # the thread runs along the row: its end may be either end of the run
                found += [(float(values.max()), abs(y0 + dy - row), x0 + int(x), y0 + dy) for x in (run[0], run[-1])]
    found.sort(key=lambda f: (-f[0], f[1]))  # the strongest first, of equals the nearest the row
    kept: list[tuple[int, int]] = []
    for _, _, x, y in found:
        # one candidate per crossing: the band's rows of one crossing give pixels a few columns apart
        if all(abs(x - kx) > 2 * row_tolerance + 2 for kx, _ in kept):
            kept.append((x, y))
            if len(kept) == count:
                break
    return kept


def _weak_extension(line: np.ndarray, old_length: float, line_response: Callable[[np.ndarray], np.ndarray],
                    reference: float, ratio: float, own: bool = False) -> bool:
    """Whether the part of ``line`` beyond ``old_length`` (arc) answers less than ``ratio``
    times ``reference`` (the median response along the view's old trace); ``line_response``
    gives the response along a whole line. With ``own`` the reference is the lesser of that and
    the median along ``line``'s own first ``old_length`` (a retrace of a thick thread may run
    along its edge, where the response is lower than on the old trace's axis)."""
    added = _arc_length(line) > old_length
    if not added.any():
        return False
    response = line_response(line)
    if own and not added.all():
        reference = min(reference, float(np.median(response[~added])))
    return float(np.mean(response[added])) < ratio * reference


def _end_row_window(
    lines: dict[str, np.ndarray], tips: dict[str, np.ndarray], view: str, slack: float, margin_px: float,
) -> tuple[float, tuple[float, float]]:
    """Where ``view`` is searched for the other view's end: that end's row, and the columns the
    tips' disparity allows there (± ``slack`` of it + ``margin_px``)."""
    guide = lines[other_view(view)]
    disparity = float(tips["left"][0] - tips["right"][0])
    reach = slack * abs(disparity) + margin_px
    centre = guide[-1, 0] - disparity if view == "right" else guide[-1, 0] + disparity  # x_right = x_left - d
    return float(guide[-1, 1]), (centre - reach, centre + reach)


def other_view(view: str) -> str:
    """The other of the two views."""
    return "right" if view == "left" else "left"


def _ends_on(line: np.ndarray, row: float, accept_px: float) -> bool:
    return len(line) >= 2 and abs(line[-1, 1] - row) <= accept_px


@dataclass(frozen=True)
class StereoDecision:
    """What `stereo_retrace` decided: the view traced again (None: the views agree; "": they
    disagree and no new trace was kept), the end it was traced from, and the two views' row
    agreement before and after."""

    view: str | None
    end: tuple[int, int] | None = None
    agreement_before: float = float("nan")
    agreement_after: float = float("nan")


def stereo_retrace(
    centerlines: dict[str, np.ndarray],
    tips: dict[str, np.ndarray],
    candidates: Callable[[str, float, tuple[float, float]], list[tuple[int, int]]],
    retrace: Callable[[str, tuple[int, int]], tuple[np.ndarray, Any] | None],
    *,
    row_px: float = 20.0,
    shorten_row_px: float = 0.0,
    past_agreement: float = 0.8,
    agreement_tie: float = 0.005,
    accept_px: float = 8.0,
    disparity_slack: float = 0.25,
    disparity_margin_px: float = 20.0,
    response_along: Callable[[str, np.ndarray], np.ndarray] | None = None,
    weak_extension: float = 0.2,
    weak_own: bool = False,
    retrace_uncut: Callable[[str, tuple[int, int]], tuple[np.ndarray, Any] | None] | None = None,
    retrace_faint: Callable[[str, tuple[int, int]], tuple[np.ndarray, Any] | None] | None = None,
) -> tuple[StereoDecision, Any]:
    """Check the two views' traces against each other and trace one again where they disagree.

    ``centerlines``: {"left", "right"} → (N, 2) rectified centreline, tip → end; ``tips`` the
    two tips (x, y). When the ends' rows differ by more than ``row_px``, each view is traced
    again from candidate ends on the other view's end row: ``candidates(view, row, (x0, x1))``
    gives them, within the columns the tips' disparity allows there (± ``disparity_slack`` of
    it + ``disparity_margin_px``: the disparity along a thread changes with its depth), and
    ``retrace(view, end)`` traces the view down from one: (the new centreline, anything the
    caller wants back), or None where that fails. A new centreline counts if its end lies
    within ``accept_px`` rows of the target row and

    - it is longer than the view's old one (the view had taken a wrong, shorter line: from the
      tip onto clutter, or it stopped on a faint stretch) and shares no fewer rows with the other
      view's (`row_agreement`) than before (two traces can cover the same rows, one running past
      the end and back up), or
    - it is shorter (the view ran past the end), shares more rows than before, and the two
      traces already shared ``past_agreement`` of their rows (one that went astray from the tip
      shares few).

    Of those sharing the most rows (within ``agreement_tie``), one that lengthens its view is
    kept, the longest; else the one sharing most. With ``response_along(view, line)`` (the
    view's filter response along a line), a lengthening is not an option where the part
    beyond the old length answers less than ``weak_extension`` times the old trace's median
    response (with ``weak_own``, or the new trace's own along the old length where that is lower):
    both views can show a crease or a fold on the rows past the end, and a view that
    stopped at the end would otherwise be lengthened onto it. With ``retrace_uncut(view, end)``
    (the same trace without the cut at a corner where another line joins), where no retrace will
    do and the two traces shared fewer than ``past_agreement`` of their rows (a view went
    astray, not past the end), those whose end the cuts moved off the row are traced that way
    and weighed alike: the other view's end vouches for the way past the corner (a bend seen
    nearly edge-on looks like a corner in one view, a shadow or crease touching it like a line
    that joins). With ``retrace_faint(view, end)`` (the same trace with its end read at a lower
    response level), a retrace whose end the end rule moved off the row is traced that way, and
    taken instead where it then ends on the row and is longer than the view's old trace (the
    thread fades towards its end in this view; the other view's end vouches for the stretch,
    and ``weak_extension`` still weighs it). Returns the decision and the kept trace's
    payload, or None (keep both).
    """
    lines = {v: np.asarray(centerlines[v], np.float64) for v in ("left", "right")}
    rows_apart = abs(lines["left"][-1, 1] - lines["right"][-1, 1])
    if rows_apart <= row_px:
        return StereoDecision(None), None
    before = row_agreement(lines["left"], lines["right"])
    options = []  # (view, row agreement, length, grows, end, payload)
    cut_off = []  # (view, end): retraces whose end the cuts moved off the row
    reference: dict[str, float] = {}

    def weigh(view: str, end: tuple[int, int], found: tuple[np.ndarray, Any] | None) -> None:
        if found is None:
            return
        line, payload = found
        guide = lines[other_view(view)]
        if not _ends_on(line, float(guide[-1, 1]), accept_px):
            cut_off.append((view, end))
            return
        old_length = polyline_length(lines[view])
        score, length = row_agreement(line, guide), polyline_length(line)
        grows = length > old_length
        # a longer trace may share as many rows as before (two traces can cover the same
        # rows, one running past the end and back up); a shorter one must share more, and
        # only where the traces mostly agreed (it ran past the end, not astray)
        shares_enough = score >= before if grows else (score > before >= past_agreement and rows_apart > shorten_row_px)
        if shares_enough and grows and response_along is not None:
            if view not in reference:  # the old trace's median response, once per view
                reference[view] = float(np.median(response_along(view, lines[view])))
            shares_enough = not _weak_extension(
                line, old_length, lambda points: response_along(view, points), reference[view], weak_extension, weak_own
            )
        if shares_enough:
            options.append((view, score, length, grows, end, payload))

    for view in ("left", "right"):
        row = float(lines[other_view(view)][-1, 1])
        for end in candidates(view, *_end_row_window(lines, tips, view, disparity_slack, disparity_margin_px)):
            found = retrace(view, end)
            if retrace_faint is not None and found is not None and not _ends_on(found[0], row, accept_px):
                faint = retrace_faint(view, end)
                if faint is not None and _ends_on(faint[0], row, accept_px) and polyline_length(faint[0]) > polyline_length(lines[view]):
                    found = faint
            weigh(view, end, found)
    if not options and retrace_uncut is not None and before < past_agreement:
        for view, end in cut_off[:]:  # only where no retrace with the cuts will do, and a view went astray
            weigh(view, end, retrace_uncut(view, end))
    if not options:
        return StereoDecision("", None, before, before), None
    top = max(o[1] for o in options)
    near = [o for o in options if o[1] >= top - agreement_tie]
    # of the traces sharing (nearly) the most rows: one that lengthens a view, the longest
    view, score, _, _, end, payload = max(near, key=lambda o: (o[3], o[2] if o[3] else o[1]))
    return StereoDecision(view, end, before, score), payload


def shorten_past_end(
    centerlines: dict[str, np.ndarray],
    tips: dict[str, np.ndarray],
    view: str,
    candidates: Callable[[str, float, tuple[float, float]], list[tuple[int, int]]],
    retrace: Callable[[str, tuple[int, int]], tuple[np.ndarray, Any] | None],
    *,
    min_shortening_px: float = 20.0,
    past_agreement: float = 0.8,
    agreement_tie: float = 0.005,
    accept_px: float = 8.0,
    disparity_slack: float = 0.25,
    disparity_margin_px: float = 20.0,
) -> tuple[tuple[int, int] | None, Any]:
    """After `stereo_retrace` lengthened the other view to ``view``'s end row, ``view`` itself
    may have run past the end: both views can go wrong at once, one stopping short and the
    other running on, and once the short one reaches the end, their end rows agree. ``view``
    is traced again from candidate ends on the other view's (new) end row; a new trace is kept
    if it ends on that row, is at least ``min_shortening_px`` shorter than before (not a few
    px of end jitter) and shares more rows with the other view than before (by
    ``agreement_tie``), where the two already shared ``past_agreement`` of them. Returns the
    end it was traced from and its payload, or (None, None)."""
    lines = {v: np.asarray(centerlines[v], np.float64) for v in ("left", "right")}
    guide = lines[other_view(view)]
    row = float(guide[-1, 1])
    before = row_agreement(lines[view], guide)
    if before < past_agreement:
        return None, None
    old_length = polyline_length(lines[view])
    best: tuple[float, tuple[int, int], Any] | None = None
    for end in candidates(view, *_end_row_window(lines, tips, view, disparity_slack, disparity_margin_px)):
        found = retrace(view, end)
        if found is None or not _ends_on(found[0], row, accept_px):
            continue
        line, payload = found
        score = row_agreement(line, guide)
        shorter = polyline_length(line) <= old_length - min_shortening_px
        if shorter and score > before + agreement_tie and (best is None or score > best[0]):
            best = (score, end, payload)
    return (None, None) if best is None else (best[1], best[2])
