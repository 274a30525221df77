"""contour.CubicSpline's compiled parts give the numbers of its former numpy code, bit for bit
(issue 7: the speed work must not move any output)."""

from __future__ import annotations

import numpy as np
import pytest
from spline_reference import pieces_numpy, system_numpy

from proprioslam.contour import CubicSpline


class _NumpySpline:
    """The former numpy implementation of contour.CubicSpline (the reference)."""

    def __init__(self, x, y, bc_type="not-a-knot"):
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        n = x.shape[0]
        h = np.diff(x)
        flat = y.reshape(n, -1)
        delta = np.diff(flat, axis=0) / h[:, None]
        if n == 2 or (n == 3 and bc_type == "not-a-knot"):
            slopes = CubicSpline._low_order_slopes(x, h, delta, n)
        else:
            natural = bc_type == "natural"
            a, b, _ = system_numpy(h, flat, natural, (h[0] ** 2, h[-1] ** 2))
            slopes = np.linalg.solve(a, b)
        self.x = x
        self._shape = y.shape[1:]
        self._c = pieces_numpy(h, flat, slopes, delta)

    def __call__(self, xi):
        xi = np.asarray(xi, dtype=float)
        k = np.clip(np.searchsorted(self.x, xi.ravel(), side="right") - 1, 0, self.x.size - 2)
        d = (xi.ravel() - self.x[k])[:, None]
        c3, c2, c1, c0 = self._c[:, k]
        out = ((c3 * d + c2) * d + c1) * d + c0
        return out.reshape(xi.shape + self._shape)


@pytest.mark.parametrize("bc", ["natural", "not-a-knot"])
def test_spline_equals_former_numpy_code_bitwise(bc):
    rng = np.random.default_rng(11)
    for case in range(120):
        n = int(rng.integers(2, 14))
        x = np.cumsum(rng.uniform(0.01, 1.5, n)) - rng.uniform(0, 3)
        shape = [(n,), (n, 2), (n, n), (n, 3, 2)][case % 4]
        y = rng.normal(0.0, 2.0, shape)
        ref, got = _NumpySpline(x, y, bc), CubicSpline(x, y, bc)
        assert got._c.tobytes() == ref._c.tobytes()
        xi = np.r_[rng.uniform(x[0] - 1.0, x[-1] + 1.0, 57), x, x[0] - 5.0, x[-1] + 5.0]
        for q in (xi, xi[: 3 * (xi.size // 3)].reshape(-1, 3), float(xi[3])):
            a, b = got(q), ref(q)
            assert a.shape == b.shape
            assert a.tobytes() == b.tobytes()
