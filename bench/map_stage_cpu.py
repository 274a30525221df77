"""Bench: CPU seconds of the `stable_poses`, `odometry` and `contour_matching` stages of
`proprioslam map`, warm (modules loaded), in one process; and a bitwise fingerprint of what they
produce.

Why: issue 7 asks for these three stages to be cheaper with byte-identical outputs. Wall time
on the shared 2-core machine moves with the other jobs, CPU time (``time.process_time``) far
less; one-time start-up costs are excluded by a first, untimed run. The stages are called as
`pipeline.run` calls them (the same functions, in the same order); each repeat starts from a
fresh motion estimate, so the odometry replay never reuses checkpoints of an earlier repeat.

``--dump FILE`` pickles the stages' outputs as plain arrays (stable poses, odometry steps,
every match field); ``--compare FILE`` checks the new outputs against such a dump bit for bit
(exit 1 on any difference): stricter than bench/map_equal.py, which reads printed files.

    .venv/bin/python bench/map_stage_cpu.py [LOG] [--repeats 3] [--json OUT] [--dump F]
        [--compare F]
"""

from __future__ import annotations

import argparse
import json
import math
import pickle
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from proprioslam import contour, match, motion_model, stable_pose
from proprioslam.atomic import atomic_write, atomic_write_text
from proprioslam.config import MapConfig
from proprioslam.motion_model import estimate_motion
from proprioslam.pipeline import NodeOdometry, choose_nodes, match_candidates
from proprioslam.runlog import read_run
from proprioslam.stable_pose import detect_stable_poses

STAGES = ("stable_poses", "odometry", "contour_matching")
DEFAULT_LOG = Path(__file__).parent / "results" / "logs" / "tube_L20_seed0.mcap"


def clear_caches() -> None:
    """Empty the stages' content caches (functools.lru_cache), so that every repeat pays what
    one `proprioslam map` process pays: a cache filled by an earlier repeat would hide work."""
    for module in (contour, match, motion_model, stable_pose):
        for value in vars(module).values():
            if callable(getattr(value, "cache_clear", None)):
                value.cache_clear()


def run_stages(run, cfg: MapConfig) -> tuple[dict[str, float], dict]:
    """One pass of the three stages from a fresh motion estimate: (CPU s per stage, outputs)."""
    motion = estimate_motion(run, cfg.motion_model)
    clear_caches()
    cpu: dict[str, float] = {}
    c0 = time.process_time()
    poses = detect_stable_poses(run, motion, cfg.stable_pose, cfg.contour)
    c1 = time.process_time()
    nodes = choose_nodes(run.t.size, poses)
    odometry = NodeOdometry(motion, nodes)
    c2 = time.process_time()
    matches = match_candidates(poses, motion, odometry, cfg)
    c3 = time.process_time()
    cpu["stable_poses"], cpu["odometry"], cpu["contour_matching"] = c1 - c0, c2 - c1, c3 - c2
    return cpu, outputs(poses, odometry, matches)


def outputs(poses, odometry, matches) -> dict:
    """The stages' results as plain values (arrays kept exact) for a bitwise comparison."""
    out: dict = {"stable_poses": [], "odometry": [], "matches": []}
    for p in poses:
        c = p.contours
        out["stable_poses"].append(
            {"index": p.index, "t": p.t, "q": p.q, "t_start": p.t_start, "t_stop": p.t_stop}
            | {name: getattr(c, name) for name in c.__dataclass_fields__}
        )
    out["odometry"] = [{"rel": rel, "cov": cov} for rel, cov in odometry.steps]
    for m in matches:
        out["matches"].append({name: getattr(m, name) for name in m.__dataclass_fields__})
    return out


def differences(ref, new, path: str = "") -> list[str]:
    """Every place where two outputs differ in any bit (nan equal to nan)."""
    if isinstance(ref, dict):
        if set(ref) != set(new):
            return [f"{path}: keys {sorted(set(ref) ^ set(new))}"]
        return [d for k in ref for d in differences(ref[k], new[k], f"{path}/{k}")]
    if isinstance(ref, list):
        if len(ref) != len(new):
            return [f"{path}: {len(ref)} vs {len(new)} items"]
        return [
            d
            for i, (a, b) in enumerate(zip(ref, new, strict=True))
            for d in differences(a, b, f"{path}[{i}]")
        ]
    if isinstance(ref, np.ndarray) or isinstance(new, np.ndarray):
        a, b = np.asarray(ref), np.asarray(new)
        if a.shape != b.shape or a.dtype != b.dtype or a.tobytes() != b.tobytes():
            return [f"{path}: arrays differ"]
        return []
    if isinstance(ref, float) and isinstance(new, float):
        same = (math.isnan(ref) and math.isnan(new)) or (
            np.float64(ref).tobytes() == np.float64(new).tobytes()
        )
        return [] if same else [f"{path}: {ref!r} vs {new!r}"]
    return [] if ref == new and type(ref) is type(new) else [f"{path}: {ref!r} vs {new!r}"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log", type=Path, nargs="?", default=DEFAULT_LOG)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument(
        "--json", type=Path, default=Path(__file__).parent / "results" / "map_stage_cpu.json"
    )
    ap.add_argument("--dump", type=Path, help="pickle the stages' outputs here")
    ap.add_argument("--compare", type=Path, help="compare the outputs bitwise with a dump")
    args = ap.parse_args()
    if not args.log.is_file():
        raise SystemExit(f"error: no such log: {args.log}")
    cfg = MapConfig()
    run = read_run(args.log)
    run_stages(run, cfg)  # warm-up: modules loaded, caches of first use filled
    times: dict[str, list[float]] = {s: [] for s in STAGES}
    out = None
    for _ in range(args.repeats):
        cpu, out = run_stages(run, cfg)
        for s in STAGES:
            times[s].append(cpu[s])
    med = {s: statistics.median(v) for s, v in times.items()}
    med["total"] = sum(med[s] for s in STAGES)
    for s in (*STAGES, "total"):
        print(f"{s:18s} {med[s]:.3f} s CPU (median of {args.repeats})")
    result = {
        "log": str(args.log),
        "repeats": args.repeats,
        "cpu_s_median": {k: round(v, 4) for k, v in med.items()},
        "cpu_s_all": {k: [round(x, 4) for x in v] for k, v in times.items()},
        "n_stable_poses": len(out["stable_poses"]),
        "n_matches": len(out["matches"]),
        "python": platform.python_version(),
        "machine": platform.processor() or platform.machine(),
        "command": " ".join(sys.argv),
        "when": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()),
    }
    atomic_write_text(args.json, json.dumps(result, indent=2) + "\n")
    if args.dump:
        atomic_write(args.dump, lambda f: pickle.dump(out, f))
    if args.compare:
        with args.compare.open("rb") as f:
            ref = pickle.load(f)
        diff = differences(ref, out)
        for d in diff[:20]:
            print("DIFF", d)
        print("SAME OUTPUTS (bitwise)" if not diff else f"DIFFERENT: {len(diff)} places")
        if diff:
            sys.exit(1)


if __name__ == "__main__":
    main()
