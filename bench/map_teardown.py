"""Bench: what the interpreter's teardown costs `proprioslam map` (wall), measured by ending
the same command with ``os._exit`` after flushing stdout and stderr.

Why: after numba's target set-up a process holds hundreds of thousands of objects (numba's
typing registries, LLVM state, the run's arrays); freeing them one by one when Python exits
took ~0.2-0.4 s of every map on this machine, after the outputs were already written. The
command's own outputs are identical either way (checked here); only the exit differs.

    .venv/bin/python bench/map_teardown.py LOG [--repeats 3]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

NORMAL = "import sys; from proprioslam.cli import main; sys.exit(main())"
FAST_EXIT = "from proprioslam.cli import console_main; console_main()"  # the installed command


def wall_of(code: str, log: Path, out: Path) -> float:
    start = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-c", code, "map", str(log), "--out", str(out), "--force"],
        capture_output=True,
        text=True,
    )
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        last = (proc.stderr.strip().splitlines() or ["?"])[-1]
        raise SystemExit(f"error: map of {log} failed: {last}")
    return wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log", type=Path)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    if not args.log.is_file():
        raise SystemExit(f"error: no such log: {args.log}")
    walls: dict[str, list[float]] = {"normal exit": [], "os._exit": []}
    with tempfile.TemporaryDirectory(prefix="map-teardown-") as tmp:
        outs = {name: Path(tmp) / name.replace(" ", "_") for name in walls}
        for _ in range(max(1, args.repeats)):  # interleaved: the machine's load hits both
            for name, code in (("normal exit", NORMAL), ("os._exit", FAST_EXIT)):
                walls[name].append(wall_of(code, args.log, outs[name]))
        same = all(
            (outs["normal exit"] / f.name).read_bytes() == f.read_bytes()
            for f in outs["os._exit"].iterdir()
            if f.name != "report.json"  # its timing_s differs run to run
        )
    med = {k: statistics.median(v) for k, v in walls.items()}
    print(
        f"{args.log.name}: normal exit {med['normal exit']:.2f} s, os._exit "
        f"{med['os._exit']:.2f} s wall (medians of {args.repeats}; teardown "
        f"{med['normal exit'] - med['os._exit']:.2f} s); outputs identical: {same}; load "
        f"{os.getloadavg()[0]:.2f}"
    )


if __name__ == "__main__":
    main()
