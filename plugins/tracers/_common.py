"""What both tracers share: the result type, the parameters, the input checks and the last steps
(path checks, centreline refinement, end placement)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from pydantic import Field
from suturekit.framework.errors import ReconstructionError
from suturekit.framework.plugin import Params

from ._centerline import (
    locate_end,
    polyline_length,
    refine_centerline,
    resample_polyline,
    twin_spread,
)
from ._corner import first_corner, junction_corner
from ._detour import cut_detours
from ._extent import thread_extent
from ._thread import ThreadComponent, local_halfwidth, off_thread_fraction, thread_component
from ._walk import arrival_slope, pixel_of


@dataclass(frozen=True)
class Trace:
    """A traced thread in one view (rectified pixels, (x, y)).

    ``centerline``: the sub-pixel centreline, tip → end, (N, 2) float64. ``end``: the refined
    other end (the centreline's last point). ``turning_point``: where front propagation turned
    (Fig. 5; the geodesic tracer has none and repeats the end). ``contour``: the raw pixel path,
    tip → end, (K, 2) float64. ``front``: the front-propagation walk, tip first (empty for the
    geodesic tracer).
    """

    centerline: np.ndarray
    end: np.ndarray
    turning_point: np.ndarray
    contour: np.ndarray
    front: np.ndarray


class TracerParams(Params):
    """Parameters both tracers share."""

    snap_px: int = Field(6, ge=0, le=50, description="the tip may lie this far (px) from the mask; farther, it is on background")
    bridge_px: int = Field(2, ge=0, le=10, description="the tip's mask component bridges gaps up to about twice this (px), and the traced path may pass this far from the mask")
    min_length_px: float = Field(10.0, ge=1, description="a centreline shorter than this (px) is no thread")
    max_off_thread: float = Field(0.2, ge=0, le=1, description="largest fraction of the traced path allowed off the thread's mask")
    spacing_px: float = Field(1.0, gt=0, le=20, description="centreline sample spacing (px)")
    keypoints: int | None = Field(None, ge=2, description="if set, resample the centreline to exactly this many key points (Algorithm 2 line 16)")
    smoothing_px: float = Field(2.0, ge=0, le=20, description="Gaussian smoothing along the centreline, σ in px")
    halfwidth_px: float = Field(6.0, gt=0, le=30, description="half-width (px) of the response profile sampled across the thread to find its ridge")
    twin_ridges: bool = Field(True, description="a thread whose response mostly shows a ridge along each rim and a valley between (a dark thread with a specular stripe on its axis) is centred between the two, and its end found on the rims (`_twin`); off: the nearest ridge, as for any thread")
    twin_rim_walk_px: float = Field(0.0, ge=0, le=300, description="with twin_ridges and stereo_check: where both views' threads are twin-ridged, each centreline is carried on past its end while both rims go on at end_level of their level before it, at most this far (px), kept if the two new ends lie within appearance_row_px rows, else the walk past the other's end row cut back to it (`walk_on_rims`, `rim_walks`: the two rims' arrival times differ, so the latest pixel can lie on the slower rim short of the end; 0: off)")
    on_level: float = Field(0.4, ge=0, lt=1, description="a point counts as off the thread where the filter response is below this fraction of the thread's ridge level, and end candidates must reach it (0: the mask alone)")
    fade_relays: int = Field(4, ge=0, le=20, description="the far end found as the latest thread pixel in arrival time (geodesic's end; front-back's extend and candidates) is carried on along a thread that fades towards its far end at most this many times, each time at the ridge level measured near the end found (`relay_thread_end`; 4, measured on the tuning scenes and bench seeds; 0: the tip's ridge level only)")
    fade_floor: float = Field(0.2, gt=0, le=1, description="with fade_relays: a relay stops where the ridge level near the end has fallen below this fraction of the tip's")
    max_slowdown: float = Field(20.0, gt=1, description="end candidates must have been crossed by the front at most this many times slower than the thread's pace (arrival-map slope, eq. 12)")
    end_inset: float = Field(2.75, ge=0, le=10, description="the end lies this many half-widths of the response inside where the response falls along the axis (1: a clean rounded end; 2.75, measured on the synthetic scenes: the entry hole darkens past the end; 0: where it falls)")
    end_inset_bright: float | None = Field(None, ge=0, le=10, description="with the rectified image wired (input 'image'): end_inset for a thread brighter than its background in luma at the tip; a puncture is dark, so it prolongs a dark thread's response past the end (what end_inset allows for) but not a bright one's (1: a clean rounded end; None: end_inset always)")
    end_inset_floor_px: float = Field(0.0, ge=0, le=10, description="end_inset counts the half-widths of the response less this many px (the filter's own blur, not the thread's width): the end lies end_inset x (half-width - this) inside where the response falls, as what lies past a real end (its cap, a puncture) grows with the thread's width (0: whole half-widths)")
    end_level: float = Field(0.5, ge=0, le=1, description="the end is where the response along the axis falls below this fraction of the thread's ridge level (0: keep the traced end)")
    tail_widening: float = Field(2.0, ge=0, le=10, description="with tail_level: points where the response is more than this many times as wide as along the thread do not count as thread either (a blob or puncture past the end; 0: width not checked)")
    max_turn_deg: float = Field(45.0, gt=0, le=180, description="when ends are weighed: a way down is thread only up to its first corner sharper than this between 8 px chords (the synthetic threads turn by at most ~40°)")
    tail_fade: float = Field(0.6, ge=0, lt=1, description="with tail_level: past the cut the thread goes on while its response mass stays at least this fraction of the few px before (a gradual fade, not a step down onto clutter; 0: no)")
    hook_px: float = Field(25.0, ge=0, le=200, description="the centreline is cut at a corner sharper than hook_turn_deg within this many px of its end (a hook onto a blob or crease beside the end; 0: no cut)")
    hook_turn_deg: float = Field(25.0, gt=0, le=180, description="a hook turns by more than this between 8 px chords (the synthetic threads turn by at most 15° in their last 25 px)")
    end_last_fall: bool = Field(True, description="the end is at the last fall of the response below end_level near the traced end, not the first (a faint stretch just before a brighter end)")
    tail_level: float = Field(0.4, ge=0, lt=1, description="the centreline is cut where the response summed across it falls below this fraction of its median along the path and stays below (the path ran on past the end onto clutter; `thread_extent`; 0: no cut)")
    detour_px: float = Field(45.0, ge=0, le=200, description="a stretch of a way down to the tip (the traced path, and each candidate end's) that swings off the thread's line and rejoins it, the chord between them at most this long (px), on the thread's mask and along the path's heading before and after, and the stretch at least detour_ratio times the chord (+4 px), is replaced by the chord (a swing into a blob or patch beside the thread; `cut_detours`; 0: off)")
    detour_ratio: float = Field(1.1, gt=1, le=10, description="with detour_px: a detour is at least this many times as long as its chord (1.1, measured on the tuning seeds: no truth centreline has such a stretch)")
    junction_turn_deg: float = Field(50.0, gt=0, le=180, description="the centreline is cut at its first turn sharper than this (between 12 px chords) where another line joins the thread's mask (a run of it on a 10 px circle that the path does not pass through): the path turned off the thread's end onto a crease or a line touching it (`junction_corner`; on the six tuning seed sets the truth centrelines turn by at most 43° there; 50, measured on them: 45 also cut a thread turning at a crossing, 55 and 60 won no more; 180: no cut)")
    stereo_check: bool = Field(True, description="after both views are traced, the ends' rectified rows are compared: more than stereo_row_px apart, a view went astray; each is traced again from ends on the other's end row and one new trace kept — one longer than before (it took a wrong, short line), else one shorter where the traces mostly agreed (it ran past the end) — if it ends on that row and shares more rows with the other view (`stereo_retrace`)")
    stereo_row_px: float = Field(15.0, gt=0, le=1000, description="with stereo_check: the ends' rows may differ by this much (px) before a view counts as astray (sound traces differ by a few: their end errors along the thread); a view is traced shorter only where they differ by more than stereo_shorten_row_px")
    stereo_shorten_row_px: float = Field(20.0, gt=0, le=1000, description="with stereo_check: a view is traced shorter (it ran past the end) only where the ends' rows differ by more than this (px): cutting a sound trace to a short one's row costs more than lengthening a short one (15 and 20, measured on the tuning scenes and bench seeds)")
    stereo_past_agreement: float = Field(0.8, ge=0, le=1, description="with stereo_check: a view is traced shorter (it ran past the end) only where the two traces shared at least this fraction of their rows (`row_agreement`; one that went astray from the tip shares few)")
    stereo_weak_extension: float = Field(0.2, ge=0, lt=1, description="with stereo_check: a view is traced longer only where the added part's mean response reaches this fraction of the median response along its old trace (both views can show a crease past the end; 0: not checked)")
    stereo_weak_own: bool = Field(False, description="with stereo_weak_extension: the added part is weighed against the lesser of the old trace's median response and the new trace's own along the old length (a retrace of a thick, braided thread may run along its edge, where the response is lower than on the old trace's axis; on in best)")
    stereo_past_end: bool = Field(True, description="with stereo_check: after a view was traced longer to the other view's end row, the other view is traced again from the new end row and kept shorter if that cuts at least 20 px and it then shares more rows (`shorten_past_end`: one view stopped short and the other ran past the end, and the lengthening made their end rows agree)")
    stereo_end_level: float | None = Field(0.2, ge=0, le=1, description="with stereo_check: a view traced again from the other view's end row whose end the end rule (end_level) moves off that row is traced once more with its end read at this fraction of the ridge level, and taken where it then ends on the row and is longer than before (the thread fades towards its end in this view; the other view's end vouches for the stretch, stereo_weak_extension still weighs it; None or >= end_level: not tried)")
    stereo_accept_px: float = Field(8.0, gt=0, le=100, description="with stereo_check: a view traced again counts as ending on the other view's end row where its end lies within this many rows of it (its own end rules may stop it a little short of the other's end, where the thread fades)")
    stereo_uncut_junction: bool = Field(True, description="with stereo_check: a view traced again from the other view's end row whose new end the junction cut (junction_turn_deg) moves off that row is traced once more without that cut (the other view's end vouches for the way; a bend seen nearly edge-on looks like a corner, a shadow touching it like a line that joins)")
    appearance_level: float = Field(0.0, ge=0, lt=1, description="with stereo_check and the rectified image wired: where both views' centrelines end in a stretch whose colour contrast against the local background has dropped below this fraction of the thread's own (projected on it) after a stretch at the thread's, and the two cut ends lie on one rectified row (appearance_row_px), both are cut there (`appearance_extent`: the path ran on past the end along a faint line, which the saturating filter response does not tell from the thread; 0: off)")
    appearance_inset: float = Field(1.0, ge=0, le=10, description="with appearance_level: the cut end lies this many half-widths of the response before the first point that no longer looks like the thread (the contrast is measured across the thread's blur)")
    appearance_row_px: float = Field(3.0, gt=0, le=100, description="with appearance_level: the two views' cut ends' rectified rows may differ by at most this (px), else neither view is cut")
    appearance_two_sided: bool = Field(False, description="with appearance_level: the contrast is taken against each side's band on its own and the lesser counts (a line stands out from both sides; the edge of a fat band or a highlight that a trace ran on along, from one only)")
    appearance_reference: float = Field(0.8, gt=0, le=1, description="with appearance_level: the thread's own contrast is the median over this first fraction of the centreline (a long run past the end must not make up the reference: 0.5 with appearance_two_sided in best)")
    appearance_min_consistency: float = Field(0.85, ge=0, le=1, description="with appearance_level: a thread whose contrast is one colour direction (within 37°) at fewer than this fraction of its reference points (a dark scene, a thread over changing ground) is not cut (0.8 in best: a thread over a highlight's glare reads a little less consistently)")
    appearance_deep_level: float | None = Field(None, le=1, description="with appearance_level: a final run at least 20 points long whose median match is at most this is cut without the thread's full contrast just before it (a trace that ran on over ground of another colour matches about 0 or less; a thread fading into the tissue keeps some of its contrast); None: off (0 in best)")
    appearance_step: float | None = Field(None, gt=0, lt=1, description="with appearance_level: also where both views' centrelines end, after a dip of the contrast match to half at a gap, in a stretch (15 points to a quarter of the line) that matches the thread at half or more but for three quarters of it at most this fraction of the stretch before the dip (a fainter line touching the thread's end: a clutter stroke the trace ran on along), on a thread whose own match stays above that at 0.8 of its points, both are cut at the gap (`appearance_run`, `_extent._step_down`); None: off (0.85 in best)")
    appearance_deep_row_px: float = Field(12.0, gt=0, le=100, description="with appearance_deep_level: where both views' final runs are deep ones, their cut ends' rectified rows may differ by this much (px; each view's cut is where its own contrast drops, a few px apart along a thread that fades into the tissue, and the matcher carries the disparity past the shorter one)")
    end_contrast_weight: float = Field(0.0, ge=0, le=1, description="with stereo_check and the rectified image wired: after both views are traced, each view's end is moved this fraction of the way to where the image's own contrast along the thread's axis ends (`contrast_end`: the peak colour contrast over the local background falls below half its level before the end, end_contrast_inset half-widths of the thread in the image plus end_contrast_offset_px back); the response's end errs with the filter's blur and a puncture, the image's with texture and light (0: the response's end alone; 0.5 in best)")
    end_contrast_inset: float = Field(2.7, ge=0, le=10, description="with end_contrast_weight: the contrast end lies this many of the thread's half-widths in the image, plus end_contrast_offset_px, back from where its contrast falls to half (a thread entering the tissue narrows and darkens past the entry point over about its width)")
    end_contrast_offset_px: float = Field(0.4, ge=-10, le=10, description="with end_contrast_weight: px added to end_contrast_inset's half-widths (negative: the end lies nearer where the contrast falls)")
    end_contrast_inset_bright: float | None = Field(None, ge=0, le=10, description="with end_contrast_weight and the image wired: end_contrast_inset for a thread brighter than its background in luma at the tip (a dark puncture prolongs a dark thread's contrast past the end, not a bright one's; None: end_contrast_inset always)")
    end_contrast_offset_bright_px: float | None = Field(None, ge=-10, le=10, description="with end_contrast_weight and the image wired: end_contrast_offset_px for a thread brighter than its background at the tip (None: end_contrast_offset_px always)")
    end_black_likeness: float | None = Field(None, ge=-10, le=10, description="with the image wired and the bright settings (end_inset_bright, end_contrast_inset_bright, end_contrast_offset_bright_px): a view takes the dark end settings where a black spot looks at least this much like the thread in the grey the filter used (its output `black_likeness`: a black spot's contrast against the background along the thread's colour direction, as a multiple of the thread's own; the colour the two views agreed on where they read different ones), else the bright ones, instead of by the thread's luma polarity (which counts where the filter read no colour: grey='luma'). A dark puncture prolongs a thread's response past its end only where it looks like the thread: a dark thread on a light board reads about 2, a blue thread on a dark green board (darker than it in luma) 0 or less (1 in best: black as thread-like as the thread; None: the luma polarity)")
    end_contrast_max_shift_px: float = Field(20.0, gt=0, le=100, description="with end_contrast_weight: a contrast end farther than this from the traced end is not used (it measured something else)")
    silhouette_centre: bool = Field(False, description="with stereo_check and the rectified image wired: after both views are traced, each view's centreline is moved across the thread to the middle of its silhouette in the image (`_silhouette`: where the colour departs from the ground's on either side): the response's ridge sits on the darker side of a thread lit from one side or striped off its axis, up to half its width off, and a bent thread's 3D length inherits that; with anchor_tip the tip stays and the move grows over silhouette_anchor_px")
    silhouette_reach_px: float = Field(11.0, ge=8, le=40, description="with silhouette_centre: how far across the thread the image is read either side (px); the ground colour is taken from the outer 4 px of it and the thread's edges looked for within all but the outer 6 px, so it should exceed the thread's half-width by 6 px or more (the synthetic threads are at most about 10 px wide at 1280x720)")
    silhouette_anchor_px: float = Field(10.0, ge=0, le=100, description="with silhouette_centre and anchor_tip: the arc length (px) from the tip over which the move grows from none to its full value")
    anchor_tip: bool = Field(False, description="the centreline starts at the given tip (sub-pixel), as the tip detector placed it, not where the refined path's first point landed (the path starts from the tip's pixel and the ridge refinement and smoothing move its first points); off: the paper's back propagation down to the tip's pixel")


def check_inputs(
    time: np.ndarray, response: np.ndarray, mask: np.ndarray, tip: Any, valid: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[int, int]]:
    """Validate shapes; return the arrays (the mask cut to ``valid`` if given) and the tip pixel.
    Bad shapes are ValueError (a bug in the wiring); a tip the front never left from is a
    ReconstructionError."""
    time = np.asarray(time, dtype=np.float64)
    response = np.asarray(response)
    mask = np.asarray(mask, dtype=bool)
    if time.ndim != 2 or response.shape != time.shape or mask.shape != time.shape:
        raise ValueError(
            f"time, response and mask must be 2-D maps of one shape, got {time.shape}, {response.shape}, {mask.shape}"
        )
    if valid is not None:
        valid = np.asarray(valid, dtype=bool)
        if valid.shape != mask.shape:
            raise ValueError(f"valid must have the maps' shape {mask.shape}, got {valid.shape}")
        mask = mask & valid
    try:
        tip_px = pixel_of(tip, time.shape)
    except ValueError as exc:
        raise ReconstructionError(f"bad tip: {exc}") from None
    if not np.isfinite(time[tip_px[1], tip_px[0]]):
        raise ReconstructionError(f"the arrival map was not computed from the tip {tip_px}")
    return time, response, mask, tip_px


def given_end(time: np.ndarray, end: Any) -> tuple[int, int]:
    """The pixel of an end given to a tracer (``end=``): in the map and reached by the front,
    else a ReconstructionError."""
    try:
        x, y = pixel_of(end, time.shape)
    except ValueError as exc:
        raise ReconstructionError(f"bad end: {exc}") from None
    if not np.isfinite(time[y, x]):
        raise ReconstructionError(f"the front did not reach the given end ({x}, {y})")
    return x, y


def find_thread(mask: np.ndarray, tip_px: tuple[int, int], p: TracerParams) -> ThreadComponent:
    return thread_component(mask, tip_px, snap_px=p.snap_px, bridge_px=p.bridge_px)


def straighten(path: np.ndarray, thread: ThreadComponent, p: TracerParams) -> np.ndarray:
    """The pixel path with its detours off the thread's line cut (`cut_detours`, on the
    thread's gap-bridged region), unless ``detour_px`` is 0."""
    if p.detour_px <= 0:
        return path
    return cut_detours(path, thread.region, max_chord_px=p.detour_px, min_ratio=p.detour_ratio)


def walk_step(thread: ThreadComponent) -> int:
    """The walk's step radius: just over the thread's half-width near the tip (see `_walk`)."""
    return int(local_halfwidth(thread.pixels, thread.anchor)) + 1


def quick_pixels(
    time: np.ndarray,
    pixels: np.ndarray,
    max_slope: float,
    *,
    max_time: float = np.inf,
    response: np.ndarray | None = None,
    min_response: float = 0.0,
    around: tuple[int, int] | None = None,
    radius: int = 0,
) -> np.ndarray:
    """The subset of ``pixels`` (optionally only within ``radius`` of ``around``) whose arrival
    slope is at most ``max_slope`` (the pixels the front crossed at the thread's pace), whose
    arrival time is at most ``max_time`` and whose ``response`` is at least ``min_response``."""
    h, w = pixels.shape
    if around is None:
        x0, y0, x1, y1 = 0, 0, w, h
    else:
        x0, x1 = max(around[0] - radius, 0), min(around[0] + radius + 1, w)
        y0, y1 = max(around[1] - radius, 0), min(around[1] + radius + 1, h)
    ys, xs = np.nonzero(pixels[y0:y1, x0:x1])
    xs, ys = xs + x0, ys + y0
    out = np.zeros_like(pixels)
    if len(xs):
        keep = (arrival_slope(time, xs, ys) <= max_slope) & (time[ys, xs] <= max_time)
        if response is not None and min_response > 0:
            keep &= response[ys, xs] >= min_response
        out[ys[keep], xs[keep]] = True
    return out


def finish(
    contour: np.ndarray,
    response: np.ndarray,
    mask: np.ndarray,
    p: TracerParams,
    *,
    turning_point: np.ndarray | None = None,
    front: np.ndarray | None = None,
    tip: np.ndarray | None = None,
    region: np.ndarray | None = None,
) -> Trace:
    """Check the traced pixel path and turn it into the refined centreline: moved onto the ridge
    (`refine_centerline`), cut at a hook near its end (`first_corner`) and, given the thread's
    mask pixels ``region``, at a sharp turn where another line joins it (`junction_corner`), cut
    where the thread's response ends for good (`thread_extent`), the end placed where the
    response falls along the axis (`locate_end`)."""
    if len(contour) < 2 or polyline_length(contour.astype(np.float64)) < p.min_length_px:
        raise ReconstructionError(f"the traced path is too short ({len(contour)} px, need {p.min_length_px:g})")
    off = off_thread_fraction(contour, mask, p.bridge_px)
    if off > p.max_off_thread:
        raise ReconstructionError(f"the traced path leaves the thread ({off:.0%} of it off the mask)")
    centerline = refine_centerline(
        contour, response, spacing=p.spacing_px, smoothing=p.smoothing_px, halfwidth=p.halfwidth_px, twins=p.twin_ridges
    )
    if p.hook_px > 0 and len(centerline) > 2:
        length = polyline_length(centerline)
        hook = first_corner(centerline, max_turn_deg=p.hook_turn_deg, after_px=length - p.hook_px)
        if hook is not None:
            centerline = resample_polyline(centerline, p.spacing_px)[: max(int(hook / p.spacing_px), 1) + 1]
    if region is not None and p.junction_turn_deg < 180 and len(centerline) > 2:
        junction = junction_corner(centerline, region, max_turn_deg=p.junction_turn_deg)
        if junction is not None:
            centerline = resample_polyline(centerline, p.spacing_px)[: max(int(junction / p.spacing_px), 1) + 1]
    if p.tail_level > 0:
        last = thread_extent(centerline, response, level=p.tail_level, max_widening=p.tail_widening, fade=p.tail_fade)
        centerline = centerline[: last + 1]
    if p.end_level > 0:
        # the rims' spacing on the refined, cut centreline (the refinement's own passes see the
        # path before it is centred)
        spread = twin_spread(centerline, response) if p.twin_ridges else 0.0
        centerline = locate_end(centerline, response, level=p.end_level, inset=p.end_inset, last_fall=p.end_last_fall,
                                across_px=spread, inset_floor=p.end_inset_floor_px)
    if p.anchor_tip and tip is not None:
        centerline = start_at(centerline, tip)
    length = polyline_length(centerline)
    if length < p.min_length_px:
        raise ReconstructionError(f"the traced centreline is too short ({length:.1f} px, need {p.min_length_px:g})")
    centerline = output_sampling(centerline, p)
    end = centerline[-1].copy()
    return Trace(
        centerline=centerline,
        end=end,
        turning_point=end.copy() if turning_point is None else np.asarray(turning_point, np.float64),
        contour=contour.astype(np.float64),
        front=np.zeros((0, 2)) if front is None else front.astype(np.float64),
    )


def output_sampling(centerline: np.ndarray, p: TracerParams) -> np.ndarray:
    """A centreline resampled as the tracers output it: ``keypoints`` points if set, else one
    every ``spacing_px``."""
    if p.keypoints is not None:
        return resample_polyline(centerline, count=p.keypoints)
    return resample_polyline(centerline, p.spacing_px)


def start_at(centerline: np.ndarray, tip: np.ndarray, ahead_px: float = 5.0, clear_px: float = 3.0) -> np.ndarray:
    """The centreline (N, 2) made to start exactly at ``tip`` (x, y): the points that lie
    behind the tip or less than ``clear_px`` ahead of it, along the direction from the tip to
    the first point ``ahead_px`` away, are dropped and the tip put first (on the thread's
    rounded end the ridge refinement is least sure, and the path started from the tip's pixel,
    not the tip). A tip lying off the refined ridge keeps its place: it is the detector's (or
    the user's) answer."""
    tip = np.asarray(tip, dtype=np.float64).reshape(2)
    line = np.asarray(centerline, dtype=np.float64)
    distance = np.hypot(*(line - tip).T)
    far = np.flatnonzero(distance >= ahead_px)
    towards = line[far[0]] - tip if len(far) else line[-1] - tip
    norm = float(np.hypot(*towards))
    if norm == 0.0:
        return line
    along = (line - tip) @ (towards / norm)
    ahead = np.flatnonzero(along > clear_px)
    if len(ahead) == 0:
        return line
    return np.vstack([tip[None, :], line[ahead[0]:]])


def valid_region(rectification: Any, view: str | None, shape: tuple[int, int], margin: int = 2) -> np.ndarray | None:
    """The rectified pixels that show the original image, ``margin`` px inside
    (`Rectification.valid_mask`); None without a rectification or for another image size."""
    if rectification is None or view is None or not hasattr(rectification, "valid_mask"):
        return None
    valid = rectification.valid_mask(view, margin)
    return valid if valid.shape == tuple(shape) else None


# The tracers read the images only where the front arrived and within this far of it (the RoI,
# the profiles across the thread): they run on that window of the images.
REACH_BEYOND_FRONT_PX = 48


def reached_window(time: np.ndarray, tip: np.ndarray, margin: int = REACH_BEYOND_FRONT_PX) -> tuple[slice, slice]:
    """Rows and columns of the bounding box of the finite arrival times (and the tip), grown
    by ``margin`` and clipped to the image. An early-stopped march (the solvers' default) leaves
    most of a large image unreached; working on the window makes the tracer's whole-image steps
    (components, peaks, remaps) cost what the thread does."""
    height, width = time.shape
    finite = np.isfinite(time)  # once: the columns are found among the rows' pixels
    rows = np.flatnonzero(finite.any(axis=1))
    if len(rows) == 0:
        return slice(0, height), slice(0, width)
    cols = np.flatnonzero(finite[rows[0]:rows[-1] + 1].any(axis=0))
    x, y = (float(v) for v in np.asarray(tip, dtype=np.float64).reshape(2))
    y0 = max(0, min(int(rows[0]), int(np.floor(y))) - margin)
    y1 = min(height, max(int(rows[-1]), int(np.ceil(y))) + margin + 1)
    x0 = max(0, min(int(cols[0]), int(np.floor(x))) - margin)
    x1 = min(width, max(int(cols[-1]), int(np.ceil(x))) + margin + 1)
    return slice(y0, y1), slice(x0, x1)
