"""The whole tube as ONE signed-distance-field collision shape (Bullet's btMiniSDF file).

Why: piecewise wall geometry (boxes, hulls, meshes) has contact normals with a small
tangential component at every seam, which acts like a hidden friction of ~0.005-0.04 and lets
the concertina gait crawl even with frictionless walls (../shared/FACTS.md). A single smooth
field has normals equal to its gradient, so the wall adds neither energy nor friction.

The field is ``min(o_left(s) - l, o_right(s) + l)`` in the tube's (arc length, lateral) frame:
positive in free space, zero exactly on the wall polylines, negative inside the wall material,
and independent of height. Its gradient is normal to the walls, bumps included.

File layout (read in Bullet's ``btMiniSDF::load``, the Discregrid layout; little endian):
domain min/max (6 double), resolution (3 uint32), cell size (3 double), inverse cell size
(3 double), number of grid cells (uint64), number of fields (uint64); then for the node values,
the cells and the cell map in turn: a count of fields (uint64) and per field a count (uint64)
followed by the items (double node values; cells of 32 uint32 node indices: 8 corners, then 24
edge nodes at +-1/3 along x, y and z; uint32 cell indices, 0xFFFFFFFF for an absent cell).
Each stored cell gets its own 32 nodes here (no sharing), which keeps the writer simple.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from proprioslam.atomic import atomic_write, atomic_write_text
from sim.tube import Tube

__all__ = ["cell_node_offsets", "sdf_bytes", "write_tube_sdf", "write_tube_urdf"]

_ABSENT = 0xFFFFFFFF


def cell_node_offsets() -> np.ndarray:
    """Local coordinates in [-1, 1]^3 of the 32 nodes of a btMiniSDF cell, in file order."""
    nodes = [(x, y, z) for z in (-1, 1) for y in (-1, 1) for x in (-1, 1)]  # corners 0-7
    third = 1.0 / 3.0
    for b, c in ((-1, -1), (-1, 1), (1, -1), (1, 1)):  # 8-15: along x, (y, z) = (b, c)
        nodes += [(-third, b, c), (third, b, c)]
    for a, c in ((-1, -1), (1, -1), (-1, 1), (1, 1)):  # 16-23: along y, (x, z) = (a, c)
        nodes += [(a, -third, c), (a, third, c)]
    for a, b in ((-1, -1), (-1, 1), (1, -1), (1, 1)):  # 24-31: along z, (x, y) = (a, b)
        nodes += [(a, b, -third), (a, b, third)]
    return np.array(nodes, dtype=float)


def sdf_bytes(
    tube: Tube,
    *,
    cell: float = 0.05,
    band: float = 0.12,
    z_range: tuple[float, float] = (-0.2, 0.0),
    pad: float = 0.6,
) -> bytes:
    """Serialise the tube's field; only cells whose values come within ``band`` of 0 are kept.

    ``z_range`` is the field's height span in the tube frame. The snake moves in the plane
    z = 0 and Bullet tests a box's 8 corners against the field; ending the domain at z = 0
    keeps only the 4 lower corners (the upper ones fall outside and make no contact). In a
    planar problem the upper contacts duplicate the lower ones; dropping them halves the
    contact constraints, which dominate the step time.

    ``pad`` extends the domain past the bounding box and past both tube ends (the walls
    continue straight there), so a snake poking out of the canal's back still meets walls.
    """
    walls = np.concatenate([tube.left, tube.right])
    lo = walls.min(axis=0) - pad
    hi = walls.max(axis=0) + pad
    res = np.maximum(np.ceil((hi - lo) / cell).astype(int), 1)
    hi = lo + res * cell
    dom_min = np.array([lo[0], lo[1], z_range[0]])
    dom_max = np.array([hi[0], hi[1], z_range[1]])
    cell_size = np.array([cell, cell, z_range[1] - z_range[0]])
    resolution = np.array([res[0], res[1], 1])

    # Candidate cells: those whose centre is near a wall (centre value within band + half diag).
    ix, iy = np.meshgrid(np.arange(res[0]), np.arange(res[1]), indexing="xy")
    centres = lo + (np.stack([ix.ravel(), iy.ravel()], axis=-1) + 0.5) * cell
    value = tube.free_distance(centres)
    s_proj, _ = tube.project(centres)
    near_tube = (s_proj > -pad) & (s_proj < tube.arc_length + pad)
    keep = near_tube & (np.abs(value) < band + 0.75 * cell)
    kept = np.flatnonzero(keep)
    flat_index = iy.ravel()[kept] * res[0] + ix.ravel()[kept]  # k = 0: i + nx * j

    offsets = cell_node_offsets()
    node_xy = centres[kept][:, None, :] + 0.5 * cell * offsets[None, :, :2]
    node_values = tube.free_distance(node_xy.reshape(-1, 2))

    n_grid = int(res[0] * res[1])
    cell_map = np.full(n_grid, _ABSENT, dtype="<u4")
    cell_map[flat_index] = np.arange(len(kept), dtype="<u4")
    cells = np.arange(len(kept) * 32, dtype="<u4").reshape(-1, 32)

    out = bytearray()
    out += struct.pack("<6d", *dom_min, *dom_max)
    out += struct.pack("<3I", *map(int, resolution))
    out += struct.pack("<3d", *cell_size)
    out += struct.pack("<3d", *(1.0 / cell_size))
    out += struct.pack("<QQ", n_grid, 1)
    out += struct.pack("<QQ", 1, node_values.size) + node_values.astype("<f8").tobytes()
    out += struct.pack("<QQ", 1, len(cells)) + cells.tobytes()
    out += struct.pack("<QQ", 1, n_grid) + cell_map.tobytes()
    return bytes(out)


def write_tube_sdf(tube: Tube, path: Path, **kwargs: float) -> Path:
    """Write the tube's ``.cdf`` file (atomically) and return its path."""
    path = Path(path)
    atomic_write(path, lambda f: f.write(sdf_bytes(tube, **kwargs)))
    return path


def write_tube_urdf(cdf_path: Path, path: Path) -> Path:
    """A static one-link URDF whose only collision shape is the tube's SDF."""
    path = Path(path)
    text = f"""<?xml version="1.0"?>
<robot name="tube">
  <link name="tube">
    <inertial><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
    <collision><origin xyz="0 0 0"/><geometry><cdf filename="{Path(cdf_path).name}"/></geometry>
    </collision>
  </link>
</robot>
"""
    atomic_write_text(path, text)
    return path


def load_tube(p, tube: Tube, folder: Path, client: int) -> int:
    """Write the tube's SDF and URDF into ``folder`` and load it as a fixed body; its id.

    Bullet reads the ``.cdf`` while loading, so the folder may go once this returns.
    """
    cdf = write_tube_sdf(tube, Path(folder) / "tube.cdf")
    urdf = write_tube_urdf(cdf, Path(folder) / "tube.urdf")
    return p.loadURDF(str(urdf), useFixedBase=True, physicsClientId=client)
