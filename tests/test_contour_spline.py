"""contour.CubicSpline: scipy's CubicSpline (natural and not-a-knot) without importing scipy."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate import CubicSpline as ScipySpline

from proprioslam.contour import CubicSpline


@pytest.mark.parametrize("bc", ["natural", "not-a-knot"])
@pytest.mark.parametrize("n", [2, 3, 4, 7, 39])
@pytest.mark.parametrize("seed", [0, 1])
def test_spline_equals_scipy(bc, n, seed):
    rng = np.random.default_rng(seed)
    x = np.cumsum(rng.uniform(0.05, 1.5, n))  # uneven knots
    y = rng.normal(size=(n, 2))
    xi = np.linspace(x[0] - 0.3, x[-1] + 0.3, 501)  # extrapolation by the end pieces too
    want = ScipySpline(x, y, bc_type=bc)(xi)
    got = CubicSpline(x, y, bc_type=bc)(xi)
    assert got.shape == want.shape
    assert np.abs(got - want).max() < 1e-12 * max(1.0, np.abs(want).max())
    # through every knot, exactly enough
    assert np.allclose(CubicSpline(x, y, bc_type=bc)(x), y, atol=1e-13)


def test_spline_shapes_scalars_and_columns():
    x = np.array([0.0, 1.0, 2.5, 3.0])
    eye = np.eye(4)
    spline = CubicSpline(x, eye, bc_type="not-a-knot")
    assert spline(1.7).shape == (4,)
    assert spline(np.zeros((3, 2))).shape == (3, 2, 4)
    # a basis: weights of the four knots sum to one everywhere (it reproduces constants)
    assert np.allclose(spline(np.linspace(0, 3, 50)).sum(axis=1), 1.0)
    one_d = CubicSpline(x, x**3, bc_type="not-a-knot")  # a cubic is reproduced exactly
    assert one_d(2.2) == pytest.approx(2.2**3, rel=1e-12)


def test_spline_rejects_bad_knots():
    with pytest.raises(ValueError, match="increase"):
        CubicSpline(np.array([0.0, 1.0, 1.0]), np.zeros(3))
    with pytest.raises(ValueError, match="end condition"):
        CubicSpline(np.array([0.0, 1.0, 2.0]), np.zeros(3), bc_type="clamped")
