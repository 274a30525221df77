"""kernels/nearest.pyx held bit for bit to a brute-force search with the same arithmetic (the
distance ``dx * dx + dy * dy`` of nearest.py, in Python floats): the nearest distance, the
lowest index among the nearest, and the index range within a radius, on random and edge
inputs (one point, repeated points, points on bucket edges, far queries, bounds)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from proprioslam.evaluation.nearest import NearestPoints
from proprioslam.kernels import nearest as kernels


def _wall_like(seed: int, n: int, *, snap: bool = False) -> np.ndarray:
    rng = np.random.default_rng(seed)
    s = np.sort(rng.uniform(0.0, 3.0, n))
    pts = np.column_stack([s, 0.3 * np.sin(s) + rng.choice([-0.2, 0.2], n)])
    return np.round(pts / 0.05) * 0.05 if snap else pts  # snap: repeats, on bucket edges


def _squared(pts: np.ndarray, q: np.ndarray) -> np.ndarray:
    """(M, N) squared distances, as the kernel computes them (point minus query)."""
    dx = pts[None, :, 0] - q[:, None, 0]
    dy = pts[None, :, 1] - q[:, None, 1]
    return dx * dx + dy * dy


def _queries(seed: int, pts: np.ndarray) -> np.ndarray:
    rng = np.random.default_rng(100 + seed)
    k = min(len(pts), 60)
    return np.concatenate(
        [
            pts[:k] + rng.normal(0, 0.005, (k, 2)),  # near the points
            rng.uniform([-1, -1], [4, 1], (150, 2)),  # around them
            rng.uniform([-20, -20], [20, 20], (10, 2)),  # far outside the grid
            pts[:5],  # on the points
        ]
    )


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("n", [1, 2, 400])
@pytest.mark.parametrize("bucket", [0.05, 0.013])
@pytest.mark.parametrize("snap", [False, True])
def test_query_equals_brute_force(seed, n, bucket, snap):
    pts = _wall_like(seed, n, snap=snap)
    q = _queries(seed, pts)
    d2 = _squared(pts, q)
    best = d2.min(axis=1)
    for bound in (math.inf, 0.05, 0.3):
        dist, index = NearestPoints(pts, bucket).query(q, max_distance=bound)
        want = np.sqrt(best)
        far = want > bound
        assert _same_bytes(dist, np.where(far, np.inf, want))
        assert index.dtype == np.int64 and np.all(index[far] == n)
        near = ~far
        # the index is a nearest point; where that point is unique (or repeated in one
        # bucket), it is the lowest index at that distance
        assert np.all(d2[near, index[near]] == best[near])
        if not snap:
            lowest = np.argmax(d2 == best[:, None], axis=1)
            assert np.array_equal(index[near], lowest[near])


def _same_bytes(a: np.ndarray, b: np.ndarray) -> bool:
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("snap", [False, True])
def test_index_range_equals_brute_force(seed, snap):
    pts = _wall_like(seed, 500, snap=snap)
    q = _queries(seed, pts)
    radius = np.random.default_rng(seed).uniform(0.0, 0.4, q.shape[0])
    radius[::7] = 0.0  # only points exactly on the query
    lo, hi = NearestPoints(pts).index_range_within(q, radius)
    inside = _squared(pts, q) <= (radius * radius)[:, None]
    idx = np.arange(len(pts))
    want_lo = np.where(inside.any(axis=1), np.where(inside, idx, len(pts)).min(axis=1), -1)
    want_hi = np.where(inside.any(axis=1), np.where(inside, idx, -1).max(axis=1), -1)
    assert _same_bytes(lo, want_lo.astype(np.int64)) and _same_bytes(hi, want_hi.astype(np.int64))
    assert inside.any(axis=1).mean() > 0.2


def test_empty_queries_and_the_bucket_of_a_coordinate():
    tree = NearestPoints(_wall_like(0, 50))
    dist, index = tree.query(np.zeros((0, 2)))
    assert dist.shape == index.shape == (0,) and dist.dtype == np.float64
    lo, hi = tree.index_range_within(np.zeros((0, 2)), 0.1)
    assert lo.shape == hi.shape == (0,) and lo.dtype == np.int64
    for x in (0.0, -0.0, 0.049999, 0.05, -1e-300, -0.07, 12.34):
        assert kernels.bucket_of(x, 0.0, 0.05, 5) == math.floor(x / 0.05)
        assert kernels.bucket_of(x, 0.0, 0.05, 0) == 0  # an empty axis: bucket 0
    with pytest.raises(ZeroDivisionError):
        kernels.bucket_of(1.0, 0.0, 0.0, 3)


def test_one_point_and_a_far_bounded_query():
    one = NearestPoints(np.array([[1.0, 2.0]]))
    dist, index = one.query(np.array([[4.0, 6.0], [1.0, 2.0]]))
    assert dist.tolist() == [5.0, 0.0] and index.tolist() == [0, 0]
    dist, index = one.query(np.array([[400.0, -300.0]]), max_distance=1.0)
    assert dist.tolist() == [math.inf] and index.tolist() == [1]
