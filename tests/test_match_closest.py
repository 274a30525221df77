"""The compiled closest-point kernel of the match equals the plain numpy formula."""

from __future__ import annotations

import numpy as np
from match_reference import closest_numpy as _closest_numpy

from proprioslam.match import _closest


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
