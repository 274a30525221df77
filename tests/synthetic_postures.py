"""Synthetic tubes and snake postures built geometrically, with exactly known answers.

A tube is a centreline with a chosen curvature profile and walls at +-W/2 along its normal.
A stable sinusoid pose is a sinusoid of amplitude A laid along the centreline (lateral offset
A sin(2 pi (u - u_head) / wavelength + phase) along the normal), walked by rigid segments of
the robot's length from the head tip backwards; the joint angles follow from the segment
headings. With A = W/2 - w/2 the apexes touch the walls, as in a calibrated stable pose.
Used by the contour / match tests and by bench/match.py.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from proprioslam.robot import RobotModel, wrap_angle

DS = 1e-3  # dense spacing of the centreline and body curves [m]


@dataclass
class Tube:
    """A dense centreline with headings and normals, arc-length parametrised."""

    s: np.ndarray  # (M,) arc length
    xy: np.ndarray  # (M, 2)
    heading: np.ndarray  # (M,)
    width: float

    def at(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Centreline points and left normals at arc lengths ``u``."""
        u = np.asarray(u, dtype=float)
        x = np.interp(u, self.s, self.xy[:, 0])
        y = np.interp(u, self.s, self.xy[:, 1])
        th = np.interp(u, self.s, self.heading)
        return np.stack([x, y], -1), np.stack([-np.sin(th), np.cos(th)], -1)

    def walls(self) -> tuple[np.ndarray, np.ndarray]:
        """Left and right wall polylines (world)."""
        c, nrm = self.at(self.s)
        return c + 0.5 * self.width * nrm, c - 0.5 * self.width * nrm


def make_tube(length: float, curvature, width: float = 0.42) -> Tube:
    """Integrate a curvature profile ``curvature(s) -> 1/m`` into a centreline from the origin."""
    s = np.arange(0.0, length + DS, DS)
    k = np.broadcast_to(np.asarray(curvature(s), dtype=float), s.shape)
    th = np.concatenate([[0.0], np.cumsum(0.5 * (k[1:] + k[:-1]) * DS)])
    dx = np.cos(th) * DS
    dy = np.sin(th) * DS
    xy = np.stack(
        [
            np.concatenate([[0.0], np.cumsum(0.5 * (dx[1:] + dx[:-1]))]),
            np.concatenate([[0.0], np.cumsum(0.5 * (dy[1:] + dy[:-1]))]),
        ],
        -1,
    )
    return Tube(s=s, xy=xy, heading=th, width=width)


def s_bend(length: float = 14.0, kappa: float = 0.35, period: float = 9.0, width: float = 0.42):
    """A tube whose curvature varies smoothly: kappa * sin(2 pi s / period)."""
    return make_tube(length, lambda s: kappa * np.sin(2.0 * np.pi * s / period), width)


def straight(length: float = 14.0, width: float = 0.42) -> Tube:
    return make_tube(length, lambda s: np.zeros_like(s), width)


@dataclass
class Posture:
    q: np.ndarray  # (n-1,) joint angles
    pose: np.ndarray  # world pose of the middle segment (the robot pose)
    points: np.ndarray  # (n+1, 2) segment end points, head tip first (world)


def snake_in_tube(
    tube: Tube,
    robot: RobotModel,
    u_head: float,
    amplitude: float | None = None,
    wavelength: float = 0.9,
    phase: float = 0.0,
) -> Posture:
    """The stable sinusoid pose whose head tip lies at arc length ``u_head`` of the tube."""
    if amplitude is None:
        amplitude = 0.5 * tube.width - 0.5 * robot.segment_width
    L = robot.segment_length
    u = np.arange(u_head, max(tube.s[0], u_head - 1.5 * robot.n_segments * L), -DS)
    c, nrm = tube.at(u)
    lateral = amplitude * np.sin(2.0 * np.pi * (u - u_head) / wavelength + phase)
    body = c + lateral[:, None] * nrm
    pts = [body[0]]
    k = 0
    for _ in range(robot.n_segments):
        d = np.hypot(*(body[k:] - pts[-1]).T)
        if not np.any(d >= L):
            raise ValueError("tube too short behind the head")
        j = k + int(np.argmax(d >= L))  # first dense point at least L away
        a, b = body[j - 1], body[j]
        # Solve |a + t (b - a) - p| = L for t in [0, 1].
        e, f = b - a, a - pts[-1]
        qa, qb, qc = e @ e, 2.0 * e @ f, f @ f - L * L
        t = (-qb + np.sqrt(qb * qb - 4.0 * qa * qc)) / (2.0 * qa)
        pts.append(a + t * e)
        k = j
    pts = np.asarray(pts)
    seg = pts[:-1] - pts[1:]  # segment i points from its back end to its front end
    th = np.arctan2(seg[:, 1], seg[:, 0])
    q = wrap_angle(th[:-1] - th[1:])
    m = robot.middle
    centre = 0.5 * (pts[m] + pts[m + 1])
    return Posture(q=np.asarray(q), pose=np.array([centre[0], centre[1], th[m]]), points=pts)
