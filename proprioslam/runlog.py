"""Run logs: one MCAP file per run, the contract between the robot and the SLAM backend.

The writer (`RunWriter`) is used by the simulator's recorder and would be used by a real robot;
the reader (`read_run`) gives the estimator what it may see: joint angles, commanded angles, the
control mask, and the `robot` / `gait` / `prior` metadata. Ground truth is written here but read
only by `proprioslam.evaluation`.

File layout (see DESIGN.md "Fixed names"):

* metadata records `robot`, `gait`, `prior`, `tube`, `sim` (every value JSON text), and at close
  `outcome` (why and where the run ended);
* `/joint_states` (`proprioslam.JointState`, JSON) at the control rate;
* `/ground_truth/segments` (`foxglove.PosesInFrame`) and `/ground_truth/walls`
  (`foxglove.SceneUpdate`, line strips), so a run opens in Foxglove;
* zstd chunks of about one second of data with full indexes, written to ``NAME.partial`` and
  renamed on close, so a killed recorder leaves everything up to its last chunk readable.

Reading speed: JSON number parsing is the bottleneck (~20k messages/s with ``json.loads`` on
this machine). The writer therefore prints every number in a fixed-width form (still valid JSON:
padding is whitespace) and the reader parses whole chunks of such messages at once with numpy,
checking every byte of the layout; any message that does not fit the layout exactly (another
writer, a hand-edited file) goes through ``json.loads`` with full validation instead.
"""

from __future__ import annotations

import json
import math
import os
import struct
import zlib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Any

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.records import Channel, Metadata, Schema
from mcap.writer import CompressionType, IndexType, Writer

from proprioslam.robot import RobotModel

__all__ = [
    "LogError",
    "McapContents",
    "Run",
    "RunInfo",
    "RunWriter",
    "SCHEMA_JOINT_STATE",
    "SCHEMA_POSES_IN_FRAME",
    "SCHEMA_SCENE_UPDATE",
    "TOPIC_GT_SEGMENTS",
    "TOPIC_GT_WALLS",
    "TOPIC_JOINT_STATES",
    "GROUND_TRUTH_TOPICS",
    "GROUND_TRUTH_METADATA",
    "read_mcap",
    "read_run",
    "run_info",
    "strip_ground_truth",
]

TOPIC_JOINT_STATES = "/joint_states"
TOPIC_GT_SEGMENTS = "/ground_truth/segments"
TOPIC_GT_WALLS = "/ground_truth/walls"
SCHEMA_JOINT_STATE = "proprioslam.JointState"
SCHEMA_POSES_IN_FRAME = "foxglove.PosesInFrame"
SCHEMA_SCENE_UPDATE = "foxglove.SceneUpdate"
GROUND_TRUTH_TOPICS = (TOPIC_GT_SEGMENTS, TOPIC_GT_WALLS)
#: Metadata records that hold ground truth (the tube's wall polylines).
GROUND_TRUTH_METADATA = ("tube",)
WORLD_FRAME = "world"

#: Angles and mask are stored to 1e-6 (rad; 0.00006 deg), far below any joint encoder.
ANGLE_DECIMALS = 6
#: Ground-truth positions are stored to 1e-5 m, quaternions to 1e-6.
POSITION_DECIMALS = 5

_MAGIC = b"\x89MCAP0\r\n"
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 1, 2, 3, 4, 5, 6
_OP_MESSAGE_INDEX, _OP_METADATA, _OP_DATA_END = 0x07, 0x0C, 0x0F
_REC_HEAD = struct.Struct("<BQ")
_MSG_HEAD = struct.Struct("<HIQQ")
_MSG_FULL = struct.Struct("<BQHIQQ")
_CHUNK_HEAD = struct.Struct("<QQQII")
_INDEX_HEAD = struct.Struct("<HI")
_U64 = struct.Struct("<Q")
_NS = 1_000_000_000


class LogError(Exception):
    """A run log that cannot be used; the message is one line meant for the user."""


# ================================================================== JSON schemas (Foxglove)
def _time_schema(description: str) -> dict:
    return {
        "type": "object",
        "title": "time",
        "description": description,
        "properties": {
            "sec": {"type": "integer", "minimum": 0},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
        },
    }


def _xyz(title: str, keys: str = "xyz") -> dict:
    return {
        "title": title,
        "type": "object",
        "properties": {k: {"type": "number"} for k in keys},
        "required": list(keys),
    }


def _pose_schema() -> dict:
    return {
        "title": "foxglove.Pose",
        "type": "object",
        "properties": {
            "position": _xyz("foxglove.Vector3"),
            "orientation": _xyz("foxglove.Quaternion", "xyzw"),
        },
        "required": ["position", "orientation"],
    }


JOINT_STATE_SCHEMA = {
    "title": SCHEMA_JOINT_STATE,
    "description": "Joint angles of the snake at the control rate; joint 0 is at the head. "
    "This (and the robot/gait/prior metadata) is all the estimator may use.",
    "type": "object",
    "properties": {
        "timestamp": _time_schema("Sample time"),
        "measured": {
            "type": "array",
            "items": {"type": "number"},
            "description": "Measured joint angles [rad], one per joint",
        },
        "commanded": {
            "type": "array",
            "items": {"type": "number"},
            "description": "Commanded (servo target) joint angles [rad], one per joint",
        },
        "mask": {
            "type": "array",
            "items": {"type": "number", "minimum": 0, "maximum": 1},
            "description": "Concertina control mask f_mask at each joint [0..1]",
        },
    },
    "required": ["timestamp", "measured", "commanded", "mask"],
}

POSES_IN_FRAME_SCHEMA = {
    "title": SCHEMA_POSES_IN_FRAME,
    "description": "Ground truth: world pose of every segment, head first",
    "type": "object",
    "properties": {
        "timestamp": _time_schema("Timestamp of the poses"),
        "frame_id": {"type": "string"},
        "poses": {"type": "array", "items": _pose_schema()},
    },
    "required": ["timestamp", "frame_id", "poses"],
}

_COLOR_SCHEMA = _xyz("foxglove.Color", "rgba")
_LINE_SCHEMA = {
    "title": "foxglove.LinePrimitive",
    "type": "object",
    "properties": {
        "type": {"type": "integer", "description": "0 LINE_STRIP, 1 LINE_LOOP, 2 LINE_LIST"},
        "pose": _pose_schema(),
        "thickness": {"type": "number"},
        "scale_invariant": {"type": "boolean"},
        "points": {"type": "array", "items": _xyz("foxglove.Point3")},
        "color": _COLOR_SCHEMA,
        "colors": {"type": "array", "items": _COLOR_SCHEMA},
        "indices": {"type": "array", "items": {"type": "integer", "minimum": 0}},
    },
    "required": [
        "type",
        "pose",
        "thickness",
        "scale_invariant",
        "points",
        "color",
        "colors",
        "indices",
    ],
}
_ENTITY_LISTS = ("arrows", "cubes", "spheres", "cylinders", "triangles", "texts", "models")
SCENE_UPDATE_SCHEMA = {
    "title": SCHEMA_SCENE_UPDATE,
    "description": "Ground truth: the tube walls as line strips",
    "type": "object",
    "properties": {
        "deletions": {"type": "array", "items": {"type": "object"}},
        "entities": {
            "type": "array",
            "items": {
                "title": "foxglove.SceneEntity",
                "type": "object",
                "properties": {
                    "timestamp": _time_schema("Timestamp of the entity"),
                    "frame_id": {"type": "string"},
                    "id": {"type": "string"},
                    "lifetime": {
                        "type": "object",
                        "title": "duration",
                        "properties": {
                            "sec": {"type": "integer"},
                            "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
                        },
                    },
                    "frame_locked": {"type": "boolean"},
                    "metadata": {"type": "array", "items": {"type": "object"}},
                    "lines": {"type": "array", "items": _LINE_SCHEMA},
                    **{k: {"type": "array", "items": {"type": "object"}} for k in _ENTITY_LISTS},
                },
            },
        },
    },
    "required": ["deletions", "entities"],
}


# ================================================================== fixed-width JSON numbers
class _FixedLayout:
    """A JSON message template whose numbers all have a fixed printed width.

    Numbers are printed right-justified (``%W.Df``), so the padding is JSON whitespace and the
    bytes of every message with the same layout line up. That lets `parse` read thousands of
    messages with a few numpy operations, while verifying each byte (literal text, digits,
    sign, no leading zeros) so nothing a JSON parser would reject is accepted.

    Numbers with one integer digit (``%9.6f`` for angles and the mask) are "strict": the
    column before the digit must be a space or '-' (values >= 10 do not fit and make the
    writer fall back to plain JSON), so all their bytes are checked in one pass over whole
    rows. Other numbers (timestamps, positions) have a variable number of digits and are
    checked column by column.
    """

    def __init__(self, parts: Sequence[str | tuple[int, int]]) -> None:
        fmt: list[str] = []
        template = bytearray()
        kind = bytearray()  # per column: 0 literal, 1 digit, 2 sign slot, 3 general number
        groups: dict[tuple[int, int], list[tuple[int, int]]] = {}  # spec -> (column, index)
        n = 0
        for part in parts:
            if isinstance(part, str):
                raw = part.encode()
                fmt.append(part.replace("%", "%%"))
                template += raw
                kind += bytes(len(raw))
            else:
                width, decimals = part
                fmt.append(f"%{width}.{decimals}f" if decimals else f"%{width}d")
                groups.setdefault(part, []).append((len(template), n))
                n += 1
                if decimals and width - decimals - 1 == 2:  # strict: sign slot + 1 digit
                    template += b" 0." + b"0" * decimals
                    kind += bytes([2, 1, 0] + [1] * decimals)
                else:
                    template += b" " * width
                    kind += bytes([3] * width)
        self.fmt = "".join(fmt)
        self.length = len(template)
        self.n_numbers = n
        kinds = np.frombuffer(bytes(kind), dtype=np.uint8)
        self._template = np.frombuffer(bytes(template), dtype=np.uint8)
        self._digit_cols = kinds == 1
        self._sign_cols = kinds == 2
        self._free_cols = (kinds == 1) | (kinds == 3)  # not compared with the template
        # Numbers of one spec at a constant stride form a run, parsed through one view.
        self._runs = []
        for spec, cols in groups.items():
            starts, out = [c for c, _ in cols], [i for _, i in cols]
            for offset, sub, idx in _strided_runs(starts, out):
                stride = sub[1] - sub[0] if len(sub) > 1 else 1
                self._runs.append((spec, offset, len(sub), stride, np.array(idx, dtype=np.intp)))

    def format_many(self, values: np.ndarray) -> list[bytes | None]:
        """Messages for rows of ``values`` (B, n_numbers); None where a value does not fit.

        Vectorised over the batch: the writer formats a chunk's worth of samples at once.
        Every value is rounded to its decimals (``rint(v * 10**d)``), and the reader returns
        exactly that decimal.
        """
        values = np.asarray(values, dtype=float)
        b = values.shape[0]
        out = np.empty((b, self.length), dtype=np.uint8)
        out[:] = self._template
        fits = np.ones(b, dtype=bool)
        for (width, decimals), start, count, stride, idx in self._runs:
            view = np.lib.stride_tricks.as_strided(
                out[:, start:], shape=(b, count, width), strides=(out.strides[0], stride, 1)
            )
            strict = bool(decimals) and width - decimals - 1 == 2
            ok, chars = _format_numbers(values[:, idx], width, decimals, strict)
            view[...] = chars
            fits &= ok.all(axis=1)
        return [out[i].tobytes() if fits[i] else None for i in range(b)]

    def parse(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Parse ``rows`` (M, length) uint8; returns (ok (M,), values (M, n_numbers))."""
        rows = np.ascontiguousarray(rows)
        m = rows.shape[0]
        good = rows == self._template  # literals, and sign slots holding a space
        good |= self._free_cols & ~self._digit_cols
        good |= self._digit_cols & ((rows - np.uint8(48)) <= 9)
        good |= self._sign_cols & (rows == 45)
        ok = good.all(axis=1)
        values = np.empty((m, self.n_numbers))
        for (width, decimals), start, count, stride, out in self._runs:
            # Strided view (M, count, width) of the numbers: no copy of the message bytes.
            block = np.lib.stride_tricks.as_strided(
                rows[:, start:],
                shape=(m, count, width),
                strides=(rows.strides[0], stride, 1),
                writeable=False,
            )
            if decimals and width - decimals - 1 == 2:
                values[:, out] = _strict_values(block, decimals)
            else:
                number_ok, value = _parse_numbers(block, width, decimals)
                ok &= number_ok.all(axis=1)
                values[:, out] = value
        return ok, values


def _format_numbers(
    v: np.ndarray, width: int, decimals: int, strict: bool
) -> tuple[np.ndarray, np.ndarray]:
    """Right-justified ``%W.Df`` text of ``v`` (B, k) as bytes (B, k, width), and what fits."""
    scale = 10.0**decimals
    finite = np.isfinite(v)
    s = np.rint(np.where(finite, v, 0.0) * scale)  # exact integers in float64 (< 2**53)
    negative = s < 0
    a = np.abs(s)
    whole = np.floor(a / scale)
    frac = a - whole * scale
    n_int = width - decimals - 1 if decimals else width
    n_dig = np.ones(v.shape, dtype=np.int64)
    for p in range(1, n_int + 1):
        n_dig += whole >= 10.0**p
    fits = finite & (n_dig + negative <= n_int) & (a < 2.0**53)
    if strict:
        fits &= n_dig == 1
    chars = np.full(v.shape + (width,), 32, dtype=np.uint8)
    rest = whole.copy()
    for p in range(n_int):  # right to left
        col = n_int - 1 - p
        digit = rest - np.floor(rest / 10.0) * 10.0
        rest = np.floor(rest / 10.0)
        chars[..., col] = np.where(
            p < n_dig, 48 + digit.astype(np.uint8), np.where(negative & (p == n_dig), 45, 32)
        )
    if decimals:
        chars[..., n_int] = 46
        rest = frac.copy()
        for p in range(decimals):
            digit = rest - np.floor(rest / 10.0) * 10.0
            rest = np.floor(rest / 10.0)
            chars[..., width - 1 - p] = 48 + digit.astype(np.uint8)
    return fits, chars


def _strict_values(block: np.ndarray, decimals: int) -> np.ndarray:
    """Values of already validated ``[ -]d.ddd...`` numbers, block (M, k, width) uint8.

    Each is built as an exact integer (float32 holds every integer below 2**24, enough for
    seven digits; float64 otherwise) and divided once by 10**decimals in float64, which is
    correctly rounded: it equals float() of the printed text.
    """
    m, k, width = block.shape
    digits = block[..., 1:] - np.uint8(48)  # one strided copy; the '.' becomes 254
    digits[..., 1] = 0
    dtype = np.float32 if decimals + 1 <= 7 else np.float64
    powers = np.concatenate([[10.0**decimals, 0.0], 10.0 ** np.arange(decimals - 1, -1, -1)])
    value = digits.reshape(m * k, width - 1).astype(dtype) @ powers.astype(dtype)
    value = value.astype(np.float64) / 10.0**decimals
    value = value.reshape(m, k)
    return np.where(block[..., 0] == 45, -value, value)


def _parse_numbers(block: np.ndarray, width: int, decimals: int) -> tuple[np.ndarray, np.ndarray]:
    """Right-justified numbers ``%W.Df`` / ``%Wd`` in ``block`` (M, k, width) -> (valid, value).

    Valid means exactly what JSON allows: spaces, at most one '-', digits without a leading
    zero, and for decimals a '.' followed by digits. The value is built as an exact integer
    (< 2**24 in float32, else float64 < 2**53) and divided once by 10**decimals, which is
    correctly rounded: it equals float() of the printed text.
    """
    m, k = block.shape[:2]
    digits = (np.ascontiguousarray(block) - np.uint8(48)).reshape(m * k, width)  # '0' -> 0
    n_int = width - decimals - 1 if decimals else width
    # In `digits`, a space is 240 and '-' is 253 (uint8 wrap-around), '.' is 254.
    col = digits[:, 0]
    seen = col <= 9
    negative = col == 253
    good = seen | negative | (col == 240)
    lead_zero = col == 0
    col *= seen
    for c in range(1, n_int):
        col = digits[:, c]
        col_d = col <= 9
        # Spaces, then at most one '-', then digits; a zero may lead only as the last digit.
        good &= col_d | (~seen & ~negative & ((col == 253) | (col == 240)))
        good &= ~(lead_zero & col_d)
        lead_zero = np.where(seen, lead_zero, col == 0)
        seen |= col_d
        negative |= col == 253
        col *= col_d
    good &= seen
    good &= digits[:, n_int - 1] <= 9
    if decimals:
        good &= digits[:, n_int] == 254
        digits[:, n_int] = 0
        for c in range(n_int + 1, width):
            good &= digits[:, c] <= 9
    powers = np.zeros(width)
    used = [c for c in range(width) if c != n_int or not decimals]
    powers[used] = 10.0 ** np.arange(len(used) - 1, -1, -1)
    dtype = np.float32 if len(used) <= 7 else np.float64
    value = (digits.astype(dtype) @ powers.astype(dtype)).astype(np.float64)
    if decimals:
        value /= 10.0**decimals
    value = np.where(negative, -value, value)
    return good.reshape(m, k), value.reshape(m, k)


def _strided_runs(starts: list[int], out: list[int]) -> list[tuple[int, list[int], list[int]]]:
    """Split positions into few arithmetic progressions (interleaved ones too: x, y, x, y)."""

    def greedy(pos: list[int], idx: list[int]) -> list[tuple[int, list[int], list[int]]]:
        runs: list[tuple[int, list[int], list[int]]] = []
        for p, o in zip(pos, idx, strict=True):
            if runs:
                _, rp, ro = runs[-1]
                if len(rp) == 1 or p - rp[-1] == rp[1] - rp[0]:
                    rp.append(p)
                    ro.append(o)
                    continue
            runs.append((p, [p], [o]))
        return runs

    best = None
    for r in range(1, 5):
        runs = [run for j in range(r) for run in greedy(starts[j::r], out[j::r])]
        if best is None or len(runs) < len(best):
            best = runs
    return best or []


def _joint_state_layout(n_joints: int) -> _FixedLayout:
    width = ANGLE_DECIMALS + 3

    def array(name: str, first: bool = False) -> list:
        parts: list = [("" if first else "],") + f'"{name}":[']
        for j in range(n_joints):
            if j:
                parts.append(",")
            parts.append((width, ANGLE_DECIMALS))
        return parts

    parts: list = ['{"timestamp":{"sec":', (10, 0), ',"nsec":', (9, 0), "},"]
    parts += array("measured", True) + array("commanded") + array("mask") + ["]}"]
    return _FixedLayout(parts)


def _poses_layout(n_segments: int) -> _FixedLayout:
    pw, qw = POSITION_DECIMALS + 7, ANGLE_DECIMALS + 3
    parts: list = [
        '{"timestamp":{"sec":',
        (10, 0),
        ',"nsec":',
        (9, 0),
        f'}},"frame_id":"{WORLD_FRAME}","poses":[',
    ]
    for i in range(n_segments):
        parts += [
            ("," if i else "") + '{"position":{"x":',
            (pw, POSITION_DECIMALS),
            ',"y":',
            (pw, POSITION_DECIMALS),
            ',"z":0},"orientation":{"x":0,"y":0,"z":',
            (qw, ANGLE_DECIMALS),
            ',"w":',
            (qw, ANGLE_DECIMALS),
            "}}",
        ]
    parts.append("]}")
    return _FixedLayout(parts)


def _split_ns(ns: int) -> tuple[int, int]:
    return divmod(int(ns), _NS)


def _to_jsonable(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, tuple | set):
        return list(value)
    raise TypeError(f"cannot store {type(value).__name__} in log metadata")


def _encode_metadata(record: dict) -> dict[str, str]:
    """MCAP metadata is str -> str: store every value as JSON text (numbers stay numbers)."""
    return {str(k): json.dumps(v, default=_to_jsonable, allow_nan=False) for k, v in record.items()}


# ================================================================== writer
class RunWriter:
    """Writes one run to MCAP: ``NAME.partial`` while recording, renamed to NAME on close.

    Chunks are closed and flushed every ``chunk_seconds`` of sample time, so a killed writer
    loses at most that much. Ground-truth segment poses are written at ``ground_truth_rate_hz``
    and always for the last sample. Use as a context manager: a KeyboardInterrupt still closes
    the file properly; any other exception leaves the flushed ``.partial`` file (readable with
    ``allow_truncated``) and propagates.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        robot: RobotModel,
        gait: dict,
        prior: dict,
        tube: dict,
        sim: dict,
        ground_truth_rate_hz: float = 20.0,
        chunk_seconds: float = 1.0,
        overwrite: bool = False,
    ) -> None:
        self.path = Path(path)
        self.partial_path = self.path.with_name(self.path.name + ".partial")
        if self.path.exists() and not overwrite:
            raise FileExistsError(f"{self.path} exists (use --force to overwrite it)")
        if not (ground_truth_rate_hz > 0 and math.isfinite(ground_truth_rate_hz)):
            raise ValueError(f"ground_truth_rate_hz must be positive, got {ground_truth_rate_hz}")
        _check_prior(prior, ValueError)
        self.robot = robot
        self._n_joints = robot.n_joints
        self._js_layout = _joint_state_layout(robot.n_joints)
        self._gt_layout = _poses_layout(robot.n_segments)
        self._gt_period_ns = int(round(_NS / ground_truth_rate_hz))
        self._chunk_ns = int(round(chunk_seconds * _NS))
        self._file = open(self.partial_path, "wb")  # noqa: SIM115 - closed in close()
        self._mcap = Writer(
            self._file,
            chunk_size=4 * 1024 * 1024,
            compression=CompressionType.ZSTD,
            index_types=IndexType.ALL,
        )
        self._mcap.start(profile="", library="proprioslam")
        for name, record in (
            ("robot", robot.to_dict()),
            ("gait", gait),
            ("prior", prior),
            ("tube", tube),
            ("sim", sim),
        ):
            self._mcap.add_metadata(name, _encode_metadata(record))
        self._channels: dict[str, int] = {}
        self._seq: dict[int, int] = {}
        for topic, name, schema in (
            (TOPIC_JOINT_STATES, SCHEMA_JOINT_STATE, JOINT_STATE_SCHEMA),
            (TOPIC_GT_SEGMENTS, SCHEMA_POSES_IN_FRAME, POSES_IN_FRAME_SCHEMA),
            (TOPIC_GT_WALLS, SCHEMA_SCENE_UPDATE, SCENE_UPDATE_SCHEMA),
        ):
            sid = self._mcap.register_schema(name, "jsonschema", json.dumps(schema).encode())
            self._channels[topic] = self._mcap.register_channel(topic, "json", sid)
            self._seq[self._channels[topic]] = 0
        self._mcap.flush()
        self._last_ns: int | None = None
        self._last_gt_ns: int | None = None
        self._last_dt_ns = 0
        self._pending_gt: tuple[int, np.ndarray] | None = None
        self._js_buf: list[tuple[int, np.ndarray]] = []
        self._gt_buf: list[tuple[int, np.ndarray]] = []
        self._chunk_start_ns: int | None = None
        self.n_samples = 0
        self.n_ground_truth = 0
        self._closed = False

    # -------------------------------------------------------------- messages
    def _add(self, topic: str, ns: int, data: bytes) -> None:
        cid = self._channels[topic]
        self._mcap.add_message(
            cid, log_time=ns, data=data, publish_time=ns, sequence=self._seq[cid]
        )
        self._seq[cid] += 1

    def write_walls(self, walls: Iterable[np.ndarray], t: float = 0.0) -> None:
        """The tube walls as a Foxglove scene (one line strip each), published once."""
        ns = int(round(t * _NS))
        sec, nsec = _split_ns(ns)
        lines = []
        for wall in walls:
            pts = np.asarray(wall, dtype=float)
            if pts.ndim != 2 or pts.shape[1] != 2 or not np.all(np.isfinite(pts)):
                raise ValueError("each wall must be a finite (K, 2) polyline")
            lines.append(
                {
                    "type": 0,
                    "pose": {
                        "position": {"x": 0, "y": 0, "z": 0},
                        "orientation": {"x": 0, "y": 0, "z": 0, "w": 1},
                    },
                    "thickness": 0.01,
                    "scale_invariant": False,
                    "points": [{"x": round(x, 6), "y": round(y, 6), "z": 0} for x, y in pts],
                    "color": {"r": 0.8, "g": 0.8, "b": 0.8, "a": 1},
                    "colors": [],
                    "indices": [],
                }
            )
        entity = {
            "timestamp": {"sec": sec, "nsec": nsec},
            "frame_id": WORLD_FRAME,
            "id": "walls",
            "lifetime": {"sec": 0, "nsec": 0},
            "frame_locked": False,
            "metadata": [],
            "lines": lines,
            **{k: [] for k in _ENTITY_LISTS},
        }
        msg = {"deletions": [], "entities": [entity]}
        self._add(TOPIC_GT_WALLS, ns, json.dumps(msg, separators=(",", ":")).encode())
        self._mcap.flush()  # a chunk of its own: ground truth stays apart from joint states

    def write_sample(
        self,
        t: float,
        measured: np.ndarray,
        commanded: np.ndarray,
        mask: np.ndarray,
        segment_poses: np.ndarray | None = None,
    ) -> None:
        """One control-rate sample; ``segment_poses`` (n, 3) world poses are ground truth.

        Samples are buffered and formatted a chunk at a time (fast); the chunk is written and
        flushed to the OS every ``chunk_seconds`` of sample time.
        """
        ns = int(round(float(t) * _NS))
        if not math.isfinite(t) or ns < 0:
            raise ValueError(f"sample time must be finite and >= 0, got {t}")
        if self._last_ns is not None and ns <= self._last_ns:
            raise ValueError(f"sample times must increase: {t} after {self._last_ns / _NS}")
        try:
            row = np.array([measured, commanded, mask], dtype=float)
        except ValueError:
            row = None
        if row is None or row.shape != (3, self._n_joints):
            raise ValueError(
                f"measured, commanded and mask must each have {self._n_joints} entries at t={t}"
            )
        if not np.isfinite(row).all():
            raise ValueError(f"non-finite joint values at t={t}")
        if row[2].min() < 0 or row[2].max() > 1:
            raise ValueError(f"mask values must lie in [0, 1] at t={t}")
        if self._chunk_start_ns is None:
            self._chunk_start_ns = ns
        elif ns - self._chunk_start_ns >= self._chunk_ns:
            self.flush()  # close the chunk: a killed recorder keeps it
            self._chunk_start_ns = ns
        self._js_buf.append((ns, row.reshape(-1)))
        if self._last_ns is not None:
            self._last_dt_ns = ns - self._last_ns
        self._last_ns = ns
        self.n_samples += 1
        if segment_poses is not None:
            poses = np.asarray(segment_poses, dtype=float)
            if poses.shape != (self.robot.n_segments, 3) or not np.isfinite(poses).all():
                raise ValueError(f"segment_poses must be finite ({self.robot.n_segments}, 3)")
            # Never leave a gap longer than the period: write now if waiting for the next
            # sample (expected one sample interval later) would overshoot it.
            last, step = self._last_gt_ns, self._last_dt_ns
            if last is None or ns + step - last > self._gt_period_ns:
                self._gt_buf.append((ns, poses.copy()))
                self._last_gt_ns = ns
                self._pending_gt = None
            else:
                self._pending_gt = (ns, poses.copy())

    def _joint_state_messages(self) -> list[bytes]:
        ns = np.array([n for n, _ in self._js_buf], dtype=np.int64)
        vals = np.stack([v for _, v in self._js_buf])
        table = np.column_stack([ns // _NS, ns % _NS, vals])
        out = self._js_layout.format_many(table)
        nj, d = self._n_joints, ANGLE_DECIMALS
        for i in np.flatnonzero([m is None for m in out]):  # a value too wide: plain JSON
            sec, nsec = _split_ns(int(ns[i]))
            r = np.round(vals[i].reshape(3, nj), d).tolist()
            msg = {"timestamp": {"sec": sec, "nsec": nsec}, "measured": r[0]}
            msg.update(commanded=r[1], mask=r[2])
            out[i] = json.dumps(msg, separators=(",", ":")).encode()
        return out

    def _poses_messages(self) -> list[bytes]:
        ns = np.array([n for n, _ in self._gt_buf], dtype=np.int64)
        poses = np.stack([p for _, p in self._gt_buf])  # (B, n, 3)
        half = 0.5 * poses[..., 2]
        quad = np.stack([poses[..., 0], poses[..., 1], np.sin(half), np.cos(half)], axis=-1)
        table = np.column_stack([ns // _NS, ns % _NS, quad.reshape(len(ns), -1)])
        out = self._gt_layout.format_many(table)
        for i in np.flatnonzero([m is None for m in out]):
            sec, nsec = _split_ns(int(ns[i]))
            msg = {
                "timestamp": {"sec": sec, "nsec": nsec},
                "frame_id": WORLD_FRAME,
                "poses": [
                    {
                        "position": {
                            "x": round(x, POSITION_DECIMALS),
                            "y": round(y, POSITION_DECIMALS),
                            "z": 0,
                        },
                        "orientation": {
                            "x": 0,
                            "y": 0,
                            "z": round(qz, ANGLE_DECIMALS),
                            "w": round(qw, ANGLE_DECIMALS),
                        },
                    }
                    for x, y, qz, qw in quad[i].tolist()
                ],
            }
            out[i] = json.dumps(msg, separators=(",", ":")).encode()
        return out

    def _write_buffers(self) -> None:
        """Write the buffered samples: joint states in one chunk, ground truth in another.

        Separate chunks let the estimator's reader skip ground truth without decompressing it
        (it sees from the message indexes which channels a chunk holds); MCAP readers merge
        overlapping chunks by log time.
        """
        if self._js_buf:
            for (ns, _), data in zip(self._js_buf, self._joint_state_messages(), strict=True):
                self._add(TOPIC_JOINT_STATES, ns, data)
            self._mcap.flush()
        if self._gt_buf:
            for (ns, _), data in zip(self._gt_buf, self._poses_messages(), strict=True):
                self._add(TOPIC_GT_SEGMENTS, ns, data)
            self._mcap.flush()
            self.n_ground_truth += len(self._gt_buf)
        self._js_buf.clear()
        self._gt_buf.clear()

    # -------------------------------------------------------------- closing
    def flush(self) -> None:
        """Write the buffered samples as a chunk and push it to the OS (survives SIGKILL)."""
        self._write_buffers()
        self._mcap.flush()

    def close(self, outcome: dict | None = None) -> Path:
        """Finish the file (indexes, summary, footer) and rename it to its final name."""
        if self._closed:
            return self.path
        if self._pending_gt is not None:
            self._gt_buf.append(self._pending_gt)  # ground truth always has the last sample
            self._pending_gt = None
        self._write_buffers()
        if outcome is not None:
            self._mcap.add_metadata("outcome", _encode_metadata(outcome))
        self._mcap.finish()
        self._file.close()
        os.replace(self.partial_path, self.path)
        self._closed = True
        return self.path

    def abandon(self) -> Path:
        """Write what was buffered and leave ``NAME.partial`` without a footer (truncated)."""
        if not self._closed:
            try:
                self.flush()
            finally:
                self._file.close()
                self._closed = True
        return self.partial_path

    def __enter__(self) -> RunWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None or issubclass(exc_type, KeyboardInterrupt):
            self.close()
        else:
            self.abandon()


# ================================================================== low-level reader
@dataclass
class TopicMessages:
    """Messages of one channel, in file order; kept payloads as blocks of equal-length rows."""

    topic: str
    schema_name: str
    schema_encoding: str
    message_encoding: str
    blocks: list[np.ndarray] = field(default_factory=list)  # (n, L) uint8 payload rows
    block_times: list[np.ndarray] = field(default_factory=list)  # (n,) uint64 log times
    publish_time: list[int] = field(default_factory=list)  # only with keep_all
    sequence: list[int] = field(default_factory=list)  # only with keep_all
    count: int = 0
    kept: bool = False
    first_ns: int | None = None
    last_ns: int | None = None

    def add(
        self, payload: np.ndarray, log_time: int, pub_time: int, seq: int, order: list | None
    ) -> None:
        """Count one message; keep its payload row when this topic is kept.

        ``order`` (the file order of every message, only with keep_all) gets the row's place.
        """
        self.count += 1
        if self.first_ns is None:
            self.first_ns = log_time
        self.last_ns = log_time
        if self.kept:
            self.blocks.append(payload[None, :])
            self.block_times.append(np.array([log_time], dtype=np.uint64))
            if order is not None:
                order.append((self.topic, len(self.blocks) - 1))
                self.publish_time.append(pub_time)
                self.sequence.append(seq)

    @property
    def data(self) -> list[bytes]:
        """Every kept payload as bytes (convenient, slower than `blocks`)."""
        return [row.tobytes() for block in self.blocks for row in block]

    @property
    def log_time(self) -> list[int]:
        return [int(t) for times in self.block_times for t in times]


@dataclass
class McapContents:
    """What a sequential pass over an MCAP file found (no seeking: works on truncated files)."""

    path: Path
    metadata: dict[str, dict[str, str]]
    topics: dict[str, TopicMessages]
    schemas: dict[int, Schema]
    channels: dict[int, Channel]
    complete: bool
    problem: str | None  # why the file is incomplete, if it is
    size: int
    order: list[tuple[str, int]] = field(default_factory=list)  # (topic, index) if keep_all


def _read_record_body(cls, body: bytes):
    return cls.read(ReadDataStream(BytesIO(body)))


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "":
        return data
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(data)
    raise LogError(f"unsupported MCAP chunk compression {compression!r}")


def read_mcap(
    path: str | os.PathLike, keep: Iterable[str] | None = None, *, keep_all: bool = False
) -> McapContents:
    """Read an MCAP file front to back; keep message payloads of the ``keep`` topics.

    Every topic is counted; only kept topics have their payloads stored. A file that ends
    early (a killed recorder) is read up to its last complete record and reported as
    incomplete instead of failing; structural damage elsewhere raises `LogError`.
    """
    path = Path(path)
    try:
        buf = path.read_bytes()
    except FileNotFoundError:
        raise LogError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise LogError(f"{path}: is a directory, not a log file") from None
    except OSError as exc:
        raise LogError(f"{path}: cannot read ({exc.strerror})") from None
    size = len(buf)
    if size == 0:
        raise LogError(f"{path}: empty file (0 bytes), not a run log")
    if size < 8 or buf[:8] != _MAGIC:
        raise LogError(f"{path}: not an MCAP file (it does not start with the MCAP magic bytes)")
    keep_set = set(keep or ())
    contents = McapContents(path, {}, {}, {}, {}, False, None, size)
    by_channel: dict[int, TopicMessages] = {}

    def channel_for(cid: int) -> TopicMessages:
        tm = by_channel.get(cid)
        if tm is None:
            ch = contents.channels.get(cid)
            if ch is None:
                raise LogError(f"{path}: message on unknown channel id {cid} (corrupt file)")
            schema = contents.schemas.get(ch.schema_id)
            tm = TopicMessages(
                ch.topic,
                schema.name if schema else "",
                schema.encoding if schema else "",
                ch.message_encoding,
                kept=keep_all or ch.topic in keep_set,
            )
            by_channel[cid] = tm
            contents.topics.setdefault(ch.topic, tm)
        return tm

    def on_message(mv: memoryview, off: int, length: int) -> None:
        cid, seq, log_time, pub_time = _MSG_HEAD.unpack_from(mv, off)
        tm = channel_for(cid)
        # a message outside chunks (unchunked files from other writers)
        payload = (
            np.frombuffer(bytes(mv[off + 22 : off + length]), dtype=np.uint8) if tm.kept else None
        )
        tm.add(payload, log_time, pub_time, seq, contents.order if keep_all else None)

    def on_record(op: int, mv: memoryview, off: int, length: int) -> None:
        if op == _OP_MESSAGE:
            on_message(mv, off, length)
        elif op == _OP_SCHEMA:
            s = _read_record_body(Schema, bytes(mv[off : off + length]))
            contents.schemas[s.id] = s
        elif op == _OP_CHANNEL:
            c = _read_record_body(Channel, bytes(mv[off : off + length]))
            contents.channels[c.id] = c

    def take_block(tm: TopicMessages, raw: bytes, p: int, end: int, ilen: int) -> bool:
        """Take the rest of a chunk at once if it is equal-length messages of one channel."""
        rec = 9 + ilen
        if (end - p) % rec or ilen < 22:
            return False
        recs = np.frombuffer(raw, np.uint8, count=end - p, offset=p).reshape(-1, rec)
        if not (recs[:, :11] == recs[0, :11]).all():  # opcode, length, channel id
            return False
        times = np.ascontiguousarray(recs[:, 15:23]).view("<u8").reshape(-1)
        tm.blocks.append(recs[:, 31:])
        tm.block_times.append(times)
        tm.count += recs.shape[0]
        if tm.first_ns is None:
            tm.first_ns = int(times[0])
        tm.last_ns = int(times[-1])
        return True

    def skip_chunk(after: int) -> bool:
        """Count a chunk from the message indexes that follow it, if none of it is kept."""
        found = []
        q = after
        while q + 15 <= size:
            qop, qlen = _REC_HEAD.unpack_from(view, q)
            if qop != _OP_MESSAGE_INDEX or q + 9 + qlen > size:
                break
            cid, rlen = _INDEX_HEAD.unpack_from(view, q + 9)
            n = rlen // 16
            if n:
                first = _U64.unpack_from(view, q + 15)[0]
                last = _U64.unpack_from(view, q + 15 + 16 * (n - 1))[0]
                found.append((cid, n, first, last))
            q += 9 + qlen
        if not found or any(
            cid not in contents.channels or keep_all or contents.channels[cid].topic in keep_set
            for cid, _, _, _ in found
        ):
            return False
        for cid, n, first, last in found:
            tm = by_channel.get(cid) or channel_for(cid)
            tm.count += n
            tm.first_ns = first if tm.first_ns is None else min(tm.first_ns, first)
            tm.last_ns = last if tm.last_ns is None else max(tm.last_ns, last)
        return True

    view = memoryview(buf)
    off = 8
    while True:
        if off == size:
            contents.problem = "it ends without an MCAP footer"
            break
        if off + 9 > size:
            contents.problem = f"its last record is cut off at byte {off}"
            break
        op, length = _REC_HEAD.unpack_from(view, off)
        body = off + 9
        if body + length > size:
            contents.problem = f"its last record is cut off at byte {off}"
            break
        try:
            if op == _OP_CHUNK and skip_chunk(body + length):
                pass
            elif op == _OP_CHUNK:
                _, _, usize, crc, clen = _CHUNK_HEAD.unpack_from(view, body)
                compression = bytes(view[body + 32 : body + 32 + clen]).decode()
                (dlen,) = struct.unpack_from("<Q", view, body + 32 + clen)
                dstart = body + 40 + clen
                raw = _decompress(compression, bytes(view[dstart : dstart + dlen]), usize)
                if crc and zlib.crc32(raw) != crc:
                    raise ValueError("chunk CRC mismatch")
                inner = memoryview(raw)
                p, end = 0, len(raw)
                tried_block = keep_all
                while p < end:  # the hot loop: one unpack per message
                    if p + 31 <= end:
                        iop, ilen, cid, seq, log_time, pub_time = _MSG_FULL.unpack_from(inner, p)
                    else:
                        iop, ilen = _REC_HEAD.unpack_from(inner, p)
                    if iop == _OP_MESSAGE:
                        tm = by_channel.get(cid) or channel_for(cid)
                        if not tried_block and tm.kept:
                            tried_block = True
                            if take_block(tm, raw, p, end, ilen):
                                break
                        row = (
                            np.frombuffer(raw, np.uint8, count=ilen - 22, offset=p + 31)
                            if tm.kept
                            else None
                        )
                        tm.add(row, log_time, pub_time, seq, contents.order if keep_all else None)
                    else:
                        on_record(iop, inner, p + 9, ilen)
                    p += 9 + ilen
            elif op == _OP_METADATA:
                md = _read_record_body(Metadata, bytes(view[body : body + length]))
                contents.metadata.setdefault(md.name, md.metadata)
            elif op == _OP_FOOTER:
                if buf[body + length : body + length + 8] != _MAGIC:
                    contents.problem = "its footer is not followed by the closing magic bytes"
                else:
                    contents.complete = True
                break
            else:
                on_record(op, view, body, length)
        except LogError:
            raise
        except Exception as exc:  # zstd errors, struct errors, bad UTF-8, CRC
            raise LogError(
                f"{path}: corrupt MCAP record at byte {off} ({type(exc).__name__}: {exc})"
            ) from None
        off = body + length
    for cid in list(contents.channels):  # channels without messages are listed too
        if cid not in by_channel:
            channel_for(cid)
    return contents


# ================================================================== run reader
@dataclass
class Run:
    """What the estimator may see of a run: joint states and a-priori knowledge, no ground truth."""

    path: Path
    t: np.ndarray  # (N,) seconds
    measured: np.ndarray  # (N, n-1) rad
    commanded: np.ndarray  # (N, n-1) rad
    mask: np.ndarray  # (N, n-1) in [0, 1]
    robot: RobotModel
    gait: dict
    prior: dict  # {"width_min": m, "width_max": m}
    truncated: bool = False
    warnings: list[str] = field(default_factory=list)

    @property
    def n_samples(self) -> int:
        return int(self.t.shape[0])

    @property
    def duration_s(self) -> float:
        return float(self.t[-1] - self.t[0]) if self.t.size else 0.0


def _decode_metadata(path: Path, contents: McapContents, name: str) -> dict:
    record = contents.metadata.get(name)
    if record is None:
        raise LogError(f"{path}: missing metadata record {name!r}")
    out = {}
    for key, text in record.items():
        try:
            out[key] = json.loads(text)
        except ValueError:
            raise LogError(
                f"{path}: malformed metadata {name!r}: value of {key!r} is not JSON"
            ) from None
    return out


def _check_prior(prior: dict, error: type[Exception], where: str = "") -> None:
    try:
        lo, hi = float(prior["width_min"]), float(prior["width_max"])
    except KeyError as exc:
        raise error(f"{where}malformed metadata 'prior': missing {exc.args[0]}") from None
    except (TypeError, ValueError):
        raise error(f"{where}malformed metadata 'prior': widths must be numbers") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
        raise error(
            f"{where}malformed metadata 'prior': need 0 < width_min <= width_max, got {lo} and {hi}"
        )


def _robot_from_metadata(path: Path, contents: McapContents) -> RobotModel:
    data = _decode_metadata(path, contents, "robot")
    missing = [k for k in RobotModel.__dataclass_fields__ if k not in data]
    if missing:
        raise LogError(f"{path}: malformed metadata 'robot': missing {', '.join(missing)}")
    try:
        return RobotModel.from_dict(data)
    except (TypeError, ValueError) as exc:
        raise LogError(f"{path}: malformed metadata 'robot': {exc}") from None


_JS_FIELDS = ("measured", "commanded", "mask")


def _decode_joint_states_slow(
    path: Path, datas: Sequence[bytes], index: Sequence[int], n_joints: int
) -> tuple[np.ndarray, np.ndarray]:
    """General JSON path with full validation; returns (ns (k,), values (k, 3, n_joints))."""
    ns = np.empty(len(datas), dtype=np.int64)
    vals = np.empty((len(datas), 3, n_joints))
    where = f"{path}: {TOPIC_JOINT_STATES} message"
    for k, (i, data) in enumerate(zip(index, datas, strict=True)):
        try:
            msg = json.loads(data)
        except ValueError:
            raise LogError(f"{where} {i} is not valid JSON") from None
        if not isinstance(msg, dict):
            raise LogError(f"{where} {i} does not match schema {SCHEMA_JOINT_STATE}: not an object")
        for name in ("timestamp", *_JS_FIELDS):
            if name not in msg:
                raise LogError(
                    f"{where} {i} does not match schema {SCHEMA_JOINT_STATE}: no field {name!r}"
                )
        stamp = msg["timestamp"]
        try:
            sec, nsec = stamp["sec"], stamp["nsec"]
        except (TypeError, KeyError):
            raise LogError(f"{where} {i}: timestamp needs integer sec and nsec") from None
        if not (isinstance(sec, int) and isinstance(nsec, int) and sec >= 0 and 0 <= nsec < _NS):
            raise LogError(f"{where} {i}: timestamp needs integer sec >= 0 and 0 <= nsec < 1e9")
        ns[k] = sec * _NS + nsec
        for f, name in enumerate(_JS_FIELDS):
            arr = msg[name]
            if not isinstance(arr, list) or not all(
                isinstance(v, int | float) and not isinstance(v, bool) for v in arr
            ):
                raise LogError(f"{where} {i}: field {name!r} must be a list of numbers")
            if len(arr) != n_joints:
                raise LogError(
                    f"{where} {i}: {name!r} has {len(arr)} entries but the robot metadata "
                    f"has {n_joints} joints"
                )
            vals[k, f] = arr
    return ns, vals


def _decode_joint_states(
    path: Path, blocks: list[np.ndarray], n_joints: int
) -> tuple[np.ndarray, np.ndarray]:
    """All joint-state payloads -> (ns (N,), values (N, 3, n_joints)); fast path when possible."""
    layout = _joint_state_layout(n_joints)
    n = sum(b.shape[0] for b in blocks)
    ns = np.empty(n, dtype=np.int64)
    vals = np.empty((n, 3, n_joints))
    slow: list[int] = []
    slow_data: dict[int, bytes] = {}
    pending: list[np.ndarray] = []  # consecutive fixed-layout blocks, parsed ~1000 rows at once
    pending_start = 0

    def parse_pending() -> None:
        if not pending:
            return
        rows = np.concatenate(pending) if len(pending) > 1 else pending[0]
        ok, parsed = layout.parse(rows)
        # Timestamps must be sec >= 0, 0 <= nsec < 1e9; else the slow path's error.
        ok &= (parsed[:, 0] >= 0) & (parsed[:, 1] >= 0) & (parsed[:, 1] < _NS)
        sl = slice(pending_start, pending_start + rows.shape[0])
        ns[sl] = parsed[:, 0].astype(np.int64) * _NS + parsed[:, 1].astype(np.int64)
        vals[sl] = parsed[:, 2:].reshape(-1, 3, n_joints)
        for k in np.flatnonzero(~ok).tolist():
            slow.append(pending_start + k)
            slow_data[pending_start + k] = rows[k].tobytes()
        pending.clear()

    start = 0
    for block in blocks:
        if block.shape[1] != layout.length:
            parse_pending()
            for k, row in enumerate(block):
                slow.append(start + k)
                slow_data[start + k] = row.tobytes()
        else:
            if not pending:
                pending_start = start
            pending.append(block)
            if sum(b.shape[0] for b in pending) >= 1024:  # ~1 MB: cache-sized batches
                parse_pending()
        start += block.shape[0]
    parse_pending()
    if slow:
        slow.sort()
        s_ns, s_vals = _decode_joint_states_slow(path, [slow_data[i] for i in slow], slow, n_joints)
        ns[slow] = s_ns
        vals[slow] = s_vals
    return ns, vals


def read_run(path: str | os.PathLike, *, allow_truncated: bool = False) -> Run:
    """Read and validate a run log; raise `LogError` (one clear line) for anything unusable.

    A truncated file (recorder killed) is an error unless ``allow_truncated``: then what was
    written up to the last complete chunk is returned with ``truncated=True`` and a warning.
    """
    path = Path(path)
    contents = read_mcap(path, keep=[TOPIC_JOINT_STATES])
    return _run_from_contents(path, contents, allow_truncated)


def _run_from_contents(path: Path, contents: McapContents, allow_truncated: bool) -> Run:
    warnings: list[str] = []
    js = contents.topics.get(TOPIC_JOINT_STATES)
    if not contents.complete:
        n = js.count if js else 0
        until = f" up to t={js.last_ns / _NS:.2f} s" if js and js.last_ns is not None else ""
        note = f"truncated file: {contents.problem}; {n} joint-state samples{until} are readable"
        if not allow_truncated:
            raise LogError(f"{path}: {note} (use --allow-truncated to read them)")
        warnings.append(note)
    robot = _robot_from_metadata(path, contents)
    gait = _decode_metadata(path, contents, "gait")
    prior = _decode_metadata(path, contents, "prior")
    _check_prior(prior, LogError, f"{path}: ")
    if js is None:
        topics = ", ".join(sorted(contents.topics)) or "none"
        raise LogError(f"{path}: missing topic {TOPIC_JOINT_STATES} (topics in file: {topics})")
    if js.schema_name != SCHEMA_JOINT_STATE or js.message_encoding != "json":
        raise LogError(
            f"{path}: wrong schema on {TOPIC_JOINT_STATES}: {js.schema_name or 'none'!r} "
            f"({js.message_encoding or 'no'} encoding), expected {SCHEMA_JOINT_STATE!r} (json)"
        )
    if js.count == 0:
        raise LogError(f"{path}: topic {TOPIC_JOINT_STATES} has no messages")
    ns, vals = _decode_joint_states(path, js.blocks, robot.n_joints)
    for f, name in enumerate(_JS_FIELDS):
        bad = ~np.isfinite(vals[:, f]).all(axis=1)
        if bad.any():
            i = int(np.argmax(bad))
            raise LogError(
                f"{path}: non-finite value in {name!r} of {TOPIC_JOINT_STATES} message {i} "
                f"(t={ns[i] / _NS:.3f} s)"
            )
    dt = np.diff(ns)
    if dt.size and (dt <= 0).any():
        i = int(np.argmax(dt <= 0)) + 1
        kind = "repeat" if dt[i - 1] == 0 else "go backwards"
        raise LogError(
            f"{path}: timestamps {kind} on {TOPIC_JOINT_STATES} at message {i} "
            f"(t={ns[i] / _NS:.6f} s after t={ns[i - 1] / _NS:.6f} s)"
        )
    mask = vals[:, 2]
    if (mask < 0).any() or (mask > 1).any():
        i = int(np.argmax(((mask < 0) | (mask > 1)).any(axis=1)))
        raise LogError(f"{path}: mask values outside [0, 1] on {TOPIC_JOINT_STATES} at message {i}")
    return Run(
        path=path,
        t=ns / _NS,
        measured=np.ascontiguousarray(vals[:, 0]),
        commanded=np.ascontiguousarray(vals[:, 1]),
        mask=np.ascontiguousarray(mask),
        robot=robot,
        gait=gait,
        prior=prior,
        truncated=not contents.complete,
        warnings=warnings,
    )


# ================================================================== info and ground-truth strip
@dataclass
class RunInfo:
    """A summary of a log for `proprioslam info`: what is in it and what is wrong with it."""

    run: Run
    size_bytes: int
    topics: dict[str, tuple[str, int, float]]  # topic -> (schema, messages, rate Hz)
    metadata_names: list[str]
    has_ground_truth: bool
    sim: dict
    outcome: dict | None

    @property
    def rate_hz(self) -> float:
        r = self.run
        return (r.n_samples - 1) / r.duration_s if r.duration_s > 0 else float("nan")


def run_info(path: str | os.PathLike, *, allow_truncated: bool = False) -> RunInfo:
    """Read a log as the estimator would and also count what else it holds (no GT decoding)."""
    path = Path(path)
    contents = read_mcap(path, keep=[TOPIC_JOINT_STATES])
    run = _run_from_contents(path, contents, allow_truncated)
    topics = {}
    for topic, tm in sorted(contents.topics.items()):
        span = ((tm.last_ns or 0) - (tm.first_ns or 0)) / _NS
        rate = (tm.count - 1) / span if tm.count > 1 and span > 0 else float("nan")
        topics[topic] = (tm.schema_name, tm.count, rate)
    gt = contents.topics.get(TOPIC_GT_SEGMENTS)

    def optional(name: str) -> dict | None:
        if name not in contents.metadata:
            return None
        try:
            return _decode_metadata(path, contents, name)
        except LogError as exc:
            run.warnings.append(str(exc).split(": ", 1)[-1])
            return None

    return RunInfo(
        run=run,
        size_bytes=contents.size,
        topics=topics,
        metadata_names=sorted(contents.metadata),
        has_ground_truth=gt is not None and gt.count > 0,
        sim=optional("sim") or {},
        outcome=optional("outcome"),
    )


def strip_ground_truth(src: str | os.PathLike, dst: str | os.PathLike) -> Path:
    """Copy a log without its ground truth (topics and the `tube` record), bytes unchanged.

    Used to prove the estimator never depends on ground truth: a map made from the copy must be
    identical to one made from the original.
    """
    src, dst = Path(src), Path(dst)
    contents = read_mcap(src, keep_all=True)
    if not contents.complete:
        raise LogError(f"{src}: truncated file ({contents.problem}); cannot copy it")
    tmp = dst.with_name(dst.name + ".partial")
    with open(tmp, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD, index_types=IndexType.ALL)
        w.start(profile="", library="proprioslam")
        for name, record in contents.metadata.items():
            if name not in GROUND_TRUTH_METADATA:
                w.add_metadata(name, dict(record))
        new_ids: dict[str, int] = {}
        for _, ch in sorted(contents.channels.items()):
            if ch.topic in GROUND_TRUTH_TOPICS or ch.topic in new_ids:
                continue
            schema = contents.schemas.get(ch.schema_id)
            sid = w.register_schema(schema.name, schema.encoding, schema.data) if schema else 0
            new_ids[ch.topic] = w.register_channel(
                ch.topic, ch.message_encoding, sid, dict(ch.metadata)
            )
        for topic, k in contents.order:  # file order, so the copy reads back identically
            if topic in new_ids:
                tm = contents.topics[topic]
                w.add_message(
                    new_ids[topic],
                    int(tm.block_times[k][0]),
                    tm.blocks[k][0].tobytes(),
                    tm.publish_time[k],
                    tm.sequence[k],
                )
        w.finish()
    os.replace(tmp, dst)
    return dst
