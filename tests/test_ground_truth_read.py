"""The ground-truth reader parses the writer's fixed layout in blocks and any other JSON
spelling one message at a time, in file order, with the same values."""

from __future__ import annotations

import json

import numpy as np
from runlog_synth import raw_log

from proprioslam.evaluation.ground_truth import read_ground_truth
from proprioslam.robot import RobotModel
from proprioslam.runlog import _poses_layout

ROBOT = RobotModel()


def _poses(k: int, n: int) -> np.ndarray:
    """Distinct, exactly printable poses for message k: (n, 4) x, y, qz, qw."""
    rng = np.random.default_rng(k)
    theta = rng.uniform(-3.0, 3.0, n)
    xy = np.round(rng.uniform(-20.0, 20.0, (n, 2)), 5)
    return np.column_stack([xy, np.round(np.sin(theta / 2), 6), np.round(np.cos(theta / 2), 6)])


def _plain(k: int, quad: np.ndarray) -> dict:
    return {
        "timestamp": {"sec": k, "nsec": 500_000_000},
        "frame_id": "world",
        "poses": [
            {"position": {"x": x, "y": y, "z": 0}, "orientation": {"x": 0, "y": 0, "z": z, "w": w}}
            for x, y, z, w in quad.tolist()
        ],
    }


def test_fixed_layout_and_plain_json_messages_read_the_same(tmp_path):
    n = ROBOT.n_segments
    layout = _poses_layout(n)
    quads = [_poses(k, n) for k in range(300)]  # two parse blocks of ~256 rows
    messages = []
    for k, quad in enumerate(quads):
        if k % 7 == 3:  # another writer's spelling: parsed one by one
            messages.append(json.dumps(_plain(k, quad)).encode())
        else:
            (fixed,) = layout.format_many(np.r_[k, 500_000_000, quad.ravel()][None, :])
            assert fixed is not None
            messages.append(fixed)
    meta = {"robot": {k: json.dumps(v) for k, v in ROBOT.to_dict().items()}}
    path = raw_log(
        tmp_path / "gt.mcap",
        messages,
        metadata=meta,
        schema="foxglove.PosesInFrame",
        topic="/ground_truth/segments",
    )
    gt = read_ground_truth(path)
    assert gt is not None and gt.segment_poses.shape == (300, n, 3)
    assert np.allclose(gt.t, np.arange(300) + 0.5, atol=1e-12)
    want = np.stack([q[:, :2] for q in quads])
    assert np.array_equal(gt.segment_poses[..., :2], want)
    theta = np.stack([2 * np.arctan2(q[:, 2], q[:, 3]) for q in quads])
    assert np.allclose(gt.segment_poses[..., 2], (theta + np.pi) % (2 * np.pi) - np.pi)
