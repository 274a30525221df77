"""The snake robot's geometry and planar kinematics: one definition, read from log metadata.

Conventions (used everywhere in the project):

* ``n`` segments, index 0 at the head; ``n - 1`` joints, joint ``j`` joins segment ``j``
  (head side) to segment ``j + 1`` (tail side) and sits at the back edge of segment ``j``.
* Joint angle ``q[j]`` is the heading of segment ``j`` minus the heading of segment ``j + 1``
  (counter-clockwise positive, viewed from above).
* The body frame is the robot pose of DESIGN.md: the centre of the middle segment ``n // 2``,
  x axis along that segment towards the head.
* A pose is ``(x, y, theta)``.

Everything is vectorised over leading axes, so a whole log of joint angles (shape
``(N, n - 1)``) goes through in one call.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

__all__ = ["RobotModel", "compose", "invert", "relative", "wrap_angle"]


@dataclass(frozen=True)
class RobotModel:
    """Geometry of the planar snake: what the estimator may know of the robot's body."""

    n_segments: int = 40
    segment_length: float = 0.15
    segment_width: float = 0.05
    segment_height: float = 0.05
    joint_limit_rad: float = math.radians(100.0)
    max_torque: float = 1.5

    def __post_init__(self) -> None:
        if self.n_segments < 3:
            raise ValueError(f"robot needs at least 3 segments, got {self.n_segments}")
        for name in ("segment_length", "segment_width", "segment_height", "joint_limit_rad"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"robot {name} must be a positive number, got {value!r}")

    @property
    def n_joints(self) -> int:
        return self.n_segments - 1

    @property
    def middle(self) -> int:
        """Index of the segment whose pose is the robot pose (DESIGN.md: ``n // 2``)."""
        return self.n_segments // 2

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> RobotModel:
        """Build from a metadata record; unknown keys are an error so typos do not pass."""
        known = set(cls.__dataclass_fields__)
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"unknown robot fields: {sorted(unknown)}")
        return cls(**{k: type(getattr(cls, k))(v) for k, v in data.items()})

    # ------------------------------------------------------------------ kinematics
    def segment_headings(self, q: np.ndarray) -> np.ndarray:
        """Heading of every segment in the body frame; shape ``(..., n)``."""
        q = np.asarray(q, dtype=float)
        m = self.middle
        head = np.zeros(q.shape[:-1] + (self.n_segments,))
        # Towards the head: theta[j] = theta[j + 1] + q[j] for j < m.
        if m > 0:
            head[..., :m] = np.cumsum(q[..., :m][..., ::-1], axis=-1)[..., ::-1]
        # Towards the tail: theta[j + 1] = theta[j] - q[j] for j >= m.
        if m < self.n_segments - 1:
            head[..., m + 1 :] = -np.cumsum(q[..., m:], axis=-1)
        return head

    def segment_poses(self, q: np.ndarray) -> np.ndarray:
        """Centre pose of every segment in the body frame; shape ``(..., n, 3)``."""
        x, y, th, _, _ = self._chain(q)
        return np.stack([x, y, th], axis=-1)

    def _chain(self, q: np.ndarray) -> tuple[np.ndarray, ...]:
        """Segment centres ``x, y``, headings ``th`` and half-segment vectors ``hx, hy``
        (centre to front edge), each ``(..., n)``.

        Why separate coordinates: the sums along the chain then run over the last, contiguous
        axis; on a log of 15k samples this is ~4x faster than cumulative sums over the
        segment axis of ``(..., n, 2)`` arrays, with the same additions in the same order.
        """
        q = np.asarray(q, dtype=float)
        th = self.segment_headings(q)
        half = 0.5 * self.segment_length
        hx, hy = np.cos(th) * half, np.sin(th) * half
        m = self.middle
        x, y = np.zeros(th.shape), np.zeros(th.shape)
        for c, d in ((x, hx), (y, hy)):
            # Head side: c[j] = c[j + 1] + d[j + 1] + d[j].
            if m > 0:
                steps = d[..., :m] + d[..., 1 : m + 1]
                c[..., :m] = np.cumsum(steps[..., ::-1], axis=-1)[..., ::-1]
            # Tail side: c[j + 1] = c[j] - d[j] - d[j + 1].
            if m < self.n_segments - 1:
                steps = -(d[..., m:-1] + d[..., m + 1 :])
                c[..., m + 1 :] = np.cumsum(steps, axis=-1)
        return x, y, th, hx, hy

    def joint_positions(self, q: np.ndarray) -> np.ndarray:
        """Position of every joint in the body frame; shape ``(..., n - 1, 2)``."""
        x, y, _, hx, hy = self._chain(q)  # a joint is at the back edge of segment j
        return np.stack([x[..., :-1] - hx[..., :-1], y[..., :-1] - hy[..., :-1]], axis=-1)

    def segment_corners(self, q: np.ndarray) -> np.ndarray:
        """The four footprint corners of every segment, body frame; shape ``(..., n, 4, 2)``.

        Corner order: front-left, back-left, back-right, front-right (counter-clockwise).
        """
        poses = self.segment_poses(q)
        return footprint_corners(poses, self.segment_length, self.segment_width)


def footprint_corners(poses: np.ndarray, length: float, width: float) -> np.ndarray:
    """Rectangle corners for poses ``(..., 3)``; shape ``(..., 4, 2)``, counter-clockwise.

    Each corner's x and y are written straight into the output (no broadcast temporaries
    and no final stack): ~1.5x faster on a log's worth of poses, the same arithmetic.
    """
    poses = np.asarray(poses, dtype=float)
    lx = np.array([0.5, -0.5, -0.5, 0.5]) * length
    ly = np.array([0.5, 0.5, -0.5, -0.5]) * width
    px, py = poses[..., 0], poses[..., 1]
    c, s = np.cos(poses[..., 2]), np.sin(poses[..., 2])
    out = np.empty(poses.shape[:-1] + (4, 2))
    for k in range(4):
        out[..., k, 0] = px + c * lx[k] - s * ly[k]
        out[..., k, 1] = py + s * lx[k] + c * ly[k]
    return out


# ---------------------------------------------------------------------- SE(2) helpers
def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pose composition ``a ⊕ b`` (b expressed in a's frame), vectorised over ``(..., 3)``."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = a[..., 0] + c * b[..., 0] - s * b[..., 1]
    y = a[..., 1] + s * b[..., 0] + c * b[..., 1]
    return np.stack([x, y, wrap_angle(a[..., 2] + b[..., 2])], axis=-1)


def invert(a: np.ndarray) -> np.ndarray:
    """Inverse pose ``a^-1``, vectorised over ``(..., 3)``."""
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = -c * a[..., 0] - s * a[..., 1]
    y = s * a[..., 0] - c * a[..., 1]
    return np.stack([x, y, wrap_angle(-a[..., 2])], axis=-1)


def relative(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The pose of ``b`` in ``a``'s frame: ``a^-1 ⊕ b``."""
    return compose(invert(a), b)


def transform_points(pose: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Map points ``(..., 2)`` from the frame ``pose`` to its parent frame."""
    pose = np.asarray(pose, dtype=float)
    pts = np.asarray(pts, dtype=float)
    c, s = math.cos(float(pose[2])), math.sin(float(pose[2]))
    rot = np.array([[c, -s], [s, c]])
    return pts @ rot.T + pose[:2]
