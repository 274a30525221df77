"""The compiled control-point design matrix of the match covariance equals its numpy reference
bit for bit (issue 7: speed work must not move any output)."""

from __future__ import annotations

import numpy as np
from synthetic_postures import make_tube, snake_in_tube

from proprioslam.contour import extract_contours
from proprioslam.match import (
    MatchConfig,
    _control_point_design,
    _control_point_design_numpy,
    _design_kernel,
    _Problem,
)
from proprioslam.robot import RobotModel, relative

ROBOT = RobotModel()


def _interp_by_kernel(x: np.ndarray, xp: np.ndarray, fp: np.ndarray) -> np.ndarray:
    """np.interp of every column of ``fp`` (G, m) at ``x`` (k,) through `_design_kernel`."""
    k, m = x.size, fp.shape[1]
    g = np.zeros((1, k, 2 * m))
    er = np.zeros((2, k, 2))
    er[0, :, 0] = 1.0  # e = (1, 0): the even columns are the weights themselves
    _design_kernel(
        g,
        np.array([0, -1]),
        np.vstack([x, np.zeros(k)]),
        np.array([1.0, 0.0]),
        er,
        xp[None],
        fp[None],
        np.array([xp.size]),
        np.array([m]),
        np.array([0]),
    )
    return g[0, :, 0::2]


def test_kernel_interpolates_exactly_as_np_interp():
    rng = np.random.default_rng(3)
    xp = np.cumsum(rng.uniform(0.001, 0.05, 256))
    xp[100] = xp[99]  # a repeated knot
    fp = rng.normal(size=(256, 5))
    fp[10:12, 2] = 0.25  # a flat piece
    x = np.r_[
        rng.uniform(xp[0] - 0.1, xp[-1] + 0.1, 40),
        xp[[0, 1, 99, 100, 101, 255]],  # on knots, both ends
        xp[0] - 1.0,
        xp[-1] + 1.0,
        np.nan,
        0.5 * (xp[10] + xp[11]),
    ]
    got = _interp_by_kernel(x, xp, fp)
    want = np.stack([np.interp(x, xp, fp[:, j]) for j in range(fp.shape[1])], 1)
    assert got.tobytes() == want.tobytes()


def test_design_matrix_equals_numpy_reference_bitwise():
    tube = make_tube(16.0, lambda s: np.clip((s - 8.0) / 0.5, 0.0, 1.0) / 3.0)
    cfg = MatchConfig()
    checked = 0
    for u_a, u_b in ((7.0, 7.6), (8.5, 9.1), (9.0, 9.4)):
        pa, pb = snake_in_tube(tube, ROBOT, u_a), snake_in_tube(tube, ROBOT, u_b)
        a, b = extract_contours(pa.q, ROBOT), extract_contours(pb.q, ROBOT)
        truth = relative(pa.pose, pb.pose)
        for b_front in (True, False):
            for xi in (truth, truth + np.array([0.02, -0.01, 0.01])):
                problem = _Problem(a.curves(), b.curves(), cfg.k, b_front)
                got = _control_point_design(problem, xi, a, b, cfg)
                want = _control_point_design_numpy(problem, xi, a, b, cfg)
                assert got is not None and want is not None
                assert got.shape == want.shape
                assert got.tobytes() == want.tobytes()
                checked += 1
    assert checked == 12


def test_pruned_closest_search_equals_a_plain_scan_bitwise():
    """The closest-point kernel skips far segment runs; on long curves and queries near and
    far from them (where runs are skipped) it must still pick what a plain scan picks."""
    from proprioslam.match import _closest

    rng = np.random.default_rng(5)
    for case in range(40):
        b, m, s = 3, 25, 300
        steps = rng.normal(0.0, 0.02, (b, s + 1, 2)) + np.array([0.02, 0.0])
        a = np.cumsum(steps, axis=1) + rng.normal(0.0, 5.0, (b, 1, 2))
        if case % 4 == 0:
            a[:, 120] = a[:, 119]  # a zero-length segment
        seg = np.diff(a, axis=1)
        length = np.hypot(seg[..., 0], seg[..., 1])
        u = seg / np.where(length > 0.0, length, np.inf)[..., None]
        arc = np.concatenate([np.zeros((b, 1)), np.cumsum(length, 1)], 1)
        s0 = rng.uniform(0.0, 0.5, b) * arc[:, -1]
        s1 = s0 + rng.uniform(0.1, 0.6, b) * arc[:, -1]
        pick = rng.integers(0, s, (b, m))
        x = a[np.arange(b)[:, None], pick] + rng.normal(0.0, 0.05 if case % 2 else 2.0, (b, m, 2))
        got = _closest(x, a, u, arc, length, s0, s1)
        # plain scan: every segment, first strict minimum (numpy argmin of the same formula)
        a0, start = a[:, :-1], arc[:, :-1]
        lo = np.maximum(s0[:, None] - start, 0.0)
        hi = np.minimum(s1[:, None] - start, length)
        ok = (length > 0.0) & (hi >= lo)
        rx = x[:, :, None, 0] - a0[:, None, :, 0]
        ry = x[:, :, None, 1] - a0[:, None, :, 1]
        proj = rx * u[:, None, :, 0] + ry * u[:, None, :, 1]
        tau = np.minimum(np.maximum(proj, lo[:, None]), hi[:, None])
        d2 = np.where(ok[:, None], rx * rx + ry * ry + tau * (tau - 2.0 * proj), np.inf)
        best = np.argmin(d2, axis=-1)
        tb = np.take_along_axis(tau, best[..., None], -1)[..., 0]
        bi = np.arange(b)[:, None]
        want_arc = start[bi, best] + tb
        assert got[1].tobytes() == want_arc.tobytes()
        assert got[0].tobytes() == (a0[bi, best] + tb[..., None] * u[bi, best]).tobytes()
