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


def _decode_poses(path: Path, blocks: list[np.ndarray], n_segments: int | None) -> tuple:
    """(ns (M,), quad (M, n, 4) of x, y, qz, qw); the writer's fixed layout is parsed in
    blocks straight from the reader's payload rows (no per-message bytes copies: those were
    the ground-truth read's memory peak, ~65 MB for a 40 m run)."""
    rows_of = [b for b in blocks if b.shape[0]]
    m = sum(b.shape[0] for b in rows_of)
    if m == 0:
        return np.zeros(0, dtype=np.int64), np.zeros((0, n_segments or 0, 4))
    if n_segments is None:
        n_segments = len(_poses_slow(path, rows_of[0][0].tobytes(), 0)[1])
    layout = _poses_layout(n_segments)
    ns = np.empty(m, dtype=np.int64)
    quad = np.empty((m, n_segments, 4))
    slow: list[tuple[int, bytes]] = []
    pending: list[tuple[int, np.ndarray]] = []  # (index of first row, rows) to parse together

    def parse_pending() -> None:
        # ~256 rows per parse: the reader's blocks are one chunk (~24 messages) each, and
        # the layout parser's cost is mostly per call
        if not pending:
            return
        rows = np.concatenate([r for _, r in pending]) if len(pending) > 1 else pending[0][1]
        idx = np.concatenate([i + np.arange(r.shape[0]) for i, r in pending])
        pending.clear()
        ok, vals = layout.parse(rows)
        ns[idx[ok]] = vals[ok, 0].astype(np.int64) * _NS + vals[ok, 1].astype(np.int64)
        quad[idx[ok]] = vals[ok, 2:].reshape(-1, n_segments, 4)
        slow.extend((int(idx[k]), rows[k].tobytes()) for k in np.flatnonzero(~ok))

    first, n_pending = 0, 0
    for block in rows_of:
        if block.shape[1] != layout.length:
            slow.extend((first + r, block[r].tobytes()) for r in range(block.shape[0]))
        else:
            pending.append((first, block))
            n_pending += block.shape[0]
            if n_pending >= 256:
                parse_pending()
                n_pending = 0
        first += block.shape[0]
    parse_pending()
    slow.sort(key=lambda item: item[0])
    for i, data in slow:
        ns[i], q = _poses_slow(path, data, i)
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
    ns, quad = _decode_poses(path, seg.blocks, n_segments)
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
