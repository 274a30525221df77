"""Plain numpy references of the contour-match loops, shared by the tests that hold the
compiled kernels to them (test_match_closest.py, test_kernels_match.py)."""

from __future__ import annotations

import numpy as np


def closest_numpy(x, a, u, arc, length, s0, s1):
    """Reference: every segment at once, clamped to the piece s0..s1 (the former code)."""
    a0, start = a[:, :-1], arc[:, :-1]
    lo = np.maximum(s0[:, None] - start, 0.0)
    hi = np.minimum(s1[:, None] - start, length)
    valid = (length > 0.0) & (hi >= lo)
    rx = x[:, :, None, 0] - a0[:, None, :, 0]
    ry = x[:, :, None, 1] - a0[:, None, :, 1]
    proj = rx * u[:, None, :, 0] + ry * u[:, None, :, 1]
    tau = np.minimum(np.maximum(proj, lo[:, None]), hi[:, None])
    d2 = np.where(valid[:, None], rx * rx + ry * ry + tau * (tau - 2.0 * proj), np.inf)
    best = np.argmin(d2, axis=-1)
    tb = np.take_along_axis(tau, best[..., None], -1)[..., 0]
    bi = np.arange(len(x))[:, None]
    ub = u[bi, best]
    return (
        a0[bi, best] + tb[..., None] * ub,
        start[bi, best] + tb,
        np.stack([-ub[..., 1], ub[..., 0]], -1),
    )
