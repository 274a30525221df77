"""Occupancy grid: free inside the free space, occupied at contacts, unknown elsewhere."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from proprioslam.occupancy_grid import FREE, OCCUPIED, UNKNOWN, GridConfig, build_grid


def test_box_rasterises_to_the_right_cells():
    free = shapely.box(0.0, 0.0, 1.0, 0.5)
    contacts = np.array([[0.52, 0.51], [1.1, 0.26]])
    g = build_grid(free, contacts, GridConfig(resolution=0.05, padding=0.1))
    assert g.grid.dtype == np.int8
    assert set(np.unique(g.grid).tolist()) == {UNKNOWN, FREE, OCCUPIED}
    # free cells: exactly the 20 x 10 cells whose centres are inside the box
    assert np.sum(g.grid == FREE) == 20 * 10
    assert np.sum(g.grid == OCCUPIED) == 2
    for p in contacts:
        r, c = g.cell_of(p)
        assert g.grid[r, c] == OCCUPIED
    # the origin is the lower-left corner of cell (0, 0), rows grow along +y
    r, c = g.cell_of(np.array([0.025, 0.025]))
    assert g.grid[r, c] == FREE and g.grid[r - 1, c] == UNKNOWN and g.grid[r, c - 1] == UNKNOWN
    x0, x1, y0, y1 = g.extent()
    assert x0 <= -0.1 + 1e-9 and x1 >= 1.2 and y0 <= -0.1 + 1e-9 and y1 >= 0.6


def test_resolution_is_configurable():
    free = shapely.box(0.0, 0.0, 1.0, 1.0)
    coarse = build_grid(free, np.zeros((0, 2)), GridConfig(resolution=0.1, padding=0.0))
    fine = build_grid(free, np.zeros((0, 2)), GridConfig(resolution=0.02, padding=0.0))
    area = lambda g: np.sum(g.grid == FREE) * g.resolution**2  # noqa: E731
    assert area(coarse) == pytest.approx(1.0)
    assert area(fine) == pytest.approx(1.0)


def test_empty_map_and_absurd_extent():
    g = build_grid(shapely.Polygon(), np.zeros((0, 2)))
    assert g.grid.shape == (1, 1) and g.grid[0, 0] == UNKNOWN
    with pytest.raises(ValueError, match="exceeds"):
        build_grid(shapely.box(0, 0, 1e4, 1e4), np.zeros((0, 2)))
    with pytest.raises(ValueError, match="resolution"):
        GridConfig(resolution=0.0)
