"""Experiment: one small body per segment (the nearest thing to maximal coordinates that
pybullet 3.2.7's API can drive), for issue 3's speed goal.

    .venv/bin/python bench/sim_segment_bodies.py speed [--max-time 10]
    .venv/bin/python bench/sim_segment_bodies.py step
    .venv/bin/python bench/sim_segment_bodies.py physics

Why: the reduced-coordinate snake pays ~10.8 us per servo row per physics step because each
row spans the 42-dof chain (`sim_speed.py --breakdown`). `bench/sim_maximal.py` measures that
``loadURDF(useMaximalCoordinates=True)`` exposes no joints to the client (no servo, no joint
angle, no link pose) and that rigid-body user constraints drive nothing. What the API does
allow: each segment its own planar multibody (fixed world link, prismatic x, prismatic y,
continuous z: 3 dofs, so motion stays planar as in production), neighbours joined by a
multibody point-to-point constraint at their shared edge, and each servo a multibody gear
constraint between the two turn dofs (one solver row touching 3 + 3 dofs). Its impulse cap is
``maxForce`` times the physics step, not the tick (measured, `calibrate`: unlike a joint motor,
see `sim.world.servo_force`), so ``maxForce`` is the servo torque itself.

The gear row is not used as Bullet means it: `btMultiBodyGearConstraint` reads the second
link's position from the *first* body (measured here: with ratio -1 its position term is
constant), so its position target only sets a constant velocity bias
``v = GEAR_GAIN * relativePositionTarget`` (GEAR_GAIN measured here, `calibrate`). The servo
is then a velocity row whose desired relative velocity is set once per control tick:
``clip(target rate + k * (target - q), +-max_velocity)`` with ``k = (1 - exp(-g T)) / T``, the
per-tick gain that removes the same fraction of an error per tick as production's continuous
gain ``g = servo_gain``. Production's motor recomputes the error every physics step.

Sections (results merged into bench/results/sim_segment_bodies.json):

- ``speed``: CPU per physics step (time.process_time; Bullet's stepping and the rest) for the
  bare bodies, with the pivots, with pivots and servos in free space, and in the 5 m tube of
  `sim_speed.py` (seed 0), next to the production snake in the same process.
- ``step``: one servo's step response (+0.5 rad then back), the other joints held at 0, in
  free space: production vs segment bodies (angle, peak rate, max velocity cap).
- ``physics``: tests/test_sim_physics.py's checks with the segment bodies: frictionless
  straight and R = 3 m arc drift per cycle (3 cycles), straight W 0.42 at friction 0.9
  (progress per cycle, anchor slip), 2 cycles.

This is not a simulator option: it swaps `sim.world._World` inside this process only.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import sim.world as world  # noqa: E402
from proprioslam.atomic import atomic_write_text  # noqa: E402
from proprioslam.robot import RobotModel  # noqa: E402
from sim.gait import GaitConfig  # noqa: E402
from sim.sdf import load_tube  # noqa: E402
from sim.snake import segment_mass  # noqa: E402
from sim.tube import TubeConfig, arc_tube, generate_tube  # noqa: E402

OUT = Path(__file__).resolve().parent / "results" / "sim_segment_bodies.json"
ROBOT, GAIT = RobotModel(), GaitConfig()
CYCLE = GAIT.cycle_time(ROBOT.n_segments)
GEAR_GAIN = 0.2  # (rad/s) / target / dt: Bullet's multibody erp 0.2; `calibrate` measures it
_SEG_LINK = 2  # the segment's link in its own multibody (after the x and y slides)


def segment_urdf(robot: RobotModel) -> str:
    """One segment on a planar base: world -> slide x -> slide y -> turn z -> box at the origin."""
    m = segment_mass(robot)
    lx, ly, lz = robot.segment_length, robot.segment_width, robot.segment_height
    ixx, iyy, izz = m * (ly**2 + lz**2) / 12, m * (lx**2 + lz**2) / 12, m * (lx**2 + ly**2) / 12
    dummy = (
        '<inertial><mass value="0.001"/>'
        '<inertia ixx="1e-7" ixy="0" ixz="0" iyy="1e-7" iyz="0" izz="1e-7"/></inertial>'
    )
    big = '<limit lower="-1000" upper="1000" effort="0" velocity="1000"/>'
    return f"""<?xml version="1.0"?>
<robot name="segment">
  <link name="world">{dummy}</link><link name="base_x">{dummy}</link>
  <link name="base_y">{dummy}</link>
  <link name="seg"><inertial><mass value="{m:.9g}"/>
    <inertia ixx="{ixx:.9g}" ixy="0" ixz="0" iyy="{iyy:.9g}" iyz="0" izz="{izz:.9g}"/></inertial>
    <collision><geometry><box size="{lx:.9g} {ly:.9g} {lz:.9g}"/></geometry></collision></link>
  <joint name="slide_x" type="prismatic"><parent link="world"/><child link="base_x"/>
    <axis xyz="1 0 0"/>{big}</joint>
  <joint name="slide_y" type="prismatic"><parent link="base_x"/><child link="base_y"/>
    <axis xyz="0 1 0"/>{big}</joint>
  <joint name="turn_z" type="continuous"><parent link="base_y"/><child link="seg"/>
    <axis xyz="0 0 1"/></joint>
</robot>
"""


def per_tick_gain(sim: world.SimConfig) -> float:
    """The per-tick proportional gain that removes the fraction exp(-g T) of an error per tick."""
    period = 1.0 / sim.control_rate_hz
    return (1.0 - math.exp(-sim.servo_gain * period)) / period


class SegmentBodies:
    """n planar one-segment multibodies, pivots and gear-row servos; poses and angles read back."""

    def __init__(self, p, c: int, robot: RobotModel, sim: world.SimConfig, folder: Path) -> None:
        self.p, self.c, self.robot, self.sim = p, c, robot, sim
        path = Path(folder) / "segment.urdf"
        path.write_text(segment_urdf(robot))
        n, half = robot.n_segments, 0.5 * robot.segment_length
        self.bodies = []
        for _ in range(n):
            b = p.loadURDF(
                str(path),
                [0, 0, 0],
                useFixedBase=True,
                flags=p.URDF_USE_INERTIA_FROM_FILE,
                physicsClientId=c,
            )
            p.setJointMotorControlArray(
                b, [0, 1, 2], p.VELOCITY_CONTROL, forces=[0.0] * 3, physicsClientId=c
            )
            for link in (-1, 0, 1, 2):
                p.changeDynamics(b, link, linearDamping=0.0, angularDamping=0.0, physicsClientId=c)
            p.changeDynamics(
                b,
                _SEG_LINK,
                lateralFriction=sim.snake_friction,
                restitution=0.0,
                physicsClientId=c,
            )
            self.bodies.append(b)
        self.pivots, self.servos = [], []
        for a, b in zip(self.bodies[:-1], self.bodies[1:], strict=True):
            # Joint j joins segment j's back edge to segment j+1's front edge (head first).
            p.setCollisionFilterPair(a, b, _SEG_LINK, _SEG_LINK, 0, physicsClientId=c)
            pivot = p.createConstraint(
                a,
                _SEG_LINK,
                b,
                _SEG_LINK,
                p.JOINT_POINT2POINT,
                [0, 0, 0],
                [-half, 0, 0],
                [half, 0, 0],
                physicsClientId=c,
            )
            p.changeConstraint(pivot, maxForce=1e6, physicsClientId=c)
            servo = p.createConstraint(
                a, _SEG_LINK, b, _SEG_LINK, p.JOINT_GEAR, [0, 0, 1], [0, 0, 0], [0, 0, 0],
                physicsClientId=c,
            )  # fmt: skip
            p.changeConstraint(
                servo,
                gearRatio=-1.0,
                erp=1.0,
                relativePositionTarget=0.0,
                maxForce=robot.max_torque,  # capped per physics step (calibrate)
                physicsClientId=c,
            )
            self.pivots.append(pivot)
            self.servos.append(servo)
        self.k_tick = per_tick_gain(sim)

    def place(self, poses: np.ndarray) -> None:
        """Put segment i's centre at ``poses[i]`` = (x, y, theta), at rest."""
        for b, (x, y, th) in zip(self.bodies, poses.tolist(), strict=True):
            for k, v in enumerate((x, y, th)):
                self.p.resetJointState(b, k, v, 0.0, physicsClientId=self.c)

    def headings(self) -> np.ndarray:
        return np.array(
            [self.p.getJointState(b, 2, physicsClientId=self.c)[0] for b in self.bodies]
        )

    def joint_angles(self) -> np.ndarray:
        """q[j] = heading of segment j - heading of segment j+1, wrapped to (-pi, pi]."""
        h = self.headings()
        return (h[:-1] - h[1:] + np.pi) % (2 * np.pi) - np.pi

    def set_targets(self, q_now: np.ndarray, q_next: np.ndarray, period: float) -> None:
        """Each servo row's desired rate for the coming tick (see the module docstring)."""
        sim, p, c = self.sim, self.p, self.c
        rate = (q_next - q_now) / period
        v = np.clip(
            rate + self.k_tick * (q_next - self.joint_angles()),
            -sim.servo_max_velocity,
            sim.servo_max_velocity,
        )
        for cid, target in zip(self.servos, (v * sim.dt / GEAR_GAIN).tolist(), strict=True):
            p.changeConstraint(cid, relativePositionTarget=target, physicsClientId=c)

    def link_states(self) -> list:
        return [
            self.p.getLinkState(
                b, _SEG_LINK, computeLinkVelocity=1, computeForwardKinematics=1,
                physicsClientId=self.c,
            )
            for b in self.bodies
        ]  # fmt: skip

    def pivot_gaps(self) -> np.ndarray:
        """Distance (m) between each joint's two edge points (0 for an ideal joint)."""
        states = self.link_states()
        xy = np.array([s[0][:2] for s in states])
        th = np.array([2.0 * math.atan2(s[1][2], s[1][3]) for s in states])
        half = 0.5 * self.robot.segment_length
        u = np.column_stack([np.cos(th), np.sin(th)])
        return np.linalg.norm((xy - half * u)[:-1] - (xy + half * u)[1:], axis=1)


class SegmentWorld(world._World):
    """`sim.world._World` with the snake as `SegmentBodies` (same tube, floor force, start)."""

    def __init__(self, tube, robot, sim, workdir: Path, tail_s: float = 0.3) -> None:
        self.p = p = world.import_pybullet()
        self.tube, self.robot, self.sim = tube, robot, sim
        self.client = c = p.connect(p.DIRECT)
        p.resetSimulation(physicsClientId=c)
        self.k_step = sim.steps_per_tick
        p.setPhysicsEngineParameter(**world.engine_parameters(sim), physicsClientId=c)
        p.setGravity(0, 0, 0, physicsClientId=c)
        with world._quiet_stdout():
            self.tube_body = load_tube(p, tube, workdir, c)
        p.changeDynamics(
            self.tube_body,
            -1,
            lateralFriction=tube.config.wall_friction,
            restitution=0.0,
            physicsClientId=c,
        )
        self.q_start = self._lay_along_centreline(tail_s)
        self.segs = SegmentBodies(p, c, robot, sim, workdir)
        self.segs.place(self._segment_chords)
        self.floor_force = tube.config.floor_friction * segment_mass(robot) * world._G
        self.steps = 0
        self._read_links()

    def set_targets(self, q_now: np.ndarray, q_next: np.ndarray, period: float) -> None:
        self.segs.set_targets(q_now, q_next, period)

    def _read_links(self) -> None:
        flat = np.array([(*st[0], *st[1], *st[6]) for st in self.segs.link_states()])
        self._com = flat[:, 0:3]
        theta = 2.0 * np.arctan2(flat[:, 5], flat[:, 6])
        self._poses = np.column_stack(
            [flat[:, 0], flat[:, 1], (theta + np.pi) % (2 * np.pi) - np.pi]
        )
        self._vel = flat[:, 7:9]

    def step_tick(self) -> None:
        p, c = self.p, self.client
        if self.floor_force > 0.0:
            forces = self.floor_forces()
            for b, (fx, fy), com in zip(
                self.segs.bodies, forces.tolist(), self._com.tolist(), strict=True
            ):
                p.applyExternalForce(
                    b, _SEG_LINK, (fx, fy, 0.0), com, p.WORLD_FRAME, physicsClientId=c
                )
        p.stepSimulation(physicsClientId=c)
        self.steps += self.k_step
        self._read_links()

    def joint_angles(self) -> np.ndarray:
        return self.segs.joint_angles()


def use_segment_bodies(on: bool) -> None:
    """Make `sim.world.simulate_tube` build `SegmentWorld` (True) or production (False)."""
    world._World = SegmentWorld if on else _PRODUCTION_WORLD


_PRODUCTION_WORLD = world._World


# ------------------------------------------------------------------------------ measurements
def _client(sim: world.SimConfig):
    p = world.import_pybullet()
    c = p.connect(p.DIRECT)
    p.setPhysicsEngineParameter(**world.engine_parameters(sim), physicsClientId=c)
    p.setGravity(0, 0, 0, physicsClientId=c)
    return p, c


def calibrate() -> dict:
    """GEAR_GAIN, the gear's position term and its torque cap, on three free segments.

    With ratio -1 the row's rate should follow the relative angle; measured: it is constant,
    because Bullet reads both positions from the first body (one physics step a call: its rate
    per unit target is GEAR_GAIN / dt). The cap: pivots removed, one saturated servo between
    two free segments for 3 ticks of production stepping gives each the angular speed
    ``cap * t / I``, so the measured cap is ``omega * I / t``."""
    robot = RobotModel(n_segments=3)
    three = np.column_stack([-robot.segment_length * np.arange(3), np.zeros((3, 2))])
    out: dict = {}
    sim = world.SimConfig(dt=1.0 / 480.0, control_rate_hz=480.0)
    p, c = _client(sim)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            segs = SegmentBodies(p, c, robot, sim, Path(tmp))
        segs.place(three)
        target = 0.01
        p.changeConstraint(
            segs.servos[0], relativePositionTarget=target, maxForce=1e3, physicsClientId=c
        )
        rates = []
        for _ in range(200):
            q0 = float(segs.joint_angles()[0])
            p.stepSimulation(physicsClientId=c)
            rates.append((float(segs.joint_angles()[0]) - q0) / sim.dt)
        out.update(
            target=target,
            rate_first_step_rad_s=rates[0],
            rate_after_200_steps_rad_s=rates[-1],
            angle_after_200_steps_rad=float(segs.joint_angles()[0]),
            gear_gain_measured=rates[-1] * sim.dt / target,
            gear_gain_used=GEAR_GAIN,
        )
    finally:
        p.disconnect(physicsClientId=c)
    sim = world.SimConfig()
    p, c = _client(sim)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            segs = SegmentBodies(p, c, robot, sim, Path(tmp))
        segs.place(three)
        for cid in [*segs.pivots, segs.servos[1]]:
            p.removeConstraint(cid, physicsClientId=c)
        torque, ticks = 0.002, 3
        p.changeConstraint(
            segs.servos[0], relativePositionTarget=100.0, maxForce=torque, physicsClientId=c
        )
        for _ in range(ticks):
            p.stepSimulation(physicsClientId=c)
        omega = p.getJointState(segs.bodies[0], 2, physicsClientId=c)[1]
        m, lx, ly = segment_mass(robot), robot.segment_length, robot.segment_width
        izz = m * (lx**2 + ly**2) / 12
        t = ticks * sim.steps_per_tick * sim.dt
        out.update(
            cap_requested_n_m=torque,
            cap_measured_n_m=omega * izz / t,
        )
    finally:
        p.disconnect(physicsClientId=c)
    return out


def _stepping_cost(mode: str, ticks: int) -> float:
    """CPU us per physics step of the straight segment bodies in free space, per ``mode``:
    bare (no constraints), pivots, pivots + servos (holding 0)."""
    sim = world.SimConfig()
    p, c = _client(sim)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            segs = SegmentBodies(p, c, ROBOT, sim, Path(tmp))
        n = ROBOT.n_segments
        segs.place(np.column_stack([-ROBOT.segment_length * np.arange(n), np.zeros((n, 2))]))
        if mode in ("bare", "pivots"):
            for cid in segs.servos:
                p.removeConstraint(cid, physicsClientId=c)
        if mode == "bare":
            for cid in segs.pivots:
                p.removeConstraint(cid, physicsClientId=c)
        cpu0 = time.process_time()
        for _ in range(ticks):
            p.stepSimulation(physicsClientId=c)
        return 1e6 * (time.process_time() - cpu0) / (ticks * sim.steps_per_tick)
    finally:
        p.disconnect(physicsClientId=c)


def _run_cost(tube, tail_s: float, max_time: float, segments: bool) -> dict:
    """`sim_speed.py`'s `_run_cost`: one run's CPU per physics step, stepping and the rest."""
    p = world.import_pybullet()
    step = p.stepSimulation
    inside = [0.0]

    def timed_step(*args, **kwargs):
        t0 = time.process_time()
        out = step(*args, **kwargs)
        inside[0] += time.process_time() - t0
        return out

    use_segment_bodies(segments)
    p.stepSimulation = timed_step
    try:
        cpu0 = time.process_time()
        result = world.simulate_tube(
            tube, ROBOT, GAIT, world.SimConfig(max_time=max_time), lambda _s: None, tail_s=tail_s
        )
        cpu = time.process_time() - cpu0
    finally:
        p.stepSimulation = step
        use_segment_bodies(False)
    steps = result.physics_steps
    return {
        "cpu_time_s": cpu,
        "physics_steps": steps,
        "cpu_us_per_physics_step": 1e6 * cpu / steps,
        "stepping_us_per_physics_step": 1e6 * inside[0] / steps,
        "other_us_per_physics_step": 1e6 * (cpu - inside[0]) / steps,
        "real_time_factor_cpu": (result.sim_time_s + result.start_time_s) / cpu,
        "progress_m": result.progress_m,
    }


def speed(args) -> dict:
    sim = world.SimConfig(max_time=args.max_time)
    ticks = int(round((args.max_time + sim.ramp_time + sim.hold_time) * sim.control_rate_hz))
    out: dict = {"calibration": calibrate()}
    print("calibration", out["calibration"], flush=True)
    out["segment_bodies_free_space_us_per_physics_step"] = {
        mode: _stepping_cost(mode, ticks) for mode in ("bare", "pivots", "pivots_and_servos")
    }
    print(out["segment_bodies_free_space_us_per_physics_step"], flush=True)
    wide = arc_tube(12.0, math.inf, 2.0, TubeConfig())
    tail = 0.5 * (12.0 - ROBOT.n_segments * ROBOT.segment_length)
    tube5 = generate_tube(TubeConfig(seed=args.seed, length=5.0))
    for name, tube, tail_s in (("gait_free_space", wide, tail), ("gait_5m_tube", tube5, 0.3)):
        for label, segments in (("production", False), ("segment_bodies", True)):
            row = _run_cost(tube, tail_s, args.max_time, segments)
            out[f"{name},{label}"] = row
            print(name, label, {k: round(v, 3) for k, v in row.items()}, flush=True)
    out["budget_us_per_physics_step_for_5x"] = 1e6 * sim.dt / 5.0
    return out


def _step_world(segments: bool):
    """A built world in a 2 m wide straight tube (nothing within reach), snake straight."""
    tube = arc_tube(12.0, math.inf, 2.0, TubeConfig())
    tmp = tempfile.TemporaryDirectory()
    cls = SegmentWorld if segments else _PRODUCTION_WORLD
    w = cls(tube, ROBOT, world.SimConfig(), Path(tmp.name), tail_s=3.0)
    return w, tmp


def step(args) -> dict:
    """Joint 20 (middle) commanded 0 -> +0.5 rad for 1 s, then -> -0.5 rad; others at 0."""
    j, period = ROBOT.middle, 1.0 / 48.0
    rows = {}
    for label, segments in (("production", False), ("segment_bodies", True)):
        w, tmp = _step_world(segments)
        try:
            q_cmd = np.zeros(ROBOT.n_joints)
            trace = []
            for k in range(96):
                target = np.zeros(ROBOT.n_joints)
                target[j] = 0.5 if k < 48 else -0.5
                w.set_targets(q_cmd, target, period)
                w.step_tick()
                q_cmd = target
                trace.append(float(w.joint_angles()[j]))
            q = np.array(trace)
            rows[label] = {
                "angle_per_tick_rad": [round(v, 5) for v in q.tolist()],
                "peak_rate_rad_s": float(np.max(np.abs(np.diff(np.concatenate([[0.0], q])))))
                / period,
                "angle_at_0.5s_rad": float(q[23]),
                "angle_at_1s_rad": float(q[47]),
                "angle_at_2s_rad": float(q[-1]),
                "other_joints_max_abs_rad": float(np.max(np.abs(np.delete(w.joint_angles(), j)))),
            }
            if segments:
                rows[label]["max_pivot_gap_m"] = float(w.segs.pivot_gaps().max())
        finally:
            w.close()
            tmp.cleanup()
        print(label, {k: v for k, v in rows[label].items() if "per_tick" not in k}, flush=True)
    a = np.array(rows["production"]["angle_per_tick_rad"])
    b = np.array(rows["segment_bodies"]["angle_per_tick_rad"])
    rows["max_abs_difference_rad"] = float(np.max(np.abs(a - b)))
    return rows


def physics(args) -> dict:
    """tests/test_sim_physics.py's frictionless and friction-0.9 checks, segment bodies."""
    from sim.world import anchor_slip

    use_segment_bodies(True)
    rows = {}
    try:
        length = 12.0
        tail = 0.5 * (length - ROBOT.n_segments * ROBOT.segment_length)
        cases = [
            ("frictionless_straight", math.inf, 0.0, 0.0, 3),
            ("frictionless_arc_R3", 3.0, 0.0, 0.0, 3),
            ("straight_friction_0.9", math.inf, 0.9, 0.001, 2),
        ]
        for name, radius, mu, floor, cycles in cases:
            tube = arc_tube(
                length, radius, 0.42, TubeConfig(wall_friction=mu, floor_friction=floor)
            )
            samples: list = []
            cpu0 = time.process_time()
            result = world.simulate_tube(
                tube, ROBOT, GAIT, world.SimConfig(max_time=cycles * CYCLE), samples.append,
                tail_s=tail,
            )  # fmt: skip
            t = np.array([s.t for s in samples])
            mask = np.array([s.mask for s in samples])
            poses = np.array([s.segment_poses for s in samples])
            slips = anchor_slip(t, mask, poses)
            rows[name] = {
                "progress_per_cycle_m": result.cycle_progress_m,
                "mean_progress_per_cycle_m": float(np.mean(result.cycle_progress_m)),
                "anchor_slip_median_m": float(np.median(slips)) if slips.size else None,
                "n_anchor_spells": int(slips.size),
                "cpu_time_s": time.process_time() - cpu0,
            }
            print(name, rows[name], flush=True)
    finally:
        use_segment_bodies(False)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="what", required=True)
    s = sub.add_parser("speed")
    s.add_argument("--max-time", type=float, default=10.0)
    s.add_argument("--seed", type=int, default=0)
    sub.add_parser("step")
    sub.add_parser("physics")
    args = ap.parse_args()
    data = {"speed": speed, "step": step, "physics": physics}[args.what](args)
    doc = json.loads(OUT.read_text()) if OUT.exists() else {}
    doc[args.what] = {
        **data,
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "machine": {
            "platform": platform.platform(),
            "cpu_count": os.cpu_count(),
            "load_average_at_end": os.getloadavg(),
            "note": "CPU time of this process (time.process_time)",
        },
        "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    OUT.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(OUT, json.dumps(doc, indent=1))


if __name__ == "__main__":
    main()
