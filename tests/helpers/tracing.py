"""Small hand-made threads and arrival maps for the tracer tests (no filter, no solver)."""
from __future__ import annotations

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree
from suturekit.plugins.tracers import FrontBack, Geodesic, trace_front_back, trace_geodesic

# The hand-made responses fall with the distance to the centreline, round its end as across it,
# so the end lies one half-width inside the response's half-level contour (end_inset = 1); the
# default inset is calibrated on rendered scenes, whose entry hole darkens past the end.
CAPSULE = {"end_inset": 1.0}
TRACE_FUNCTIONS = {
    "front-back": lambda *a, **k: trace_front_back(*a, **{**CAPSULE, **k}),
    "geodesic": lambda *a, **k: trace_geodesic(*a, **{**CAPSULE, **k}),
}
PLUGINS = {"front-back": FrontBack, "geodesic": Geodesic}


def dense_polyline(vertices: np.ndarray, step: float = 0.1) -> np.ndarray:
    """The polyline through ``vertices`` sampled every ``step`` px."""
    vertices = np.asarray(vertices, dtype=np.float64)
    seg = np.hypot(*np.diff(vertices, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    t = np.arange(0.0, s[-1] + step / 2, step)
    return np.column_stack([np.interp(t, s, vertices[:, 0]), np.interp(t, s, vertices[:, 1])])


def u_curve(left_x: float, right_x: float, top_y: float, bottom_y: float) -> np.ndarray:
    """A U: down the left leg, round a half circle, up the right leg (dense, 0.1 px)."""
    radius = (right_x - left_x) / 2
    cx, cy = (left_x + right_x) / 2, bottom_y - radius
    down = np.array([[left_x, top_y], [left_x, cy]])
    angles = np.linspace(np.pi, 0.0, 200)
    arc = np.column_stack([cx + radius * np.cos(angles), cy + radius * np.sin(angles)])
    up = np.array([[right_x, cy], [right_x, top_y]])
    return dense_polyline(np.vstack([down, arc[1:-1], up]))


def ridge_response(shape: tuple[int, int], curve: np.ndarray, sigma: float = 1.2) -> np.ndarray:
    """A response map peaking (1.0) on ``curve``, Gaussian across it, ending with it."""
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w]
    dist, _ = cKDTree(curve).query(np.column_stack([xx.ravel(), yy.ravel()]))
    return np.exp(-0.5 * (dist.reshape(h, w) / sigma) ** 2).astype(np.float32)


def grid_arrival(cost: np.ndarray, source: tuple[int, int]) -> np.ndarray:
    """Shortest-path arrival time on the 8-connected pixel grid: an edge costs the mean of its two
    pixels' costs times its length (a discrete eq. 11). ``source`` is (x, y)."""
    h, w = cost.shape
    index = np.arange(h * w).reshape(h, w)
    rows, cols, weights = [], [], []
    for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
        ys, xs = np.mgrid[0:h, 0:w]
        ok = (ys + dy < h) & (xs + dx >= 0) & (xs + dx < w)
        a = index[ys[ok], xs[ok]]
        b = index[ys[ok] + dy, xs[ok] + dx]
        weight = 0.5 * (cost.ravel()[a] + cost.ravel()[b]) * np.hypot(dx, dy)
        rows += [a, b]
        cols += [b, a]
        weights += [weight, weight]
    graph = sparse.csr_matrix(
        (np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))), shape=(h * w, h * w)
    )
    return dijkstra(graph, indices=index[source[1], source[0]]).reshape(h, w)


def ridge_cost(response: np.ndarray, s: float = 1.0, xi: float = 0.1, w: float = 1e-3) -> np.ndarray:
    """The ridge potential (s·T + ξ)^-4 + w (eq. 9-10 with T for ‖∇T‖)."""
    return (s * np.asarray(response, dtype=np.float64) + xi) ** -4 + w


def distance_to_polyline(points: np.ndarray, polyline: np.ndarray) -> np.ndarray:
    """Each point's distance to the polyline (segments, not just vertices)."""
    a, b = polyline[:-1], polyline[1:]
    ab = b - a
    length2 = np.maximum((ab * ab).sum(1), 1e-12)
    out = np.empty(len(points))
    for i, p in enumerate(np.asarray(points, dtype=np.float64)):
        t = np.clip(((p - a) * ab).sum(1) / length2, 0.0, 1.0)
        out[i] = np.hypot(*(a + t[:, None] * ab - p).T).min()
    return out


def lines_scene(shape, strong, faint=(), faint_level=0.45, sigma=1.2):
    """A response with strong lines (1.0) and faint ones (``faint_level``), its mask and the
    arrival map from the first strong line's first point."""
    response = np.zeros(shape, np.float32)
    for line in strong:
        response = np.maximum(response, ridge_response(shape, line, sigma))
    for line in faint:
        response = np.maximum(response, faint_level * ridge_response(shape, line, sigma))
    src = np.round(strong[0][0]).astype(int)
    time = grid_arrival(ridge_cost(response), (int(src[0]), int(src[1])))
    return time, response, response > 0.2


def trace_both_views(name: str, inputs: dict, **params):
    """Both views traced by tracer plugin ``name`` (``end_inset`` 1 unless given, ``params``
    otherwise) and then reconciled: (each view's outputs, the reconciled outputs, what the
    reconciliation logged as (name, value, view) tuples)."""
    from suturekit.framework.plugin import StageContext

    plugin = PLUGINS[name](PLUGINS[name].Params(**{"end_inset": 1.0, **params}))
    outputs = {v: plugin.run(inputs[v], StageContext(stage="trace", view=v, rng=np.random.default_rng(0)))
               for v in ("left", "right")}
    logged: list = []
    ctx = StageContext(stage="trace", view=None, rng=np.random.default_rng(0), _logger=lambda *a: logged.append(a))
    return outputs, plugin.reconcile(outputs, ctx), logged
