"""Run-log size and write/read throughput for a 20 m-equivalent run (issue 4's goal).

Synthetic samples stand in for the simulator (tests/runlog_synth.py: Algorithm 1 commands, a
lagging noisy measurement, kinematic ground truth), at the sim's control rate (48 Hz) for
420 s, which is 20 m at 0.45 m per 9.5 s gait cycle (the slow end of the measured progress),
with ground truth at 20 Hz. A second row uses 240 Hz to show the headroom.

Goals: file <= 30 MB, `read_run` >= 100k joint-state messages/s.

    .venv/bin/python bench/log_io.py [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from runlog_synth import synthetic_samples, synthetic_walls  # noqa: E402

from proprioslam.evaluation.ground_truth import read_ground_truth  # noqa: E402
from proprioslam.robot import RobotModel  # noqa: E402
from proprioslam.runlog import (  # noqa: E402
    TOPIC_JOINT_STATES,
    RunWriter,
    read_mcap,
    read_run,
    run_info,
)

DURATION_S = 420.0


def best_of(repeat: int, fn) -> tuple[float, float, object]:
    """(best wall s, best CPU s, last result): the machine is shared, so take the best."""
    walls, cpus, out = [], [], None
    for _ in range(repeat):
        w0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        walls.append(time.perf_counter() - w0)
        cpus.append(time.process_time() - c0)
    return min(walls), min(cpus), out


def bench(rate_hz: float, repeat: int, folder: Path) -> dict:
    robot = RobotModel()
    samples = list(synthetic_samples(robot, DURATION_S, rate_hz, seed=0))
    path = folder / f"run_{rate_hz:g}hz.mcap"

    def write() -> int:
        with RunWriter(
            path,
            robot=robot,
            gait={"jointAmp": 70.0},
            prior={"width_min": 0.40, "width_max": 0.45},
            tube={"seed": 0, "walls": synthetic_walls(20.0)},
            sim={"control_rate_hz": rate_hz},
            overwrite=True,
        ) as w:
            w.write_walls(synthetic_walls(20.0))
            for s in samples:
                w.write_sample(s.t, s.measured, s.commanded, s.mask, s.segment_poses)
        return w.n_ground_truth

    w_wall, w_cpu, n_gt = best_of(repeat, write)
    r_wall, r_cpu, run = best_of(repeat, lambda: read_run(path))
    g_wall, _, gt = best_of(repeat, lambda: read_ground_truth(path))
    i_wall, _, _ = best_of(repeat, lambda: run_info(path))
    n = len(samples)
    assert run.n_samples == n and gt is not None
    # Baseline for a load-independent comparison: json.loads per message (FACTS: ~50k msg/s).
    datas = read_mcap(path, keep=[TOPIC_JOINT_STATES]).topics[TOPIC_JOINT_STATES].data

    def baseline() -> np.ndarray:
        msgs = [json.loads(d) for d in datas]
        return np.array([[m["measured"], m["commanded"], m["mask"]] for m in msgs])

    b_wall, b_cpu, _ = best_of(repeat, baseline)
    return {
        "control_rate_hz": rate_hz,
        "duration_s": DURATION_S,
        "joint_state_messages": n,
        "ground_truth_messages": int(n_gt),
        "file_mb": round(path.stat().st_size / 1e6, 2),
        "write_msgs_per_s": round(n / w_wall),
        "write_msgs_per_cpu_s": round(n / w_cpu),
        "read_run_s": round(r_wall, 3),
        "read_msgs_per_s": round(n / r_wall),
        "read_msgs_per_cpu_s": round(n / r_cpu),
        "json_loads_baseline_msgs_per_s": round(n / b_wall),
        "json_loads_baseline_msgs_per_cpu_s": round(n / b_cpu),
        "read_ground_truth_s": round(g_wall, 3),
        "info_s": round(i_wall, 3),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--out", type=Path, default=ROOT / "bench/results/log_io.json")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        rows = [bench(rate, args.repeat, Path(tmp)) for rate in (48.0, 240.0)]
    result = {
        "what": "run log (MCAP) size and throughput, synthetic 20 m-equivalent run",
        "command": f"python bench/log_io.py --repeat {args.repeat}",
        "machine": {
            "cpus": os.cpu_count(),
            "load_avg_1min_at_end": round(os.getloadavg()[0], 2),
            "python": platform.python_version(),
        },
        "goals": {"file_mb_max": 30, "read_msgs_per_s_min": 100_000},
        "rows": rows,
    }
    text = json.dumps(result, indent=2)
    tmp_out = args.out.with_name(args.out.name + ".partial")
    tmp_out.write_text(text + "\n")
    os.replace(tmp_out, args.out)
    print(text)


if __name__ == "__main__":
    main()
