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
