"""The match's Levenberg-Marquardt stops where scipy's MINPACK one does."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import least_squares
from synthetic_postures import s_bend, snake_in_tube

from proprioslam.contour import extract_contours
from proprioslam.match import _front_is_b, _Problem, levenberg_marquardt
from proprioslam.robot import RobotModel, relative

ROBOT = RobotModel()


def test_known_minimum_of_a_curved_valley() -> None:
    """Rosenbrock's valley as residuals (10 (y - x^2), 1 - x): minimum at (1, 1)."""

    def fun(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x, y = p
        return np.array([10.0 * (y - x * x), 1.0 - x]), np.array([[-20.0 * x, 10.0], [-1.0, 0]])

    np.testing.assert_allclose(levenberg_marquardt(fun, np.array([-1.2, 1.0])), [1.0, 1.0])


def test_linear_least_squares_in_one_step_region() -> None:
    rng = np.random.default_rng(0)
    a = rng.normal(size=(30, 3))
    b = rng.normal(size=30)
    got = levenberg_marquardt(lambda x: (a @ x - b, a), np.zeros(3))
    np.testing.assert_allclose(got, np.linalg.lstsq(a, b, rcond=None)[0], atol=1e-9)


@pytest.mark.parametrize("seed", range(4))
def test_contour_fits_agree_with_scipy(seed: int) -> None:
    rng = np.random.default_rng(seed)
    u = rng.uniform(6.5, 12.0)
    pa = snake_in_tube(s_bend(), ROBOT, u)
    pb = snake_in_tube(s_bend(), ROBOT, u + rng.uniform(0.3, 0.7))
    a, b = extract_contours(pa.q, ROBOT), extract_contours(pb.q, ROBOT)
    x0 = relative(pa.pose, pb.pose) + np.r_[rng.uniform(-0.1, 0.1, 2), math.radians(5.0)]
    problem = _Problem(a.curves(), b.curves(), 10, _front_is_b(a, b, x0))
    ours = levenberg_marquardt(lambda x: problem.evaluate(x)[:2], x0)
    ref = least_squares(
        lambda x: problem.evaluate(x)[0],
        x0,
        jac=lambda x: problem.evaluate(x)[1],
        method="lm",
        xtol=1e-10,
        ftol=1e-10,
    ).x
    cost = lambda x: float(np.sum(problem.evaluate(x)[0] ** 2))  # noqa: E731
    assert cost(ours) <= cost(ref) * (1.0 + 1e-6)
    np.testing.assert_allclose(ours, ref, atol=1e-5)
