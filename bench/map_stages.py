"""Bench: CPU time of the map stages after the pose graph (self-occupancy, contacts, grid,
evaluation, output writers) on one log, and the figures they produce.

Why: issue 7's goal (a 20 m run mapped in < 3 s) needs every stage after the motion model to
be a fraction of a second; this times them in isolation, by CPU time (``time.process_time``),
so a loaded machine does not distort the numbers. The front end (log, motion model, stable
poses, matching, pose graph) runs once and is cached in a pickle (``--cache``; ``--fresh``
re-runs it after the front end's code changed).

    .venv/bin/python bench/map_stages.py /work/runs/logs/tube20_s2.mcap [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import pickle
import statistics
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from proprioslam import pipeline
from proprioslam.contact import detect_contacts, place_contacts
from proprioslam.evaluation.report import evaluate_result
from proprioslam.occupancy_grid import build_grid
from proprioslam.self_occupancy import collect_self_occupancy, free_space, place_self_occupancy


def front_end(log: Path, cache: Path) -> pipeline.Result:
    """The pipeline's result (cached: the front end is another engineer's stage)."""
    if cache.is_file():
        with cache.open("rb") as f:
            res = pickle.load(f)
        res.graph = _Graph()
        return res
    res = pipeline.run(log, evaluate=False)
    graph = res.graph
    res.graph = None
    with cache.open("wb") as f:
        pickle.dump(res, f)
    res.graph = graph
    return res


class _Graph:
    """Stand-in for the (unpicklable) pose graph: write_g2o is not timed here."""

    def write_g2o(self, path: Path) -> Path:
        Path(path).write_text("")
        return Path(path)


def timed(fn, repeats: int):
    """(median CPU seconds, last return value)."""
    times, out = [], None
    for _ in range(repeats):
        start = time.process_time()
        out = fn()
        times.append(time.process_time() - start)
    return statistics.median(times), out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log", type=Path)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--cache", type=Path, default=None, help="front-end pickle")
    ap.add_argument("--fresh", action="store_true", help="re-run the front end (new code)")
    args = ap.parse_args()
    cache = args.cache or Path(tempfile.gettempdir()) / f"map_stages_{args.log.stem}.pkl"
    if args.fresh:
        cache.unlink(missing_ok=True)
    res = front_end(args.log, cache)
    cfg, run = res.config, res.run
    m = res.motion
    cpu: dict[str, float] = {}

    def self_occupancy():
        occ = collect_self_occupancy(
            run.t, run.measured, m.poses, res.node_samples, run.robot, cfg.self_occupancy
        )
        raw = free_space(place_self_occupancy(occ, res.node_poses_raw), cfg.self_occupancy)
        opt = free_space(place_self_occupancy(occ, res.node_poses_optimised), cfg.self_occupancy)
        return occ, raw, opt

    cpu["self_occupancy"], (occ, free_raw, free_opt) = timed(self_occupancy, args.repeats)

    def contacts():
        return detect_contacts(
            run.t,
            run.measured,
            run.commanded,
            m.active,
            m.poses,
            res.node_samples,
            run.robot,
            cfg.contact,
        )

    cpu["contacts"], cts = timed(contacts, args.repeats)
    cpu["occupancy_grid"], grid = timed(
        lambda: build_grid(free_opt, place_contacts(cts, res.node_poses_optimised), cfg.grid),
        args.repeats,
    )
    res = replace(
        res,
        self_occupancy=occ,
        free_space_raw=free_raw,
        free_space_optimised=free_opt,
        contacts=cts,
        grid=grid,
    )
    cpu["evaluation"], evaluation = timed(lambda: evaluate_result(res), args.repeats)
    res.evaluation = evaluation
    with tempfile.TemporaryDirectory(prefix="map-stages-") as tmp:
        out = Path(tmp) / "map"
        cpu["write_outputs"], _ = timed(
            lambda: pipeline.write_outputs(res, out, force=True), args.repeats
        )
    figures = {
        "free_space_area_raw_m2": free_raw.area,
        "free_space_area_optimised_m2": free_opt.area,
        "n_free_cells": int((grid.grid == 0).sum()),
        "n_contacts": len(cts),
        **{k: v for k, v in evaluation.items() if isinstance(v, float | int)},
    }
    print(json.dumps({"log": str(args.log), "cpu_s": cpu, "figures": figures}, indent=1))


if __name__ == "__main__":
    main()
