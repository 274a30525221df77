"""stable_pose.window_variance (compiled) gives the numbers of the numpy formula, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from proprioslam.stable_pose import window_variance


def _numpy_window_variance(q: np.ndarray, window: int) -> np.ndarray:
    """The former numpy implementation (the reference)."""
    n = q.shape[0]
    c1 = np.vstack([np.zeros((1, q.shape[1])), np.cumsum(q, axis=0)])
    c2 = np.vstack([np.zeros((1, q.shape[1])), np.cumsum(q * q, axis=0)])
    i = np.arange(n)
    lo = np.clip(i - window // 2, 0, n)
    hi = np.clip(lo + window, 0, n)
    cnt = (hi - lo)[:, None].astype(float)
    mean = (c1[hi] - c1[lo]) / cnt
    return np.maximum((c2[hi] - c2[lo]) / cnt - mean * mean, 0.0)


@pytest.mark.parametrize("window", [2, 3, 20, 21, 500])
def test_window_variance_equals_numpy_formula_bitwise(window):
    rng = np.random.default_rng(window)
    q = np.cumsum(rng.normal(0.0, 0.01, (400, 7)), axis=0) + rng.normal(0.0, 1.0, 7)
    q[50:120, 2] = 0.3  # still: the variance is (nearly) zero, clipped at 0
    q[10, 4] = -0.0
    got = window_variance(q, window)
    want = _numpy_window_variance(q, window)
    assert got.shape == want.shape
    assert got.tobytes() == want.tobytes()
