"""Bench: wall time of the installed `proprioslam` command, start-up included (issue 7).

Why: every batch `map`/`info` call pays the interpreter, the imports and the argument parsing
before its body runs; typer's parsing alone was ~0.15 s. This times the real script
(`proprioslam` beside this Python) in fresh processes: `--version`, `map --help` and, given a
log, a whole `map LOG --out TMP --force`, each REPEATS times, and prints the medians.

    .venv/bin/python bench/cli_startup.py [--log LOG] [--repeats 5] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from proprioslam.atomic import atomic_write_text


def wall_of(argv: list[str]) -> float:
    """Seconds from spawn to exit of one fresh process; a failure is an error, not a time."""
    start = time.perf_counter()
    proc = subprocess.run(argv, capture_output=True, text=True)
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        last = (proc.stderr.strip().splitlines() or ["?"])[-1]
        raise SystemExit(f"error: {' '.join(argv[1:])} failed ({proc.returncode}): {last}")
    return wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--log", type=Path, default=None, help="also time `map LOG` on this log")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", type=Path, default=None, help="write the medians here")
    args = ap.parse_args()
    script = Path(sys.executable).parent / "proprioslam"
    if not script.is_file():
        raise SystemExit(f"error: no installed command at {script}")
    if args.log is not None and not args.log.is_file():
        raise SystemExit(f"error: no such log: {args.log}")
    if args.repeats < 1:
        raise SystemExit("error: --repeats must be at least 1")
    with tempfile.TemporaryDirectory(prefix="cli-startup-") as tmp:
        cases = {
            "--version": [str(script), "--version"],
            "map --help": [str(script), "map", "--help"],
        }
        if args.log is not None:
            cases["map LOG"] = [str(script), "map", str(args.log), "--out", f"{tmp}/m", "--force"]
        walls = {name: [] for name in cases}
        for _ in range(args.repeats):  # interleaved, so a load change hits every case alike
            for name, argv in cases.items():
                walls[name].append(wall_of(argv))
    result = {
        "script": str(script),
        "log": str(args.log) if args.log else None,
        "repeats": args.repeats,
        "load_average_1min": round(os.getloadavg()[0], 2),
        "wall_s_median": {k: round(statistics.median(v), 3) for k, v in walls.items()},
        "wall_s_all": {k: [round(w, 3) for w in v] for k, v in walls.items()},
    }
    print(
        ", ".join(f"{k} {v:.3f} s" for k, v in result["wall_s_median"].items())
        + f" (medians of {args.repeats}, load {result['load_average_1min']})"
    )
    if args.json:
        atomic_write_text(args.json, json.dumps(result, indent=2) + "\n")
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
