"""occupancy.png without matplotlib: a plot a person reads, at a fraction of the cost."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import shapely
from PIL import Image

from proprioslam import export
from proprioslam.occupancy_grid import GridConfig, build_grid


def test_ticks_are_round_numbers_inside_the_range():
    ticks = export._ticks(-1.25, 15.05, 7)
    values = [v for v, _ in ticks]
    assert values == pytest.approx([0.0, 2.5, 5.0, 7.5, 10.0, 12.5, 15.0])
    assert [t for _, t in ticks][:3] == ["0.0", "2.5", "5.0"]
    assert [t for _, t in export._ticks(-0.45, 0.5, 4)] == ["-0.25", "0.00", "0.25", "0.50"]
    assert [t for _, t in export._ticks(0.0, 40.0, 5)] == ["0", "10", "20", "30", "40"]


def test_png_is_drawn_where_the_map_is(tmp_path):
    # an L-shaped free area: the picture's white pixels must form the same L, in the right
    # place of the axes (x to the right, y up), with the trajectory's colour on it
    free = shapely.union_all([shapely.box(0, 0, 4, 0.4), shapely.box(3.6, 0, 4, 3)])
    grid = build_grid(free, np.zeros((0, 2)), GridConfig())
    traj = np.column_stack([np.linspace(0.2, 3.8, 40), np.full(40, 0.2), np.zeros(40)])
    path = export.write_occupancy_png(tmp_path / "occ.png", grid, {"optimised": traj}, None)
    img = np.asarray(Image.open(path).convert("RGB")).astype(int)
    white = np.all(img == 255, axis=2)
    grey = np.all(img == 0xB0, axis=2)
    # the axes: the rows and columns mostly grey (text edges and the legend have a few)
    rows, cols = np.flatnonzero(grey.sum(1) > 100), np.flatnonzero(grey.sum(0) > 100)
    top, bottom, left, right = rows.min(), rows.max() + 1, cols.min(), cols.max() + 1
    k = (right - left) / (grid.extent()[1] - grid.extent()[0])  # pixels per metre
    x0, _, _, y1 = grid.extent()

    def pixel(x, y):
        return int(round(top + (y1 - y) * k)), int(round(left + (x - x0) * k))

    for x, y, want in [(1.0, 0.3, True), (3.8, 2.5, True), (1.0, 2.0, False), (2.0, 1.5, False)]:
        r, c = pixel(x, y)
        assert white[r - 2 : r + 3, c - 2 : c + 3].any() == want, (x, y)
    blue = np.all(np.abs(img - [0x1F, 0x77, 0xB4]) < 40, axis=2)
    r, c = pixel(2.0, 0.2)
    assert blue[r - 3 : r + 4, c - 3 : c + 4].any()
    assert bottom - top > 100 and right - left > 500


def test_writing_the_png_does_not_import_matplotlib(tmp_path):
    code = (
        "import sys, numpy as np, shapely\n"
        "from proprioslam import export\n"
        "from proprioslam.occupancy_grid import build_grid\n"
        "g = build_grid(shapely.box(0, 0, 2, 0.4), np.array([[1.0, 0.4]]))\n"
        "t = np.column_stack([np.linspace(0, 2, 9), np.zeros(9), np.zeros(9)])\n"
        f"export.write_occupancy_png({str(tmp_path / 'o.png')!r}, g, {{'raw': t}}, t[:, :2])\n"
        "print('matplotlib' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
    assert (tmp_path / "o.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_png_of_odd_inputs_still_draws(tmp_path):
    # one free cell, a trajectory with a NaN pose and one of a single pose, a NaN contact
    grid = build_grid(shapely.box(0, 0, 0.05, 0.05), np.zeros((0, 2)), GridConfig(padding=0.0))
    traj = np.array([[0.0, 0.0, 0.0], [np.nan, 0.01, 0.0], [0.02, 0.02, 0.1]])
    contacts = np.array([[0.01, 0.01], [np.nan, np.nan]])
    trajs = {"raw": traj, "optimised": traj[:1]}
    path = export.write_occupancy_png(tmp_path / "odd.png", grid, trajs, contacts, dpi=60)
    img = Image.open(path)
    assert img.size[0] == 600 and img.size[1] >= 150
