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
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np
import shapely
import shapely.affinity
from shapely.geometry import LineString, MultiLineString, Polygon
from shapely.geometry.base import BaseGeometry
from shapely.ops import substring

from proprioslam.evaluation.nearest import NearestPoints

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


def _line_points(coords: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Points at arc lengths ``d`` along the polyline ``coords`` (numpy, no per-point GEOS)."""
    coords = np.asarray(coords, dtype=float)[:, :2]
    s = np.r_[0.0, np.cumsum(np.hypot(*np.diff(coords, axis=0).T))]
    d = np.clip(d, 0.0, s[-1])
    seg = np.clip(np.searchsorted(s, d, side="right") - 1, 0, max(coords.shape[0] - 2, 0))
    seg_len = s[seg + 1] - s[seg] if coords.shape[0] > 1 else np.zeros_like(d)
    frac = np.divide(d - s[seg], seg_len, out=np.zeros_like(d), where=seg_len > 0)
    if coords.shape[0] == 1:
        return np.repeat(coords, d.size, axis=0)
    return coords[seg] + frac[:, None] * (coords[seg + 1] - coords[seg])


class _BinnedPoints:
    """Points binned into squares once, for `_nearest_extremes` on several walls."""

    def __init__(self, pts: np.ndarray, cell: float = 0.1) -> None:
        self.pts = pts
        xs, ys = pts[:, 0], pts[:, 1]
        lo = np.array([xs.min(), ys.min()])
        span = np.array([xs.max(), ys.max()]) - lo
        self.cell = max(cell, float(np.sqrt(span[0] * span[1] / 4e6)))  # at most ~4M bins
        self.nx, self.ny = (np.floor(span / self.cell).astype(np.int64) + 1).tolist()
        # int32 bin numbers (< ~4M bins), computed in place: memory of ~1M points stays small
        flat = ((xs - lo[0]) * (1.0 / self.cell)).astype(np.int32)  # >= 0: floor
        np.minimum(flat, self.nx - 1, out=flat)
        flat *= self.ny
        iy = ((ys - lo[1]) * (1.0 / self.cell)).astype(np.int32)
        np.minimum(iy, self.ny - 1, out=iy)
        flat += iy
        del iy
        self.flat = flat
        self.bins = np.flatnonzero(np.bincount(self.flat, minlength=self.nx * self.ny))
        ij = np.column_stack([self.bins // self.ny, self.bins % self.ny])
        self.centres = lo + (ij + 0.5) * self.cell
        self.subsample = pts[:: max(1, pts.shape[0] // 5000)]


def _nearest_extremes(tree: NearestPoints, pts: np.ndarray | _BinnedPoints) -> tuple[int, int]:
    """Smallest and largest index of the tree point nearest to any of ``pts``: the same as
    ``tree.query(pts)[1].min()`` and ``.max()``, without querying every point.

    Why: the body points of a 20 m run are about a million. They are binned into squares; a
    square's centre c with nearest-sample distance d_c bounds the nearest sample of any point
    in the square to within d_c + 2 r of c (r the square's half-diagonal), so only squares
    whose bound reaches beyond the extremes found on a subsample need exact queries.
    """
    if not isinstance(pts, _BinnedPoints):
        if pts.shape[0] <= 20000:
            _, idx = tree.query(pts)
            return int(idx.min()), int(idx.max())
        pts = _BinnedPoints(pts)
    d_c, _ = tree.query(pts.centres)
    reach = d_c + 2.0 * (pts.cell * np.sqrt(0.5)) + 1e-12
    bin_lo, bin_hi = tree.index_range_within(pts.centres, reach)  # never empty: reach >= d_c
    _, idx = tree.query(pts.subsample)  # bounds to beat
    best_lo, best_hi = int(idx.min()), int(idx.max())
    candidate = np.zeros(pts.nx * pts.ny, dtype=bool)
    candidate[pts.bins[(bin_lo < best_lo) | (bin_hi > best_hi)]] = True
    sel = pts.pts[candidate[pts.flat]]
    if sel.shape[0]:
        _, idx = tree.query(sel)
        best_lo, best_hi = min(best_lo, int(idx.min())), max(best_hi, int(idx.max()))
    return best_lo, best_hi


def _wall_range(
    wall: LineString, pts: np.ndarray | _BinnedPoints, step: float = 0.005
) -> tuple[float, float]:
    """Arc-length range on ``wall`` of the points' projections (to within ``step``)."""
    d = np.linspace(0.0, wall.length, max(2, int(math.ceil(wall.length / step)) + 1))
    samples = _line_points(np.asarray(wall.coords), d)
    i_lo, i_hi = _nearest_extremes(NearestPoints(samples), pts)
    return float(d[i_lo]), float(d[i_hi])


def traversed_tube(
    left: np.ndarray, right: np.ndarray, body_points: np.ndarray
) -> tuple[Polygon, LineString, LineString]:
    """The part of the tube the robot's body reached, and the two traversed wall stretches.

    ``body_points`` are true body positions over the run (e.g. every segment's footprint
    corners at every ground-truth sample); their projections on each wall bound the stretch.
    """
    pts = np.asarray(body_points, dtype=float).reshape(-1, 2)
    if pts.shape[0] > 20000:
        pts = _BinnedPoints(pts)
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
        out.append(_line_points(np.asarray(line.coords), d))
    return np.vstack(out) if out else np.zeros((0, 2))


def outer_boundary(geom: BaseGeometry) -> MultiLineString:
    """The exterior rings of every polygon of ``geom`` (holes left out)."""
    rings = [
        LineString(p.exterior.coords)
        for p in getattr(geom, "geoms", [geom])
        if p.geom_type == "Polygon" and not p.is_empty
    ]
    return MultiLineString(rings)


@dataclass
class _Truth:
    """What every map of one run is compared with: computed once for raw and optimised."""

    tube: Polygon
    traversed: Polygon
    walls: tuple[LineString, LineString]
    wall_tree: NearestPoints
    traversed_wall_pts: np.ndarray


def _truth(left, right, body_points, cfg: MapMetricsConfig) -> _Truth:
    trav, lsub, rsub = traversed_tube(left, right, body_points)
    walls = LineString(np.asarray(left, float)), LineString(np.asarray(right, float))
    wall_pts = np.vstack([_sample_line(w, cfg.sample_step_m) for w in walls])
    trav_wall_pts = np.vstack(
        [_sample_line(lsub, cfg.sample_step_m), _sample_line(rsub, cfg.sample_step_m)]
    )
    shapely.prepare(trav)
    return _Truth(tube_polygon(left, right), trav, walls, NearestPoints(wall_pts), trav_wall_pts)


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
    return _map_metrics(free_space_geom, contacts, _truth(left, right, body_points, cfg), cfg)


def _map_metrics(
    free_space_geom: BaseGeometry, contacts: np.ndarray, truth: _Truth, cfg: MapMetricsConfig
) -> MapMetrics:
    contacts = np.asarray(contacts, dtype=float).reshape(-1, 2)
    trav, walls, wall_tree = truth.traversed, truth.walls, truth.wall_tree
    trav_wall_pts = truth.traversed_wall_pts
    free = free_space_geom if free_space_geom is not None else Polygon()
    inter = free.intersection(trav).area
    union = free.area + trav.area - inter
    iou = inter / union if union > 0 else float("nan")
    outside = free.difference(truth.tube).area

    if contacts.shape[0]:
        # distances only matter up to the tolerances: a bounded search (inf beyond) stays
        # fast for a raw map that drifted metres from the walls
        d_contact, _ = wall_tree.query(
            contacts, max_distance=cfg.contact_tol_m + 0.5 * cfg.sample_step_m + 1e-9
        )
        # the sampled wall is within step/2 of the true one (d_true <= d_sampled <=
        # d_true + step/2): only contacts in between need the exact distance to the lines
        ok = d_contact <= cfg.contact_tol_m
        unsure = ~ok & (d_contact <= cfg.contact_tol_m + 0.5 * cfg.sample_step_m + 1e-12)
        if unsure.any():
            pts = shapely.points(contacts[unsure])
            exact = np.minimum(shapely.distance(walls[0], pts), shapely.distance(walls[1], pts))
            ok[unsure] = exact <= cfg.contact_tol_m
        precision = float(np.sum(ok)) / contacts.shape[0]
        d_recall, _ = NearestPoints(contacts).query(trav_wall_pts, cfg.recall_radius_m)
        recall = float(np.mean(d_recall <= cfg.recall_radius_m))
    else:
        precision, recall = float("nan"), 0.0

    boundary_pts = (
        _sample_line(outer_boundary(free), cfg.sample_step_m) if not free.is_empty else None
    )
    if boundary_pts is not None and boundary_pts.shape[0]:
        d_cov, _ = NearestPoints(boundary_pts).query(trav_wall_pts, cfg.boundary_tol_m)
        coverage = float(np.mean(d_cov <= cfg.boundary_tol_m))
        d_dev, _ = wall_tree.query(boundary_pts, cfg.boundary_tol_m)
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
    maps: dict[str, tuple[BaseGeometry, np.ndarray] | Callable[[], tuple]],
    left: np.ndarray,
    right: np.ndarray,
    body_points: np.ndarray,
    cfg: MapMetricsConfig | None = None,
) -> dict[str, float]:
    """Flat report keys for several maps, e.g. ``{"raw": (free, contacts), "optimised": ...}``
    gives ``free_space_iou_raw``, ``contact_precision_optimised``, ...

    A map may be given as a function returning its ``(free, contacts)``: it is called in
    turn, after the maps before it are scored (a map still being computed elsewhere).
    """
    cfg = cfg or MapMetricsConfig()
    truth = _truth(left, right, body_points, cfg)  # the same for every map: computed once
    out: dict[str, float] = {}
    for name, entry in maps.items():
        free, contacts = entry() if callable(entry) else entry
        for key, value in _map_metrics(free, contacts, truth, cfg).to_dict().items():
            out[f"{key}_{name}"] = value
    return out
