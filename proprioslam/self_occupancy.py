"""Self-occupancy (paper VI-B): where the body has been, space is free.

At regular intervals every segment's footprint polygon is recorded. Each observation is stored
in the frame of the graph node (stable pose) nearest to it in time, using the raw relative pose
between that node's sample and the observation sample. The footprints are then rigid in their
node's frame, so re-placing the whole map after pose-graph optimisation is one SE(2) transform
per node, not a recomputation from joint angles (the paper's reason for keeping polygons).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from proprioslam.robot import RobotModel, relative

__all__ = [
    "SelfOccupancy",
    "SelfOccupancyConfig",
    "collect_self_occupancy",
    "fill_small_holes",
    "free_space",
    "nearest_node",
    "observation_samples",
    "place_self_occupancy",
    "transform_corners",
]


@dataclass(frozen=True)
class SelfOccupancyConfig:
    """How often the body's footprint is recorded and how the union is simplified."""

    interval_s: float = 0.1  # record every segment's footprint this often. Measured on a
    #   pybullet run (4 m tube): free-space IoU 0.78 / 0.86 / 0.91 / 0.92 at 0.5 / 0.25 / 0.1 /
    #   0.05 s, union CPU time roughly proportional; 0.1 s is the knee
    dedup_m: float = 0.002  # skip a footprint whose corners all moved less than this since
    #                         the last kept footprint of the same segment (anchored segments)
    simplify_m: float = 0.002  # tolerance for simplifying the free-space union (0: exact)
    min_hole_m2: float = 0.0025  # fill holes smaller than one 5 cm grid cell: gaps between
    #                              footprints sampled at intervals, below the map's resolution

    def __post_init__(self) -> None:
        if not (np.isfinite(self.interval_s) and self.interval_s > 0):
            raise ValueError(f"self-occupancy interval_s must be > 0, got {self.interval_s!r}")
        if min(self.dedup_m, self.simplify_m, self.min_hole_m2) < 0:
            raise ValueError("self-occupancy dedup_m, simplify_m, min_hole_m2 must be >= 0")


@dataclass
class SelfOccupancy:
    """Footprints of every segment at every observation, each in its node's frame."""

    node: np.ndarray  # (M,) int: index into the graph nodes (rows of node_poses)
    corners: np.ndarray  # (M, n, 4, 2) footprint corners in the node's frame
    t: np.ndarray  # (M,) observation times [s]
    sample: np.ndarray  # (M,) int: sample index of each observation

    def __len__(self) -> int:
        return int(self.node.shape[0])


def observation_samples(t: np.ndarray, interval_s: float) -> np.ndarray:
    """Sample indices at every ``interval_s`` from the first sample (first sample at or after).

    Why: the paper collects body positions "at frequent periodic intervals"; periodic in time,
    not per sample, keeps the polygon count independent of the control rate.
    """
    t = np.asarray(t, dtype=float)
    if t.size == 0:
        return np.zeros(0, dtype=int)
    ticks = t[0] + interval_s * np.arange(int(np.floor((t[-1] - t[0]) / interval_s)) + 1)
    idx = np.searchsorted(t, ticks - 1e-9 * interval_s, side="left")
    idx = idx[idx < t.size]
    return np.unique(idx)


def nearest_node(t: np.ndarray, node_samples: np.ndarray, samples: np.ndarray) -> np.ndarray:
    """For each sample, the index of the graph node nearest to it in time (ties: earlier)."""
    node_t = np.asarray(t, dtype=float)[np.asarray(node_samples, dtype=int)]
    st = np.asarray(t, dtype=float)[np.asarray(samples, dtype=int)]
    right = np.clip(np.searchsorted(node_t, st, side="left"), 0, node_t.size - 1)
    left = np.clip(right - 1, 0, node_t.size - 1)
    use_left = np.abs(st - node_t[left]) <= np.abs(node_t[right] - st)
    return np.where(use_left, left, right).astype(int)


def transform_corners(poses: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Map points ``(M, ..., 2)`` from frames ``poses`` ``(M, 3)`` to their parent frame."""
    poses = np.asarray(poses, dtype=float)
    pts = np.asarray(pts, dtype=float)
    extra = (1,) * (pts.ndim - 2)
    c = np.cos(poses[:, 2]).reshape((-1,) + extra)
    s = np.sin(poses[:, 2]).reshape((-1,) + extra)
    x = poses[:, 0].reshape((-1,) + extra) + c * pts[..., 0] - s * pts[..., 1]
    y = poses[:, 1].reshape((-1,) + extra) + s * pts[..., 0] + c * pts[..., 1]
    return np.stack([x, y], axis=-1)


def _check_inputs(t, measured, raw_poses, node_samples, robot: RobotModel):
    t = np.asarray(t, dtype=float)
    measured = np.asarray(measured, dtype=float)
    raw_poses = np.asarray(raw_poses, dtype=float)
    node_samples = np.asarray(node_samples, dtype=int)
    n = t.shape[0]
    if measured.shape != (n, robot.n_joints):
        raise ValueError(f"measured must be ({n}, {robot.n_joints}), got {measured.shape}")
    if raw_poses.shape != (n, 3):
        raise ValueError(f"raw_poses must be ({n}, 3), got {raw_poses.shape}")
    if node_samples.size == 0:
        raise ValueError("no graph nodes: cannot anchor the map to any stable pose")
    if np.any(np.diff(node_samples) < 0) or node_samples[0] < 0 or node_samples[-1] >= n:
        raise ValueError("node_samples must be sorted sample indices within the log")
    return t, measured, raw_poses, node_samples


def collect_self_occupancy(
    t: np.ndarray,
    measured: np.ndarray,
    raw_poses: np.ndarray,
    node_samples: np.ndarray,
    robot: RobotModel,
    cfg: SelfOccupancyConfig | None = None,
) -> SelfOccupancy:
    """Record every segment's footprint every ``cfg.interval_s``, in its nearest node's frame.

    ``raw_poses`` are the motion model's robot poses; only relative poses between an
    observation and its node are used, so the raw world drift does not enter the stored map.
    """
    cfg = cfg or SelfOccupancyConfig()
    t, measured, raw_poses, node_samples = _check_inputs(
        t, measured, raw_poses, node_samples, robot
    )
    samples = observation_samples(t, cfg.interval_s)
    node = nearest_node(t, node_samples, samples)
    body = robot.segment_corners(measured[samples])  # (M, n, 4, 2) in the body frame
    rel = relative(raw_poses[node_samples[node]], raw_poses[samples])  # obs in node frame
    corners = transform_corners(rel, body)
    return SelfOccupancy(node=node, corners=corners, t=t[samples], sample=samples)


def place_self_occupancy(occ: SelfOccupancy, node_poses: np.ndarray) -> np.ndarray:
    """World corners ``(M, n, 4, 2)`` of every stored footprint, given the node poses ``(K, 3)``.

    Call with the raw node poses for the raw map and the optimised ones for the optimised map.
    """
    node_poses = np.asarray(node_poses, dtype=float)
    if node_poses.ndim != 2 or node_poses.shape[1] != 3:
        raise ValueError(f"node_poses must be (K, 3), got {node_poses.shape}")
    if len(occ) and occ.node.max() >= node_poses.shape[0]:
        raise ValueError(
            f"self-occupancy refers to node {occ.node.max()} but only "
            f"{node_poses.shape[0]} node poses were given"
        )
    return transform_corners(node_poses[occ.node], occ.corners)


def _moved_mask(world_corners: np.ndarray, eps: float) -> np.ndarray:
    """(M, n) bool: keep a footprint unless it sits within ``eps`` of the last kept one."""
    m, n = world_corners.shape[:2]
    keep = np.ones((m, n), dtype=bool)
    if eps <= 0 or m == 0:
        return keep
    last = world_corners[0].copy()
    for i in range(1, m):
        moved = np.max(np.linalg.norm(world_corners[i] - last, axis=-1), axis=-1) >= eps
        keep[i] = moved
        last[moved] = world_corners[i][moved]
    return keep


def fill_small_holes(geom: BaseGeometry, min_area: float) -> BaseGeometry:
    """Drop interior rings smaller than ``min_area`` from every polygon of ``geom``."""
    parts = []
    for poly in getattr(geom, "geoms", [geom]):
        if poly.is_empty or poly.geom_type != "Polygon":
            continue
        holes = [r for r in poly.interiors if shapely.Polygon(r).area >= min_area]
        parts.append(shapely.Polygon(poly.exterior, holes))
    if not parts:
        return shapely.Polygon()
    return parts[0] if len(parts) == 1 else shapely.MultiPolygon(parts)


def free_space(world_corners: np.ndarray, cfg: SelfOccupancyConfig | None = None) -> BaseGeometry:
    """The free space: the union of all footprint polygons (a shapely (Multi)Polygon).

    Footprints of segments that have not moved since their last recorded footprint (anchored
    segments) are skipped: they add nothing but cost union time.
    """
    cfg = cfg or SelfOccupancyConfig()
    world_corners = np.asarray(world_corners, dtype=float)
    if world_corners.ndim != 4 or world_corners.shape[2:] != (4, 2):
        raise ValueError(f"world corners must be (M, n, 4, 2), got {world_corners.shape}")
    if world_corners.shape[0] == 0:
        return shapely.Polygon()
    keep = _moved_mask(world_corners, cfg.dedup_m)
    polys = shapely.polygons(world_corners[keep])
    union = shapely.union_all(polys)
    if cfg.min_hole_m2 > 0:
        union = fill_small_holes(union, cfg.min_hole_m2)
    if cfg.simplify_m > 0:
        union = shapely.simplify(union, cfg.simplify_m, preserve_topology=True)
    return union
