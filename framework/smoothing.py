"""Cubic smoothing splines at fixed abscissas, for many ordinates and penalties.

`suturekit.framework.reconstruct` fits the thread's curve with smoothing splines (the minimiser of
``sum |y_i - f(x_i)|² + λ ∫ f''²``, a natural cubic spline with knots at the x_i) many times on one
parameter ``x``: two fits per rung of its smoothing ladder (twicing), up to eight rungs.
``scipy.interpolate.make_smoothing_spline`` rebuilds, on every call, the two banded matrices of
the problem in the basis of natural splines: the design matrix X (the natural-spline basis at
the x_i, from the B-spline design matrix) and the penalty matrix E (from the divided differences
of the x_i), both functions of x alone. `SmoothingSplines` builds them once; a fit is then one
banded solve of ``(X + λ E) c = y`` and the change back to the B-spline basis.

The matrices are built with the same arithmetic as scipy 1.17's (unit weights, the divided
differences' products taken in the same order), so a fit gives the same spline as
``make_smoothing_spline(x, y, lam=λ)``, bit for bit (tests/framework/test_smoothing.py).
"""
from __future__ import annotations

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from scipy.interpolate import BSpline
from scipy.linalg import solve_banded


def divided_difference_weights(x: np.ndarray) -> np.ndarray:
    """The weights of the divided difference over each row of ``x`` (..., m): for point i,
    1 / prod_{k != i} (x_i - x_k), the product taken in the order of k."""
    x = np.asarray(x, np.float64)
    m = x.shape[-1]
    out = np.empty_like(x)
    for i in range(m):
        product = np.ones(x.shape[:-1])
        for k in range(m):
            if k != i:
                product = product * (x[..., i] - x[..., k])
        out[..., i] = 1.0 / product
    return out


class SmoothingSplines:
    """Cubic smoothing splines through ordinates at the abscissas ``x`` (N ≥ 5, strictly
    increasing), unit weights; `fit` gives the spline for an ordinate array and a penalty λ."""

    def __init__(self, x: np.ndarray) -> None:
        x = np.ascontiguousarray(x, dtype=np.float64)
        if x.ndim != 1 or len(x) < 5:
            raise ValueError(f"x must be 1-D with at least 5 points, got shape {x.shape}")
        if np.any(x[1:] - x[:-1] <= 0):
            raise ValueError("x must be strictly increasing")
        self.x = x
        self.knots = np.r_[[x[0]] * 3, x, [x[-1]] * 3]
        self.design = self._design(x, self.knots)
        self.penalty = self._penalty(x)

    @staticmethod
    def _design(x: np.ndarray, knots: np.ndarray) -> np.ndarray:
        """X: the natural-spline basis at the x_i, (5, N) banded (diagonal ordered form)."""
        n = len(x)
        b = BSpline.design_matrix(x, knots, 3).tocsr()

        def at(rows, cols) -> np.ndarray:
            return np.asarray(b[np.asarray(rows), np.asarray(cols)]).ravel()

        design = np.zeros((5, n))
        k = np.arange(n - 4)
        for i in range(1, 4):  # the central columns are the B-splines themselves
            design[i, 2:-2] = at(i + k, 3 + k)
        # the two first and two last natural splines combine the end B-splines
        b00, b11, b12, b22 = at([0, 1, 1, 2], [0, 1, 2, 2])
        design[1, 1] = b00
        design[2, :2] = ((x[2] + x[1] - 2 * x[0]) * b00, b11 + b12)
        design[3, :2] = ((x[2] - x[0]) * b11, b22)
        e33, e22, e23, e11 = at([n - 3, n - 2, n - 2, n - 1], [n - 1, n, n - 1, n + 1])
        design[1, -2:] = (e33, (x[-1] - x[-3]) * e22)
        design[2, -2:] = (e23 + e22, (2 * x[-1] - x[-2] - x[-3]) * e11)
        design[3, -2] = e11
        return design

    @staticmethod
    def _penalty(x: np.ndarray) -> np.ndarray:
        """E: the penalty ∫ f''² in the natural-spline basis, (5, N) banded."""
        n = len(x)
        penalty = np.zeros((5, n))
        penalty[2:, 0] = divided_difference_weights(x[:3])
        penalty[1:, 1] = divided_difference_weights(x[:4])
        inner = divided_difference_weights(sliding_window_view(x, 5))  # (N - 4, 5)
        penalty[:, 2:-2] = ((x[4:] - x[:-4])[:, None] * inner).T
        penalty[:-1, -2] = -divided_difference_weights(x[-4:])
        penalty[:-2, -1] = divided_difference_weights(x[-3:])
        penalty *= 6
        return penalty

    def fit(self, y: np.ndarray, lam: float) -> BSpline:
        """The smoothing spline through ``y`` (N,) or (N, D) with penalty ``lam`` ≥ 0."""
        if not lam >= 0:
            raise ValueError(f"lam must be >= 0, got {lam}")
        y = np.ascontiguousarray(y, dtype=np.float64)
        if y.shape[0] != len(self.x):
            raise ValueError(f"y has {y.shape[0]} rows for {len(self.x)} abscissas")
        trailing = y.shape[1:]
        if trailing != ():
            y = y.reshape((len(self.x), -1))
        c = solve_banded((2, 2), self.design + lam * self.penalty, y)
        c = c.reshape((c.shape[0], *trailing))
        t = self.knots
        first, second = c[0:1], c[1:2]
        last, before_last = c[-1:-2:-1], c[-2:-3:-1]
        # back to the B-spline basis
        coefficients = np.r_[
            first * (t[5] + t[4] - 2 * t[3]) + second,
            first * (t[5] - t[3]) + second,
            c[1:-1],
            last * (t[-4] - t[-6]) + before_last,
            last * (2 * t[-4] - t[-5] - t[-6]) + before_last,
        ]
        return BSpline.construct_fast(t, coefficients, 3, axis=0)
