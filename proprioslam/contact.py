"""Contact detection from joint angles only (paper VI-A): no tactile sensors, no ground truth.

The idea of the grasping work the paper cites: a joint whose servo cannot reach its commanded
angle is being resisted by the environment. In a tube the concertina posture is wider than the
tube, so the walls flatten the bends: at a wall contact the joint bends *less* than commanded,
in the commanded direction (the resisted side of the curve), and the wall touches the *outer*
side of that bend. Measured on a pybullet run (4 m tube, 1967 samples): anchored bending
joints whose outer side touches a wall (< 1 cm) fall short by 25-35 deg (quartiles), all the
others by -0.5 to 0 deg, so a 5 deg threshold separates them cleanly.

Over-bent joints (pushed further than commanded) are not wall contacts of that bend, and
joints that are moving are not evidence at all: only anchored joints (the motion model's
active reference points, mask at 1 and locally still) are used, as the paper requires ("so
long as we properly anchor during contact detection").

A contact point is placed on the outer side of the bend at the joint: the joint position plus
half a segment width along the outward bisector of the two adjacent segments. Like the
self-occupancy footprints, each point is stored in the frame of the nearest graph node, so
re-placing it after optimisation is a rigid transform.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from proprioslam.robot import RobotModel, relative
from proprioslam.self_occupancy import (
    nearest_node,
    observation_samples,
    transform_corners,
)

__all__ = [
    "ContactConfig",
    "Contacts",
    "contact_points_body",
    "detect_contacts",
    "place_contacts",
    "resisted_joints",
]


@dataclass(frozen=True)
class ContactConfig:
    """Thresholds of the contact rule (angles in radians)."""

    interval_s: float = 0.5  # test the joints this often (periodic, like self-occupancy)
    error_threshold_rad: float = math.radians(5.0)  # resisted if commanded bend exceeds the
    #                                                 measured bend by more than this
    min_command_rad: float = math.radians(10.0)  # only joints commanded to bend this much
    apex_only: bool = False  # keep only the most bent joint of each same-direction bend
    #   (for robots whose whole wave is squeezed; in the pybullet snake only the touching
    #   joints fall short, often not the most bent one, and apex_only cut recall to ~0.1)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.interval_s) and self.interval_s > 0):
            raise ValueError(f"contact interval_s must be > 0, got {self.interval_s!r}")
        if self.error_threshold_rad < 0 or self.min_command_rad < 0:
            raise ValueError("contact thresholds must be >= 0")


@dataclass
class Contacts:
    """Detected wall contacts, each in the frame of its graph node."""

    node: np.ndarray  # (C,) int: index into the graph nodes (rows of node_poses)
    points: np.ndarray  # (C, 2) contact points in the node's frame
    joint: np.ndarray  # (C,) int: the joint whose bend was resisted
    t: np.ndarray  # (C,) detection times [s]
    sample: np.ndarray  # (C,) int: sample index of each detection

    def __len__(self) -> int:
        return int(self.node.shape[0])


def _apex(measured: np.ndarray, candidate: np.ndarray) -> np.ndarray:
    """Keep, in each run of consecutive same-sign measured bends, only its most bent joint.

    The wall touches the apex of a flattened bend; the other joints of that bend are also
    short of their command (the whole wave is squeezed) but sit a few cm off the wall.
    """
    sign = np.sign(measured)
    keep = np.zeros_like(candidate)
    for row in range(measured.shape[0]):
        s = sign[row]
        start = 0
        n = s.size
        while start < n:
            end = start + 1
            while end < n and s[end] == s[start]:
                end += 1
            if s[start] != 0:
                j = start + int(np.argmax(np.abs(measured[row, start:end])))
                # an end joint has no neighbour on one side: whether it is the apex of a bend
                # that continues past the body's end cannot be told, so it is not used
                if 0 < j < n - 1:
                    keep[row, j] = candidate[row, j]
            start = end
    return keep


def resisted_joints(
    measured: np.ndarray,
    commanded: np.ndarray,
    active: np.ndarray,
    cfg: ContactConfig | None = None,
) -> np.ndarray:
    """(..., n-1) bool: anchored joints whose commanded bend the environment resists."""
    cfg = cfg or ContactConfig()
    measured = np.asarray(measured, dtype=float)
    commanded = np.asarray(commanded, dtype=float)
    direction = np.sign(commanded)
    shortfall = direction * (commanded - measured)  # > 0: bent less than commanded
    resisted = (
        np.asarray(active, dtype=bool)
        & (np.abs(commanded) >= cfg.min_command_rad)
        & (shortfall > cfg.error_threshold_rad)
        & (np.sign(measured) == direction)  # still bent the commanded way: the outer side
    )  # of the bend is well defined
    if cfg.apex_only:
        flat = resisted.reshape(-1, resisted.shape[-1])
        resisted = _apex(measured.reshape(flat.shape), flat).reshape(resisted.shape)
    return resisted


def contact_points_body(robot: RobotModel, measured: np.ndarray) -> np.ndarray:
    """Outer-side point of every joint's bend in the body frame; shape ``(..., n-1, 2)``.

    For a bend to the left (q > 0) the outer side is the right side of the body, and vice
    versa; the point sits half a segment width out along the bisector of the two segments.
    """
    measured = np.asarray(measured, dtype=float)
    joints = robot.joint_positions(measured)
    th = robot.segment_headings(measured)
    bis = th[..., :-1] - 0.5 * measured  # heading halfway between segments j and j+1
    side = np.where(measured >= 0, -1.0, 1.0)  # -1: right side (outer for a left bend)
    normal = np.stack([-np.sin(bis), np.cos(bis)], axis=-1) * side[..., None]
    return joints + 0.5 * robot.segment_width * normal


def detect_contacts(
    t: np.ndarray,
    measured: np.ndarray,
    commanded: np.ndarray,
    active: np.ndarray,
    raw_poses: np.ndarray,
    node_samples: np.ndarray,
    robot: RobotModel,
    cfg: ContactConfig | None = None,
) -> Contacts:
    """Detect wall contacts every ``cfg.interval_s`` and store them in nearest-node frames."""
    cfg = cfg or ContactConfig()
    t = np.asarray(t, dtype=float)
    measured = np.asarray(measured, dtype=float)
    commanded = np.asarray(commanded, dtype=float)
    active = np.asarray(active, dtype=bool)
    raw_poses = np.asarray(raw_poses, dtype=float)
    node_samples = np.asarray(node_samples, dtype=int)
    n = t.shape[0]
    shape = (n, robot.n_joints)
    for name, arr in (("measured", measured), ("commanded", commanded), ("active", active)):
        if arr.shape != shape:
            raise ValueError(f"{name} must be {shape}, got {arr.shape}")
    if raw_poses.shape != (n, 3):
        raise ValueError(f"raw_poses must be ({n}, 3), got {raw_poses.shape}")
    if node_samples.size == 0:
        raise ValueError("no graph nodes: cannot anchor contacts to any stable pose")
    samples = observation_samples(t, cfg.interval_s)
    hit = resisted_joints(measured[samples], commanded[samples], active[samples], cfg)
    obs, joint = np.nonzero(hit)
    if obs.size == 0:
        empty = np.zeros(0, dtype=int)
        return Contacts(empty, np.zeros((0, 2)), empty.copy(), np.zeros(0), empty.copy())
    smp = samples[obs]
    body = contact_points_body(robot, measured[smp])[np.arange(obs.size), joint]  # (C, 2)
    node = nearest_node(t, node_samples, smp)
    rel = relative(raw_poses[node_samples[node]], raw_poses[smp])
    points = transform_corners(rel, body[:, None, :])[:, 0, :]
    return Contacts(node=node, points=points, joint=joint, t=t[smp], sample=smp)


def place_contacts(contacts: Contacts, node_poses: np.ndarray) -> np.ndarray:
    """World positions ``(C, 2)`` of the contacts, given the node poses ``(K, 3)``."""
    node_poses = np.asarray(node_poses, dtype=float)
    if node_poses.ndim != 2 or node_poses.shape[1] != 3:
        raise ValueError(f"node_poses must be (K, 3), got {node_poses.shape}")
    if len(contacts) == 0:
        return np.zeros((0, 2))
    if contacts.node.max() >= node_poses.shape[0]:
        raise ValueError(
            f"contacts refer to node {contacts.node.max()} but only "
            f"{node_poses.shape[0]} node poses were given"
        )
    return transform_corners(node_poses[contacts.node], contacts.points[:, None, :])[:, 0, :]
