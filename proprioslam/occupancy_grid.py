"""Occupancy grid (paper VI-B, Fig. 8b/c): free from self-occupancy, occupied at contacts.

The polygons are the map; the grid is the picture of it "for display and analysis" (the
paper's words), in the ROS / Foxglove convention: int8 cells, -1 unknown, 0 free, 100
occupied, row-major with row 0 at ``origin`` (the lower-left corner of cell (0, 0)) and rows
increasing along +y. The authors' grid used 0.05 m cells, the default here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

__all__ = ["FREE", "OCCUPIED", "UNKNOWN", "GridConfig", "OccupancyGrid", "build_grid"]

UNKNOWN = -1
FREE = 0
OCCUPIED = 100


@dataclass(frozen=True)
class GridConfig:
    """Cell size and the margin of unknown cells around the mapped area."""

    resolution: float = 0.05  # [m] cell size (the authors' choice)
    padding: float = 0.25  # [m] unknown margin around free space and contacts
    max_cells: int = 25_000_000  # refuse absurd grids (a diverged trajectory) clearly

    def __post_init__(self) -> None:
        if not (math.isfinite(self.resolution) and self.resolution > 0):
            raise ValueError(f"grid resolution must be > 0, got {self.resolution!r}")
        if not (math.isfinite(self.padding) and self.padding >= 0):
            raise ValueError(f"grid padding must be >= 0, got {self.padding!r}")
        if self.max_cells < 1:
            raise ValueError(f"grid max_cells must be >= 1, got {self.max_cells!r}")


@dataclass
class OccupancyGrid:
    """A rasterised map: ``grid[row, col]`` covers ``origin + (col, row) * resolution``."""

    grid: np.ndarray  # (H, W) int8: -1 unknown, 0 free, 100 occupied
    origin: np.ndarray  # (2,) world position of the lower-left corner of cell (0, 0)
    resolution: float

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.grid.shape[0]), int(self.grid.shape[1]))

    def extent(self) -> tuple[float, float, float, float]:
        """(xmin, xmax, ymin, ymax) of the grid, for plotting."""
        h, w = self.shape
        x0, y0 = float(self.origin[0]), float(self.origin[1])
        return (x0, x0 + w * self.resolution, y0, y0 + h * self.resolution)

    def cell_of(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(row, col) integer indices of world points ``(..., 2)`` (may lie outside)."""
        xy = np.asarray(xy, dtype=float)
        col = np.floor((xy[..., 0] - self.origin[0]) / self.resolution).astype(int)
        row = np.floor((xy[..., 1] - self.origin[1]) / self.resolution).astype(int)
        return row, col

    def cell_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """World x and y of every cell centre, each (H, W)."""
        h, w = self.shape
        xs = self.origin[0] + (np.arange(w) + 0.5) * self.resolution
        ys = self.origin[1] + (np.arange(h) + 0.5) * self.resolution
        return np.meshgrid(xs, ys)


def build_grid(
    free_space_geom: BaseGeometry,
    contact_points: np.ndarray,
    cfg: GridConfig | None = None,
) -> OccupancyGrid:
    """Rasterise: a cell is free if its centre lies in the free space, occupied if it holds a
    contact point (contacts win: they are evidence of an obstacle), unknown otherwise."""
    cfg = cfg or GridConfig()
    pts = np.asarray(contact_points, dtype=float).reshape(-1, 2)
    boxes = []
    if free_space_geom is not None and not free_space_geom.is_empty:
        boxes.append(np.asarray(free_space_geom.bounds, dtype=float))
    if pts.shape[0]:
        boxes.append(np.r_[pts.min(axis=0), pts.max(axis=0)])
    res = cfg.resolution
    if not boxes:
        return OccupancyGrid(
            grid=np.full((1, 1), UNKNOWN, dtype=np.int8), origin=np.zeros(2), resolution=res
        )
    b = np.array(boxes)
    lo = np.floor((b[:, :2].min(axis=0) - cfg.padding) / res) * res
    hi = b[:, 2:].max(axis=0) + cfg.padding
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise ValueError("cannot build an occupancy grid from non-finite map coordinates")
    w, h = (np.ceil((hi - lo) / res).astype(int) + 1).tolist()
    if w * h > cfg.max_cells:
        raise ValueError(
            f"occupancy grid of {w} x {h} cells at {res} m exceeds {cfg.max_cells} cells: "
            "the map spans too far (a diverged trajectory?) or the resolution is too fine"
        )
    out = OccupancyGrid(np.full((h, w), UNKNOWN, dtype=np.int8), lo, res)
    if free_space_geom is not None and not free_space_geom.is_empty:
        shapely.prepare(free_space_geom)
        cx, cy = out.cell_centres()
        inside = shapely.contains_xy(free_space_geom, cx, cy)
        out.grid[inside] = FREE
    if pts.shape[0]:
        row, col = out.cell_of(pts)
        out.grid[row, col] = OCCUPIED
    return out
