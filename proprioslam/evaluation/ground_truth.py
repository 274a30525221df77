"""The ground-truth reader: the one place that opens a log's ground-truth topics.

The estimator never calls this (DESIGN.md layering rule 2); evaluation code uses it to score a
reconstruction. It returns None for a log without ground truth (a real robot's, or one copied
with `proprioslam.runlog.strip_ground_truth`).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from proprioslam.runlog import (
    SCHEMA_POSES_IN_FRAME,
    SCHEMA_SCENE_UPDATE,
    TOPIC_GT_SEGMENTS,
    TOPIC_GT_WALLS,
    LogError,
    _poses_layout,
    read_mcap,
)

__all__ = ["GroundTruth", "read_ground_truth"]

_NS = 1_000_000_000


@dataclass
class GroundTruth:
    """True world poses of every segment over time, and the tube the run happened in."""

    t: np.ndarray  # (M,) seconds
    segment_poses: np.ndarray  # (M, n, 3) world (x, y, theta), head first
    walls: list[np.ndarray]  # (K, 2) world polylines
    tube: dict  # the `tube` metadata record (generator parameters, seed, walls)


def _poses_slow(path: Path, data: bytes, i: int) -> tuple[int, np.ndarray]:
    where = f"{path}: {TOPIC_GT_SEGMENTS} message {i}"
    try:
        msg = json.loads(data)
        stamp = msg["timestamp"]
        ns = int(stamp["sec"]) * _NS + int(stamp["nsec"])
        rows = [
            (
                p["position"]["x"],
                p["position"]["y"],
                p["orientation"]["z"],
                p["orientation"]["w"],
            )
            for p in msg["poses"]
        ]
    except (ValueError, KeyError, TypeError):
        raise LogError(f"{where} does not match schema {SCHEMA_POSES_IN_FRAME}") from None
    return ns, np.array(rows, dtype=float).reshape(-1, 4)


def _decode_poses(path: Path, datas: list[bytes], n_segments: int | None) -> tuple:
    """(ns (M,), x, y, qz, qw each (M, n)); the writer's fixed layout is parsed in blocks."""
    m = len(datas)
    if m == 0:
        return np.zeros(0, dtype=np.int64), np.zeros((0, n_segments or 0, 4))
    if n_segments is None:
        n_segments = len(_poses_slow(path, datas[0], 0)[1])
    layout = _poses_layout(n_segments)
    ns = np.empty(m, dtype=np.int64)
    quad = np.empty((m, n_segments, 4))
    fast = np.flatnonzero([len(d) == layout.length for d in datas])
    slow = sorted(set(range(m)) - set(fast.tolist()))
    for b in range(0, fast.size, 256):
        idx = fast[b : b + 256]
        rows = np.frombuffer(b"".join([datas[i] for i in idx]), dtype=np.uint8)
        ok, vals = layout.parse(rows.reshape(idx.size, layout.length))
        ns[idx[ok]] = vals[ok, 0].astype(np.int64) * _NS + vals[ok, 1].astype(np.int64)
        quad[idx[ok]] = vals[ok, 2:].reshape(-1, n_segments, 4)
        slow.extend(idx[~ok].tolist())
    for i in slow:
        ns[i], q = _poses_slow(path, datas[i], i)
        if q.shape != (n_segments, 4):
            raise LogError(
                f"{path}: {TOPIC_GT_SEGMENTS} message {i} has {q.shape[0]} poses, "
                f"expected {n_segments}"
            )
        quad[i] = q
    return ns, quad


def _walls_from_scene(path: Path, datas: list[bytes]) -> list[np.ndarray]:
    walls: list[np.ndarray] = []
    for data in datas[:1]:  # published once at the start
        try:
            msg = json.loads(data)
            for entity in msg["entities"]:
                for line in entity.get("lines", []):
                    walls.append(np.array([[p["x"], p["y"]] for p in line["points"]], dtype=float))
        except (ValueError, KeyError, TypeError):
            raise LogError(
                f"{path}: {TOPIC_GT_WALLS} does not match {SCHEMA_SCENE_UPDATE}"
            ) from None
    return walls


def read_ground_truth(
    path: str | os.PathLike, *, allow_truncated: bool = True
) -> GroundTruth | None:
    """Ground truth of a run log, or None when the log has none.

    Segment poses come from `/ground_truth/segments` (yaw from the planar quaternion); walls
    from the exact polylines in the `tube` metadata, else from the `/ground_truth/walls` scene.
    A truncated log gives the ground truth written up to its last chunk.
    """
    path = Path(path)
    contents = read_mcap(path, keep=[TOPIC_GT_SEGMENTS, TOPIC_GT_WALLS])
    if not contents.complete and not allow_truncated:
        raise LogError(f"{path}: truncated file ({contents.problem})")
    seg = contents.topics.get(TOPIC_GT_SEGMENTS)
    if seg is None or seg.count == 0:
        return None
    if seg.schema_name != SCHEMA_POSES_IN_FRAME:
        raise LogError(f"{path}: wrong schema on {TOPIC_GT_SEGMENTS}: {seg.schema_name!r}")
    n_segments = None
    robot = contents.metadata.get("robot", {})
    if "n_segments" in robot:
        try:
            n_segments = int(json.loads(robot["n_segments"]))
        except (ValueError, TypeError):
            n_segments = None
    ns, quad = _decode_poses(path, seg.data, n_segments)
    if ns.size > 1 and (np.diff(ns) <= 0).any():
        raise LogError(f"{path}: ground-truth timestamps do not increase")
    theta = 2.0 * np.arctan2(quad[..., 2], quad[..., 3])
    theta = (theta + np.pi) % (2.0 * np.pi) - np.pi
    poses = np.stack([quad[..., 0], quad[..., 1], theta], axis=-1)
    tube: dict = {}
    for key, text in contents.metadata.get("tube", {}).items():
        try:
            tube[key] = json.loads(text)
        except ValueError:
            raise LogError(f"{path}: malformed metadata 'tube': {key!r} is not JSON") from None
    walls: list[np.ndarray] = []
    stored = tube.get("walls")
    if isinstance(stored, dict):  # {"left": [...], "right": [...]}
        stored = list(stored.values())
    if isinstance(stored, list) and stored:
        try:
            walls = [np.asarray(w, dtype=float).reshape(-1, 2) for w in stored]
        except (ValueError, TypeError):
            raise LogError(f"{path}: malformed metadata 'tube': walls are not polylines") from None
    elif TOPIC_GT_WALLS in contents.topics:
        walls = _walls_from_scene(path, contents.topics[TOPIC_GT_WALLS].data)
    return GroundTruth(t=ns / _NS, segment_poses=poses, walls=walls, tube=tube)
