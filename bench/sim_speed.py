"""Simulator speed: real-time factor and physics steps per second for a 5 m tube.

    .venv/bin/python bench/sim_speed.py [--max-time 60] [--seed 0]

Runs the default configs (the settings logs are recorded with) on a 5 m tube, first as one
process, then as two processes at once (the 2-core machine's worst case), and writes
bench/results/sim_speed.json with the machine, the load average and the command. The
real-time factor counts the simulated start procedure plus the gait time, and is given per
wall-clock second and per CPU second of the process (``time.process_time``, world building
included): on a shared machine the CPU figure is the fair one.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from proprioslam.atomic import atomic_write_text
from proprioslam.robot import RobotModel  # noqa: E402
from sim.gait import GaitConfig  # noqa: E402
from sim.tube import TubeConfig  # noqa: E402
from sim.world import SimConfig, sim_metadata, simulate  # noqa: E402

OUT = Path(__file__).resolve().parent / "results" / "sim_speed.json"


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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--max-time", type=float, default=60.0, help="gait seconds per run")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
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
