"""Physics measurements of the simulated testbed, for the issue note.

    .venv/bin/python bench/sim_physics.py progress      # progress/cycle, straight and curved
    .venv/bin/python bench/sim_physics.py friction      # wall-friction table: progress, slip
    .venv/bin/python bench/sim_physics.py frictionless  # wall + floor friction 0: no progress
    .venv/bin/python bench/sim_physics.py completion --seeds 0 1 2   # 20 m tubes completed
    .venv/bin/python bench/sim_physics.py blocky --seeds 0 1 2  # piecewise-straight walls
    .venv/bin/python bench/sim_physics.py zigzag --seeds 0 1    # corners, constant width
    .venv/bin/python bench/sim_physics.py stride   # paper vs stride-matched gait, per friction

``--dt`` and ``--solver-iterations`` override the defaults to compare settings; such results are
kept under their own key (e.g. ``frictionless@solver_iterations=10``), as are runs given a
``--tag`` (``completion@TAG``: e.g. the same seeds after a change of the simulator code).
``--gait paper`` runs a section with the paper's fixed mask instead of the default
stride-matched gait (key ``SECTION@gait=paper``).

Each section is merged into bench/results/sim_physics.json (written atomically) together with
the command line, the configs and the machine, so every number says where it came from. Run
one at a time: each is one heavy process.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from proprioslam.atomic import atomic_write_text
from proprioslam.robot import RobotModel  # noqa: E402
from sim.gait import GaitConfig, gait_config  # noqa: E402
from sim.stride_matching import true_apex_offsets  # noqa: E402
from sim.tube import Tube, TubeConfig, arc_tube, generate_tube  # noqa: E402
from sim.world import SimConfig, anchor_slip, simulate, simulate_tube  # noqa: E402

OUT = Path(__file__).resolve().parent / "results" / "sim_physics.json"
ROBOT = RobotModel()
GAIT = GaitConfig()
CYCLE = GAIT.cycle_time(ROBOT.n_segments)


SIM_OVERRIDES: dict = {}  # --dt / --solver-iterations: settings compared with the defaults
TAGS: list[str] = []  # --tag: a results key of its own (e.g. a code change compared with before)


def _sim(**kwargs) -> SimConfig:
    """The run's `SimConfig`: the defaults, the command line's overrides, then ``kwargs``."""
    return SimConfig(**{**SIM_OVERRIDES, **kwargs})


def _section(name: str) -> str:
    """Results key: the section, tagged with any overridden settings (defaults stay apart)."""
    tags = [f"{k}={v:.6g}" for k, v in sorted(SIM_OVERRIDES.items())]
    return "@".join([name, *tags, *TAGS])


def _stats(values) -> dict:
    v = np.asarray(values, dtype=float)
    if v.size == 0:
        return {"n": 0}
    return {
        "n": int(v.size),
        "mean": float(v.mean()),
        "median": float(np.median(v)),
        "p90": float(np.percentile(v, 90)),
        "min": float(v.min()),
        "max": float(v.max()),
    }


def _run_tube(tube, sim: SimConfig, tail_s: float) -> dict:
    samples: list = []
    result = simulate_tube(tube, ROBOT, GAIT, sim, samples.append, tail_s=tail_s)
    t = np.array([s.t for s in samples])
    mask = np.array([s.mask for s in samples])
    poses = np.array([s.segment_poses for s in samples])
    slip = anchor_slip(t, mask, poses)
    return {
        "reason": result.reason,
        "cycles": result.cycles,
        "progress_per_cycle_m": result.cycle_progress_m,
        "progress_per_cycle": _stats(result.cycle_progress_m),
        "anchor_slip_m": _stats(slip),
        "wall_time_s": result.wall_time_s,
    }


def stride(args) -> dict:
    """Paper vs stride-matched gait in a straight W 0.42 m tube, per wall friction: step per
    cycle, the controller's sigma2 and measured apex offset, and the TRUE apex offset (rest
    postures at the cycle ends placed by the true middle-segment poses) against the last."""
    rows = {}
    for mu in args.frictions:
        for name in ("paper", "stride-matched"):
            gait = gait_config(name)
            cycle = gait.cycle_time(ROBOT.n_segments)
            samples: list = []
            tube = arc_tube(14.0, math.inf, 0.42, TubeConfig(wall_friction=mu))
            result = simulate_tube(
                tube, ROBOT, gait, _sim(max_time=args.cycles * cycle), samples.append, tail_s=1.0
            )
            true = true_apex_offsets(samples, ROBOT, cycle, result.cycles)
            rows[f"{mu:g}/{name}"] = {
                "cycle_progress_m": result.cycle_progress_m,
                "cycle_sigma2": result.cycle_sigma2,
                "cycle_apex_offset_m": result.cycle_apex_offset_m,
                "true_apex_offset_m": true,
            }
            print(
                f"mu={mu:g} {name}: step {np.round(result.cycle_progress_m, 3)}, sigma2 "
                f"{np.round(result.cycle_sigma2, 2)}, true apex offset {np.round(true, 3)}",
                flush=True,
            )
    return {"cycles_per_run": args.cycles, "width_m": 0.42, "rows": rows}


def _centred_tail(length: float) -> float:
    return 0.5 * (length - ROBOT.n_segments * ROBOT.segment_length)


def progress(args) -> dict:
    """Progress per cycle in straight tubes of three widths and inside R = 3 m / 1.5 m arcs."""
    sim = _sim(max_time=args.cycles * CYCLE)
    rows = {}
    for name, radius, width in [
        ("straight_W0.40", math.inf, 0.40),
        ("straight_W0.42", math.inf, 0.42),
        ("straight_W0.45", math.inf, 0.45),
        ("arc_R3_W0.42", 3.0, 0.42),
        ("arc_R1.5_W0.42", 1.5, 0.42),
    ]:
        length = 14.0
        tube = arc_tube(length, radius, width, TubeConfig())
        rows[name] = _run_tube(tube, sim, tail_s=_centred_tail(length) - 2.0)
        print(name, np.round(rows[name]["progress_per_cycle_m"], 3), flush=True)
    return {"cycles_per_run": args.cycles, "rows": rows}


def friction(args) -> dict:
    """Wall-friction sweep in a straight W 0.42 m tube, floor friction 0.001 (the default)."""
    sim = _sim(max_time=args.cycles * CYCLE)
    rows = {}
    for mu in (0.0, 0.01, 0.05, 0.1, 0.3, 0.9, 1.2):
        length = 12.0
        tube = arc_tube(length, args.radius, 0.42, TubeConfig(wall_friction=mu))
        rows[str(mu)] = _run_tube(tube, sim, tail_s=_centred_tail(length) - 1.0)
        r = rows[str(mu)]
        print(
            f"mu={mu}: progress/cycle {np.round(r['progress_per_cycle_m'], 3)} "
            f"slip median {r['anchor_slip_m'].get('median', float('nan')):.4f}",
            flush=True,
        )
    return {"cycles_per_run": args.cycles, "radius_m": args.radius, "width_m": 0.42, "rows": rows}


def frictionless(args) -> dict:
    """Wall and floor friction 0: net progress per cycle must be ~0 (no hidden friction)."""
    sim = _sim(max_time=args.cycles * CYCLE)
    rows = {}
    for name, radius in [("straight_W0.42", math.inf), ("arc_R3_W0.42", 3.0)]:
        length = 12.0
        tube = arc_tube(length, radius, 0.42, TubeConfig(wall_friction=0.0, floor_friction=0.0))
        rows[name] = _run_tube(tube, sim, tail_s=_centred_tail(length))
        print(name, np.round(rows[name]["progress_per_cycle_m"], 4), flush=True)
    return {"cycles_per_run": args.cycles, "rows": rows}


def straight_rough_tube(seed: int, style: str, wall_friction: float, floor_friction: float):
    """A straight tube of rough walls (``style`` blocky or smooth bumps, default roughness);
    the snake's tail 1 m past the roughness ramp, so the whole snake lies between rough walls
    (returns the tube and the tail's arc length)."""
    cfg = TubeConfig(
        seed=seed,
        length=20.0,
        entrance_canal_length=1.0,
        turn_max_deg=0.0,
        wall_style=style,
        wall_friction=wall_friction,
        floor_friction=floor_friction,
    )
    return generate_tube(cfg), cfg.entrance_canal_length + 2.0


def blocky(args) -> dict:
    """Blocky (piecewise-straight) walls: frictionless drift per cycle in a straight section
    (and the same for smooth bumpy walls, for comparison), progress and anchor slip at the
    default friction there, and whole runs through short curved blocky tubes."""
    sim = _sim(max_time=args.cycles * CYCLE)
    rows: dict = {}
    cases = (
        ("blocky_frictionless", "blocky", 0.0, 0.0),
        ("smooth_frictionless", "smooth", 0.0, 0.0),
        ("blocky_friction_0.9", "blocky", 0.9, 0.001),
    )
    for seed in args.seeds:
        for name, style, mu, floor in cases:
            tube, tail = straight_rough_tube(seed, style, mu, floor)
            row = _run_tube(tube, sim, tail_s=tail)
            rows[f"straight_{name}_seed{seed}"] = row
            print(seed, name, np.round(row["progress_per_cycle_m"], 4), flush=True)
    runs: dict = {}
    for seed in args.seeds:
        cfg = TubeConfig(
            seed=seed, length=args.length, entrance_canal_length=6.5, wall_style="blocky"
        )
        samples: list = []
        result = simulate(cfg, ROBOT, GAIT, _sim(max_time=args.max_time), samples.append)
        t = np.array([s.t for s in samples])
        mask = np.array([s.mask for s in samples])
        poses = np.array([s.segment_poses for s in samples])
        runs[str(seed)] = {
            "reason": result.reason,
            "progress_m": result.progress_m,
            "sim_time_s": result.sim_time_s,
            "cycles": result.cycles,
            "progress_per_cycle": _stats(result.cycle_progress_m),
            "anchor_slip_m": _stats(anchor_slip(t, mask, poses)),
            "wall_time_s": result.wall_time_s,
        }
        print(seed, "run", runs[str(seed)]["reason"], round(result.progress_m, 2), flush=True)

    def drift(kind: str) -> dict:
        per_cycle = [p for k, r in rows.items() if kind in k for p in r["progress_per_cycle_m"]]
        return _stats(np.abs(per_cycle))

    return {
        "cycles_per_run": args.cycles,
        "block_length_m": TubeConfig().block_length,
        "straight": rows,
        "abs_frictionless_progress_per_cycle_m": {
            "blocky": drift("blocky_frictionless"),
            "smooth": drift("smooth_frictionless"),
        },
        "runs_length_m": args.length,
        "runs": runs,
    }


def zigzag_tube(seed: int, amplitude: float, piece: float = 0.25, length: float = 16.0):
    """A straight, constant-width (0.42 m) channel whose two walls are parallel and zigzag
    together: piecewise straight with shared corners, each shifted sideways by up to
    ``amplitude``. Corners without width variation; frictionless walls and floor."""
    rng = np.random.default_rng(seed)
    inner = np.arange(2.0 + piece, length - 0.2, piece)
    corners = np.concatenate([[0.0, 2.0], inner + rng.uniform(-0.03, 0.03, inner.size), [length]])
    shift = np.concatenate([[0.0, 0.0], rng.uniform(-amplitude, amplitude, inner.size), [0.0]])
    s = np.union1d(np.linspace(0.0, length, int(round(length / 0.02)) + 1), corners)
    z = np.interp(s, corners, shift)
    centre = np.stack([s, np.zeros_like(s)], axis=-1)
    cfg = TubeConfig(wall_friction=0.0, floor_friction=0.0)
    return Tube(cfg, s, centre, np.zeros_like(s), 0.21 + z, 0.21 - z)


def zigzag(args) -> dict:
    """Frictionless progress per cycle in constant-width zigzag channels (corners only)."""
    sim = _sim(max_time=args.cycles * CYCLE)
    rows = {}
    for amplitude in args.amplitudes:
        for seed in args.seeds:
            row = _run_tube(zigzag_tube(seed, amplitude), sim, tail_s=4.0)
            rows[f"amplitude{amplitude}_seed{seed}"] = row
            print(amplitude, seed, np.round(row["progress_per_cycle_m"], 4), flush=True)
    return {"cycles_per_run": args.cycles, "rows": rows}


def completion(args) -> dict:
    """Full default 20 m tubes: does the snake reach the end? (one run per seed)."""
    prior = _load().get(_section("completion"), {}).get("runs", {})
    runs = dict(prior)
    for seed in args.seeds:
        cfg = TubeConfig(seed=seed)
        t0 = time.perf_counter()
        result = simulate(cfg, ROBOT, GAIT, _sim(max_time=args.max_time), lambda s: None)
        runs[str(seed)] = {
            "reason": result.reason,
            "progress_m": result.progress_m,
            "tube_length_m": generate_tube(cfg).arc_length,
            "sim_time_s": result.sim_time_s,
            "cycles": result.cycles,
            "mean_progress_per_cycle_m": float(np.mean(result.cycle_progress_m))
            if result.cycle_progress_m
            else None,
            "wall_time_s": time.perf_counter() - t0,
        }
        print(seed, runs[str(seed)], flush=True)
    done = [r["reason"] == "reached_end" for r in runs.values()]
    return {
        "max_time_s": args.max_time,
        "runs": runs,
        "n_seeds": len(done),
        "fraction_completed": float(np.mean(done)) if done else None,
    }


def _load() -> dict:
    if OUT.exists():
        return json.loads(OUT.read_text())
    return {}


def _save(section: str, data: dict) -> None:
    doc = _load()
    doc[section] = {
        **data,
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "machine": {
            "platform": platform.platform(),
            "cpu_count": os.cpu_count(),
            "load_average_at_end": os.getloadavg(),
        },
        "configs": {
            "robot": ROBOT.to_dict(),
            "gait": GAIT.to_dict(ROBOT.n_segments),
            "sim": _sim().to_dict(),
        },
        "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    OUT.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(OUT, json.dumps(doc, indent=1))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="what", required=True)
    a = sub.add_parser("progress")
    a.add_argument("--cycles", type=int, default=3)
    b = sub.add_parser("friction")
    b.add_argument("--cycles", type=int, default=3)
    b.add_argument("--radius", type=float, default=math.inf, help="inf: straight tube")
    f = sub.add_parser("frictionless")
    f.add_argument("--cycles", type=int, default=3)
    c = sub.add_parser("completion")
    c.add_argument("--seeds", type=int, nargs="+", required=True)
    c.add_argument("--max-time", type=float, default=900.0)
    k = sub.add_parser("blocky")
    k.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    k.add_argument("--cycles", type=int, default=3)
    k.add_argument("--length", type=float, default=3.0, help="random part of the run tubes (m)")
    k.add_argument("--max-time", type=float, default=150.0)
    z = sub.add_parser("zigzag")
    z.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    z.add_argument("--cycles", type=int, default=3)
    z.add_argument("--amplitudes", type=float, nargs="+", default=[0.005, 0.001])
    st = sub.add_parser("stride")
    st.add_argument("--cycles", type=int, default=6)
    st.add_argument("--frictions", type=float, nargs="+", default=[0.1, 0.3, 0.6, 0.9, 1.2])
    for sp in (a, b, f, c, k, z, st):
        sp.add_argument("--gait", choices=["stride-matched", "paper"], default="stride-matched")
        sp.add_argument("--dt", type=float, default=None, help="physics step (s), e.g. 1/480")
        sp.add_argument("--solver-iterations", type=int, default=None)
        sp.add_argument("--tag", default=None, help="store the results under SECTION@TAG")
    args = ap.parse_args()
    if args.tag:
        TAGS.append(args.tag)
    if args.gait != "stride-matched" and args.what != "stride":
        global GAIT
        GAIT = gait_config(args.gait)
        TAGS.append(f"gait={args.gait}")
    if args.dt is not None:
        SIM_OVERRIDES["dt"] = args.dt
    if args.solver_iterations is not None:
        SIM_OVERRIDES["solver_iterations"] = args.solver_iterations
    table = {
        "zigzag": zigzag,
        "progress": progress,
        "friction": friction,
        "frictionless": frictionless,
        "blocky": blocky,
        "stride": stride,
    }
    data = {**table, "completion": completion}[args.what](args)
    _save(_section(args.what), data)


if __name__ == "__main__":
    main()
