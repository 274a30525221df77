"""Writers for the map outputs of DESIGN.md: TUM trajectories, GeoJSON, grid PNG/NPZ, map.mcap.

Every writer is atomic: it writes a temp file in the destination folder and renames it over the
target (``os.replace``), so a crash never leaves a half-written output behind.

Frames: everything is in the estimator's world frame (the robot pose at sample 0), metres.
"""

from __future__ import annotations

import base64
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np
import shapely
from shapely.geometry import mapping
from shapely.geometry.base import BaseGeometry

from proprioslam.atomic import atomic_write
from proprioslam.occupancy_grid import FREE, OCCUPIED, OccupancyGrid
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
    rows = np.column_stack([t, poses[:, 0], poses[:, 1], np.sin(half), np.cos(half)]).tolist()
    lines = "".join([fmt % tuple(r) for r in rows])
    return atomic_write(path, lambda f: f.write(lines.encode()))


# ----------------------------------------------------------------------------- layers
@dataclass
class MapLayers:
    """One estimate's map in world coordinates: what GeoJSON and map.mcap show."""

    estimate: str  # "raw" or "optimised"
    free_space: BaseGeometry | None = None
    contacts: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # (C, 2)
    trajectory: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # (N, 3)
    contours: dict[str, list[np.ndarray]] = field(default_factory=dict)  # kind -> polylines


def _feature(geom: BaseGeometry, **props: Any) -> dict:
    return _feature_dict(mapping(geom), **props)


def _feature_dict(geom: dict, **props: Any) -> dict:
    return {"type": "Feature", "geometry": geom, "properties": props}


def geojson_features(layers: Sequence[MapLayers]) -> list[dict]:
    """The features of map.geojson, each with ``layer`` and ``estimate`` properties."""
    feats = []
    for lay in layers:
        common = {"estimate": lay.estimate, "frame": FRAME_NOTE}
        if lay.free_space is not None and not lay.free_space.is_empty:
            fs = shapely.set_precision(lay.free_space, 1e-6)
            feats.append(_feature(fs, layer="free_space", area_m2=float(fs.area), **common))
        # points and lines as GeoJSON dicts straight from numpy (what shapely's mapping()
        # gives, without building and iterating ~40k coordinate tuples)
        pts = np.asarray(lay.contacts, float).reshape(-1, 2)
        if pts.shape[0]:
            geom = {"type": "MultiPoint", "coordinates": np.round(pts, 6).tolist()}
            feats.append(_feature_dict(geom, layer="contacts", n=len(pts), **common))
        for kind, lines in lay.contours.items():
            parts = [
                np.round(np.asarray(p, float)[:, :2], 6).tolist() for p in lines if len(p) >= 2
            ]
            if parts:
                geom = {"type": "MultiLineString", "coordinates": parts}
                feats.append(_feature_dict(geom, layer="contours", kind=kind, **common))
        traj = np.asarray(lay.trajectory, float).reshape(-1, 3)
        if traj.shape[0] >= 2:
            geom = {"type": "LineString", "coordinates": np.round(traj[:, :2], 6).tolist()}
            feats.append(_feature_dict(geom, layer="trajectory", **common))
    return feats


def write_geojson(path: str | Path, layers: Sequence[MapLayers]) -> Path:
    """map.geojson: free space, contacts, wall contours and trajectory, per estimate."""
    doc = {"type": "FeatureCollection", "features": geojson_features(layers)}
    data = json.dumps(doc, separators=(",", ":")).encode()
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


def write_occupancy_png(
    path: str | Path,
    grid: OccupancyGrid,
    trajectories: Mapping[str, np.ndarray] | None = None,
    contacts: np.ndarray | None = None,
    *,
    title: str = "proprioceptive occupancy map",
    dpi: int = 150,
) -> Path:
    """occupancy.png: free (white), contact (black), unknown (grey), trajectories on top."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.colors import ListedColormap
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    codes = np.full(grid.grid.shape, 0, dtype=np.int8)  # 0 unknown, 1 free, 2 occupied
    codes[grid.grid == FREE] = 1
    codes[grid.grid == OCCUPIED] = 2
    cmap = ListedColormap(["#b0b0b0", "#ffffff", "#000000"])
    x0, x1, y0, y1 = grid.extent()
    aspect = (y1 - y0) / max(x1 - x0, 1e-9)
    width_in = 10.0
    height_in = float(np.clip(width_in * aspect, 3.0, 14.0))
    fig = Figure(figsize=(width_in, height_in))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    ax.imshow(
        codes,
        cmap=cmap,
        vmin=0,
        vmax=2,
        origin="lower",
        extent=(x0, x1, y0, y1),
        interpolation="nearest",
    )
    handles = [
        Patch(facecolor="#ffffff", edgecolor="k", label="free (self-occupancy)"),
        Patch(facecolor="#000000", label="contact (occupied)"),
        Patch(facecolor="#b0b0b0", label="unknown"),
    ]
    # raw first and dashed, so the optimised trajectory stays visible where they coincide
    order = sorted((trajectories or {}).items(), key=lambda kv: kv[0] != "raw")
    for name, traj in order:
        traj = _plot_decimated(_check_poses(traj, name=f"trajectory {name}"))
        (line,) = ax.plot(
            traj[:, 0],
            traj[:, 1],
            lw=1.6 if name == "raw" else 1.0,
            ls="--" if name == "raw" else "-",
            label=f"trajectory ({name})",
            color=_TRAJECTORY_COLOURS.get(name),
        )
        handles.append(line)
    if contacts is not None and len(contacts):
        c = np.asarray(contacts, float).reshape(-1, 2)
        handles.append(ax.scatter(c[:, 0], c[:, 1], s=4, c="#d62728", label="contact points"))
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"{title} ({grid.resolution:g} m cells)")
    ax.legend(handles=handles, loc="best", fontsize=7, framealpha=0.8)
    fig.tight_layout()
    # zlib level 1: ~3x faster than the default 6 for a slightly larger file (a picture)
    return atomic_write(
        path,
        lambda f: fig.savefig(f, format="png", dpi=dpi, pil_kwargs={"compress_level": 1}),
    )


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
    xs, ys = poses[:, 0].tolist(), poses[:, 1].tolist()
    halves = (0.5 * poses[:, 2]).tolist()
    return [
        _POSE_JSON % (x, y, math.sin(h), math.cos(h))
        for x, y, h in zip(xs, ys, halves, strict=True)
    ]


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
        spheres = [
            {
                "pose": _pose_msg(np.array([p[0], p[1], 0.0])),
                "size": {"x": 0.03, "y": 0.03, "z": 0.03},
                "color": {"r": 0.84, "g": 0.15, "b": 0.16, "a": 1.0},
            }
            for p in pts
        ]
        scene = {"deletions": [], "entities": [_entity(stamp0, "contacts", spheres=spheres)]}
        put(channel(MAP_TOPICS["contacts"], SCHEMA_SCENE_UPDATE), scene, log0)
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
                    "points": [
                        {"x": x, "y": y, "z": 0.0} for x, y in np.asarray(line, float).tolist()
                    ],
                    "color": {"r": r, "g": g, "b": b, "a": 1.0},
                    "colors": [],
                    "indices": [],
                }
                for line in lines
                if len(line) >= 2
            ]
            entities.append(_entity(stamp0, f"contours_{kind}", lines=prims))
        scene = {"deletions": [], "entities": entities}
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


def write_result_layers(out_dir: str | Path, result: Any) -> list[Path]:
    """map.geojson, occupancy.png, occupancy.npz and map.mcap of a pipeline `Result`."""
    out_dir = Path(out_dir)
    raw, opt = layers_from_result(result)
    trajs = {"optimised": opt.trajectory, "raw": raw.trajectory}
    return [
        write_geojson(out_dir / "map.geojson", [raw, opt]),
        write_occupancy_png(out_dir / "occupancy.png", result.grid, trajs, opt.contacts),
        write_occupancy_npz(out_dir / "occupancy.npz", result.grid),
        write_map_mcap(
            out_dir / "map.mcap", trajs, result.run.t, result.grid, opt.contacts, opt.contours
        ),
    ]
