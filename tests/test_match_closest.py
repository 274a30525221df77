"""The compiled closest-point kernel of the match equals the plain numpy formula."""

from __future__ import annotations

import numpy as np

from proprioslam.match import _closest


def _closest_numpy(x, a, u, arc, length, s0, s1):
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


def test_compiled_closest_points_equal_the_numpy_formula() -> None:
    rng = np.random.default_rng(0)
    for case in range(200):
        b, m, s = (int(v) for v in rng.integers(1, [7, 12, 40]))
        a = np.cumsum(rng.normal(0.0, 0.05, (b, s + 1, 2)), axis=1)
        if case % 5 == 0:
            a[:, s // 2 + 1] = a[:, s // 2]  # a zero-length segment (padding does this)
        seg = np.diff(a, axis=1)
        length = np.hypot(seg[..., 0], seg[..., 1])
        u = seg / np.where(length > 0.0, length, np.inf)[..., None]
        arc = np.concatenate([np.zeros((b, 1)), np.cumsum(length, 1)], 1)
        s0 = rng.uniform(-0.1, 0.5, b) * arc[:, -1]
        s1 = s0 + rng.uniform(-0.1, 1.0, b) * arc[:, -1]  # some pieces are empty
        x = rng.normal(0.0, 0.3, (b, m, 2)) + a[:, :1]
        for got, want in zip(
            _closest(x, a, u, arc, length, s0, s1),
            _closest_numpy(x, a, u, arc, length, s0, s1),
            strict=True,
        ):
            np.testing.assert_array_equal(got, want)
