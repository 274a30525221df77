"""Writers for the map outputs of DESIGN.md: TUM trajectories, GeoJSON, grid PNG/NPZ, map.mcap.

Every writer is atomic: it writes a temp file in the destination folder and renames it over the
target (``os.replace``), so a crash never leaves a half-written output behind.

Frames: everything is in the estimator's world frame (the robot pose at sample 0), metres.
"""

from __future__ import annotations

import base64
import json
import math
import re
from collections.abc import Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np
import shapely
from shapely.geometry import mapping
from shapely.geometry.base import BaseGeometry

from proprioslam.atomic import atomic_write
from proprioslam.occupancy_grid import FREE, OCCUPIED, OccupancyGrid
from proprioslam.parallel import Background
from proprioslam.robot import transform_points

__all__ = [
    "MAP_TOPICS",
    "MapLayers",
    "atomic_write",
    "layers_from_result",
    "write_geojson",
    "write_map_mcap",
    "write_occupancy_npz",
    "write_occupancy_png",
    "write_result_layers",
    "write_tum",
]

FRAME_ID = "world"
FRAME_NOTE = "estimator world: robot pose (middle segment) at sample 0; metres"


# ----------------------------------------------------------------------------- atomic writes
def _check_poses(poses: np.ndarray, n: int | None = None, name: str = "poses") -> np.ndarray:
    poses = np.asarray(poses, dtype=float)
    if poses.ndim != 2 or poses.shape[1] != 3:
        raise ValueError(f"{name} must be (N, 3) (x, y, theta), got {poses.shape}")
    if n is not None and poses.shape[0] != n:
        raise ValueError(f"{name} has {poses.shape[0]} rows but there are {n} timestamps")
    return poses


# ----------------------------------------------------------------------------- TUM
def write_tum(path: str | Path, t: np.ndarray, poses: np.ndarray) -> Path:
    """TUM trajectory: one line per sample, ``t x y z qx qy qz qw``, z = 0, yaw about z."""
    t = np.asarray(t, dtype=float).reshape(-1)
    poses = _check_poses(poses, t.size)
    half = 0.5 * poses[:, 2]
    # z, qx, qy are zero: written as constants ("0.0"), one %-format per line (fast)
    fmt = "%.9f %.9f %.9f 0.0 0.0 0.0 %.9f %.9f\n"
    table = np.column_stack([t, poses[:, 0], poses[:, 1], np.sin(half), np.cos(half)])
    lines = _format_rows(fmt, table)
    return atomic_write(path, lambda f: f.write(lines.encode()))


def _format_rows(fmt: str, table: np.ndarray, sep: str = "") -> str:
    """``sep.join(fmt % row for row in table)`` as one %-format of a repeated template.

    Why: the outputs hold ~15k-row tables; one C-level format of the whole table is ~3x
    faster than formatting row by row in Python, and gives the same characters.
    """
    table = np.asarray(table, dtype=float)
    if table.shape[0] == 0:
        return ""
    return (sep.join([fmt] * table.shape[0])) % tuple(table.ravel().tolist())


# ----------------------------------------------------------------------------- layers
@dataclass
class MapLayers:
    """One estimate's map in world coordinates: what GeoJSON and map.mcap show."""

    estimate: str  # "raw" or "optimised"
    free_space: BaseGeometry | None = None
    contacts: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # (C, 2)
    trajectory: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # (N, 3)
    contours: dict[str, list[np.ndarray]] = field(default_factory=dict)  # kind -> polylines


def _coords_json(xy: np.ndarray) -> str:
    """GeoJSON coordinates ``[[x,y],...]`` of an (N, 2) array, to 1e-6 m, as JSON text.

    Why: json.dumps of ~60k rounded floats was most of map.geojson's time; one %-format of
    the table with the trailing zeros dropped (``1.500000`` -> ``1.5``, ``2.000000``
    -> ``2``) give the same numbers. Non-finite values take the json path (its NaN spelling).
    """
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    if not np.all(np.isfinite(xy)):
        return json.dumps(np.round(xy, 6).tolist(), separators=(",", ":"))
    text = _format_rows("[%.6f,%.6f]", xy, ",")
    # every number has exactly six decimals, so six passes strip all trailing zeros and the
    # decimal point stops them from eating into the integer part (str.replace is ~4x faster
    # than a regex here)
    for _ in range(6):
        text = text.replace("0,", ",").replace("0]", "]")
    text = text.replace(".,", ",").replace(".]", "]").replace("-0,", "0,").replace("-0]", "0]")
    return "[" + text + "]"


def _feature_text(geom_type: str, coords: str, **props: Any) -> str:
    geom = f'{{"type":"{geom_type}","coordinates":{coords}}}'
    return _feature_json(geom, props)


def _feature_json(geom: str, props: dict) -> str:
    return (
        f'{{"type":"Feature","geometry":{geom},'
        f'"properties":{json.dumps(props, separators=(",", ":"))}}}'
    )


def _feature_texts(layers: Sequence[MapLayers]) -> list[str]:
    """Each feature of map.geojson as compact JSON text (see `geojson_features`)."""
    feats = []
    for lay in layers:
        common = {"estimate": lay.estimate, "frame": FRAME_NOTE}
        if lay.free_space is not None and not lay.free_space.is_empty:
            fs = shapely.set_precision(lay.free_space, 1e-6)
            geom = json.dumps(mapping(fs), separators=(",", ":"))
            props = {"layer": "free_space", "area_m2": float(fs.area), **common}
            feats.append(_feature_json(geom, props))
        # points and lines as GeoJSON text straight from numpy (what shapely's mapping()
        # gives, without building and iterating ~40k coordinate tuples)
        pts = np.asarray(lay.contacts, float).reshape(-1, 2)
        if pts.shape[0]:
            feats.append(
                _feature_text(
                    "MultiPoint", _coords_json(pts), layer="contacts", n=len(pts), **common
                )
            )
        for kind, lines in lay.contours.items():
            parts = [_coords_json(np.asarray(p, float)[:, :2]) for p in lines if len(p) >= 2]
            if parts:
                coords = "[" + ",".join(parts) + "]"
                feats.append(
                    _feature_text("MultiLineString", coords, layer="contours", kind=kind, **common)
                )
        traj = np.asarray(lay.trajectory, float).reshape(-1, 3)
        if traj.shape[0] >= 2:
            coords = _coords_json(traj[:, :2])
            feats.append(_feature_text("LineString", coords, layer="trajectory", **common))
    return feats


def geojson_features(layers: Sequence[MapLayers]) -> list[dict]:
    """The features of map.geojson, each with ``layer`` and ``estimate`` properties."""
    return [json.loads(text) for text in _feature_texts(layers)]


def write_geojson(path: str | Path, layers: Sequence[MapLayers]) -> Path:
    """map.geojson: free space, contacts, wall contours and trajectory, per estimate."""
    text = '{"type":"FeatureCollection","features":[' + ",".join(_feature_texts(layers)) + "]}"
    data = text.encode()
    return atomic_write(path, lambda f: f.write(data))


# ----------------------------------------------------------------------------- grid files
def write_occupancy_npz(path: str | Path, grid: OccupancyGrid) -> Path:
    """occupancy.npz: ``grid`` (H, W) int8, ``origin`` (2,), ``resolution`` (scalar)."""
    return atomic_write(
        path,
        lambda f: np.savez_compressed(
            f,
            grid=grid.grid.astype(np.int8),
            origin=np.asarray(grid.origin, dtype=float),
            resolution=np.float64(grid.resolution),
        ),
    )


_TRAJECTORY_COLOURS = {"optimised": "#1f77b4", "raw": "#ff7f0e"}
_CELL_COLOURS = np.array([[0xB0, 0xB0, 0xB0], [0xFF, 0xFF, 0xFF], [0, 0, 0]], dtype=np.uint8)
_CONTACT_COLOUR = "#d62728"


def write_occupancy_png(
    path: str | Path,
    grid: OccupancyGrid,
    trajectories: Mapping[str, np.ndarray] | None = None,
    contacts: np.ndarray | None = None,
    *,
    title: str = "proprioceptive occupancy map",
    dpi: int = 150,
) -> Path:
    """occupancy.png: free (white), contact (black), unknown (grey), trajectories on top.

    Drawn with Pillow rather than matplotlib: importing and running matplotlib was ~1.2 s of
    every `proprioslam map` (a fixed cost, even for a 5 m run), for a picture of one grid, two
    lines and some dots. The layout is a plot all the same: a 10 inch wide figure at ``dpi``,
    equal axes in metres with ticks, a title and a legend in the emptiest corner.
    """
    from PIL import Image, ImageDraw

    trajs = {
        name: _check_poses(traj, name=f"trajectory {name}")
        for name, traj in (trajectories or {}).items()
    }
    pts = np.zeros((0, 2)) if contacts is None else np.asarray(contacts, float).reshape(-1, 2)
    pts = pts[np.isfinite(pts).all(axis=1)]  # Pillow cannot draw NaN; matplotlib skipped them
    x0, x1, y0, y1 = grid.extent()
    aspect = (y1 - y0) / max(x1 - x0, 1e-9)
    width_px = max(200, round(10.0 * dpi))
    height_px = max(150, round(float(np.clip(10.0 * aspect, 3.0, 14.0)) * dpi))
    pt = dpi / 72.0  # pixels per typographic point
    f_title, f_tick, f_legend = _font(12 * pt), _font(10 * pt), _font(7 * pt)
    img = Image.new("RGB", (width_px, height_px), "white")
    draw = ImageDraw.Draw(img)

    # axes box: room for the title above, tick labels and axis labels left of and below it
    # about one tick per 1.2 inch of axis (the axes fill ~85 % of the figure)
    x_ticks = _ticks(x0, x1, max(3, round(0.85 * width_px / (1.2 * dpi))))
    y_ticks = _ticks(y0, y1, max(3, round(0.85 * height_px / (1.2 * dpi))))
    tick_len = round(3.5 * pt)
    label_w = max(draw.textlength(t, font=f_tick) for _, t in y_ticks)
    text_h = _text_height(draw, f_tick)
    left = round(label_w + 2.2 * text_h + tick_len + 8 * pt)
    bottom = round(2.4 * text_h + tick_len + 8 * pt)
    top = round(_text_height(draw, f_title) + 12 * pt)
    right = round(10 * pt)
    avail_w, avail_h = width_px - left - right, height_px - top - bottom
    k = min(avail_w / max(x1 - x0, 1e-9), avail_h / max(y1 - y0, 1e-9))  # pixels per metre
    plot_w, plot_h = max(1, round((x1 - x0) * k)), max(1, round((y1 - y0) * k))
    px0 = left + (avail_w - plot_w) // 2
    py0 = top + (avail_h - plot_h) // 2

    def to_px(xy: np.ndarray) -> np.ndarray:
        return np.column_stack([px0 + (xy[:, 0] - x0) * k, py0 + (y1 - xy[:, 1]) * k])

    codes = np.zeros(grid.grid.shape, dtype=np.intp)  # 0 unknown, 1 free, 2 occupied
    codes[grid.grid == FREE] = 1
    codes[grid.grid == OCCUPIED] = 2
    cells = Image.fromarray(np.ascontiguousarray(_CELL_COLOURS[codes[::-1]]), "RGB")
    img.paste(cells.resize((plot_w, plot_h), Image.Resampling.NEAREST), (px0, py0))

    # raw first and dashed, so the optimised trajectory stays visible where they coincide
    legend: list[tuple[str, str, str]] = [
        ("patch", "#ffffff", "free (self-occupancy)"),
        ("patch", "#000000", "contact (occupied)"),
        ("patch", "#b0b0b0", "unknown"),
    ]
    for name in sorted(trajs, key=lambda n: n != "raw"):
        colour = _TRAJECTORY_COLOURS.get(name, "#2ca02c")
        traj = trajs[name][np.isfinite(trajs[name][:, :2]).all(axis=1)]
        xy = to_px(_plot_decimated(traj)[:, :2])
        if name == "raw":
            _dashed_line(draw, xy, colour, max(1, round(1.6 * pt)), 6 * pt, 2.5 * pt)
        elif xy.shape[0] >= 2:
            draw.line([tuple(p) for p in xy.tolist()], fill=colour, width=max(1, round(pt)))
        legend.append(("dash" if name == "raw" else "line", colour, f"trajectory ({name})"))
    if pts.shape[0]:
        r = max(1.0, 1.1 * pt)
        for cx, cy in to_px(pts).tolist():
            draw.ellipse((cx - r, cy - r, cx + r, cy + r), fill=_CONTACT_COLOUR)
        legend.append(("dot", _CONTACT_COLOUR, "contact points"))

    # frame, ticks and labels (drawn after the data so dots never cover the frame)
    draw.rectangle((px0 - 1, py0 - 1, px0 + plot_w, py0 + plot_h), outline="black")
    for value, text in x_ticks:
        x = px0 + (value - x0) * k
        draw.line([(x, py0 + plot_h), (x, py0 + plot_h + tick_len)], fill="black")
        draw.text(
            (x, py0 + plot_h + tick_len + 2 * pt), text, fill="black", font=f_tick, anchor="mt"
        )
    for value, text in y_ticks:
        y = py0 + (y1 - value) * k
        draw.line([(px0 - tick_len, y), (px0, y)], fill="black")
        draw.text((px0 - tick_len - 2 * pt, y), text, fill="black", font=f_tick, anchor="rm")
    draw.text(
        (px0 + plot_w / 2, height_px - 4 * pt), "x [m]", fill="black", font=f_tick, anchor="md"
    )
    ylab = Image.new("RGB", (round(draw.textlength("y [m]", font=f_tick)) + 4, text_h + 6), "white")
    ImageDraw.Draw(ylab).text((2, 1), "y [m]", fill="black", font=f_tick)
    ylab = ylab.rotate(90, expand=True)
    ylab_x = max(0, round(px0 - tick_len - label_w - 6 * pt - ylab.width))
    img.paste(ylab, (ylab_x, round(py0 + plot_h / 2 - ylab.height / 2)))
    draw.text(
        (width_px / 2, 6 * pt),
        f"{title} ({grid.resolution:g} m cells)",
        fill="black",
        font=f_title,
        anchor="mt",
    )
    _legend(draw, legend, f_legend, pt, codes[::-1], (px0, py0, plot_w, plot_h))
    # zlib level 1: ~3x faster than the default 6 for a slightly larger file (a picture)
    return atomic_write(path, lambda f: img.save(f, format="PNG", compress_level=1))


def _font(size_px: float):
    """Pillow's bundled scalable font at ``size_px`` (its bitmap font if FreeType is absent)."""
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=max(6.0, size_px))
    except (TypeError, ImportError, OSError):  # an old Pillow or no FreeType
        return ImageFont.load_default()


def _text_height(draw, font) -> int:
    left, top, right, bottom = draw.textbbox((0, 0), "0.5 [m]", font=font)
    return int(bottom - top)


def _ticks(lo: float, hi: float, target: int = 7) -> list[tuple[float, str]]:
    """Round tick values (1, 2, 2.5 or 5 times a power of ten) inside [lo, hi], as text
    with the decimals the step needs (0.0, 2.5, 5.0), like a plotting library's axis."""
    span = hi - lo
    if not (math.isfinite(span) and span > 0):
        return [(lo, f"{lo:g}")]
    raw = span / target
    mag = 10.0 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1.0, 2.0, 2.5, 5.0, 10.0) if m * mag >= raw * (1 - 1e-9))
    decimals = next(d for d in range(12) if abs(round(step, d) - step) < 1e-9 * step)
    first = math.ceil(lo / step - 1e-9)
    values = [i * step for i in range(first, math.floor(hi / step + 1e-9) + 1)]
    return [(v, f"{0.0 if abs(v) < 1e-12 * step else v:.{decimals}f}") for v in values]


def _dashed_line(draw, xy: np.ndarray, colour: str, width: int, dash: float, gap: float) -> None:
    """A dashed polyline (Pillow draws only solid ones): pieces of ``dash`` pixels of arc
    length every ``dash + gap`` pixels, cut out of the polyline by interpolation."""
    if xy.shape[0] < 2:
        return
    s = np.r_[0.0, np.cumsum(np.hypot(*np.diff(xy, axis=0).T))]
    period = dash + gap
    for start in np.arange(0.0, s[-1], period):
        stop = min(start + dash, s[-1])
        inside = (s > start) & (s < stop)
        piece_s = np.r_[start, s[inside], stop]
        piece = np.column_stack([np.interp(piece_s, s, xy[:, 0]), np.interp(piece_s, s, xy[:, 1])])
        draw.line([tuple(p) for p in piece.tolist()], fill=colour, width=width)


def _legend(draw, entries, font, pt: float, codes: np.ndarray, box: tuple) -> None:
    """The legend in the corner of the axes that covers the fewest mapped cells (what
    matplotlib's ``loc="best"`` does, judged on the grid rather than on every artist)."""
    px0, py0, plot_w, plot_h = box
    line_h = _text_height(draw, font) + 4 * pt
    swatch = 14 * pt
    pad = 4 * pt
    text_w = max(draw.textlength(label, font=font) for _, _, label in entries)
    w = pad * 3 + swatch + text_w
    h = pad * 2 + line_h * len(entries)
    margin = 6 * pt
    rows, cols = codes.shape
    best = None
    for cx, cy in ((0, 0), (1, 0), (0, 1), (1, 1)):  # upper left, upper right, lower ...
        lx = px0 + margin if cx == 0 else px0 + plot_w - margin - w
        ly = py0 + margin if cy == 0 else py0 + plot_h - margin - h
        c0 = int(np.clip((lx - px0) / plot_w * cols, 0, cols))
        c1 = int(np.clip((lx + w - px0) / plot_w * cols, 0, cols))
        r0 = int(np.clip((ly - py0) / plot_h * rows, 0, rows))
        r1 = int(np.clip((ly + h - py0) / plot_h * rows, 0, rows))
        covered = int(np.count_nonzero(codes[r0:r1, c0:c1]))
        if best is None or covered < best[0]:
            best = (covered, lx, ly)
    _, lx, ly = best
    draw.rectangle((lx, ly, lx + w, ly + h), fill="#f4f4f4", outline="#cccccc")
    for i, (kind, colour, label) in enumerate(entries):
        y = ly + pad + line_h * (i + 0.5)
        sx = lx + pad
        if kind == "patch":
            draw.rectangle(
                (sx, y - 0.3 * line_h, sx + swatch, y + 0.3 * line_h),
                fill=colour,
                outline="black" if colour == "#ffffff" else colour,
            )
        elif kind == "dot":
            r = 1.5 * pt
            draw.ellipse((sx + swatch / 2 - r, y - r, sx + swatch / 2 + r, y + r), fill=colour)
        elif kind == "dash":
            for a in (0.0, 0.55):
                draw.line(
                    [(sx + a * swatch, y), (sx + (a + 0.4) * swatch, y)],
                    fill=colour,
                    width=max(1, round(1.6 * pt)),
                )
        else:
            draw.line([(sx, y), (sx + swatch, y)], fill=colour, width=max(1, round(pt)))
        draw.text((sx + swatch + pad, y), label, fill="black", font=font, anchor="lm")


def _plot_decimated(traj: np.ndarray, max_points: int = 4000) -> np.ndarray:
    """Every k-th pose (and the last) so a line has at most ~``max_points`` vertices.

    Why: a 20 m run has ~15k samples per trajectory, ten times more than the PNG has pixels
    across; drawing (and the legend's "best" placement) costs in proportion to vertices.
    """
    if traj.shape[0] <= max_points:
        return traj
    step = int(np.ceil(traj.shape[0] / max_points))
    idx = np.r_[np.arange(0, traj.shape[0], step), traj.shape[0] - 1]
    return traj[np.unique(idx)]


# ----------------------------------------------------------------------------- Foxglove JSON
# JSON schemas with the field names of Foxglove's well-known schemas (foxglove/schemas,
# jsonschema folder), built from small parts. Foxglove reads `contentEncoding: base64` on a
# string to decode bytes fields (Grid.data).
def _obj(title: str | None, props: dict) -> dict:
    out: dict[str, Any] = {"type": "object", "properties": props}
    if title:
        out["title"] = title
    return out


_NUM = {"type": "number"}
_TIME = _obj(
    "time",
    {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
    },
)
_DURATION = _obj(
    "duration",
    {"sec": {"type": "integer"}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}},
)
_VEC3 = _obj("foxglove.Vector3", {"x": _NUM, "y": _NUM, "z": _NUM})
_POINT3 = _obj("foxglove.Point3", {"x": _NUM, "y": _NUM, "z": _NUM})
_QUAT = _obj("foxglove.Quaternion", {"x": _NUM, "y": _NUM, "z": _NUM, "w": _NUM})
_POSE = _obj("foxglove.Pose", {"position": _VEC3, "orientation": _QUAT})
_COLOR = _obj("foxglove.Color", {"r": _NUM, "g": _NUM, "b": _NUM, "a": _NUM})


def _enum(title: str, names: Sequence[str]) -> dict:
    return {"title": title, "oneOf": [{"title": n, "const": i} for i, n in enumerate(names)]}


def _array(items: dict) -> dict:
    return {"type": "array", "items": items}


SCHEMA_POSES_IN_FRAME = _obj(
    "foxglove.PosesInFrame",
    {"timestamp": _TIME, "frame_id": {"type": "string"}, "poses": _array(_POSE)},
)
SCHEMA_POSE_IN_FRAME = _obj(
    "foxglove.PoseInFrame",
    {"timestamp": _TIME, "frame_id": {"type": "string"}, "pose": _POSE},
)
_NUMERIC_TYPE = _enum(
    "foxglove.NumericType",
    ["UNKNOWN", "UINT8", "INT8", "UINT16", "INT16", "UINT32", "INT32", "FLOAT32", "FLOAT64"],
)
SCHEMA_GRID = _obj(
    "foxglove.Grid",
    {
        "timestamp": _TIME,
        "frame_id": {"type": "string"},
        "pose": _POSE,
        "column_count": {"type": "integer", "minimum": 0},
        "cell_size": _obj("foxglove.Vector2", {"x": _NUM, "y": _NUM}),
        "row_stride": {"type": "integer", "minimum": 0},
        "cell_stride": {"type": "integer", "minimum": 0},
        "fields": _array(
            _obj(
                "foxglove.PackedElementField",
                {
                    "name": {"type": "string"},
                    "offset": {"type": "integer", "minimum": 0},
                    "type": _NUMERIC_TYPE,
                },
            )
        ),
        "data": {"type": "string", "contentEncoding": "base64"},
    },
)
_SPHERE = _obj("foxglove.SpherePrimitive", {"pose": _POSE, "size": _VEC3, "color": _COLOR})
_LINE = _obj(
    "foxglove.LinePrimitive",
    {
        "type": _enum("foxglove.LineType", ["LINE_STRIP", "LINE_LOOP", "LINE_LIST"]),
        "pose": _POSE,
        "thickness": _NUM,
        "scale_invariant": {"type": "boolean"},
        "points": _array(_POINT3),
        "color": _COLOR,
        "colors": _array(_COLOR),
        "indices": _array({"type": "integer", "minimum": 0}),
    },
)
_PRIMITIVE_KINDS = (
    "arrows",
    "cubes",
    "spheres",
    "cylinders",
    "lines",
    "triangles",
    "texts",
    "models",
)
SCHEMA_SCENE_UPDATE = _obj(
    "foxglove.SceneUpdate",
    {
        "deletions": _array(
            _obj(
                "foxglove.SceneEntityDeletion",
                {
                    "timestamp": _TIME,
                    "type": _enum("foxglove.SceneEntityDeletionType", ["MATCHING_ID", "ALL"]),
                    "id": {"type": "string"},
                },
            )
        ),
        "entities": _array(
            _obj(
                "foxglove.SceneEntity",
                {
                    "timestamp": _TIME,
                    "frame_id": {"type": "string"},
                    "id": {"type": "string"},
                    "lifetime": _DURATION,
                    "frame_locked": {"type": "boolean"},
                    "metadata": _array(
                        _obj(
                            "foxglove.KeyValuePair",
                            {"key": {"type": "string"}, "value": {"type": "string"}},
                        )
                    ),
                    **{k: _array({"type": "object"}) for k in _PRIMITIVE_KINDS},
                    "spheres": _array(_SPHERE),
                    "lines": _array(_LINE),
                },
            )
        ),
    },
)

MAP_TOPICS = {
    "grid": "/map/grid",
    "contacts": "/map/contacts",
    "contours": "/map/contours",
}


def trajectory_topic(name: str) -> str:
    return f"/map/trajectory_{name}"


def pose_topic(name: str) -> str:
    return f"/map/pose_{name}"


def _stamp(t: float) -> dict:
    ns = max(0, int(round(t * 1e9)))
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _pose_msg(p: np.ndarray) -> dict:
    h = 0.5 * float(p[2])
    return {
        "position": {"x": float(p[0]), "y": float(p[1]), "z": 0.0},
        "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(h), "w": math.cos(h)},
    }


_IDENTITY = _pose_msg(np.zeros(3))

_POSE_JSON = (
    '{"position":{"x":%.6f,"y":%.6f,"z":0.0},"orientation":{"x":0.0,"y":0.0,"z":%.9f,"w":%.9f}}'
)


def _pose_json(poses: np.ndarray) -> list[str]:
    """Each pose as compact JSON text of `_pose_msg`'s fields, positions to 1 um and the
    quaternion to 1e-9, by one %-format per pose: json.dumps of ~30k nested dicts (and the
    shortest float repr) was most of map.mcap's time."""
    if not np.all(np.isfinite(poses)):  # NaN / inf: let json spell them
        return [json.dumps(_pose_msg(p), separators=(",", ":")) for p in poses]
    half = 0.5 * poses[:, 2]
    table = np.column_stack([poses[:, 0], poses[:, 1], np.sin(half), np.cos(half)])
    if table.shape[0] == 0:
        return []
    return _format_rows(_POSE_JSON, table, "\n").split("\n")


def _stamp_json(t: float) -> str:
    """`_stamp` as compact JSON text."""
    ns = max(0, int(round(t * 1e9)))
    return f'{{"sec":{ns // 1_000_000_000},"nsec":{ns % 1_000_000_000}}}'


def _entity(stamp: dict, ident: str, **prims: list) -> dict:
    ent: dict[str, Any] = {
        "timestamp": stamp,
        "frame_id": FRAME_ID,
        "id": ident,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": False,
        "metadata": [],
    }
    for k in _PRIMITIVE_KINDS:
        ent[k] = prims.get(k, [])
    return ent


def grid_message(grid: OccupancyGrid, stamp: dict) -> dict:
    """foxglove.Grid of the occupancy values (one int8 field ``occupancy``), row 0 at origin."""
    h, w = grid.shape
    data = np.ascontiguousarray(grid.grid.astype(np.int8)).tobytes()
    return {
        "timestamp": stamp,
        "frame_id": FRAME_ID,
        "pose": _pose_msg(np.array([grid.origin[0], grid.origin[1], 0.0])),
        "column_count": int(w),
        "cell_size": {"x": float(grid.resolution), "y": float(grid.resolution)},
        "row_stride": int(w),
        "cell_stride": 1,
        "fields": [{"name": "occupancy", "offset": 0, "type": 2}],  # INT8
        "data": base64.b64encode(data).decode("ascii"),
    }


_SPHERE_JSON = (
    '{"pose":{"position":{"x":%.6f,"y":%.6f,"z":0.0},'
    '"orientation":{"x":0.0,"y":0.0,"z":0.0,"w":1.0}},'
    '"size":{"x":0.03,"y":0.03,"z":0.03},"color":{"r":0.84,"g":0.15,"b":0.16,"a":1.0}}'
)
_POINT_JSON = '{"x":%.6f,"y":%.6f,"z":0.0}'


def _spheres_json(pts: np.ndarray) -> str:
    """The contact spheres of /map/contacts as a JSON list (positions to 1e-6 m)."""
    if not np.all(np.isfinite(pts)):
        items = [
            {
                "pose": _pose_msg(np.array([p[0], p[1], 0.0])),
                "size": {"x": 0.03, "y": 0.03, "z": 0.03},
                "color": {"r": 0.84, "g": 0.15, "b": 0.16, "a": 1.0},
            }
            for p in pts
        ]
        return json.dumps(items, separators=(",", ":"))
    return "[" + _format_rows(_SPHERE_JSON, pts[:, :2], ",") + "]"


def _points_json(line: np.ndarray) -> str:
    """A polyline's foxglove.Point3 list as JSON (to 1e-6 m)."""
    xy = line[:, :2]
    if not np.all(np.isfinite(xy)):
        return json.dumps([{"x": x, "y": y, "z": 0.0} for x, y in xy.tolist()])
    return "[" + _format_rows(_POINT_JSON, xy, ",") + "]"


def _with_raw(msg: dict, raw: dict[str, str]) -> str:
    """``msg`` as compact JSON with each placeholder string replaced by its JSON text."""
    out = json.dumps(msg, separators=(",", ":"))
    return re.sub(r'"@@raw\d+@@"', lambda m: raw[m.group(0)[1:-1]], out)


def write_map_mcap(
    path: str | Path,
    trajectories: Mapping[str, np.ndarray],
    t: np.ndarray,
    grid: OccupancyGrid,
    contacts: np.ndarray,
    contours: Mapping[str, list[np.ndarray]] | Sequence[np.ndarray],
    *,
    pose_rate_hz: float = 10.0,
) -> Path:
    """map.mcap for Foxglove: trajectories (PosesInFrame, plus a PoseInFrame stream for
    playback), the grid (Grid), contacts and contours (SceneUpdate), all in frame ``world``."""
    from mcap.writer import CompressionType, IndexType, Writer

    t = np.asarray(t, dtype=float).reshape(-1)
    trajs = {k: _check_poses(v, t.size, f"trajectory {k}") for k, v in trajectories.items()}
    if not isinstance(contours, Mapping):
        contours = {"contour": list(contours)}
    t0 = float(t[0]) if t.size else 0.0
    stamp0 = _stamp(t0)
    log0 = max(0, int(round(t0 * 1e9)))

    def write(f: IO[bytes]) -> None:
        w = Writer(f, compression=CompressionType.ZSTD, index_types=IndexType.ALL)
        w.start(profile="", library="proprioslam")
        schemas: dict[str, int] = {}

        def channel(topic: str, schema: dict) -> int:
            name = schema["title"]
            if name not in schemas:
                schemas[name] = w.register_schema(
                    name=name, encoding="jsonschema", data=json.dumps(schema).encode()
                )
            return w.register_channel(topic=topic, message_encoding="json", schema_id=schemas[name])

        def put(ch: int, msg: dict | str, log_time: int) -> None:
            data = msg if isinstance(msg, str) else json.dumps(msg, separators=(",", ":"))
            w.add_message(
                channel_id=ch, log_time=log_time, publish_time=log_time, data=data.encode()
            )

        head = f',"frame_id":{json.dumps(FRAME_ID)},'
        for name, traj in trajs.items():
            ch = channel(trajectory_topic(name), SCHEMA_POSES_IN_FRAME)
            poses = _pose_json(traj)
            put(ch, f'{{"timestamp":{_stamp_json(t0)}{head}"poses":[{",".join(poses)}]}}', log0)
            if pose_rate_hz > 0 and t.size:
                ch_pose = channel(pose_topic(name), SCHEMA_POSE_IN_FRAME)
                next_t = -math.inf
                for ti, pose in zip(t.tolist(), poses, strict=True):
                    if ti + 1e-9 < next_t:
                        continue
                    next_t = ti + 1.0 / pose_rate_hz
                    msg = f'{{"timestamp":{_stamp_json(ti)}{head}"pose":{pose}}}'
                    put(ch_pose, msg, max(0, int(round(ti * 1e9))))
        put(channel(MAP_TOPICS["grid"], SCHEMA_GRID), grid_message(grid, stamp0), log0)
        pts = np.asarray(contacts, float).reshape(-1, 2)
        # the long lists (a sphere per contact, a point per contour vertex) go in as text
        # formatted from the arrays; json.dumps of ~10k small dicts was a third of map.mcap
        raw: dict[str, str] = {}

        def text(value: str) -> str:
            key = f"@@raw{len(raw)}@@"
            raw[key] = value
            return key

        scene = {
            "deletions": [],
            "entities": [_entity(stamp0, "contacts", spheres=text(_spheres_json(pts)))],
        }
        put(channel(MAP_TOPICS["contacts"], SCHEMA_SCENE_UPDATE), _with_raw(scene, raw), log0)
        colours = [(0.12, 0.47, 0.71), (0.17, 0.63, 0.17), (0.58, 0.4, 0.74), (0.5, 0.5, 0.5)]
        entities = []
        for i, (kind, lines) in enumerate(contours.items()):
            r, g, b = colours[i % len(colours)]
            prims = [
                {
                    "type": 0,
                    "pose": _IDENTITY,
                    "thickness": 0.01,
                    "scale_invariant": False,
                    "points": text(_points_json(np.asarray(line, float))),
                    "color": {"r": r, "g": g, "b": b, "a": 1.0},
                    "colors": [],
                    "indices": [],
                }
                for line in lines
                if len(line) >= 2
            ]
            entities.append(_entity(stamp0, f"contours_{kind}", lines=prims))
        scene = _with_raw({"deletions": [], "entities": entities}, raw)
        put(channel(MAP_TOPICS["contours"], SCHEMA_SCENE_UPDATE), scene, log0)
        w.finish()

    return atomic_write(path, write)


# ----------------------------------------------------------------------------- pipeline hook
def _contours_world(result: Any, node_poses: np.ndarray) -> dict[str, list[np.ndarray]]:
    """Wall contours (peaks, troughs) and centrelines of every stable pose, placed by the
    node poses (a stable pose's contours live in its body frame = its node's frame)."""
    out: dict[str, list[np.ndarray]] = {"peaks": [], "troughs": [], "centre": []}
    node_samples = np.asarray(result.node_samples, dtype=int)
    for sp in result.stable_poses:
        k = int(np.searchsorted(node_samples, sp.index))
        if k >= node_samples.size or node_samples[k] != sp.index:
            continue
        for kind in out:
            line = np.asarray(getattr(sp.contours, kind), dtype=float)
            if line.ndim == 2 and line.shape[0] >= 2:
                out[kind].append(transform_points(node_poses[k], line))
    return out


def layers_from_result(result: Any) -> list[MapLayers]:
    """Raw and optimised map layers of a pipeline `Result` (duck-typed, no import cycle)."""
    return [
        MapLayers(
            estimate="raw",
            free_space=result.free_space_raw,
            contacts=result.contacts_raw,
            trajectory=result.trajectory_raw,
            contours=_contours_world(result, result.node_poses_raw),
        ),
        MapLayers(
            estimate="optimised",
            free_space=result.free_space_optimised,
            contacts=result.contacts_optimised,
            trajectory=result.trajectory_optimised,
            contours=_contours_world(result, result.node_poses_optimised),
        ),
    ]


def write_result_layers(
    out_dir: str | Path, result: Any, *, trajectories: bool = False
) -> list[Path]:
    """map.geojson, occupancy.png, occupancy.npz and map.mcap of a pipeline `Result`, and with
    ``trajectories`` also trajectory_raw.tum and trajectory_optimised.tum."""
    out_dir = Path(out_dir)
    raw, opt = layers_from_result(result)
    trajs = {"optimised": opt.trajectory, "raw": raw.trajectory}
    # The files do not depend on each other. map.mcap and the trajectories (pure Python
    # formatting, about half the time) are written by a forked worker process
    # (`proprioslam.parallel`; started before any thread exists here), the picture on a second
    # thread (Pillow releases the GIL while it compresses, ~0.07 s of a 20 m map's PNG), and
    # GeoJSON and the array here.
    side = Background(_side_files, out_dir, result, trajs, opt, trajectories)
    try:
        with ThreadPoolExecutor(max_workers=1) as pool:
            png = pool.submit(
                write_occupancy_png, out_dir / "occupancy.png", result.grid, trajs, opt.contacts
            )
            geojson = write_geojson(out_dir / "map.geojson", [raw, opt])
            npz = write_occupancy_npz(out_dir / "occupancy.npz", result.grid)
            png_path = png.result()
    except BaseException:
        side.cancel()
        raise
    return [geojson, png_path, npz, *side.result()]


def _side_files(
    out_dir: Path, result: Any, trajs: dict, opt: MapLayers, trajectories: bool
) -> list[Path]:
    """`write_result_layers`' worker: map.mcap, then the TUM trajectories if asked for."""
    t = result.run.t
    paths = [
        write_map_mcap(out_dir / "map.mcap", trajs, t, result.grid, opt.contacts, opt.contours)
    ]
    if trajectories:
        paths.append(write_tum(out_dir / "trajectory_raw.tum", t, result.trajectory_raw))
        paths.append(
            write_tum(out_dir / "trajectory_optimised.tum", t, result.trajectory_optimised)
        )
    return paths
