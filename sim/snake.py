"""The pybullet snake, built from `proprioslam.robot.RobotModel` (the one robot definition).

Structure (what worked in ../shared/FACTS.md): a fixed world link, then prismatic x, prismatic
y and a continuous z joint (1 g dummy links) carrying the middle segment ``n // 2``; from it one
chain runs to the head and one to the tail. Rooting at the middle keeps integration error
symmetric; the planar base keeps motion planar (no chimney climbing) without a floor contact,
so the floor's friction is applied as an explicit force (see `sim.world`).

Joint frames follow URDF: each segment's link frame sits at the joint that attaches it to its
parent, and its box (and centre of mass) is half a segment further away. A head-side segment
``j`` is the child of ``j + 1``, rotated by ``+q[j]``; a tail-side segment ``j + 1`` is the child
of ``j``, rotated by ``-q[j]``. `JOINT_SIGN` records that flip once.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from proprioslam.robot import RobotModel

__all__ = ["SnakeHandles", "snake_urdf", "segment_mass"]

SEGMENT_DENSITY = 0.1 / (0.15 * 0.05 * 0.05)  # kg/m^3: 0.1 kg for the default segment


def segment_mass(robot: RobotModel) -> float:
    """Mass of one segment (uniform density, 0.1 kg for the default 0.15x0.05x0.05 m box)."""
    return SEGMENT_DENSITY * robot.segment_length * robot.segment_width * robot.segment_height


def _box_link(name: str, robot: RobotModel, x_offset: float) -> str:
    m = segment_mass(robot)
    lx, ly, lz = robot.segment_length, robot.segment_width, robot.segment_height
    ixx = m * (ly**2 + lz**2) / 12
    iyy = m * (lx**2 + lz**2) / 12
    izz = m * (lx**2 + ly**2) / 12
    origin = f'<origin xyz="{x_offset:.9g} 0 0"/>'
    return f"""  <link name="{name}">
    <inertial>{origin}<mass value="{m:.9g}"/>
      <inertia ixx="{ixx:.9g}" ixy="0" ixz="0" iyy="{iyy:.9g}" iyz="0" izz="{izz:.9g}"/>
    </inertial>
    <collision>{origin}<geometry><box size="{lx:.9g} {ly:.9g} {lz:.9g}"/></geometry>
    </collision>
  </link>
"""


def _dummy_link(name: str) -> str:
    return f"""  <link name="{name}">
    <inertial><mass value="0.001"/>
      <inertia ixx="1e-7" ixy="0" ixz="0" iyy="1e-7" iyz="0" izz="1e-7"/></inertial>
  </link>
"""


def _joint(name: str, kind: str, parent: str, child: str, xyz: tuple, axis: str, limit: str = ""):
    return f"""  <joint name="{name}" type="{kind}">
    <parent link="{parent}"/><child link="{child}"/>
    <origin xyz="{xyz[0]:.9g} {xyz[1]:.9g} {xyz[2]:.9g}"/><axis xyz="{axis}"/>{limit}
  </joint>
"""


def snake_urdf(robot: RobotModel) -> str:
    """URDF text of the snake; segment ``i`` is link ``seg{i}``, joint ``j`` is ``joint{j}``."""
    n, m, length = robot.n_segments, robot.middle, robot.segment_length
    lim = robot.joint_limit_rad
    limit = (
        f'\n    <limit lower="{-lim:.9g}" upper="{lim:.9g}" effort="{robot.max_torque:.9g}" '
        f'velocity="100"/>'
    )
    parts = ['<?xml version="1.0"?>\n<robot name="snake">\n']
    parts.append(_dummy_link("world"))
    parts.append(_dummy_link("base_x"))
    parts.append(_dummy_link("base_y"))
    big = '\n    <limit lower="-1000" upper="1000" effort="0" velocity="1000"/>'
    parts.append(_joint("slide_x", "prismatic", "world", "base_x", (0, 0, 0), "1 0 0", big))
    parts.append(_joint("slide_y", "prismatic", "base_x", "base_y", (0, 0, 0), "0 1 0", big))
    parts.append(_box_link(f"seg{m}", robot, 0.0))
    parts.append(_joint("turn_z", "continuous", "base_y", f"seg{m}", (0, 0, 0), "0 0 1"))
    # Head chain: seg j is the child of seg j+1, jointed at seg j+1's front edge.
    for j in range(m - 1, -1, -1):
        parts.append(_box_link(f"seg{j}", robot, 0.5 * length))
        at = 0.5 * length if j + 1 == m else length
        parts.append(
            _joint(f"joint{j}", "revolute", f"seg{j + 1}", f"seg{j}", (at, 0, 0), "0 0 1", limit)
        )
    # Tail chain: seg j+1 is the child of seg j, jointed at seg j's back edge.
    for j in range(m, n - 1):
        parts.append(_box_link(f"seg{j + 1}", robot, -0.5 * length))
        at = -0.5 * length if j == m else -length
        parts.append(
            _joint(f"joint{j}", "revolute", f"seg{j}", f"seg{j + 1}", (at, 0, 0), "0 0 1", limit)
        )
    parts.append("</robot>\n")
    return "".join(parts)


def joint_sign(robot: RobotModel) -> np.ndarray:
    """Per joint: pybullet joint angle = sign * q[j] (head side +1, tail side -1)."""
    return np.where(np.arange(robot.n_joints) < robot.middle, 1.0, -1.0)


@dataclass
class SnakeHandles:
    """pybullet indices of a loaded snake, resolved by name (URDF order is not relied on)."""

    body: int
    joints: list[int]  # pybullet joint index of q[j], j = 0..n-2
    segments: list[int]  # pybullet link index of segment i, i = 0..n-1 (head first)
    base_joints: list[int]  # slide_x, slide_y, turn_z
    sign: np.ndarray  # (n-1,) pybullet angle = sign * q

    @classmethod
    def load(cls, p, client: int, robot: RobotModel, urdf_path: Path, base_pose) -> SnakeHandles:
        """Load the URDF at ``urdf_path`` with the middle segment at ``base_pose`` (x, y, th)."""
        flags = (
            p.URDF_USE_SELF_COLLISION
            | p.URDF_USE_SELF_COLLISION_EXCLUDE_PARENT
            | p.URDF_USE_INERTIA_FROM_FILE
        )
        body = p.loadURDF(
            str(urdf_path), [0, 0, 0], useFixedBase=True, flags=flags, physicsClientId=client
        )
        by_joint: dict[str, int] = {}
        by_link: dict[str, int] = {}
        for i in range(p.getNumJoints(body, physicsClientId=client)):
            info = p.getJointInfo(body, i, physicsClientId=client)
            by_joint[info[1].decode()] = i
            by_link[info[12].decode()] = i
        handles = cls(
            body=body,
            joints=[by_joint[f"joint{j}"] for j in range(robot.n_joints)],
            segments=[by_link[f"seg{i}"] for i in range(robot.n_segments)],
            base_joints=[by_joint["slide_x"], by_joint["slide_y"], by_joint["turn_z"]],
            sign=joint_sign(robot),
        )
        for k, value in zip(handles.base_joints, base_pose, strict=True):
            p.resetJointState(body, k, float(value), physicsClientId=client)
        # Base joints are passive: disable pybullet's default velocity motors on them.
        p.setJointMotorControlArray(
            body,
            handles.base_joints,
            p.VELOCITY_CONTROL,
            forces=[0.0, 0.0, 0.0],
            physicsClientId=client,
        )
        return handles
