"""Experiment: the snake in maximal coordinates (issue 3's speed goal, direction 2).

    .venv/bin/python bench/sim_maximal.py [--ticks 480]

Why: `bench/sim_speed.py --breakdown` measures ~10.8 us per servo row per physics step in the
reduced-coordinate (Featherstone) snake, because each row spans the whole 42-dof chain. With
the links as separate rigid bodies joined by constraints, a servo row would touch two bodies
only. This script measures what pybullet 3.2.7 offers for that, on the production snake URDF
(`sim.snake.snake_urdf`) and on two free boxes, and writes bench/results/sim_maximal.json:

- ``urdf``: the snake loaded with ``useMaximalCoordinates`` False / True (planar base as in
  production, and without it): the joints and links the client API sees, whether a position
  servo can be set (also the multi-dof call) and a joint angle, link pose or link AABB read,
  and the CPU per physics step of the bare snake (no servo rows, nothing touching; production
  `engine_parameters`).
- ``rigid_constraints``: the user constraints `createConstraint` makes between two
  maximal-coordinate boxes (segment size, 0.1 kg each, gravity 0), and for each one made:
  box B spun at 1 rad/s about z for 0.5 s (does the constraint hold the pivot and the relative
  yaw?), and `changeConstraint` to a 0.5 rad child-frame yaw with a 1.5 N m cap for 1 s (does
  it drive the relative yaw: a servo?).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import re
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from proprioslam.atomic import atomic_write_text  # noqa: E402
from proprioslam.robot import RobotModel  # noqa: E402
from sim.snake import snake_urdf  # noqa: E402
from sim.world import SimConfig, engine_parameters, import_pybullet  # noqa: E402

OUT = Path(__file__).resolve().parent / "results" / "sim_maximal.json"
ROBOT = RobotModel()


def _without_planar_base(urdf: str) -> str:
    """The snake URDF rooted at the middle segment, without the world / slide / turn links."""
    out = re.sub(r'  <link name="(world|base_x|base_y)">.*?</link>\n', "", urdf, flags=re.S)
    return re.sub(r'  <joint name="(slide_x|slide_y|turn_z)".*?</joint>\n', "", out, flags=re.S)


def _try(fn, *args, **kwargs) -> str:
    """What a pybullet call gives: its result (shortened) or its error message."""
    try:
        out = fn(*args, **kwargs)
    except Exception as exc:  # pybullet raises pybullet.error, a plain Exception subclass
        return f"error: {exc}"
    return "ok, returned None" if out is None else repr(out)[:160]


def urdf_section(ticks: int) -> dict:
    """The snake URDF in both coordinate kinds: API access and bare-step CPU."""
    p = import_pybullet()
    sim = SimConfig()
    flags = (
        p.URDF_USE_SELF_COLLISION
        | p.URDF_USE_SELF_COLLISION_EXCLUDE_PARENT
        | p.URDF_USE_INERTIA_FROM_FILE
    )
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        texts = {
            "planar_base": snake_urdf(ROBOT),
            "no_planar_base": _without_planar_base(snake_urdf(ROBOT)),
        }
        for base, text in texts.items():
            path = Path(tmp) / f"{base}.urdf"
            path.write_text(text)
            for maximal in (False, True):
                c = p.connect(p.DIRECT)
                try:
                    p.setPhysicsEngineParameter(**engine_parameters(sim), physicsClientId=c)
                    p.setGravity(0, 0, 0, physicsClientId=c)
                    body = p.loadURDF(
                        str(path),
                        [0, 0, 0],
                        useFixedBase=base == "planar_base",
                        flags=flags,
                        useMaximalCoordinates=maximal,
                        physicsClientId=c,
                    )
                    n_joints = p.getNumJoints(body, physicsClientId=c)
                    j = min(5, max(n_joints - 1, 0))
                    row = {
                        "num_joints_seen_by_client": n_joints,
                        "num_bodies": p.getNumBodies(physicsClientId=c),
                        "getJointState": _try(p.getJointState, body, j, physicsClientId=c),
                        "getLinkState": _try(p.getLinkState, body, j, physicsClientId=c),
                        "setJointMotorControl2_position": _try(
                            p.setJointMotorControl2,
                            body,
                            j,
                            p.POSITION_CONTROL,
                            targetPosition=0.3,
                            force=1.5,
                            physicsClientId=c,
                        ),
                        "setJointMotorControlMultiDof_position": _try(
                            p.setJointMotorControlMultiDof,
                            body,
                            j,
                            p.POSITION_CONTROL,
                            targetPosition=[0.3],
                            force=[1.5],
                            physicsClientId=c,
                        ),
                        "getJointStateMultiDof": _try(
                            p.getJointStateMultiDof, body, j, physicsClientId=c
                        ),
                        "getLinkStates": _try(p.getLinkStates, body, [j], physicsClientId=c),
                        "getAABB_link": _try(p.getAABB, body, j, physicsClientId=c),
                    }
                    if n_joints:  # bare snake: no motor rows (production disables them too)
                        p.setJointMotorControlArray(
                            body,
                            list(range(n_joints)),
                            p.VELOCITY_CONTROL,
                            forces=[0.0] * n_joints,
                            physicsClientId=c,
                        )
                    cpu0 = time.process_time()
                    for _ in range(ticks):
                        p.stepSimulation(physicsClientId=c)
                    cpu = time.process_time() - cpu0
                    row["bare_step_cpu_us_per_physics_step"] = (
                        1e6 * cpu / (ticks * sim.steps_per_tick)
                    )
                finally:
                    p.disconnect(physicsClientId=c)
                key = f"{base},maximal={maximal}"
                rows[key] = row
                print(key, row, flush=True)
    return rows


def _yaw(p, body: int, c: int) -> float:
    return p.getEulerFromQuaternion(p.getBasePositionAndOrientation(body, physicsClientId=c)[1])[2]


def _two_boxes(p, c: int) -> tuple[int, int]:
    half = [0.5 * ROBOT.segment_length, 0.5 * ROBOT.segment_width, 0.5 * ROBOT.segment_height]
    shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c)
    boxes = []
    for x in (0.0, ROBOT.segment_length):
        b = p.createMultiBody(
            0.1, shape, basePosition=[x, 0, 0], useMaximalCoordinates=True, physicsClientId=c
        )
        p.changeDynamics(
            b,
            -1,
            linearDamping=0.0,
            angularDamping=0.0,
            activationState=p.ACTIVATION_STATE_DISABLE_SLEEPING,
            physicsClientId=c,
        )
        boxes.append(b)
    p.setCollisionFilterPair(boxes[0], boxes[1], -1, -1, 0, physicsClientId=c)
    return boxes[0], boxes[1]


def _pivot_gap(p, a: int, b: int, c: int) -> float:
    """Distance between box A's front-edge centre and box B's back-edge centre (m)."""
    half = 0.5 * ROBOT.segment_length
    pts = []
    for body, sign in ((a, 1.0), (b, -1.0)):
        pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=c)
        th = p.getEulerFromQuaternion(orn)[2]
        pts.append((pos[0] + sign * half * math.cos(th), pos[1] + sign * half * math.sin(th)))
    return math.dist(*pts)


def rigid_constraint_section() -> dict:
    """Which user constraints join two maximal-coordinate boxes, and what they hold or drive."""
    p = import_pybullet()
    half = 0.5 * ROBOT.segment_length
    rows = {}
    names = [
        "JOINT_REVOLUTE",
        "JOINT_PRISMATIC",
        "JOINT_PLANAR",
        "JOINT_SPHERICAL",
        "JOINT_FIXED",
        "JOINT_POINT2POINT",
        "JOINT_GEAR",
    ]
    for name in names:
        row: dict = {}
        for test in ("spin", "target"):
            c = p.connect(p.DIRECT)
            try:
                p.setPhysicsEngineParameter(
                    fixedTimeStep=1.0 / 480.0,
                    numSubSteps=1,
                    numSolverIterations=20,
                    physicsClientId=c,
                )
                p.setGravity(0, 0, 0, physicsClientId=c)
                a, b = _two_boxes(p, c)
                try:
                    cid = p.createConstraint(
                        a,
                        -1,
                        b,
                        -1,
                        getattr(p, name),
                        [0, 0, 1],
                        [half, 0, 0],
                        [-half, 0, 0],
                        physicsClientId=c,
                    )
                except Exception as exc:
                    row["created"] = f"error: {exc}"
                    break
                row["created"] = "ok"
                if test == "spin":
                    p.resetBaseVelocity(b, [0, 0, 0], [0, 0, 1.0], physicsClientId=c)
                    for _ in range(240):
                        p.stepSimulation(physicsClientId=c)
                    row["spin_relative_yaw_rad"] = _yaw(p, b, c) - _yaw(p, a, c)
                    row["spin_pivot_gap_m"] = _pivot_gap(p, a, b, c)
                else:
                    row["changeConstraint"] = _try(
                        p.changeConstraint,
                        cid,
                        jointChildFrameOrientation=p.getQuaternionFromEuler([0, 0, 0.5]),
                        maxForce=1.5,
                        physicsClientId=c,
                    )
                    for _ in range(480):
                        p.stepSimulation(physicsClientId=c)
                    row["target_0.5rad_relative_yaw_rad"] = abs(_yaw(p, b, c) - _yaw(p, a, c))
                    row["target_pivot_gap_m"] = _pivot_gap(p, a, b, c)
            finally:
                p.disconnect(physicsClientId=c)
        rows[name] = row
        print(name, row, flush=True)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=480, help="control ticks per bare-step timing")
    args = ap.parse_args()
    doc = {
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "urdf": urdf_section(args.ticks),
        "rigid_constraints": rigid_constraint_section(),
        "machine": {
            "platform": platform.platform(),
            "cpu_count": os.cpu_count(),
            "load_average_at_end": os.getloadavg(),
            "note": "CPU time of this process (time.process_time)",
        },
        "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    atomic_write_text(OUT, json.dumps(doc, indent=1))


if __name__ == "__main__":
    main()
