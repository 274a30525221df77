"""Simulator speed: real-time factor and physics steps per second for a 5 m tube.

    .venv/bin/python bench/sim_speed.py [--max-time 60] [--seed 0]
    .venv/bin/python bench/sim_speed.py --breakdown [--max-time 10]   # where a step's CPU goes

Runs the default configs (the settings logs are recorded with) on a 5 m tube, first as one
process, then as two processes at once (the 2-core machine's worst case), and writes
bench/results/sim_speed.json with the machine, the load average and the command. The
real-time factor counts the simulated start procedure plus the gait time, and is given per
wall-clock second and per CPU second of the process (``time.process_time``, world building
included): on a shared machine the CPU figure is the fair one.

``--breakdown`` (one process, CPU time) splits a physics step's cost into what Bullet's
multibody solver is given: the bare 42-dof snake (motors off, nothing touching), the same
with the 39 position servos (one solver row each) in free space, and the real run with the
wall contacts; then the real run at other time steps and solver iterations (the physics those
change is `bench/sim_physics.py`'s business). Results: bench/results/sim_speed_breakdown.json.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from proprioslam.atomic import atomic_write_text  # noqa: E402
from proprioslam.robot import RobotModel  # noqa: E402
from sim.gait import GaitConfig  # noqa: E402
from sim.snake import SnakeHandles, snake_urdf  # noqa: E402
from sim.tube import TubeConfig, arc_tube, generate_tube  # noqa: E402
from sim.world import (  # noqa: E402
    SimConfig,
    engine_parameters,
    import_pybullet,
    sim_metadata,
    simulate,
    simulate_tube,
)

OUT = Path(__file__).resolve().parent / "results" / "sim_speed.json"
OUT_BREAKDOWN = OUT.with_name("sim_speed_breakdown.json")


def one_run(args: tuple[int, float]) -> dict:
    """One simulate() on a 5 m tube; returns timing figures."""
    seed, max_time = args
    n = [0]

    def count(_sample) -> None:
        n[0] += 1

    cpu0 = time.process_time()
    result = simulate(
        TubeConfig(seed=seed, length=5.0),
        RobotModel(),
        GaitConfig(),
        SimConfig(max_time=max_time),
        count,
    )
    cpu = time.process_time() - cpu0
    simulated = result.sim_time_s + result.start_time_s
    return {
        "reason": result.reason,
        "simulated_s": simulated,
        "wall_time_s": result.wall_time_s,
        "cpu_time_s": cpu,
        "real_time_factor": simulated / result.wall_time_s,
        "real_time_factor_cpu": simulated / cpu,
        "physics_steps": result.physics_steps,
        "physics_steps_per_s": result.physics_steps / result.wall_time_s,
        "physics_steps_per_cpu_s": result.physics_steps / cpu,
        "samples": n[0],
        "progress_m": result.progress_m,
    }


def _bare_snake_step_cpu(sim: SimConfig, ticks: int) -> float:
    """CPU seconds per physics step of the snake alone: motors off, nothing touching, so
    Bullet's solver has no rows (the cost floor of stepping the 42-dof multibody)."""
    p = import_pybullet()
    robot = RobotModel()
    client = p.connect(p.DIRECT)
    try:
        p.setPhysicsEngineParameter(**engine_parameters(sim), physicsClientId=client)
        p.setGravity(0, 0, 0, physicsClientId=client)
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "snake.urdf"
            path.write_text(snake_urdf(robot))
            h = SnakeHandles.load(p, client, robot, path, (0.0, 0.0, 0.0))
        zeros = [0.0] * len(h.joints)
        p.setJointMotorControlArray(
            h.body, h.joints, p.VELOCITY_CONTROL, forces=zeros, physicsClientId=client
        )
        cpu0 = time.process_time()
        for _ in range(ticks):
            p.stepSimulation(physicsClientId=client)
        return (time.process_time() - cpu0) / (ticks * sim.steps_per_tick)
    finally:
        p.disconnect(physicsClientId=client)


def _run_cost(tube, sim: SimConfig, tail_s: float) -> dict:
    """CPU per physics step of one run in a given tube, split into Bullet's stepping and the
    rest (world building, Python per tick), and its real-time factor (CPU)."""
    p = import_pybullet()
    step = p.stepSimulation
    inside = [0.0]

    def timed_step(*args, **kwargs):  # pybullet's own call, timed
        t0 = time.process_time()
        out = step(*args, **kwargs)
        inside[0] += time.process_time() - t0
        return out

    p.stepSimulation = timed_step
    try:
        cpu0 = time.process_time()
        result = simulate_tube(
            tube, RobotModel(), GaitConfig(), sim, lambda _s: None, tail_s=tail_s
        )
        cpu = time.process_time() - cpu0
    finally:
        p.stepSimulation = step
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


def breakdown(seed: int, max_time: float) -> dict:
    """Where a physics step's CPU goes, and the speed of other dt / solver iterations."""
    sim = SimConfig(max_time=max_time)
    robot = RobotModel()
    ticks = int(round((max_time + sim.ramp_time + sim.hold_time) * sim.control_rate_hz))
    bare = 1e6 * _bare_snake_step_cpu(sim, ticks)
    print(f"bare snake: {bare:.0f} us/step", flush=True)
    # The production code in free space: a straight tube 2 m wide, no wall within reach.
    wide = arc_tube(12.0, float("inf"), 2.0, TubeConfig())
    tail = 0.5 * (12.0 - robot.n_segments * robot.segment_length)
    free = _run_cost(wide, sim, tail)
    print(f"servos, free space: {free['stepping_us_per_physics_step']:.0f} us/step", flush=True)
    tube5 = generate_tube(TubeConfig(seed=seed, length=5.0))
    settings = {}
    for dt_inv, iters in [(480, 20), (480, 10), (336, 20), (240, 20), (240, 10)]:
        cfg = SimConfig(max_time=max_time, dt=1.0 / dt_inv, solver_iterations=iters)
        row = _run_cost(tube5, cfg, 0.3)
        settings[f"dt=1/{dt_inv},iterations={iters}"] = row
        print(dt_inv, iters, {k: round(v, 3) for k, v in row.items()}, flush=True)
    real = settings["dt=1/480,iterations=20"]
    n_servo = robot.n_joints
    budget = 1e6 / (5.0 / sim.dt)  # CPU per step that 5x real time allows at this dt
    return {
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "stepping_us_per_physics_step": {
            "bare_snake_no_rows": bare,
            "servos_free_space": free["stepping_us_per_physics_step"],
            "servos_and_wall_contacts_5m_tube": real["stepping_us_per_physics_step"],
        },
        "derived_us_per_physics_step": {
            "per_servo_row": (free["stepping_us_per_physics_step"] - bare) / n_servo,
            "all_servo_rows": free["stepping_us_per_physics_step"] - bare,
            "wall_contacts": real["stepping_us_per_physics_step"]
            - free["stepping_us_per_physics_step"],
            "outside_stepping_5m_tube": real["other_us_per_physics_step"],
            "total_5m_tube": real["cpu_us_per_physics_step"],
            "budget_for_5x_real_time_at_default_dt": budget,
        },
        "free_space_run": free,
        "settings_5m_tube": settings,
        "machine": {
            "cpu_count": os.cpu_count(),
            "load_average_at_end": os.getloadavg(),
            "note": "CPU time of this process (time.process_time), world building included",
        },
        "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--max-time", type=float, default=60.0, help="gait seconds per run")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--breakdown", action="store_true", help="cost of a step, and settings")
    args = ap.parse_args()
    if args.breakdown:
        doc = breakdown(args.seed, args.max_time)
        atomic_write_text(OUT_BREAKDOWN, json.dumps(doc, indent=1))
        return
    load0 = os.getloadavg()
    single = one_run((args.seed, args.max_time))
    print("one process:", single, flush=True)
    ctx = mp.get_context("spawn")
    with ctx.Pool(2) as pool:
        pair = pool.map(one_run, [(args.seed, args.max_time), (args.seed + 1, args.max_time)])
    print("two at once:", pair, flush=True)
    doc = {
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "one_process": single,
        "two_processes": pair,
        "sim": sim_metadata(SimConfig(max_time=args.max_time)),
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor(),
            "cpu_count": os.cpu_count(),
            "load_average_before": load0,
            "load_average_after": os.getloadavg(),
            "note": "machine shared with other jobs; load average says how busy it was",
        },
        "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    OUT.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(OUT, json.dumps(doc, indent=1))


if __name__ == "__main__":
    main()
