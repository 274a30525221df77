"""Experiment: the servos computed outside Bullet's solver (issue 3's speed goal, direction 1).

    .venv/bin/python bench/sim_servo_outside_solver.py [--alpha 0.3] [--beta 0.3]

Why: `bench/sim_speed.py --breakdown` measures that the 39 position servos, one solver row each,
cost more than half of every physics step. Here each servo is instead a torque computed in
Python before every physics step (so one `stepSimulation` per dt, not per tick) and applied with
TORQUE_CONTROL, Bullet's motors disabled: a per-joint velocity loop with the production servo's
desired velocity ``clip(target rate + servo_gain * error, +-servo_max_velocity)``, the same
torque cap, and a PI law on the velocity error scaled by the joint's free-space effective
inertia (``1 / (M^-1)_jj`` from `calculateMassMatrix`, once per tick):
``e = (v_des - qdot) / (dt (M^-1)_jj)``, ``I += alpha * e``, ``tau = clip(I + beta * e, +-cap)``.
Floor friction is the production law (computed per tick, held), re-applied before each step.

It runs the checks the default servo passes (frictionless straight and R = 3 m arc drift per
cycle, 3 cycles; straight W 0.42 at wall friction 0.9: progress per cycle and anchor slip) and
the 5 m speed run, next to the same runs with the production servo, and writes
bench/results/sim_servo_outside_solver.json. This is not a simulator option: it patches
`sim.world._World` inside this process only.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import sim.world as world  # noqa: E402
from proprioslam.atomic import atomic_write_text  # noqa: E402
from proprioslam.robot import RobotModel  # noqa: E402
from sim.gait import GaitConfig  # noqa: E402
from sim.tube import TubeConfig, arc_tube, generate_tube  # noqa: E402

OUT = Path(__file__).resolve().parent / "results" / "sim_servo_outside_solver.json"
ROBOT, GAIT = RobotModel(), GaitConfig()
CYCLE = GAIT.cycle_time(ROBOT.n_segments)


def patch_explicit_servo(alpha: float, beta: float) -> None:
    """Replace the solver-row servos of `sim.world._World` with the explicit PI servo."""
    base_init = world._World.__init__

    def init(self, *args, **kwargs) -> None:
        base_init(self, *args, **kwargs)
        p, c, h = self.p, self.client, self.snake
        p.setPhysicsEngineParameter(fixedTimeStep=self.sim.dt, numSubSteps=1, physicsClientId=c)
        zeros = [0.0] * len(h.joints)
        p.setJointMotorControlArray(
            h.body, h.joints, p.VELOCITY_CONTROL, forces=zeros, physicsClientId=c
        )
        self._integral = np.zeros(len(h.joints))
        self._all_joints = list(range(p.getNumJoints(h.body, physicsClientId=c)))
        self._target = (np.zeros(len(h.joints)), np.zeros(len(h.joints)))

    def set_targets(self, q_now: np.ndarray, q_next: np.ndarray, period: float) -> None:
        sign = self.snake.sign
        self._target = (sign * q_next, sign * (q_next - q_now) / period)

    def step_tick(self) -> None:
        p, c, h, sim = self.p, self.client, self.snake, self.sim
        q_all = [s[0] for s in p.getJointStates(h.body, self._all_joints, physicsClientId=c)]
        m_inv = np.linalg.inv(np.array(p.calculateMassMatrix(h.body, q_all, physicsClientId=c)))
        scale = 1.0 / (sim.dt * np.diag(m_inv)[np.array(h.joints)])
        forces = self.floor_forces().tolist() if self.floor_force > 0.0 else None
        com = self._com.tolist()
        cap, (q_t, v_t) = self.robot.max_torque, self._target
        for _ in range(self.k_step):
            states = p.getJointStates(h.body, h.joints, physicsClientId=c)
            q = np.array([s[0] for s in states])
            qd = np.array([s[1] for s in states])
            v_des = np.clip(
                v_t + sim.servo_gain * (q_t - q), -sim.servo_max_velocity, sim.servo_max_velocity
            )
            e = (v_des - qd) * scale
            self._integral = np.clip(self._integral + alpha * e, -cap, cap)
            tau = np.clip(self._integral + beta * e, -cap, cap)
            p.setJointMotorControlArray(
                h.body, h.joints, p.TORQUE_CONTROL, forces=tau.tolist(), physicsClientId=c
            )
            if forces is not None:
                for link, (fx, fy), xyz in zip(h.segments, forces, com, strict=True):
                    p.applyExternalForce(
                        h.body, link, (fx, fy, 0.0), xyz, p.WORLD_FRAME, physicsClientId=c
                    )
            p.stepSimulation(physicsClientId=c)
        self.steps += self.k_step
        self._read_links()

    world._World.__init__ = init
    world._World.set_targets = set_targets
    world._World.step_tick = step_tick


def checks() -> dict:
    """The physics rows and the speed run, CPU-timed."""
    out: dict = {}
    sim3 = world.SimConfig(max_time=3 * CYCLE)
    centred = 0.5 * (12.0 - ROBOT.n_segments * ROBOT.segment_length)
    for name, radius, mu, floor, tail in [
        ("frictionless_straight_W0.42", math.inf, 0.0, 0.0, centred),
        ("frictionless_arc_R3_W0.42", 3.0, 0.0, 0.0, centred),
        ("straight_W0.42_friction_0.9", math.inf, 0.9, 0.001, centred - 1.0),
    ]:
        tube = arc_tube(12.0, radius, 0.42, TubeConfig(wall_friction=mu, floor_friction=floor))
        samples: list = []
        cpu0 = time.process_time()
        r = world.simulate_tube(tube, ROBOT, GAIT, sim3, samples.append, tail_s=tail)
        cpu = time.process_time() - cpu0
        t = np.array([s.t for s in samples])
        mask = np.array([s.mask for s in samples])
        poses = np.array([s.segment_poses for s in samples])
        measured = np.array([s.measured for s in samples])
        commanded = np.array([s.commanded for s in samples])
        slip = world.anchor_slip(t, mask, poses)
        out[name] = {
            "reason": r.reason,
            "progress_per_cycle_m": r.cycle_progress_m,
            "anchor_slip_median_m": float(np.median(slip)) if slip.size else None,
            "anchor_slip_p90_m": float(np.percentile(slip, 90)) if slip.size else None,
            "tracking_rms_deg": math.degrees(math.sqrt(np.mean((measured - commanded) ** 2))),
            "real_time_factor_cpu": (r.sim_time_s + r.start_time_s) / cpu,
        }
        print(name, {k: v for k, v in out[name].items() if k != "reason"}, flush=True)
    tube5 = generate_tube(TubeConfig(seed=0, length=5.0))
    cpu0 = time.process_time()
    r = world.simulate_tube(tube5, ROBOT, GAIT, world.SimConfig(max_time=30.0), lambda _s: None)
    cpu = time.process_time() - cpu0
    out["speed_5m_tube_30s"] = {
        "real_time_factor_cpu": (r.sim_time_s + r.start_time_s) / cpu,
        "progress_per_cycle_m": r.cycle_progress_m,
    }
    print("speed", out["speed_5m_tube_30s"], flush=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--alpha", type=float, default=0.3, help="integral gain (per step)")
    ap.add_argument("--beta", type=float, default=0.3, help="proportional gain")
    ap.add_argument("--skip-default", action="store_true", help="only the explicit servo")
    args = ap.parse_args()
    prior = json.loads(OUT.read_text()) if OUT.exists() else {}
    doc = {**prior, "command": " ".join([Path(sys.executable).name, *sys.argv])}
    if not args.skip_default:
        doc["solver_servo_default"] = checks()
    patch_explicit_servo(args.alpha, args.beta)
    doc[f"explicit_servo_alpha={args.alpha:g}_beta={args.beta:g}"] = checks()
    doc["machine"] = {"cpu_count": os.cpu_count(), "load_average_at_end": os.getloadavg()}
    doc["finished_utc"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    atomic_write_text(OUT, json.dumps(doc, indent=1))


if __name__ == "__main__":
    main()
