"""Small image operations shared by the stages: grey conversion, thread polarity, sub-pixel sampling."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

# Polarity near the tip: the thread's pixels are the extreme of a small disc around the tip, the
# background is the median of a ring around it (wide enough to clear the thread's width).
TIP_DISC_RADIUS = 4
TIP_RING_RADII = (10, 20)
TIP_DISC_PERCENTILES = (10.0, 90.0)
# Without a tip: a thin thread is a small fraction of the image, a tail of its histogram.
IMAGE_TAIL_PERCENTILES = (1.0, 99.0)
# The check of a polarity near the tip (`tip_line_score`): circles round the tip, the lateral
# offset (px) a line's crossing of a circle is compared with, how far apart (degrees) two
# crossings must lie to be two lines, and how much more line-like than the first choice the
# other polarity must look to replace it.
TIP_LINE_RADII = (10.0, 14.0, 18.0, 22.0, 26.0, 30.0)
TIP_LINE_LATERAL_PX = 3.0
TIP_LINE_APART_DEG = 60.0
TIP_LINE_SWITCH_RATIO = 4.0
TIP_RING_SHARE_PCT = 3.0  # the thread's crossing of the ring: a few % of its pixels
# The two views' thread colours (their directions from the background) disagree below this
# cosine (`stereo_thread_colour`): on the tuning scenes sound pairs lie above 0.58, the pairs
# where one view read a shadow or a crease at 0.15 and -0.05.
STEREO_COLOUR_MIN_COS = 0.5


def check_box(box, shape: tuple[int, ...]) -> tuple[int, int, int, int]:
    """``box`` (x0, y0, x1, y1; x1 and y1 exclusive) as ints, checked to be non-empty and inside
    an image of ``shape`` (H, W, ...); ValueError otherwise."""
    x0, y0, x1, y1 = (int(v) for v in box)
    height, width = shape[:2]
    if not (0 <= x0 < x1 <= width and 0 <= y0 < y1 <= height):
        raise ValueError(f"box {box} is empty or not inside the {width}x{height} image")
    return x0, y0, x1, y1


def unit_float(image: np.ndarray) -> np.ndarray:
    """A float32 copy of ``image`` clipped to [0, 1], NaN as 0 (+inf 1, -inf 0). Clipping first
    and then zeroing the NaNs gives what ``np.nan_to_num`` then a clip give, several times faster
    (nan_to_num took 9 ms on a 749x441x3 view)."""
    out = np.clip(np.asarray(image, np.float32), 0.0, 1.0)
    np.copyto(out, np.float32(0.0), where=np.isnan(out))
    return out


def to_gray(image: np.ndarray) -> np.ndarray:
    """The image as float32 HxW grey in [0, 1].

    uint8 is divided by 255, uint16 by 65535, bool becomes 0/1, floats are clipped to [0, 1]
    (NaN becomes 0). HxWx3 is BGR and HxWx4 BGRA (OpenCV's order, converted by
    `cv2.cvtColor`), HxWx1 is grey. Other dtypes or shapes raise ValueError.
    """
    image = np.asarray(image)
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] not in (3, 4)):
        raise ValueError(
            f"expected an HxW, HxWx1, HxWx3 (BGR) or HxWx4 (BGRA) image, got shape {image.shape}"
        )

    if image.dtype == np.uint8:
        gray = image.astype(np.float32) * np.float32(1.0 / 255.0)
    elif image.dtype == np.uint16:
        gray = image.astype(np.float32) * np.float32(1.0 / 65535.0)
    elif image.dtype == bool:
        gray = image.astype(np.float32)
    elif image.dtype.kind == "f":
        gray = unit_float(image)
    else:
        raise ValueError(
            f"unsupported image dtype {image.dtype} (use uint8, uint16, bool or float)"
        )

    if gray.ndim == 3:
        code = cv2.COLOR_BGR2GRAY if gray.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
        gray = cv2.cvtColor(np.ascontiguousarray(gray), code)
    return np.ascontiguousarray(gray, dtype=np.float32)


def to_float(image: np.ndarray) -> np.ndarray:
    """HxW or HxWxC as float32, uint8 divided by 255 and uint16 by 65535 (so in [0, 1]); other
    dtypes converted as they are. The colour counterpart of `to_gray`, for stages that compare
    colours."""
    image = np.asarray(image)
    scale = 1.0 / 65535.0 if image.dtype == np.uint16 else 1.0 / 255.0 if image.dtype == np.uint8 else 1.0
    return image.astype(np.float32) * np.float32(scale)


def highlight_mask(image: np.ndarray, level: float = 0.96, min_area_px: int = 0, grow_px: int = 2) -> np.ndarray:
    """HxW bool: the specular highlights of ``image`` (HxW or HxWxC), where every channel reaches
    ``level`` of its full scale (255 for uint8, 65535 for uint16, 1 otherwise): the sensor is
    clipped there and shows nothing of what lies under the glare. Regions of fewer than
    ``min_area_px`` pixels (8-connected) are left out; the rest is grown by ``grow_px`` (the
    glare's blurred rim)."""
    image = np.asarray(image)
    full = 65535.0 if image.dtype == np.uint16 else 255.0 if image.dtype == np.uint8 else 1.0
    if image.dtype in (np.uint8, np.uint16) and image.ndim in (2, 3) and (image.ndim == 2 or image.shape[2] <= 4):
        channels = 1 if image.ndim == 2 else image.shape[2]
        low = float(np.ceil(level * full))
        mask = cv2.inRange(image, (low,) * channels, (full,) * channels) // 255  # one pass, no temporaries
    else:
        clipped = image >= level * full
        mask = (clipped.all(axis=2) if clipped.ndim == 3 else clipped).astype(np.uint8)
    return _grown(_large_regions(mask, min_area_px), grow_px).astype(bool)


def _large_regions(mask: np.ndarray, min_area_px: float, area_scale: int = 1) -> np.ndarray:
    """``mask`` (HxW uint8 0/1) without its 8-connected regions of fewer than ``min_area_px``
    pixels, each region's pixels counted ``area_scale`` times (a half-resolution mask: 4)."""
    if min_area_px <= 1 or not mask.any():
        return mask
    ltype = cv2.CV_16U if int(np.count_nonzero(mask)) < 65535 else cv2.CV_32S  # 16-bit labels where they cannot overflow
    count, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8, ltype=ltype)
    keep = stats[:, cv2.CC_STAT_AREA] * area_scale >= min_area_px
    keep[0] = False
    return keep.astype(np.uint8)[labels]


def _grown(mask: np.ndarray, grow_px: int) -> np.ndarray:
    """``mask`` (HxW uint8) dilated by a square of ``grow_px`` to each side, eroded where it is negative."""
    if grow_px > 0 and mask.any():
        return cv2.dilate(mask, np.ones((2 * grow_px + 1, 2 * grow_px + 1), np.uint8))
    if grow_px < 0 and mask.any():
        return cv2.erode(mask, np.ones((1 - 2 * grow_px, 1 - 2 * grow_px), np.uint8))
    return mask


def pale_mask(image: np.ndarray, ratio: float = 2.0, saturation: float = 0.45, open_px: int = 5, min_area_px: int = 500,
              grow_px: int = 2) -> np.ndarray:
    """HxW bool: the pale patches of the colour ``image`` (HxWxC, C >= 3, BGR): fat on red tissue,
    glare that did not clip. Found at half resolution (each pixel the mean colour of four): a pixel
    is pale where its least channel is at least ``ratio`` times the image's median least channel
    and its saturation (max - min) / max is below ``saturation``; the pale pixels are opened, then
    closed, by a square of side ``open_px`` (made odd; twice that at full resolution: a pale
    thread, narrower than that, is no patch; a dark thread crossing a patch does not split it),
    regions of fewer than ``min_area_px`` pixels (counted at full resolution, 8-connected) left
    out; the rest, back at full resolution, grown by ``grow_px`` (shrunk where it is negative). A
    grey image has none."""
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] < 3 or image.size == 0:
        return np.zeros(image.shape[:2], bool)
    height, width = image.shape[:2]
    colour = np.ascontiguousarray(image[..., :3])
    if colour.dtype not in (np.uint8, np.uint16, np.float32):
        colour = colour.astype(np.float32)
    b, g, r = cv2.split(cv2.resize(colour, ((width + 1) // 2, (height + 1) // 2), interpolation=cv2.INTER_AREA))
    high = cv2.max(cv2.max(b, g), r)
    low = cv2.min(cv2.min(b, g), r)
    if low.dtype == np.uint8:  # the median and the saturation test by table, exactly
        counts = np.cumsum(np.bincount(low.ravel(), minlength=256))
        floor = float(np.searchsorted(counts, (low.size + 1) // 2))
        limit = np.ceil(np.float32(saturation) * np.arange(256, dtype=np.float32)).astype(np.uint8)
        pale = cv2.compare(low, float(np.ceil(ratio * max(floor, 1e-6))), cv2.CMP_GE) & cv2.compare(cv2.subtract(high, low), cv2.LUT(high, limit), cv2.CMP_LT)
    else:
        floor = float(np.median(low))
        high, low = high.astype(np.float32), low.astype(np.float32)
        pale = (((low >= np.float32(ratio * max(floor, 1e-6))) & (high - low < np.float32(saturation) * high)) * 255).astype(np.uint8)
    if not pale.any():
        return np.zeros((height, width), bool)
    mask = (pale > 0).view(np.uint8)
    if open_px > 0:
        side = open_px | 1  # odd: an even square shifts what it opens and closes
        square = np.ones((side, side), np.uint8)
        mask = cv2.morphologyEx(cv2.morphologyEx(mask, cv2.MORPH_OPEN, square), cv2.MORPH_CLOSE, square)
    mask = cv2.resize(_large_regions(mask, min_area_px, area_scale=4), (width, height), interpolation=cv2.INTER_NEAREST)
    return _grown(mask, grow_px).astype(bool)


# The unit value of each 8-bit level, computed as `to_float` computes it (a float32 product), so
# a table look-up gives its result bit for bit without the whole image's float32 temporary.
_UNIT_OF_UINT8 = np.arange(256, dtype=np.float32) * np.float32(1.0 / 255.0)


def unit_colour(image: np.ndarray) -> np.ndarray:
    """`to_float` of ``image``, bit for bit; a uint8 image by one table look-up (`cv2.LUT`, one
    pass instead of a conversion and a product over a 1920x1080x3 colour image's 25 MB)."""
    image = np.asarray(image)
    if image.dtype != np.uint8 or image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] > 4):
        return to_float(image)
    out = cv2.LUT(np.ascontiguousarray(image), _UNIT_OF_UINT8)
    return out.reshape(image.shape)


def _tip_window(image: np.ndarray, tip: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The image's pixels within `TIP_RING_RADII`[1] of the tip (x, y) (a square window, clipped
    to the image) and each one's squared distance from the tip; None when the window is empty."""
    x, y = (float(v) for v in np.asarray(tip, dtype=np.float64).reshape(2))
    height, width = image.shape[:2]
    outer = TIP_RING_RADII[1]
    x0, x1 = max(0, round(x) - outer), min(width, round(x) + outer + 1)
    y0, y1 = max(0, round(y) - outer), min(height, round(y) + outer + 1)
    if x0 >= x1 or y0 >= y1:
        return None
    yy, xx = np.mgrid[y0:y1, x0:x1]
    return image[y0:y1, x0:x1], (xx - x) ** 2 + (yy - y) ** 2


def _disc(dist2: np.ndarray) -> np.ndarray:
    return dist2 <= TIP_DISC_RADIUS**2


def _ring_of(dist2: np.ndarray) -> np.ndarray:
    return (dist2 >= TIP_RING_RADII[0] ** 2) & (dist2 <= TIP_RING_RADII[1] ** 2)


def auto_polarity(gray: np.ndarray, tip: np.ndarray | None = None) -> str:
    """ "dark" if the thread is darker than its background, else "bright".

    With a tip (x, y): the background level is the median of a ring 10-20 px around the tip; the
    thread is whichever extreme of the disc of radius 4 px around the tip (its 10th or 90th
    percentile) lies farther from that level. The disc need not be filled by the thread (the tip
    is its end, and a detector may miss by a pixel or two): a few thread pixels move one
    extreme. Without a tip: the same rule on the whole image, with its median as the background
    and its 1st and 99th percentiles as the extremes (a thin thread is one tail of the
    histogram). Ties go to "dark", the paper's case. (Not checked by `tip_line_score` as
    `contrast_gray`'s colour is: on luma the two polarities' scores are often both at the noise
    level, and on the tuning views of bench/tracers.py the check flipped two right choices of
    seven.)
    """
    gray = np.asarray(gray, dtype=np.float32)
    if gray.ndim != 2:
        raise ValueError(f"expected an HxW grey image, got shape {gray.shape}")
    if tip is not None:
        window = _tip_window(gray, tip)
        if window is not None:
            patch, dist2 = window
            disc, ring = patch[_disc(dist2)], patch[_ring_of(dist2)]
            if disc.size and ring.size:
                low, high = np.percentile(disc, TIP_DISC_PERCENTILES)
                return _darker_or_brighter(float(np.median(ring)), float(low), float(high))
        # A tip off the image: fall back on the whole image.
    low, median, high = np.percentile(
        gray, (IMAGE_TAIL_PERCENTILES[0], 50.0, IMAGE_TAIL_PERCENTILES[1])
    )
    return _darker_or_brighter(float(median), float(low), float(high))


def tip_line_score(gray: np.ndarray, tip: np.ndarray) -> float:
    """How clearly ``gray`` (HxW; the thread the bright side) shows one line ending at the tip.

    The tip is the thread's end, so every circle round it (radii `TIP_LINE_RADII`) crosses the
    thread once: there the grey level along the circle peaks above its level `TIP_LINE_LATERAL_PX`
    to both sides (the higher of the two; beside a dark line or on a blob's edge one side is as
    high). On each circle the highest such peak less the highest one at least
    `TIP_LINE_APART_DEG` away from it scores the circle; the median over the circles is the score
    (grey units). A line passing through the tip (a crease) crosses each circle twice and a blob
    (a highlight) gives no narrow peak, so both score near 0: the disc's extreme at the tip
    (`auto_polarity`, `contrast_gray`) can be either, the thread's own colour scores high.
    The image is smoothed (σ = 1 px) in a window round the tip first; 0 when the tip is off it.
    """
    x, y = (float(v) for v in np.asarray(tip, dtype=np.float64).reshape(2))
    height, width = gray.shape[:2]
    reach = int(np.ceil(max(TIP_LINE_RADII) + TIP_LINE_LATERAL_PX)) + 4
    x0, x1 = max(0, round(x) - reach), min(width, round(x) + reach + 1)
    y0, y1 = max(0, round(y) - reach), min(height, round(y) + reach + 1)
    if x0 >= x1 or y0 >= y1:
        return 0.0
    window = cv2.GaussianBlur(np.ascontiguousarray(gray[y0:y1, x0:x1], dtype=np.float32), (0, 0), 1.0)
    scores = []
    for radius in TIP_LINE_RADII:
        count = int(np.ceil(2 * np.pi * radius))
        angle = 2 * np.pi * np.arange(count) / count
        map_x = (x - x0 + radius * np.cos(angle)).astype(np.float32).reshape(1, -1)
        map_y = (y - y0 + radius * np.sin(angle)).astype(np.float32).reshape(1, -1)
        level = cv2.remap(window, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).ravel()
        shift = max(1, round(TIP_LINE_LATERAL_PX * count / (2 * np.pi * radius)))
        peak = level - np.maximum(np.roll(level, shift), np.roll(level, -shift))
        best = int(np.argmax(peak))
        apart = np.abs((np.arange(count) - best + count // 2) % count - count // 2) * (360.0 / count)
        second = peak[apart > TIP_LINE_APART_DEG]
        scores.append(float(peak[best]) - max(float(second.max()) if second.size else 0.0, 0.0))
    return float(np.median(scores))


def polarity_at_tip(image: np.ndarray, tip: np.ndarray) -> str:
    """`auto_polarity` of the image's luma (`to_gray`) at the tip, converting only the window
    round the tip that it reads (a whole 1920x1080 colour image costs some 0.1 s to convert);
    a tip off the image reads the whole image, as `auto_polarity` does."""
    image = np.asarray(image)
    x, y = (float(v) for v in np.asarray(tip, dtype=np.float64).reshape(2))
    reach = TIP_RING_RADII[1] + 2
    x0, y0 = max(0, round(x) - reach), max(0, round(y) - reach)
    crop = image[y0 : max(y0, round(y) + reach + 1), x0 : max(x0, round(x) + reach + 1)]
    if crop.size == 0:
        return auto_polarity(to_gray(image), tip)
    return auto_polarity(to_gray(crop), np.array([x - x0, y - y0]))


def _darker_or_brighter(background: float, low: float, high: float) -> str:
    return "dark" if background - low >= high - background else "bright"


def contrast_gray(image: np.ndarray, tip: np.ndarray | None, *, return_level: bool = False, thread: np.ndarray | None = None,
                  colours: TipColours | None = None, grounds: list[np.ndarray] | None = None):
    """A grey image in which the thread stands out as much as its colour allows, and its polarity.

    Luma (`to_gray`) can all but erase a coloured thread: a violet thread on a dark blue drape, a
    blue one on red meat. Here the colour of the thread at the tip (the disc pixels farthest in
    colour from the ring's median, as in `auto_polarity`) and of its background (that median)
    give a direction d in BGR; the image is projected onto w = d / Σ|d| and shifted by -Σ min(w, 0),
    so it stays in [0, 1] and the thread is the bright side ("bright"). Its contrast is
    |d|² / Σ|d| ≥ the contrast in any single channel's share of luma. Grey images, a tip off the
    image or a thread of the background's own colour fall back on `to_gray` and `auto_polarity`.
    With ``return_level`` also the thread's own grey level (its colour projected like the image;
    None on the fallbacks), for `local_polarity`. ``thread`` (BGR in [0, 1], as `tip_colours`
    gives it): the thread's colour, instead of the one read at the tip (`stereo_thread_colour`:
    the colour both views agree on). ``colours``: this image's `tip_colours` at ``tip``, when
    already read (not read again). ``grounds``: backgrounds (BGR in [0, 1]) to show the thread
    against instead of the one read at this tip (`both_grounds_gray`).
    """
    if grounds is not None:
        found = colours if colours is not None else tip_colours(image, tip)
        if found is not None:
            used = found.thread if thread is None else np.asarray(thread, np.float64)
            made = both_grounds_gray(found.colour, used, grounds)
            if made is not None:
                return made if return_level else made[:2]
    gray, polarity, level = _contrast_gray(image, tip, thread, colours)
    return (gray, polarity, level) if return_level else (gray, polarity)


@dataclass(frozen=True)
class TipColours:
    """The colours `contrast_gray` reads at a tip: the image as unit colour (`unit_colour`), the
    thread's colour there (checked, `_checked_colour`) and its background's (BGR in [0, 1])."""

    colour: np.ndarray
    thread: np.ndarray
    background: np.ndarray


def tip_colours(image: np.ndarray, tip: np.ndarray | None) -> TipColours | None:
    """The thread's and its background's colour at the tip (see `contrast_gray`); None where
    `contrast_gray` falls back on luma (a grey image, a tip off the image, no colour difference)."""
    image = np.asarray(image)
    if tip is None or image.ndim != 3 or image.shape[2] < 3:
        return None
    colour = unit_colour(image[:, :, :3])
    window = _tip_window(colour, tip)
    if window is None:
        return None
    patch = cv2.GaussianBlur(np.ascontiguousarray(window[0]), (0, 0), 1.0)
    disc, ring = patch[_disc(window[1])], patch[_ring_of(window[1])]
    if not (disc.size and ring.size):
        return None
    background = np.median(ring, axis=0)
    far = np.linalg.norm(disc - background, axis=1)
    thread = disc[far >= np.percentile(far, 75.0)].mean(axis=0)
    thread = _checked_colour(colour, tip, disc, ring, background, thread)
    if np.abs(thread - background).sum() < 1e-4:  # no colour difference to use
        return None
    return TipColours(colour, np.asarray(thread, np.float64), np.asarray(background, np.float64))


def black_likeness(colours: TipColours) -> float:
    """How much a black spot on the thread's background looks like the thread in the grey
    `contrast_gray` makes (the thread's colour direction d from its background b): the black
    spot's contrast along d as a multiple of the thread's own, -b·d / d·d. At 1 or more a dark
    hole beside the thread (the puncture it enters) is at least as thread-like as the thread and
    prolongs its response; a thread told from its background by a colour that is not a
    darkening of it (a blue thread on a dark green board, a bright thread) reads near or below 0."""
    d = colours.thread - colours.background
    return float(-(colours.background @ d) / max(float(d @ d), 1e-12))


# `distinct_grounds`: the thread must stand out of every blend of the two grounds by at least this
# share of its least contrast against either (a thread whose colour lies between a glare's white
# and the tissue's pink is no brighter than their blurred rims in any grey).
GROUNDS_MIN_SHARE = 0.5


def distinct_grounds(thread: np.ndarray, grounds: list[np.ndarray], min_cos: float = STEREO_COLOUR_MIN_COS,
                     min_share: float = GROUNDS_MIN_SHARE) -> bool:
    """Whether the thread (BGR in [0, 1]) lies against two different grounds (each view's
    background at its tip) that `both_grounds_gray` can show it against at once: its directions
    from the two disagree (cosine below ``min_cos``, as two views' readings do in
    `stereo_thread_colour`; grounds that agree need no second look) and its colour lies away from
    every blend of them (its distance from the segment between the grounds at least ``min_share``
    of its distance from the nearer ground)."""
    a, b = (np.asarray(thread, np.float64) - np.asarray(g, np.float64) for g in grounds)
    na, nb = float(np.linalg.norm(a)), float(np.linalg.norm(b))
    if min(na, nb) < 1e-6 or float(a @ b) / (na * nb) >= min_cos:
        return False
    e = b - a
    nearest = a + float(np.clip(-(a @ e) / max(float(e @ e), 1e-12), 0.0, 1.0)) * e  # thread less the nearest blend
    return float(np.linalg.norm(nearest)) >= min_share * min(na, nb)


# `ground_beside` / `beside_is_another_ground` (the filters' `thread_grounds`): the ground read in
# a band round the thread's first response, both views pooled, joins the tips' where the thread's
# direction from it and from every tip ground differ (cosine below `BESIDE_MIN_COS`), where the
# thread stands clearly off its tip's ground in both views (`BESIDE_MIN_CONTRAST`, the distance
# in BGR of [0, 1]: a faint thread's colour read at its tip is too uncertain a direction), and
# where the two views read one ground at their tips (`BESIDE_MAX_TIP_DIFFERENCE`). Measured on the
# scenes it mended and on those it broke without the last two (see docs/plugins.md).
BESIDE_MIN_COS = 0.7
BESIDE_MIN_CONTRAST = 0.3
BESIDE_MAX_TIP_DIFFERENCE = 0.1
BESIDE_BAND_PX = (4, 9)  # the band round the component: from 4 to 9 px off it
BESIDE_TIP_REACH_PX = 4  # the component is the one most of the mask's pixels this near the tip belong to
BESIDE_MIN_PIXELS = 50


def disk(radius: int) -> np.ndarray:
    """A disc of ``radius`` px as a morphology kernel ((2r+1)x(2r+1) uint8 ellipse)."""
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))


def fill_component(image: np.ndarray, seed: tuple[int, int], filled: np.ndarray | None = None,
                   mark: int = 1) -> tuple[np.ndarray, tuple[int, int, int, int]]:
    """The 8-connected component of ``image``'s pixels (uint8, C-contiguous; a binary mask) that
    holds ``seed`` (x, y), written as ``mark`` into ``filled`` ((H+2)x(W+2) uint8, a flood fill's
    mask: 0 where free, any other value a barrier; a new one of zeros if None): (``filled``, the
    component's bounding box (x, y, w, h)). A flood fill visits the component only: labelling
    every component of a 1920x1080 mask took 11 ms."""
    if filled is None:
        filled = np.zeros((image.shape[0] + 2, image.shape[1] + 2), np.uint8)
    _, _, _, rect = cv2.floodFill(image, filled, (int(seed[0]), int(seed[1])), 0, 0, 0,
                                  flags=8 | cv2.FLOODFILL_MASK_ONLY | (int(mark) << 8))
    return filled, tuple(int(v) for v in rect)  # type: ignore[return-value]


def component_at(mask: np.ndarray, point, reach: int = BESIDE_TIP_REACH_PX) -> tuple[np.ndarray, int, int] | None:
    """The 8-connected component of ``mask`` (HxW bool) that most of its pixels within ``reach``
    px of ``point`` (x, y) belong to (between equal counts, the one whose pixel comes first in the
    window's raster order), as (its pixels in its bounding box, bool; the box's x0, y0); None where no
    mask pixel lies that near. Flood fills from those pixels find it (`fill_component`)."""
    image = np.ascontiguousarray(mask, dtype=np.uint8)
    height, width = image.shape
    x, y = (int(round(float(c))) for c in np.asarray(point, np.float64).reshape(2))
    wx0, wy0 = max(0, x - reach), max(0, y - reach)
    ys, xs = np.nonzero(image[wy0:min(height, y + reach + 1), wx0:min(width, x + reach + 1)])
    if not len(ys):
        return None
    filled = np.zeros((height + 2, width + 2), np.uint8)  # the flood fills' marks, one value per component
    found = []
    for py, px in zip(ys + wy0, xs + wx0):  # raster order
        if filled[py + 1, px + 1]:
            continue
        mark = len(found) + 1  # at most (2 reach + 1)² < 256 components
        found.append((mark, fill_component(image, (px, py), filled, mark)[1]))
    near = filled[ys + wy0 + 1, xs + wx0 + 1]
    counts = [int(np.count_nonzero(near == mark)) for mark, _ in found]
    mark, (rx, ry, rw, rh) = found[int(np.argmax(counts))]  # a tie: the one met first
    return filled[ry + 1 : ry + rh + 1, rx + 1 : rx + rw + 1] == mark, rx, ry


def ground_beside(views: list[tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None]]) -> np.ndarray | None:
    """The ground a thread runs over, as its first response shows it: in each view (``colour``
    HxWx3 `unit_colour`, ``mask`` HxW bool the filter's mask, ``tip`` (x, y), ``valid`` HxW bool or
    None) the mask's component at the tip (`component_at`), and the band `BESIDE_BAND_PX` round it
    (inside ``valid``); the median colour (BGR in [0, 1]) of every view's band pooled, or None where
    a view has no component at its tip or the bands hold fewer than `BESIDE_MIN_PIXELS` pixels."""
    inner, outer = BESIDE_BAND_PX
    pooled = []
    for colour, mask, tip, valid in views:
        found = None if tip is None else component_at(mask, tip)
        if found is None:
            return None
        pixels, left, top = found
        height, width = np.shape(mask)[:2]
        x0, y0 = max(0, left - outer), max(0, top - outer)  # dilations reach `outer` px: a window that holds them
        x1, y1 = min(width, left + pixels.shape[1] + outer), min(height, top + pixels.shape[0] + outer)
        component = np.zeros((y1 - y0, x1 - x0), np.uint8)
        component[top - y0 : top - y0 + pixels.shape[0], left - x0 : left - x0 + pixels.shape[1]] = pixels
        band = (cv2.dilate(component, disk(outer)) > 0) & (cv2.dilate(component, disk(inner)) == 0)
        if valid is not None:
            band &= np.asarray(valid, bool)[y0:y1, x0:x1]
        pooled.append(np.asarray(colour)[y0:y1, x0:x1][band])
    pooled_all = np.concatenate(pooled, axis=0)
    return None if len(pooled_all) < BESIDE_MIN_PIXELS else np.median(pooled_all, axis=0).astype(np.float64)


def tips_read_clearly(found: dict[str, TipColours], threads: dict[str, np.ndarray]) -> bool:
    """The gates of `beside_is_another_ground` that need no ground beside: the two views read one
    ground at their tips (`BESIDE_MAX_TIP_DIFFERENCE`) and the thread stands clearly off it in both
    (`BESIDE_MIN_CONTRAST`)."""
    if set(found) != {"left", "right"}:
        return False
    if float(np.linalg.norm(found["left"].background - found["right"].background)) > BESIDE_MAX_TIP_DIFFERENCE:
        return False
    return all(float(np.linalg.norm(threads[v] - found[v].background)) >= BESIDE_MIN_CONTRAST for v in found)


def beside_is_another_ground(found: dict[str, TipColours], threads: dict[str, np.ndarray],
                             grounds: dict[str, list[np.ndarray]], beside: np.ndarray | None) -> bool:
    """Whether the ground beside the thread (`ground_beside`) should join each view's ``grounds``
    (its tip's background, or both views' where `stereo_grounds` already shows the thread against
    both): the gates of `BESIDE_MIN_COS` (through `distinct_grounds`, against every one of them),
    `BESIDE_MIN_CONTRAST` and `BESIDE_MAX_TIP_DIFFERENCE`. ``found``: each view's `tip_colours`;
    ``threads``: the thread colour each view is filtered with."""
    if beside is None or not tips_read_clearly(found, threads):
        return False
    return all(distinct_grounds(threads[v], [g, beside], min_cos=BESIDE_MIN_COS) for v in found for g in grounds[v])


def both_grounds_gray(colour: np.ndarray, thread: np.ndarray, grounds: list[np.ndarray]) -> tuple[np.ndarray, str, float] | None:
    """A grey image in which the thread stands out of several grounds at once, and its
    polarity ("bright") and level: at each pixel the least of its projections onto each
    direction d_i = thread - ground_i, each scaled so that its ground reads 0 and the thread 1
    ((c - g_i)·d_i / d_i·d_i), times the least of the grounds' own contrasts (|d|² / Σ|d|, as
    `contrast_gray` gives for one ground) and shifted into [0, 1]. Where the two views' tips lie on
    different grounds (one on a dark cavity, the other on pink tissue) the thread crosses both:
    a projection on one ground's direction alone leaves it darker than the other ground (a grey
    in which it changes polarity along its length), the lesser of the two leaves every ground
    below it. With grounds that agree it is `contrast_gray`'s grey up to a shift. ``colour``:
    `unit_colour` of the image; None where the thread has a ground's own colour."""
    thread = np.asarray(thread, np.float64)
    ds = [thread - np.asarray(g, np.float64) for g in grounds]
    if not ds or min(float(np.abs(d).sum()) for d in ds) < 1e-4:
        return None
    scale = min(float(d @ d) / float(np.abs(d).sum()) for d in ds)
    height, width = colour.shape[:2]
    base = 0.5 * (1.0 - scale)  # the grounds at base, the thread at base + scale
    least = None
    for d, g in zip(ds, grounds):
        weights = (d / float(d @ d)).reshape(1, 3).astype(np.float32)
        proj = cv2.transform(colour, weights).reshape(height, width)
        proj -= np.float32(float(np.asarray(g, np.float64) @ d) / float(d @ d))
        least = proj if least is None else np.minimum(least, proj, out=least)
    gray = least * np.float32(scale) + np.float32(base)
    np.clip(gray, 0.0, 1.0, out=gray)
    return np.ascontiguousarray(gray, dtype=np.float32), "bright", float(base + scale)


def _contrast_gray(image: np.ndarray, tip: np.ndarray | None, thread: np.ndarray | None = None,
                   colours: TipColours | None = None) -> tuple[np.ndarray, str, float | None]:
    found = colours if colours is not None else tip_colours(image, tip)
    if found is not None:
        thread = found.thread if thread is None else np.asarray(thread, np.float64)
    if found is None or np.abs(thread - found.background).sum() < 1e-4:  # no colour to use (or the background's own)
        gray = to_gray(image)
        return gray, auto_polarity(gray, tip), None  # (a tip off the image: auto_polarity reads the whole image)
    colour = found.colour
    direction = (thread - found.background).astype(np.float64)
    height, width = colour.shape[:2]
    weights = direction / np.abs(direction).sum()
    offset = -np.minimum(weights, 0.0).sum()
    gray = cv2.transform(colour, weights.reshape(1, 3).astype(np.float32)).reshape(height, width)
    gray += np.float32(offset)
    np.clip(gray, 0.0, 1.0, out=gray)
    level = float(np.clip(thread @ weights + offset, 0.0, 1.0))
    return np.ascontiguousarray(gray, dtype=np.float32), "bright", level


def _line_score_along(colour: np.ndarray, tip: np.ndarray, direction: np.ndarray) -> float:
    """`tip_line_score` of the unit-colour image projected onto ``direction`` (the thread the
    bright side), computed on the window round the tip that it reads."""
    unit = (direction / np.linalg.norm(direction)).astype(np.float32)
    x, y = (float(v) for v in np.asarray(tip, dtype=np.float64).reshape(2))
    reach = int(np.ceil(max(TIP_LINE_RADII) + TIP_LINE_LATERAL_PX)) + 8
    x0, y0 = max(0, round(x) - reach), max(0, round(y) - reach)
    crop = colour[y0 : round(y) + reach + 1, x0 : round(x) + reach + 1]
    gray = cv2.transform(np.ascontiguousarray(crop), unit.reshape(1, 3)).reshape(crop.shape[:2])
    return tip_line_score(gray, np.array([x - x0, y - y0]))


def stereo_thread_colour(found: dict[str, TipColours], tips: dict[str, np.ndarray],
                         min_cos: float = STEREO_COLOUR_MIN_COS) -> np.ndarray | None:
    """The thread's colour for both views where their own readings disagree, else None.

    Both views see one thread, so its colour's direction from the background (`contrast_gray`)
    should agree; where the cosine between the two views' directions is below ``min_cos``, one
    view read a shadow, a crease or a highlight at its tip. Each view's reading is then tried in
    both views (against each view's own background) and the one that shows a line ending at the
    tip more clearly in the two together (`tip_line_score`, summed) is returned, for both.
    ``found``: each view's `tip_colours` (both needed), ``tips`` the tips in the same pixels."""
    if set(found) != {"left", "right"}:
        return None
    directions = {v: found[v].thread - found[v].background for v in found}
    cos = float(directions["left"] @ directions["right"]) / (
        float(np.linalg.norm(directions["left"]) * np.linalg.norm(directions["right"])) + 1e-12)
    if cos >= min_cos:
        return None

    def score(thread: np.ndarray) -> float:
        total = 0.0
        for v in ("left", "right"):
            d = thread - found[v].background
            total += _line_score_along(found[v].colour, tips[v], d) if np.abs(d).sum() > 1e-4 else 0.0
        return total

    candidates = [found["left"].thread, found["right"].thread]
    scores = [score(c) for c in candidates]
    return candidates[int(np.argmax(scores))]


def _checked_colour(colour: np.ndarray, tip: np.ndarray, disc: np.ndarray, ring: np.ndarray,
                    background: np.ndarray, thread: np.ndarray) -> np.ndarray:
    """The thread's colour at the tip, ``thread`` (the disc's farthest from the background), or
    an extreme on the other side of the background's brightness — of the disc, or of the disc and
    the ring together (where the tip lies in a highlight, the thread's own colour shows only where
    it leaves it) — where that colour makes a line ending at the tip `TIP_LINE_SWITCH_RATIO` times
    as clearly (`tip_line_score` on the image projected onto each colour's direction from the
    background): a white highlight or a dark crease at the tip can lie farther from the
    background than the thread."""
    luma_weights = np.array([0.114, 0.587, 0.299])  # BGR, as to_gray
    brighter = float((thread - background) @ luma_weights) > 0
    others = []
    for pixels, share in ((disc, TIP_DISC_PERCENTILES[0]), (np.concatenate([disc, ring]), TIP_RING_SHARE_PCT)):
        luma = pixels @ luma_weights
        if brighter:
            other = pixels[luma <= np.percentile(luma, share)].mean(axis=0)
        else:
            other = pixels[luma >= np.percentile(luma, 100.0 - share)].mean(axis=0)
        second = other - background
        if (float(second @ luma_weights) > 0) != brighter and np.abs(second).sum() > 1e-4:
            others.append(other)  # the other side of the background: another polarity to weigh
    if not others:
        return thread

    scores = [_line_score_along(colour, tip, other - background) for other in others]
    best = int(np.argmax(scores))
    own = _line_score_along(colour, tip, thread - background)
    return others[best] if scores[best] > TIP_LINE_SWITCH_RATIO * max(own, 0.0) else thread


# The neighbourhood a thread is compared with, for a polarity per pixel: wide enough that the
# thread itself (at most a few px wide) moves the local mean only a little.
LOCAL_BACKGROUND_SIGMA_PX = 12.0
_LOCAL_BACKGROUND_STEP = 4  # the local mean is smooth: computed at 1/4 resolution
# The polarity flips only where the neighbourhood lies beyond the thread's level by this fraction
# of the contrast at the tip: shading and texture of a background that stays on one side of the
# thread must not flip it.
LOCAL_FLIP_MARGIN = 0.5


def thread_level(gray: np.ndarray, tip: np.ndarray, polarity: str) -> float | None:
    """The thread's own grey level at the tip: the extreme of the disc of radius 4 px around it
    that its polarity names (10th percentile if dark, 90th if bright; see `auto_polarity`), or
    None when the tip is off the image."""
    window = _tip_window(gray, tip)
    if window is None:
        return None
    disc = window[0][_disc(window[1])]
    if not disc.size:
        return None
    low, high = np.percentile(disc, TIP_DISC_PERCENTILES)
    return float(low if polarity == "dark" else high)


def tip_contrast(gray: np.ndarray, tip: np.ndarray, polarity: str, level: float | None = None) -> float | None:
    """How far the thread's grey level at the tip lies from its background's: |median of the
    ring 10-20 px around the tip - the thread's level| (`thread_level` unless ``level`` is
    given), in the grey image's units; None when the tip is off the image."""
    gray = np.asarray(gray, dtype=np.float32)
    if level is None:
        level = thread_level(gray, tip, polarity)
    ring = _ring(gray, tip)
    if level is None or ring is None:
        return None
    return abs(float(np.median(ring)) - float(level))


def local_polarity(gray: np.ndarray, tip: np.ndarray, polarity: str,
                   sigma_px: float = LOCAL_BACKGROUND_SIGMA_PX, level: float | None = None) -> np.ndarray | None:
    """A polarity per pixel, HxW bool (True: the thread would be dark there), or None (no tip
    on the image).

    A thread keeps its colour while the background changes: a grey thread is brighter than red
    tissue and darker than a white highlight or a fat patch it crosses. So the thread's grey level
    at the tip (`thread_level`) is compared with the local mean of the image around each pixel
    (Gaussian, ``sigma_px``): where the neighbourhood is brighter than the thread, a thread there
    would be dark. Near the tip this agrees with ``polarity``, the tip's own; the polarity only
    flips where the neighbourhood lies beyond the thread's level by `LOCAL_FLIP_MARGIN` of the
    contrast at the tip (the ring 10-20 px around it against the level). ``level``, if known
    (`contrast_gray` gives it from the thread's colour), replaces `thread_level`.
    """
    gray = np.asarray(gray, dtype=np.float32)
    if level is None:
        level = thread_level(gray, tip, polarity)
    contrast = tip_contrast(gray, tip, polarity, level) if level is not None else None
    if contrast is None:
        return None
    margin = LOCAL_FLIP_MARGIN * contrast
    height, width = gray.shape
    step = _LOCAL_BACKGROUND_STEP if min(height, width) >= 8 * _LOCAL_BACKGROUND_STEP else 1
    small = cv2.resize(gray, (max(1, width // step), max(1, height // step)), interpolation=cv2.INTER_AREA)
    small = cv2.GaussianBlur(small, (0, 0), sigma_px / step, borderType=cv2.BORDER_REFLECT)
    background = cv2.resize(small, (width, height), interpolation=cv2.INTER_LINEAR)
    if polarity == "dark":
        return background >= np.float32(level - margin)
    return background > np.float32(level + margin)


def _ring(gray: np.ndarray, tip: np.ndarray) -> np.ndarray | None:
    """The pixels 10-20 px around the tip (the background there), or None if there are none."""
    window = _tip_window(gray, tip)
    if window is None:
        return None
    ring = window[0][_ring_of(window[1])]
    return ring if ring.size else None


def sample_cubic_window(image: np.ndarray, points: np.ndarray, convert=None) -> np.ndarray:
    """`sample_cubic` of ``image`` (HxW, or HxWxC, any dtype) at ``points`` (..., 2), converting
    only the part of the image the points reach: a margin for the cubic kernel's reach, clipped to
    the image (whose replicated edge the crop's own then is), so the samples are those of the whole
    image up to the float32 rounding of the shifted positions (a few 1e-6 of the values' range).
    ``convert`` turns that crop into the field sampled (default: its values as float32;
    `to_float` for [0, 1]). Returns (..., C) float32, C = 1 for a grey image."""
    points = np.asarray(points, dtype=np.float64)
    height, width = np.shape(image)[:2]
    x0 = int(np.clip(np.floor(points[..., 0].min()) - 3, 0, width - 1))
    y0 = int(np.clip(np.floor(points[..., 1].min()) - 3, 0, height - 1))
    x1 = int(np.clip(np.ceil(points[..., 0].max()) + 4, x0 + 1, width))
    y1 = int(np.clip(np.ceil(points[..., 1].max()) + 4, y0 + 1, height))
    crop = np.asarray(image)[y0:y1, x0:x1]
    field = np.asarray(crop, dtype=np.float32) if convert is None else convert(crop)
    if field.ndim == 2:
        field = field[..., None]
    samples = sample_cubic(np.ascontiguousarray(field), points - np.array([x0, y0], dtype=np.float64))
    return samples.reshape(points.shape[:-1] + (field.shape[2],))


def sample_cubic(field: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``field`` (HxW, or HxWxC) at sub-pixel (x, y) ``points`` (..., 2) by cubic convolution
    (OpenCV's 4x4 kernel), edges replicated; float32 of the points' leading shape (and C). Smoother than bilinear,
    whose kinks at pixel centres pull a fitted peak or minimum towards the nearest pixel. The
    kernel (a = -0.75) is exact on pixels and halfway between them; elsewhere it leans a linear
    ramp's value by up to 0.05 px."""
    points = np.asarray(points, dtype=np.float32)
    shape = points.shape[:-1]
    flat = points.reshape(-1, 2)
    width = 1024  # OpenCV maps must stay under 32767 rows and columns
    rows = max(-(-len(flat) // width), 1)
    grid = np.zeros((rows * width, 2), np.float32)
    grid[: len(flat)] = flat
    grid = grid.reshape(rows, width, 2)
    field = np.asarray(field, dtype=np.float32)
    values = cv2.remap(field, grid[..., 0], grid[..., 1], cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)
    channels = field.shape[2:]
    return values.reshape(-1, *channels)[: len(flat)].reshape(shape + channels)
