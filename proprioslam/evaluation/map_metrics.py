"""How good is the map? Free space and contacts against the true tube walls (ground truth).

All inputs are in the ground truth's world frame: the caller moves estimates there first
(`to_frame`), since the estimator's world is the robot pose at sample 0.

* Free-space IoU against the true tube polygon, restricted to the traversed part of the tube
  (the stretch between the cross-sections at the robot's rearmost and foremost reach), and the
  area of free space that falls outside the true tube (mapping space that is rock).
* Contact precision: share of contacts within ``contact_tol_m`` of a true wall. Contact recall:
  share of the traversed wall length with a contact within ``recall_radius_m``.
* Coverage and deviation, the underground-mapping convention: coverage is the share of the
  traversed true wall within ``boundary_tol_m`` of the mapped free-space boundary; deviation is
  the share of that boundary farther than ``boundary_tol_m`` from any true wall. The boundary
  is the outer ring of each free-space polygon: that is where the map claims a wall. Holes
  inside the free space are unknown pockets, not claimed walls, so they do not count.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import shapely
import shapely.affinity
from scipy.spatial import cKDTree
from shapely.geometry import LineString, MultiLineString, Polygon
from shapely.geometry.base import BaseGeometry
from shapely.ops import substring

__all__ = [
    "MapMetrics",
    "MapMetricsConfig",
    "evaluate_maps",
    "map_metrics",
    "outer_boundary",
    "to_frame",
    "traversed_tube",
    "tube_polygon",
]


@dataclass(frozen=True)
class MapMetricsConfig:
    """Tolerances of the map metrics; defaults are one segment width / one segment length."""

    contact_tol_m: float = 0.05  # a contact within this of a true wall is correct
    recall_radius_m: float = 0.15  # a wall point with a contact this near is "found"
    boundary_tol_m: float = 0.05  # coverage / deviation tolerance
    sample_step_m: float = 0.01  # spacing of points sampled along walls and boundaries


@dataclass
class MapMetrics:
    """Figures of one map (raw or optimised)."""

    free_space_iou: float
    free_space_area_m2: float
    traversed_tube_area_m2: float
    area_outside_tube_m2: float
    n_contacts: int
    contact_precision: float  # nan without contacts
    contact_recall: float
    coverage: float
    deviation: float  # nan without a free-space boundary

    def to_dict(self) -> dict[str, float]:
        return {k: (float(v) if isinstance(v, float) else v) for k, v in asdict(self).items()}


def to_frame(pose: np.ndarray, geom: BaseGeometry | None = None, points=None):
    """Move a geometry and/or points ``(..., 2)`` by the SE(2) transform ``pose`` (x, y, theta).

    Use it to carry estimator-world maps into the ground-truth world (pose = the true robot
    pose at sample 0 for first-pose alignment, or an Umeyama fit).
    """
    x, y, th = (float(v) for v in np.asarray(pose, dtype=float))
    c, s = math.cos(th), math.sin(th)
    out_geom = None
    if geom is not None:
        out_geom = shapely.affinity.affine_transform(geom, [c, -s, s, c, x, y])
    out_pts = None
    if points is not None:
        p = np.asarray(points, dtype=float)
        out_pts = p @ np.array([[c, s], [-s, c]]) + np.array([x, y])
    if geom is not None and points is not None:
        return out_geom, out_pts
    return out_geom if geom is not None else out_pts


def tube_polygon(left: np.ndarray, right: np.ndarray) -> Polygon:
    """The true tube as one polygon: the left wall forward, the right wall back."""
    ring = np.vstack([np.asarray(left, float), np.asarray(right, float)[::-1]])
    poly = Polygon(ring)
    return poly if poly.is_valid else shapely.make_valid(poly).buffer(0)


def _wall_range(wall: LineString, pts: np.ndarray, step: float = 0.005) -> tuple[float, float]:
    """Arc-length range on ``wall`` of the points' projections (to within ``step``)."""
    d = np.linspace(0.0, wall.length, max(2, int(math.ceil(wall.length / step)) + 1))
    samples = shapely.get_coordinates(shapely.line_interpolate_point(wall, d))
    _, idx = cKDTree(samples).query(pts)
    return float(d[idx.min()]), float(d[idx.max()])


def traversed_tube(
    left: np.ndarray, right: np.ndarray, body_points: np.ndarray
) -> tuple[Polygon, LineString, LineString]:
    """The part of the tube the robot's body reached, and the two traversed wall stretches.

    ``body_points`` are true body positions over the run (e.g. every segment's footprint
    corners at every ground-truth sample); their projections on each wall bound the stretch.
    """
    pts = np.asarray(body_points, dtype=float).reshape(-1, 2)
    lw, rw = LineString(left), LineString(right)
    la, lb = _wall_range(lw, pts)
    ra, rb = _wall_range(rw, pts)
    lsub, rsub = substring(lw, la, lb), substring(rw, ra, rb)
    poly = tube_polygon(np.asarray(lsub.coords), np.asarray(rsub.coords))
    return poly, lsub, rsub


def _sample_line(geom: BaseGeometry, step: float) -> np.ndarray:
    """Points every ``step`` along every line of ``geom`` (a (Multi)LineString or ring set)."""
    out = []
    for line in getattr(geom, "geoms", [geom]):
        if line.is_empty or line.length == 0:
            continue
        d = np.linspace(0.0, line.length, max(2, int(math.ceil(line.length / step)) + 1))
        out.append(shapely.get_coordinates(shapely.line_interpolate_point(line, d)))
    return np.vstack(out) if out else np.zeros((0, 2))


def outer_boundary(geom: BaseGeometry) -> MultiLineString:
    """The exterior rings of every polygon of ``geom`` (holes left out)."""
    rings = [
        LineString(p.exterior.coords)
        for p in getattr(geom, "geoms", [geom])
        if p.geom_type == "Polygon" and not p.is_empty
    ]
    return MultiLineString(rings)


def map_metrics(
    free_space_geom: BaseGeometry,
    contacts: np.ndarray,
    left: np.ndarray,
    right: np.ndarray,
    body_points: np.ndarray,
    cfg: MapMetricsConfig | None = None,
) -> MapMetrics:
    """All map figures for one map, in the ground truth's world frame."""
    cfg = cfg or MapMetricsConfig()
    contacts = np.asarray(contacts, dtype=float).reshape(-1, 2)
    tube = tube_polygon(left, right)
    trav, lsub, rsub = traversed_tube(left, right, body_points)
    free = free_space_geom if free_space_geom is not None else Polygon()
    inter = free.intersection(trav).area
    union = free.union(trav).area
    iou = inter / union if union > 0 else float("nan")
    outside = free.difference(tube).area

    walls = LineString(np.asarray(left, float)), LineString(np.asarray(right, float))
    wall_pts = np.vstack([_sample_line(w, cfg.sample_step_m) for w in walls])
    wall_tree = cKDTree(wall_pts)
    trav_wall_pts = np.vstack(
        [_sample_line(lsub, cfg.sample_step_m), _sample_line(rsub, cfg.sample_step_m)]
    )
    if contacts.shape[0]:
        d_contact, _ = wall_tree.query(contacts)
        # the sampled wall is within step/2 of the true one: exact distance on the lines
        near = d_contact <= cfg.contact_tol_m + cfg.sample_step_m
        exact = np.minimum(
            shapely.distance(walls[0], shapely.points(contacts[near])),
            shapely.distance(walls[1], shapely.points(contacts[near])),
        )
        precision = float(np.sum(exact <= cfg.contact_tol_m)) / contacts.shape[0]
        d_recall, _ = cKDTree(contacts).query(trav_wall_pts)
        recall = float(np.mean(d_recall <= cfg.recall_radius_m))
    else:
        precision, recall = float("nan"), 0.0

    boundary_pts = (
        _sample_line(outer_boundary(free), cfg.sample_step_m) if not free.is_empty else None
    )
    if boundary_pts is not None and boundary_pts.shape[0]:
        d_cov, _ = cKDTree(boundary_pts).query(trav_wall_pts)
        coverage = float(np.mean(d_cov <= cfg.boundary_tol_m))
        d_dev, _ = wall_tree.query(boundary_pts)
        deviation = float(np.mean(d_dev > cfg.boundary_tol_m))
    else:
        coverage, deviation = 0.0, float("nan")
    return MapMetrics(
        free_space_iou=float(iou),
        free_space_area_m2=float(free.area),
        traversed_tube_area_m2=float(trav.area),
        area_outside_tube_m2=float(outside),
        n_contacts=int(contacts.shape[0]),
        contact_precision=precision,
        contact_recall=recall,
        coverage=coverage,
        deviation=deviation,
    )


def evaluate_maps(
    maps: dict[str, tuple[BaseGeometry, np.ndarray]],
    left: np.ndarray,
    right: np.ndarray,
    body_points: np.ndarray,
    cfg: MapMetricsConfig | None = None,
) -> dict[str, float]:
    """Flat report keys for several maps, e.g. ``{"raw": (free, contacts), "optimised": ...}``
    gives ``free_space_iou_raw``, ``contact_precision_optimised``, ..."""
    out: dict[str, float] = {}
    for name, (free, contacts) in maps.items():
        for key, value in (
            map_metrics(free, contacts, left, right, body_points, cfg).to_dict().items()
        ):
            out[f"{key}_{name}"] = value
    return out
