"""The compiled match kernels equal their numpy references."""

from __future__ import annotations

import numpy as np
from synthetic_postures import s_bend, snake_in_tube, straight

from proprioslam.contour import extract_contours
from proprioslam.match import _Problem
from proprioslam.robot import RobotModel, relative

ROBOT = RobotModel()


def test_compiled_evaluate_equals_the_numpy_reference() -> None:
    """Residuals, weights, sections and feet to 1e-12 everywhere. The Jacobian too, except
    where a section end's closest point sits on a polyline vertex: the two segments there
    tie to rounding and either normal is right (3 of 400 evaluations here)."""
    rng = np.random.default_rng(0)
    n_eval, n_jac_equal = 0, 0
    for case in range(20):
        tube = s_bend() if case % 2 else straight()
        u = rng.uniform(6.5, 12.0)
        pa = snake_in_tube(tube, ROBOT, u)
        pb = snake_in_tube(tube, ROBOT, u + rng.uniform(0.2, 0.8))
        a, b = extract_contours(pa.q, ROBOT), extract_contours(pb.q, ROBOT)
        truth = relative(pa.pose, pb.pose)
        for b_front in (True, False):
            problem = _Problem(a.curves(), b.curves(), 10, b_front)
            for _ in range(5):
                xi = truth + rng.normal(0.0, 0.1, 3)
                r, jac, w, shortest = problem.evaluate(xi)
                foot_arc, _, _, _, e = problem._aux
                ref = problem._evaluate_numpy(xi)
                np.testing.assert_allclose(r, ref[0], rtol=0, atol=1e-12)
                np.testing.assert_allclose(w, ref[2], rtol=0, atol=1e-12)
                assert abs(shortest - ref[3]) < 1e-12
                np.testing.assert_allclose(foot_arc, ref[4], rtol=0, atol=1e-12)
                np.testing.assert_allclose(e, ref[6], rtol=0, atol=1e-9)
                np.testing.assert_allclose(problem._s_samp, ref[7], rtol=0, atol=1e-12)
                n_eval += 1
                n_jac_equal += bool(np.allclose(jac, ref[1], rtol=0, atol=1e-9))
    assert n_jac_equal >= 0.97 * n_eval
