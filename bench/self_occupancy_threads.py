"""Bench: does the self-occupancy union still use two cores with the compiled (Cython) kernels?

Why: `union_footprints` merges the strips in GEOS on a second thread while the boundary test
(`kernels/self_occupancy.pyx`, `boundary_kernel`) runs in the caller; the kernel releases the
GIL, so both run at once and the process's CPU time exceeds its wall time. This maps a log
once (in-process, evaluation off) to get its real footprints, then times, warm:

- `free_space` of the optimised map with the strips merged in turn (`_WORKERS = 1`) and on
  the second thread (`_WORKERS = 2`), CPU (time.process_time, all threads) and wall;
- the boundary kernel on the union's real inputs: twice in turn, then twice on two threads.

    .venv/bin/python bench/self_occupancy_threads.py [LOG] [--repeats 5]

Wall time on the shared 2-core machine moves with the other jobs: read CPU > wall as "two
cores were busy", not the exact speed-up.
"""

from __future__ import annotations

import argparse
import os
import statistics
import threading
import time
from pathlib import Path

os.environ.setdefault("PROPRIOSLAM_WORKERS", "1")  # the map in this process: its arrays here

from proprioslam import pipeline  # noqa: E402
from proprioslam import self_occupancy as so  # noqa: E402
from proprioslam.config import MapConfig  # noqa: E402

DEFAULT_LOG = Path(__file__).parent / "results" / "logs" / "tube_L20_seed0.mcap"


def timed(fn, repeats: int) -> tuple[float, float]:
    """Median CPU and wall seconds of ``fn()`` over ``repeats`` calls (after one warm call)."""
    fn()
    cpu, wall = [], []
    for _ in range(repeats):
        c0, w0 = time.process_time(), time.perf_counter()
        fn()
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - w0)
    return statistics.median(cpu), statistics.median(wall)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("log", nargs="?", type=Path, default=DEFAULT_LOG)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    cfg = MapConfig()
    result = pipeline.run(args.log, cfg, evaluate=False)
    world = so.place_self_occupancy(result.self_occupancy, result.node_poses_optimised)
    print(f"{args.log.name}: {world.shape[0]} observations x {world.shape[1]} segments")

    for workers in (1, 2):
        so._WORKERS = workers
        cpu, wall = timed(lambda: so.free_space(world, cfg.self_occupancy), args.repeats)
        print(f"free_space, _WORKERS={workers}: {cpu:.3f} s CPU, {wall:.3f} s wall")
    so._WORKERS = 2

    captured = []
    real = so._kernels

    class Capture:  # the kernel's arguments in this union, captured once
        @staticmethod
        def boundary_kernel(*a):
            captured.append(a)
            return real.boundary_kernel(*a)

        moved_kernel = staticmethod(real.moved_kernel)
        scan_cells = staticmethod(real.scan_cells)

    so._kernels = Capture
    so.free_space(world, cfg.self_occupancy)
    so._kernels = real
    kernel_args = captured[0]

    def in_turn() -> None:
        for _ in range(2):
            real.boundary_kernel(*kernel_args)

    def on_two_threads() -> None:
        threads = [threading.Thread(target=real.boundary_kernel, args=kernel_args) for _ in "ab"]
        for t in threads:
            t.start()
        for t in threads:
            t.join()

    for name, fn in (("in turn", in_turn), ("on two threads", on_two_threads)):
        cpu, wall = timed(fn, args.repeats)
        print(f"boundary_kernel x2 {name}: {cpu:.3f} s CPU, {wall:.3f} s wall")


if __name__ == "__main__":
    main()
