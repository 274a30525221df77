"""The compiled spline kernels (proprioslam/kernels/contour.pyx) equal the numpy formulas of
contour.CubicSpline bit for bit (issue 7: moving them off numba must not move any output)."""

from __future__ import annotations

import numpy as np
import pytest
from spline_reference import pieces_numpy as _pieces_numpy
from spline_reference import system_numpy as _system_numpy

from proprioslam.kernels import contour as kernels


def _eval_python(x, coef, xi):
    """Plain Python: bisection for the first knot > v (a NaN compares false: first piece)."""
    n, m = x.shape[0], coef.shape[2]
    out = np.empty((xi.shape[0], m))
    for p, v in enumerate(xi.tolist()):
        lo, hi = 0, n
        while lo < hi:
            mid = (lo + hi) // 2
            if x[mid] <= v:
                lo = mid + 1
            else:
                hi = mid
        k = min(max(lo - 1, 0), n - 2)
        d = v - float(x[k])
        for c in range(m):
            c3, c2, c1, c0 = (float(coef[r, k, c]) for r in range(4))
            out[p, c] = ((c3 * d + c2) * d + c1) * d + c0
    return out


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def _knots(rng, n, rounded=False):
    x = np.cumsum(rng.uniform(0.01, 1.5, n)) - rng.uniform(0.0, 3.0)
    return np.round(x, 1) + np.arange(n) * 0.1 if rounded else x


@pytest.mark.parametrize("natural", [True, False])
def test_spline_system_equals_numpy_formula_bitwise(natural):
    rng = np.random.default_rng(21)
    for case in range(150):
        n = int(rng.integers(2 if natural else 3, 15))
        m = int(rng.integers(0, 5))  # m = 0: no columns at all
        h = np.diff(_knots(rng, n, rounded=case % 6 == 0))  # rounded: repeated steps
        flat = rng.normal(0.0, 2.0, (n, m))
        if case % 5 == 0 and m:
            flat[rng.integers(0, n), rng.integers(0, m)] = np.nan
        if case % 7 == 0 and m:
            flat[:, 0] = 1.25  # a constant column
        sq = np.zeros(2) if natural else np.array([h[0] ** 2, h[-1] ** 2])
        got = kernels.spline_system(h, flat, natural, sq)
        want = _system_numpy(h, flat, natural, sq)
        assert all(_same(g, w) for g, w in zip(got, want, strict=True)), case


def test_spline_pieces_equal_numpy_formula_bitwise():
    rng = np.random.default_rng(22)
    for case in range(150):
        n = int(rng.integers(2, 15))
        m = int(rng.integers(0, 5))
        h = np.diff(_knots(rng, n))
        flat = rng.normal(0.0, 2.0, (n, m))
        slopes = rng.normal(0.0, 1.0, (n, m))
        if case % 4 == 0 and m:
            slopes[rng.integers(0, n), 0] = np.nan
        delta = np.diff(flat, axis=0) / h[:, None]
        assert _same(
            kernels.spline_pieces(h, flat, slopes, delta), _pieces_numpy(h, flat, slopes, delta)
        )


def test_spline_eval_equals_plain_bisection_bitwise():
    rng = np.random.default_rng(23)
    for case in range(150):
        n = int(rng.integers(2, 15))
        m = int(rng.integers(1, 4))
        x = _knots(rng, n)
        coef = rng.normal(0.0, 1.0, (4, n - 1, m))
        xi = np.r_[rng.uniform(x[0] - 1.0, x[-1] + 1.0, 25), x, x[0] - 9.0, x[-1] + 9.0]
        xi = np.r_[xi, np.nan, np.inf, -np.inf, 0.0, -0.0]
        got = kernels.spline_eval(x, coef, xi)
        assert _same(got, _eval_python(x, coef, xi)), case
        # knots: the piece starting there (the last knot: the last piece)
        assert _same(kernels.spline_eval(x, coef, x)[:, 0], _eval_python(x, coef, x)[:, 0])
    empty = kernels.spline_eval(x, coef, np.zeros(0))
    assert empty.shape == (0, m) and empty.dtype == np.float64
    one = kernels.spline_eval(np.array([0.0, 1.0]), np.ones((4, 1, 1)), np.array([0.5]))
    assert one.tolist() == [[((0.5 + 1.0) * 0.5 + 1.0) * 0.5 + 1.0]]


def test_zero_step_raises_zero_division_like_python():
    """Division keeps Python semantics (no cdivision): a zero knot step raises."""
    h = np.array([0.5, 0.0, 0.5])
    flat = np.ones((4, 1))
    with pytest.raises(ZeroDivisionError):
        kernels.spline_system(h, flat, True, np.zeros(2))
    with pytest.raises(ZeroDivisionError):
        kernels.spline_pieces(h, flat, np.ones((4, 1)), np.zeros((3, 1)))


def test_bad_shapes_and_dtypes_raise_instead_of_reading_out_of_bounds():
    with pytest.raises(ValueError):
        kernels.spline_system(np.ones(2), np.ones((3, 1)), False, np.zeros(1))
    with pytest.raises(ValueError):
        kernels.spline_system(np.ones(1), np.ones((3, 1)), True, np.zeros(2))
    with pytest.raises(ValueError):
        kernels.spline_pieces(np.ones(2), np.ones((3, 1)), np.ones((2, 1)), np.ones((2, 1)))
    with pytest.raises(ValueError):
        kernels.spline_eval(np.array([0.0]), np.ones((4, 0, 1)), np.zeros(3))
    with pytest.raises(ValueError):
        kernels.spline_eval(np.array([0.0, 1.0, 2.0]), np.ones((4, 1, 1)), np.zeros(3))
    with pytest.raises(TypeError):
        kernels.spline_eval(np.array([0, 1]), np.ones((4, 1, 1)), np.zeros(3))  # int64 knots
    with pytest.raises(ValueError):  # not C-contiguous
        kernels.spline_eval(np.arange(4.0)[::2], np.ones((4, 1, 1)), np.zeros(3))


def test_cubic_spline_accepts_strided_inputs():
    """The kernels need contiguous arrays; CubicSpline hands them contiguous copies."""
    from proprioslam.contour import CubicSpline

    rng = np.random.default_rng(24)
    x = np.cumsum(rng.uniform(0.1, 1.0, 12))
    y = rng.normal(size=(12, 4))
    xi = np.linspace(x[0] - 1.0, x[-1] + 1.0, 40)
    for bc in ("natural", "not-a-knot"):
        strided = CubicSpline(x[::2], y[::2, ::2], bc)(xi[::3])
        plain = CubicSpline(x[::2].copy(), y[::2, ::2].copy(), bc)(xi[::3].copy())
        assert _same(strided, plain)
