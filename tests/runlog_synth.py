"""Synthetic concertina-like runs for log tests and the log I/O bench (no simulator needed).

The samples look like a real run where it matters for the log: the commanded angles follow the
paper's Algorithm 1 and f_mask, the measured angles lag them with seeded noise, and the
ground-truth segment poses come from the robot's kinematics on a slowly advancing base.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from mcap.writer import CompressionType, IndexType, Writer

from proprioslam.robot import RobotModel, compose

ROBOT = RobotModel()


@dataclass
class SyntheticSample:
    t: float
    measured: np.ndarray
    commanded: np.ndarray
    mask: np.ndarray
    segment_poses: np.ndarray


def f_mask(n_joints: int, phase: float, n_segments: int) -> np.ndarray:
    """The paper's control mask (two Gaussians clamped at 1, unit steps outside)."""
    i = np.arange(n_joints, dtype=float)
    big_t = 0.9 * n_segments

    def g(x: np.ndarray, mu: float, sigma: float) -> np.ndarray:
        return 1.5 * np.exp(-((x - mu) ** 2) / (2.0 * sigma**2))

    h = np.minimum(1.0, np.maximum(g(i, phase - big_t, 5.0), g(i, phase, 9.0)))
    inside = (i <= phase) & (i >= phase - big_t)
    return np.where(inside, h, 1.0)


def synthetic_samples(
    robot: RobotModel, duration_s: float, rate_hz: float, seed: int
) -> Iterator[SyntheticSample]:
    """Yield control-rate samples for ``duration_s`` seconds."""
    rng = np.random.default_rng(seed)
    nj = robot.n_joints
    amp = math.radians(70.0)
    shape = amp * np.sin(np.arange(nj) * 2.0 * math.pi / 8.0)
    mask_speed = 8.0  # joints per second
    period = (robot.n_segments + 0.9 * robot.n_segments) / mask_speed
    measured = shape.copy()
    base = np.zeros(3)
    n = int(duration_s * rate_hz)
    for k in range(n):
        t = k / rate_hz
        phase = (t % period) * mask_speed
        mask = f_mask(nj, phase, robot.n_segments)
        commanded = shape * mask
        measured += 0.2 * (commanded - measured) + rng.normal(0.0, 2e-4, nj)
        base = compose(base, np.array([0.06 / rate_hz, 0.0, 0.01 / rate_hz]))
        poses_body = robot.segment_poses(measured)
        poses = compose(np.broadcast_to(base, poses_body.shape), poses_body)
        yield SyntheticSample(t, measured.copy(), commanded, mask, poses)


def synthetic_walls(length_m: float = 5.0, width_m: float = 0.42) -> list[np.ndarray]:
    """Two straight wall polylines."""
    x = np.linspace(-1.0, length_m, 50)
    return [np.stack([x, np.full_like(x, s * width_m / 2)], axis=1) for s in (1.0, -1.0)]


# ---------------------------------------------------------------- bad inputs
def raw_log(
    path: Path,
    messages: list,
    *,
    metadata: dict | None = None,
    schema: str = "proprioslam.JointState",
    topic: str = "/joint_states",
    finish: bool = True,
    chunked: bool = True,
) -> Path:
    """An MCAP written with the plain mcap Writer: any content, including bad content."""
    if metadata is None:
        metadata = {
            "robot": {k: json.dumps(v) for k, v in ROBOT.to_dict().items()},
            "gait": {"jointAmp": "70"},
            "prior": {"width_min": "0.4", "width_max": "0.45"},
        }
    with open(path, "wb") as f:
        w = Writer(
            f,
            compression=CompressionType.ZSTD,
            index_types=IndexType.ALL,
            use_chunking=chunked,
        )
        w.start()
        for name, record in metadata.items():
            w.add_metadata(name, record)
        sid = w.register_schema(schema, "jsonschema", b"{}")
        cid = w.register_channel(topic, "json", sid)
        for k, msg in enumerate(messages):
            data = msg if isinstance(msg, bytes) else json.dumps(msg).encode()
            w.add_message(cid, log_time=k, data=data, publish_time=k)
        if finish:
            w.finish()
        else:
            w.flush()
    return path


def js(k: int, nj: int = 39, value: float = 0.1, sec: int | None = None) -> dict:
    return {
        "timestamp": {"sec": k if sec is None else sec, "nsec": 0},
        "measured": [value] * nj,
        "commanded": [0.2] * nj,
        "mask": [1.0] * nj,
    }


GOOD = [js(k) for k in range(5)]
META_OK = {
    "robot": {k: json.dumps(v) for k, v in ROBOT.to_dict().items()},
    "gait": {"jointAmp": "70"},
    "prior": {"width_min": "0.4", "width_max": "0.45"},
}


def bad_inputs(tmp: Path) -> dict[str, tuple[Path, str]]:
    """Every bad input of issue 4: (file, expected message fragment)."""
    cases: dict[str, tuple[Path, str]] = {}
    (tmp / "text.mcap").write_text("hello, not a log\n")
    cases["not_mcap"] = (tmp / "text.mcap", "not an MCAP file")
    (tmp / "empty.mcap").write_bytes(b"")
    cases["empty"] = (tmp / "empty.mcap", "empty file")
    full = raw_log(tmp / "full.mcap", GOOD)
    data = full.read_bytes()
    (tmp / "cut.mcap").write_bytes(data[: len(data) - 40])
    cases["truncated"] = (tmp / "cut.mcap", "truncated file")
    cases["missing_topic"] = (
        raw_log(tmp / "topic.mcap", GOOD, topic="/joints"),
        "missing topic /joint_states",
    )
    no_prior = {k: v for k, v in META_OK.items() if k != "prior"}
    cases["missing_metadata"] = (
        raw_log(tmp / "meta.mcap", GOOD, metadata=no_prior),
        "missing metadata record 'prior'",
    )
    bad_robot = {**META_OK, "robot": {**META_OK["robot"], "segment_length": "0.15.1"}}
    cases["malformed_metadata"] = (
        raw_log(tmp / "robot.mcap", GOOD, metadata=bad_robot),
        "malformed metadata 'robot'",
    )
    bad_prior = {**META_OK, "prior": {"width_min": "0.5", "width_max": "0.4"}}
    cases["malformed_prior"] = (
        raw_log(tmp / "prior.mcap", GOOD, metadata=bad_prior),
        "malformed metadata 'prior'",
    )
    cases["wrong_schema"] = (
        raw_log(tmp / "schema.mcap", GOOD, schema="sensor_msgs/JointState"),
        "wrong schema on /joint_states",
    )
    cases["missing_field"] = (
        raw_log(tmp / "field.mcap", [*GOOD, {"timestamp": {"sec": 9, "nsec": 0}}]),
        "does not match schema proprioslam.JointState",
    )
    cases["field_lengths"] = (
        raw_log(tmp / "len.mcap", [*GOOD, js(9, nj=38)]),
        "has 38 entries but the robot metadata has 39 joints",
    )
    cases["non_finite"] = (
        raw_log(tmp / "nan.mcap", [*GOOD, js(9, value=float("nan"))]),
        "non-finite value in 'measured'",
    )
    cases["backwards"] = (
        raw_log(tmp / "back.mcap", [*GOOD, js(3)]),
        "timestamps go backwards",
    )
    cases["repeated"] = (raw_log(tmp / "rep.mcap", [*GOOD, js(4)]), "timestamps repeat")
    cases["no_messages"] = (raw_log(tmp / "none.mcap", []), "has no messages")
    cases["not_json"] = (raw_log(tmp / "junk.mcap", [*GOOD, b"{nope"]), "is not valid JSON")
    # Damage inside the compressed chunk (the JSON payload region), footer intact.
    spoiled = bytearray(data)
    at = data.index(b"\x28\xb5\x2f\xfd")  # zstd frame magic: start of the chunk data
    spoiled[at + 20 : at + 28] = b"\xff" * 8
    (tmp / "corrupt.mcap").write_bytes(bytes(spoiled))
    cases["corrupt"] = (tmp / "corrupt.mcap", "corrupt MCAP record")
    return cases
