"""The former numpy formulas of contour.CubicSpline's slopes system and pieces, shared by the
tests that hold the compiled spline kernels to them (test_contour_spline_kernel.py,
test_kernels_contour.py)."""

from __future__ import annotations

import numpy as np


def system_numpy(h, flat, natural, sq):
    """The slopes' tridiagonal system as numpy expressions (the former CubicSpline code)."""
    n = flat.shape[0]
    delta = np.diff(flat, axis=0) / h[:, None]
    a = np.zeros((n, n))
    b = np.empty((n, flat.shape[1]))
    i = np.arange(1, n - 1)
    a[i, i - 1] = h[1:]
    a[i, i] = 2.0 * (h[:-1] + h[1:])
    a[i, i + 1] = h[:-1]
    b[1:-1] = 3.0 * (h[1:, None] * delta[:-1] + h[:-1, None] * delta[1:])
    if natural:
        a[0, :2] = 2.0, 1.0
        b[0] = 3.0 * delta[0]
        a[-1, -2:] = 1.0, 2.0
        b[-1] = 3.0 * delta[-1]
    else:
        d0 = h[0] + h[1]
        a[0, :2] = h[1], d0
        b[0] = ((h[0] + 2.0 * d0) * h[1] * delta[0] + sq[0] * delta[1]) / d0
        d1 = h[-1] + h[-2]
        a[-1, -2:] = d1, h[-2]
        b[-1] = (sq[1] * delta[-2] + (2.0 * d1 + h[-1]) * h[-2] * delta[-1]) / d1
    return a, b, delta


def pieces_numpy(h, flat, slopes, delta):
    t = (slopes[:-1] + slopes[1:] - 2.0 * delta) / h[:, None]
    return np.stack(
        [t / h[:, None], (delta - slopes[:-1]) / h[:, None] - t, slopes[:-1], flat[:-1]]
    )
