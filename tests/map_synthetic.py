"""A synthetic tube with exact snake postures, for the map-product tests (known answers).

The tube follows a gently curving centreline with constant width. The snake's body is a
sinusoid about that centreline whose outer edge just reaches the walls; the wave travels along
the tube while the snake advances, so over time the body sweeps the whole tube. Joint angles
come from fitting the chain of segments to the curve (joints on the curve, one segment length
apart), so they are exactly consistent with `RobotModel` kinematics.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from proprioslam.robot import RobotModel, wrap_angle

ROBOT = RobotModel()


@dataclass
class SyntheticRun:
    t: np.ndarray  # (N,)
    measured: np.ndarray  # (N, n-1)
    poses: np.ndarray  # (N, 3) exact robot poses, world
    segment_poses: np.ndarray  # (N, n, 3) exact, world
    left: np.ndarray  # (K, 2) left wall polyline
    right: np.ndarray  # (K, 2) right wall polyline
    width: float


class Centreline:
    """psi(s) = bend * sin(s / scale): curvature below bend / scale (gentle)."""

    def __init__(self, bend: float = 0.4, scale: float = 2.5, length: float = 12.0) -> None:
        self.bend, self.scale, self.length = bend, scale, length
        self._s = np.linspace(-2.0, length + 2.0, 8001)
        psi = self.heading(self._s)
        ds = np.diff(self._s)
        xy = np.zeros((self._s.size, 2))
        mid = 0.5 * (psi[1:] + psi[:-1])
        xy[1:, 0] = np.cumsum(np.cos(mid) * ds)
        xy[1:, 1] = np.cumsum(np.sin(mid) * ds)
        xy -= np.interp(0.0, self._s, xy[:, 0]), np.interp(0.0, self._s, xy[:, 1])
        self._xy = xy

    def heading(self, s):
        return self.bend * np.sin(np.asarray(s) / self.scale)

    def point(self, s):
        s = np.asarray(s, dtype=float)
        return np.stack(
            [np.interp(s, self._s, self._xy[:, 0]), np.interp(s, self._s, self._xy[:, 1])], -1
        )

    def normal(self, s):
        psi = self.heading(s)
        return np.stack([-np.sin(psi), np.cos(psi)], -1)


def body_points(line: Centreline, s_head: float, phase: float, amp: float, lam: float, robot):
    """Edge points P_0..P_n (head front edge to tail back edge), one segment length apart."""
    length = robot.segment_length
    s = np.arange(s_head, s_head - 2.0 * length * (robot.n_segments + 1), -1e-3)
    curve = line.point(s) + (amp * np.sin(2 * np.pi * (s - phase) / lam))[:, None] * line.normal(s)
    pts = [curve[0]]
    i = 0
    for _ in range(robot.n_segments):
        d = np.linalg.norm(curve[i : i + 800] - pts[-1], axis=1)
        k = int(np.argmax(d >= length))  # first dense point one segment length away
        a, b = curve[i + k - 1], curve[i + k]
        da, db = d[k - 1], d[k]
        # refine on the chord between the two dense points (exact to ~1e-9 m)
        f = (length - da) / (db - da)
        for _ in range(3):
            p = a + f * (b - a)
            e = np.linalg.norm(p - pts[-1]) - length
            f -= e / max(np.linalg.norm(b - a), 1e-12)
        pts.append(a + f * (b - a))
        i += k
    return np.array(pts)


def posture(points: np.ndarray, robot: RobotModel):
    """Joint angles and the robot pose (middle segment centre) from edge points."""
    d = points[:-1] - points[1:]  # segment k: back edge P_{k+1} -> front edge P_k
    th = np.arctan2(d[:, 1], d[:, 0])
    q = wrap_angle(th[:-1] - th[1:])
    m = robot.middle
    centres = 0.5 * (points[:-1] + points[1:])
    seg = np.concatenate([centres, th[:, None]], axis=1)
    return q, seg[m].copy(), seg


@lru_cache(maxsize=4)
def make_run(
    n_obs: int = 120,
    width: float = 0.42,
    advance: float = 3.0,
    wave_travel: float = 9.0,
    robot: RobotModel = ROBOT,
    dt: float = 0.1,
) -> SyntheticRun:
    """The snake advances ``advance`` metres while its wave travels ``wave_travel`` metres.

    Cached: test modules share one run per argument set; do not modify the arrays.
    """
    line = Centreline(length=robot.n_segments * robot.segment_length + advance + 1.5)
    lam = 1.0
    amp = 0.5 * width - 0.5 * robot.segment_width  # the body's outer edge reaches the wall
    s0 = robot.n_segments * robot.segment_length + 0.3
    t = np.arange(n_obs) * dt
    frac = np.linspace(0.0, 1.0, n_obs)
    qs, poses, segs = [], [], []
    for f in frac:
        pts = body_points(line, s0 + advance * f, wave_travel * f, amp, lam, robot)
        q, pose, seg = posture(pts, robot)
        qs.append(q)
        poses.append(pose)
        segs.append(seg)
    s = np.linspace(-1.0, line.length + 1.0, 2000)
    c, nrm = line.point(s), line.normal(s)
    return SyntheticRun(
        t=t,
        measured=np.array(qs),
        poses=np.array(poses),
        segment_poses=np.array(segs),
        left=c + 0.5 * width * nrm,
        right=c - 0.5 * width * nrm,
        width=width,
    )
