"""`simulate(...)`: build the tube world, start the snake in the entrance canal, step the gait.

One call = one run: the world is rebuilt (new pybullet DIRECT client), so the same configs
give a bit-identical run. The callback gets one `Sample` per control tick, from the first tick
of the gait (``t = 0``) after the start procedure: the snake is laid straight along the canal's
centreline, the servo targets ramp to the gait's ``t = 0`` shape, then are held still.

Physics choices (validated in ../shared/FACTS.md and by tests/test_sim_physics.py):
gravity is off because the planar base carries the weight, and the floor's Coulomb friction
(``TubeConfig.floor_friction``) is applied as an explicit force ``-mu m g v/|v|`` on every
segment (regularised below 5 mm/s so a still segment is not pushed), computed from the
velocities at the start of each control tick and held over the tick's physics steps, which
Bullet runs as substeps of one call (`engine_parameters`); link damping is 0 (it
made pybullet drift); the snake's lateral friction is 1.0 so the wall's coefficient is the
product Bullet uses.
"""

from __future__ import annotations

import contextlib
import ctypes
import math
import os
import sys
import tempfile
import time as _time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from proprioslam.robot import RobotModel
from sim.gait import GaitConfig, commanded_angles
from sim.sdf import load_tube
from sim.snake import SnakeHandles, segment_mass, snake_urdf
from sim.stride_matching import StrideMatcher
from sim.tube import Tube, TubeConfig, generate_tube

__all__ = [
    "Sample",
    "SimConfig",
    "SimResult",
    "anchor_slip",
    "engine_parameters",
    "import_pybullet",
    "joint_bias",
    "servo_force",
    "simulate",
    "simulate_tube",
]

_G = 9.81
_V_REG = 0.005  # m/s: below this the floor friction force is proportional to speed
_END_CHECK_RADIUS = 2.0  # m: the head's projection on the centreline is computed within this


@dataclass(frozen=True)
class SimConfig:
    """Physics, control, stopping and sensor settings of one run.

    The control rate (the sample rate of the callback and of the servo target updates) is
    48 Hz: the mask front passes a joint every 1/8 s at the default speed, so each joint's
    rise and fall is sampled ~6 times per joint unit; the reference-point detector's ~20-sample
    variance window then spans ~0.4 s (the authors' code used ~20 samples); and 48 divides
    480 and 960, so a tick is a whole number of physics steps.
    """

    # Validated together by tests/test_sim_physics.py: dt 1/480 with 20 iterations keeps the
    # frictionless drift at ~0.1-0.2 cm/cycle; dt 1/240 drifted 0.8 cm/cycle in a straight tube.
    dt: float = 1.0 / 480.0  # physics time step (s)
    solver_iterations: int = 20
    control_rate_hz: float = 48.0
    max_time: float = 1200.0  # gait time limit (s)
    stall_cycles: int = 3  # stop when the middle segment gained < stall_progress in this many
    stall_progress: float = 0.05  # m
    ramp_time: float = 3.0  # start: targets ramp to the gait's t = 0 shape (s)
    hold_time: float = 2.0  # start: then held (s)
    servo_gain: float = 24.0  # 1/s: servo's desired velocity = gain * error + target velocity
    servo_max_velocity: float = 4.0  # rad/s
    snake_friction: float = 1.0  # Bullet multiplies it with the wall's
    joint_noise_std_deg: float = 0.0  # sensor model: Gaussian noise on measured angles
    joint_bias_deg: float = 0.0  # constant offset on every measured angle
    joint_bias_std_deg: float = 0.0  # per-joint offsets, drawn once per run: N(0, std), seeded
    joint_quantisation_deg: float = 0.0  # encoder step; 0 = exact
    seed: int = 0  # sensor noise seed

    def __post_init__(self) -> None:
        steps = self.steps_per_tick
        if steps < 1 or abs(steps * self.dt * self.control_rate_hz - 1.0) > 1e-9:
            raise ValueError(
                f"control period 1/{self.control_rate_hz} s must be a whole number of "
                f"physics steps of {self.dt} s"
            )
        if self.solver_iterations < 1 or self.stall_cycles < 1 or self.max_time <= 0:
            raise ValueError("solver_iterations, stall_cycles and max_time must be positive")
        for name in ("joint_noise_std_deg", "joint_bias_std_deg", "joint_quantisation_deg"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"sensor {name} must be >= 0, got {value!r}")

    @property
    def steps_per_tick(self) -> int:
        return int(round(1.0 / (self.dt * self.control_rate_hz)))

    def to_dict(self) -> dict:
        """The `sim` metadata record (package versions added by `sim_metadata`)."""
        return asdict(self)


@dataclass
class Sample:
    """One control tick: what the robot senses plus ground truth (segment_poses)."""

    t: float  # gait time (s), 0 at the first tick
    measured: np.ndarray  # (n-1,) joint angles through the sensor model (rad)
    commanded: np.ndarray  # (n-1,) servo targets (rad)
    mask: np.ndarray  # (n-1,) f_mask values
    segment_poses: np.ndarray  # (n, 3) world centre pose of every segment, head first


@dataclass
class SimResult:
    """How a run ended and what it achieved."""

    reason: str  # "reached_end" | "time_limit" | "stall" | "interrupted"
    sim_time_s: float  # gait time simulated (start procedure excluded)
    n_samples: int
    progress_m: float  # head's distance gained along the tube
    wall_time_s: float
    cycles: int  # completed gait cycles
    start_time_s: float = 0.0  # simulated start procedure (s)
    physics_steps: int = 0
    cycle_progress_m: list[float] = field(default_factory=list)  # middle segment, per cycle
    # the mask's sigma2 in each completed cycle, and the apex offset the stride-matching
    # controller measured at its end (None: not measured; both empty with the paper's mask)
    cycle_sigma2: list[float] = field(default_factory=list)
    cycle_apex_offset_m: list[float | None] = field(default_factory=list)

    def to_dict(self) -> dict:
        return asdict(self)


@contextlib.contextmanager
def _quiet_stdout() -> Iterator[None]:
    """Silence C-level stdout (pybullet's build banner and SDF loader warnings)."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "wb") as devnull:
            os.dup2(devnull.fileno(), 1)
        yield
    finally:
        with contextlib.suppress(OSError, AttributeError, ValueError):
            libc = ctypes.CDLL(None)  # flush C's stdout buffer into /dev/null, not later
            libc.fflush(ctypes.c_void_p.in_dll(libc, "stdout"))
        os.dup2(saved, 1)
        os.close(saved)


def import_pybullet():
    """Import pybullet without its banner on stdout (a CLI's stdout stays clean)."""
    with _quiet_stdout():
        import pybullet

    return pybullet


def sim_metadata(sim: SimConfig, n_joints: int | None = None) -> dict:
    """The `sim` record: settings plus the versions that produced the physics.

    With ``n_joints`` and a per-joint bias, the drawn offsets are recorded too
    (``joint_bias_per_joint_deg``, joint 0 first): ground truth for sensor-model studies.
    """
    import importlib.metadata as md

    versions = {}
    for pkg in ("pybullet", "numpy", "scipy"):
        with contextlib.suppress(md.PackageNotFoundError):
            versions[pkg] = md.version(pkg)
    record = {**sim.to_dict(), "versions": versions, "python": sys.version.split()[0]}
    # How the physics was stepped (session 3: one stepSimulation of numSubSteps per control
    # tick, floor friction held over the tick; logs without this key stepped every dt).
    record["stepping"] = "per_tick_substeps"
    if n_joints is not None and sim.joint_bias_std_deg > 0:
        bias = np.degrees(joint_bias(sim, n_joints))
        record["joint_bias_per_joint_deg"] = [round(float(b), 9) for b in bias]
    return record


def engine_parameters(sim: SimConfig) -> dict:
    """`setPhysicsEngineParameter` settings: one `stepSimulation` call per control tick.

    Python calls per physics step cost as much as a fifth of the run, so Bullet does the
    ``steps_per_tick`` physics steps of one tick itself: it divides the tick by the count
    (exactly ``sim.dt``, checked in `SimConfig`) and holds the servo targets and the applied
    forces over all substeps (tests/test_sim_stepping.py measures both).
    """
    k = sim.steps_per_tick
    return {
        "fixedTimeStep": sim.dt * k,
        "numSubSteps": k,
        "numSolverIterations": sim.solver_iterations,
        "deterministicOverlappingPairs": 1,
    }


def servo_force(sim: SimConfig, max_torque: float) -> float:
    """The ``force`` to give `setJointMotorControl2` for a servo torque cap of ``max_torque``.

    pybullet caps a servo's impulse per substep at ``force`` times its fixed time step, which
    is the whole tick here (`engine_parameters`); scaling by substep / tick, written this way,
    makes the cap bit for bit ``max_torque * dt``, as with one call per physics step.
    """
    return max_torque * sim.dt / (sim.dt * sim.steps_per_tick)


class _World:
    """A built world: pybullet client, tube, snake; freed by `close`."""

    def __init__(
        self, tube: Tube, robot: RobotModel, sim: SimConfig, workdir: Path, tail_s: float = 0.3
    ) -> None:
        self.p = p = import_pybullet()
        self.tube, self.robot, self.sim = tube, robot, sim
        self.client = c = p.connect(p.DIRECT)
        p.resetSimulation(physicsClientId=c)
        self.k_step = sim.steps_per_tick
        p.setPhysicsEngineParameter(**engine_parameters(sim), physicsClientId=c)
        p.setGravity(0, 0, 0, physicsClientId=c)
        snake_path = workdir / "snake.urdf"
        snake_path.write_text(snake_urdf(robot))
        with _quiet_stdout():
            self.tube_body = load_tube(p, tube, workdir, c)
        p.changeDynamics(
            self.tube_body,
            -1,
            lateralFriction=tube.config.wall_friction,
            restitution=0.0,
            physicsClientId=c,
        )
        # Lay the snake along the centreline (straight in the canal), tail end at tail_s.
        self.q_start = self._lay_along_centreline(tail_s)
        m = robot.middle
        base = self._segment_chords[m]
        self.snake = h = SnakeHandles.load(p, c, robot, snake_path, tuple(base))
        for j, qq in zip(h.joints, (h.sign * self.q_start).tolist(), strict=True):
            p.resetJointState(h.body, j, qq, physicsClientId=c)
        for link in h.segments:
            p.changeDynamics(
                h.body,
                link,
                lateralFriction=sim.snake_friction,
                restitution=0.0,
                linearDamping=0.0,
                angularDamping=0.0,
                physicsClientId=c,
            )
        p.changeDynamics(h.body, -1, linearDamping=0.0, angularDamping=0.0, physicsClientId=c)
        self.floor_force = tube.config.floor_friction * segment_mass(robot) * _G
        self.steps = 0
        self._read_links()

    def _lay_along_centreline(self, tail_s: float) -> np.ndarray:
        """Joint angles that put every joint on the centreline; segment chords kept for the base."""
        tube, robot = self.tube, self.robot
        n, seg = robot.n_segments, robot.segment_length
        # Joint positions: back edge of the tail at tail_s, then one segment length apart.
        s_edges = tail_s + seg * np.arange(n + 1)[::-1]  # edge k: front of segment k (k = 0..n)
        edges = np.stack([np.interp(s_edges, tube.s, tube.centreline[:, k]) for k in (0, 1)], -1)
        front, back = edges[:-1], edges[1:]
        heading = np.arctan2(front[:, 1] - back[:, 1], front[:, 0] - back[:, 0])
        centre = 0.5 * (front + back)
        self._segment_chords = np.concatenate([centre, heading[:, None]], axis=-1)
        q = heading[:-1] - heading[1:]
        return (q + np.pi) % (2 * np.pi) - np.pi

    def close(self) -> None:
        self.p.disconnect(physicsClientId=self.client)

    def set_targets(self, q_now: np.ndarray, q_next: np.ndarray, period: float) -> None:
        """Position servos towards ``q_next`` (robot convention) with its finite-difference rate.

        One call per joint: only `setJointMotorControl2` takes the servo's ``maxVelocity``
        (a limit on the motor's desired speed; the joint itself stays free to move faster, which
        the wall contacts need: clamping joint speed lets segments sink into the walls).
        """
        p, h, sim, c = self.p, self.snake, self.sim, self.client
        pos = h.sign * q_next
        vel = h.sign * (q_next - q_now) / period
        kp = sim.servo_gain * sim.dt
        torque = servo_force(sim, self.robot.max_torque)
        for j, qt, vt in zip(h.joints, pos.tolist(), vel.tolist(), strict=True):
            p.setJointMotorControl2(
                h.body,
                j,
                p.POSITION_CONTROL,
                targetPosition=qt,
                targetVelocity=vt,
                force=torque,
                positionGain=kp,
                velocityGain=1.0,
                maxVelocity=sim.servo_max_velocity,
                physicsClientId=c,
            )

    def _read_links(self) -> None:
        """Every segment's world pose, centre of mass and planar velocity, in one call."""
        states = self.p.getLinkStates(  # forward kinematics: else poses lag one step
            self.snake.body,
            self.snake.segments,
            computeLinkVelocity=1,
            computeForwardKinematics=1,
            physicsClientId=self.client,
        )
        # Per segment: COM position (3), orientation (4), linear velocity (3).
        flat = np.array([(*st[0], *st[1], *st[6]) for st in states])
        self._com = flat[:, 0:3]
        theta = 2.0 * np.arctan2(flat[:, 5], flat[:, 6])
        self._poses = np.column_stack(
            [flat[:, 0], flat[:, 1], (theta + np.pi) % (2 * np.pi) - np.pi]
        )
        self._vel = flat[:, 7:9]

    def floor_forces(self) -> np.ndarray:
        """Floor Coulomb friction on every segment, ``-mu m g v/|v|`` (regularised), (n, 2) N."""
        speed = np.maximum(np.hypot(self._vel[:, 0], self._vel[:, 1]), _V_REG)
        return -(self.floor_force / speed)[:, None] * self._vel

    def step_tick(self) -> None:
        """Advance one control tick (``steps_per_tick`` physics steps in one call).

        The floor friction is computed from the velocities at the tick's start and held over
        the tick (by default 0.001 m g per segment; its regularised law changes over ~0.5 s at
        low speed, far longer than a 1/48 s tick).
        """
        p, c, h = self.p, self.client, self.snake
        if self.floor_force > 0.0:
            forces = self.floor_forces()
            for link, (fx, fy), com in zip(
                h.segments, forces.tolist(), self._com.tolist(), strict=True
            ):
                p.applyExternalForce(
                    h.body, link, (fx, fy, 0.0), com, p.WORLD_FRAME, physicsClientId=c
                )
        p.stepSimulation(physicsClientId=c)
        self.steps += self.k_step
        self._read_links()

    def joint_angles(self) -> np.ndarray:
        """True joint angles in the robot convention (q[j], joint 0 at the head)."""
        states = self.p.getJointStates(
            self.snake.body, self.snake.joints, physicsClientId=self.client
        )
        return self.snake.sign * np.array([s[0] for s in states])

    def segment_poses(self) -> np.ndarray:
        """World (x, y, theta) of every segment centre, head first (read after each tick)."""
        return self._poses.copy()


def joint_bias(sim: SimConfig, n_joints: int) -> np.ndarray:
    """The sensor's bias of every joint (rad): the constant ``joint_bias_deg`` plus, per joint,
    a fixed offset drawn from N(0, ``joint_bias_std_deg``), as a real encoder's calibration
    error. Drawn from its own stream of ``sim.seed``, so adding it leaves the noise unchanged."""
    bias = np.full(n_joints, math.radians(sim.joint_bias_deg))
    if sim.joint_bias_std_deg > 0:
        rng = np.random.default_rng([sim.seed, 1])
        bias = bias + rng.normal(0.0, math.radians(sim.joint_bias_std_deg), size=n_joints)
    return bias


class _Sensor:
    """Measured joint angles: exact by default; noise, bias and quantisation in degrees."""

    def __init__(self, sim: SimConfig, n_joints: int | None = None) -> None:
        self.sim = sim
        self.rng = np.random.default_rng(sim.seed)
        self.std = math.radians(sim.joint_noise_std_deg)
        self.step = math.radians(sim.joint_quantisation_deg)
        self.bias: np.ndarray | None = None if n_joints is None else joint_bias(sim, n_joints)

    def __call__(self, q: np.ndarray) -> np.ndarray:
        if self.bias is None:  # one draw per sensor, for the joints it first sees
            self.bias = joint_bias(self.sim, q.shape[-1])
        elif self.bias.shape[-1] != q.shape[-1]:
            raise ValueError(f"sensor has {self.bias.shape[-1]} joints, got {q.shape[-1]}")
        out = q + self.bias
        if self.std > 0:
            out = out + self.rng.normal(0.0, self.std, size=q.shape)
        if self.step > 0:
            out = np.round(out / self.step) * self.step
        return out


def simulate(
    tube: TubeConfig,
    robot: RobotModel,
    gait: GaitConfig,
    sim: SimConfig,
    on_sample: Callable[[Sample], None],
    on_start: Callable[[Tube], None] | None = None,
    stop: Callable[[], bool] | None = None,
) -> SimResult:
    """Run the snake through the tube until the head reaches the end, a limit, or a stall."""
    wall0 = _time.perf_counter()
    return simulate_tube(
        generate_tube(tube), robot, gait, sim, on_sample, on_start, stop, wall0=wall0
    )


def simulate_tube(
    tube: Tube,
    robot: RobotModel,
    gait: GaitConfig,
    sim: SimConfig,
    on_sample: Callable[[Sample], None],
    on_start: Callable[[Tube], None] | None = None,
    stop: Callable[[], bool] | None = None,
    *,
    tail_s: float = 0.3,
    wall0: float | None = None,
) -> SimResult:
    """`simulate` for a given `Tube` (e.g. `sim.tube.arc_tube` in physics tests); the snake's
    tail starts ``tail_s`` metres along the centreline."""
    wall0 = _time.perf_counter() if wall0 is None else wall0
    with tempfile.TemporaryDirectory(prefix="proprioslam-sim-") as tmp:
        world = _World(tube, robot, sim, Path(tmp), tail_s=tail_s)
        try:
            return _run(world, gait, on_sample, on_start, stop, wall0)
        finally:
            world.close()


def _run(world: _World, gait: GaitConfig, on_sample, on_start, stop, wall0: float) -> SimResult:
    robot, sim, tube = world.robot, world.sim, world.tube
    n = robot.n_segments
    period = 1.0 / sim.control_rate_hz
    sensor = _Sensor(sim, n - 1)

    # Start procedure: ramp from straight to the gait's t = 0 shape (smoothstep), then hold.
    shape0, _ = commanded_angles(gait, n, 0.0)
    n_ramp = int(round(sim.ramp_time / period))
    n_hold = int(round(sim.hold_time / period))
    q_start = world.q_start
    prev = q_start
    for k in range(n_ramp + n_hold):
        u = min(1.0, (k + 1) / max(n_ramp, 1))
        w = u * u * (3.0 - 2.0 * u)
        target = (1.0 - w) * q_start + w * shape0
        world.set_targets(prev, target, period)
        world.step_tick()
        prev = target
    start_time = (n_ramp + n_hold) * period
    if on_start is not None:
        on_start(tube)

    cycle_time = gait.cycle_time(n)
    mid = robot.middle
    poses = world.segment_poses()
    head_s0 = float(tube.progress(poses[0, :2])[0])
    cycle_start_s = float(tube.progress(poses[mid, :2])[0])
    cycle_progress: list[float] = []
    matcher = None
    if gait.stride_matching is not None:
        matcher = StrideMatcher(robot, gait.sigma2, gait.stride_matching)
    end_xy = tube.centreline[-1]
    n_samples = 0
    reason = "time_limit"
    k = 0
    while True:
        t = k * period
        commanded, mask = commanded_angles(gait, n, t)
        q = world.joint_angles()
        sample = Sample(t, sensor(q), commanded, mask, poses)
        on_sample(sample)
        if matcher is not None:
            matcher.add(t, sample.measured, mask)
        n_samples += 1
        # The end check projects the head only near the tube's end: it moves centimetres per
        # tick inside the tube, so it cannot pass the end while farther than this from it.
        if math.dist(poses[0, :2], end_xy) < _END_CHECK_RADIUS:
            head_s = float(tube.progress(poses[0, :2])[0])
            if head_s >= tube.arc_length:
                reason = "reached_end"
                break
        cycle = int(math.floor((t + 1e-9) / cycle_time))
        if cycle > len(cycle_progress):  # a cycle just completed
            s_mid = float(tube.progress(poses[mid, :2])[0])
            cycle_progress.append(s_mid - cycle_start_s)
            cycle_start_s = s_mid
            if matcher is not None:  # the band is empty at the reset: a seamless change
                gait = replace(gait, sigma2=matcher.cycle_done())
            recent = cycle_progress[-sim.stall_cycles :]
            if len(recent) == sim.stall_cycles and sum(recent) < sim.stall_progress:
                reason = "stall"
                break
        if t + period > sim.max_time + 1e-9:
            reason = "time_limit"
            break
        if stop is not None and stop():
            reason = "interrupted"
            break
        target_next, _ = commanded_angles(gait, n, t + period)
        world.set_targets(commanded, target_next, period)
        world.step_tick()
        poses = world.segment_poses()
        k += 1
    head_s = float(tube.progress(poses[0, :2])[0])
    return SimResult(
        reason=reason,
        sim_time_s=k * period,
        n_samples=n_samples,
        progress_m=head_s - head_s0,
        wall_time_s=_time.perf_counter() - wall0,
        cycles=len(cycle_progress),
        start_time_s=start_time,
        physics_steps=world.steps,
        cycle_progress_m=cycle_progress,
        cycle_sigma2=[] if matcher is None else matcher.sigma2_history,
        cycle_apex_offset_m=[] if matcher is None else matcher.offset_history,
    )


def anchor_slip(
    t: np.ndarray,
    mask: np.ndarray,
    segment_poses: np.ndarray,
    *,
    min_duration: float = 1.0,
    settle: float = 0.25,
) -> np.ndarray:
    """Ground-truth creep of anchored segments: one world displacement (m) per anchored spell.

    A segment is anchored while every joint next to it has mask 1 (its posture is held). Each
    spell of at least ``min_duration`` s gives the distance its centre moved from ``settle`` s
    after the spell began to the spell's end; a spell spans about one gait cycle, so this is
    the paper's anchor slip per cycle. ``t`` (N,), ``mask`` (N, n-1), ``segment_poses`` (N, n, 3).
    """
    t = np.asarray(t, dtype=float)
    held = np.asarray(mask) >= 1.0 - 1e-12
    n = segment_poses.shape[1]
    out: list[float] = []
    for i in range(n):
        joints = [j for j in (i - 1, i) if 0 <= j < n - 1]
        still = np.all(held[:, joints], axis=1)
        edges = np.flatnonzero(np.diff(np.concatenate([[0], still.astype(int), [0]])))
        for a, b in zip(edges[::2], edges[1::2], strict=True):  # spell = samples a..b-1
            if t[b - 1] - t[a] < min_duration:
                continue
            a2 = int(np.searchsorted(t, t[a] + settle))
            out.append(
                float(np.linalg.norm(segment_poses[b - 1, i, :2] - segment_poses[a2, i, :2]))
            )
    return np.array(out)
