"""Exact nearest-point queries in the plane on a uniform grid (what the map metrics need).

Why not scipy's cKDTree: it was the last scipy import of `proprioslam map`, ~0.45 s of CPU at
every start for a few nearest-sample queries on wall and boundary samples. The samples are
spread along lines at millimetre to centimetre spacing, where a grid of buckets is as fast as
a k-d tree, and a ring search over the buckets is exact: after ring ``r`` around the query's
bucket, every point not yet seen is at least ``r`` buckets away. Buckets of 5 cm suit the
metrics' queries, which lie within a tube width (~0.4 m, 8 rings) of the points. The
searches are compiled loops (`kernels/nearest.pyx`); tests/test_kernels_nearest.py holds them
to a plain Python search bit for bit.
"""

from __future__ import annotations

import math

import numpy as np

from proprioslam.kernels import nearest as _kernels

__all__ = ["NearestPoints"]

_MAX_BUCKETS = 4_000_000  # a map spread over kilometres gets bigger buckets, not more
BUCKET_M = 0.05


class NearestPoints:
    """Points ``(N, 2)`` bucketed once; `query` gives each query's nearest point exactly."""

    def __init__(self, points: np.ndarray, bucket: float = BUCKET_M) -> None:
        pts = np.ascontiguousarray(np.asarray(points, dtype=float).reshape(-1, 2))
        if pts.shape[0] == 0:
            raise ValueError("NearestPoints needs at least one point")
        if not np.all(np.isfinite(pts)):
            raise ValueError("NearestPoints needs finite points")
        self.points = pts
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        span = np.maximum(hi - lo, 1e-9)
        if not (math.isfinite(bucket) and bucket > 0):
            raise ValueError(f"bucket must be > 0, got {bucket!r}")
        bucket = max(float(bucket), math.sqrt(span[0] * span[1] / _MAX_BUCKETS))
        self.bucket = bucket
        self.lo = lo
        self.nx, self.ny = (np.floor(span / bucket).astype(np.int64) + 1).tolist()
        ix = np.minimum(((pts[:, 0] - lo[0]) / bucket).astype(np.int64), self.nx - 1)
        iy = np.minimum(((pts[:, 1] - lo[1]) / bucket).astype(np.int64), self.ny - 1)
        key = ix * self.ny + iy
        self.order = np.argsort(key, kind="stable")
        # dense bucket table: the points of bucket k are order[start[k]:start[k + 1]]
        self.start = np.searchsorted(key[self.order], np.arange(self.nx * self.ny + 1))

    def _args(self):
        return (
            self.points,
            self.order,
            self.start,
            self.lo,
            self.bucket,
            self.nx,
            self.ny,
        )

    def query(
        self, queries: np.ndarray, max_distance: float = np.inf
    ) -> tuple[np.ndarray, np.ndarray]:
        """Distance to and index of the nearest point, for every query ``(M, 2)``.

        Like ``cKDTree(points).query(queries, distance_upper_bound=max_distance)``: a query
        with no point within ``max_distance`` gets distance inf and index N (ties between
        equidistant points may pick another of them). Why the bound: the search visits
        (distance / bucket)^2 buckets, so a far query (a diverged raw map) must say how far
        is far enough.
        """
        q = np.ascontiguousarray(np.asarray(queries, dtype=float).reshape(-1, 2))
        if not np.all(np.isfinite(q)):
            raise ValueError("NearestPoints.query needs finite queries")
        if not max_distance > 0:
            raise ValueError(f"max_distance must be > 0, got {max_distance!r}")
        return _kernels.query(q, float(max_distance), *self._args())

    def index_range_within(
        self, queries: np.ndarray, radius: np.ndarray | float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Smallest and largest index of the points within ``radius`` of each query (-1, -1
        where there is none): ``min`` and ``max`` of ``cKDTree.query_ball_point``'s lists."""
        q = np.ascontiguousarray(np.asarray(queries, dtype=float).reshape(-1, 2))
        r = np.broadcast_to(np.asarray(radius, dtype=float), (q.shape[0],)).copy()
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(r))):
            raise ValueError("NearestPoints.index_range_within needs finite input")
        return _kernels.index_range(q, r, *self._args())
