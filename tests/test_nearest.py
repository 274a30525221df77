"""evaluation.nearest: exact nearest points on a grid, checked against scipy's cKDTree."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from proprioslam.evaluation.nearest import NearestPoints


def _wall_like(seed: int, n: int) -> np.ndarray:
    """Samples along two wavy lines, like the walls the metrics query."""
    rng = np.random.default_rng(seed)
    s = np.sort(rng.uniform(0.0, 6.0, n))
    y = 0.3 * np.sin(s) + rng.choice([-0.2, 0.2], n)
    return np.column_stack([s, y])


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("bucket", [0.05, 0.013])
def test_query_equals_cKDTree(seed, bucket):
    pts = _wall_like(seed, 3000)
    rng = np.random.default_rng(10 + seed)
    queries = np.concatenate(
        [
            pts[:200] + rng.normal(0, 0.005, (200, 2)),  # near the points
            rng.uniform([-1, -1], [7, 1], (500, 2)),  # anywhere around them
            rng.uniform([-30, -30], [30, 30], (50, 2)),  # far outside the grid
            pts[:20],  # on the points
        ]
    )
    d, i = NearestPoints(pts, bucket).query(queries)
    want_d, _ = cKDTree(pts).query(queries)
    assert np.allclose(d, want_d, rtol=0, atol=1e-12)
    assert np.allclose(np.hypot(*(pts[i] - queries).T), want_d, rtol=0, atol=1e-12)


@pytest.mark.parametrize("seed", [0, 1])
def test_index_range_within_equals_ball_query(seed):
    pts = _wall_like(seed, 2000)
    rng = np.random.default_rng(20 + seed)
    centres = rng.uniform([-0.5, -0.6], [6.5, 0.6], (300, 2))
    radius = rng.uniform(0.0, 0.4, 300)
    lo, hi = NearestPoints(pts).index_range_within(centres, radius)
    near = cKDTree(pts).query_ball_point(centres, radius)
    for k, idx in enumerate(near):
        if idx:
            assert (lo[k], hi[k]) == (min(idx), max(idx))
        else:
            assert (lo[k], hi[k]) == (-1, -1)


def test_bad_input_fails_clearly():
    with pytest.raises(ValueError, match="at least one"):
        NearestPoints(np.zeros((0, 2)))
    with pytest.raises(ValueError, match="finite"):
        NearestPoints(np.array([[0.0, np.nan]]))
    one = NearestPoints(np.array([[1.0, 2.0]]))
    d, i = one.query(np.array([[4.0, 6.0]]))
    assert d[0] == pytest.approx(5.0) and i[0] == 0


def test_bounded_query_equals_cKDTree_upper_bound():
    pts = _wall_like(3, 2000)
    rng = np.random.default_rng(33)
    queries = np.concatenate([pts[:100] + rng.normal(0, 0.05, (100, 2)), [[500.0, -400.0]]])
    for bound in (0.01, 0.05, 0.3):
        d, i = NearestPoints(pts).query(queries, max_distance=bound)
        want_d, want_i = cKDTree(pts).query(queries)
        inside = want_d <= bound
        assert np.allclose(d[inside], want_d[inside], rtol=0, atol=1e-12)
        assert np.all(np.isinf(d[~inside])) and np.all(i[~inside] == len(pts))
    assert np.isinf(NearestPoints(pts).query(queries[-1:], 1.0)[0][0])  # far away: no search
