"""Bench: CPU time of every stage of `proprioslam map`, each run in a fresh child process.

Why: `report.json`'s `timing_s` is wall time, which on the team's shared 2-core machine moves
with the other jobs; CPU time moves far less. And only a fresh process shows the once-per-
process costs a user pays (imports, numba's first kernel load, first use of each writer), which
`map_stages.py` (one warm process) hides. The child runs the real CLI (`proprioslam map LOG
--out DIR --force`) with the pipeline's stage timer wrapped to also record
`time.process_time()`: CPU of all threads, so work moved to a second thread still counts.

    .venv/bin/python bench/map_cpu.py LOG [--repeats 3] [--json OUT]

Prints the medians: start-up (interpreter + imports), "parsing" (from `cli.main()` to the first
pipeline stage: the argument parsing and the command's set-up, the wait for the log reader
included), each pipeline stage, the output writers, the whole child (user + sys) and its wall
time.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from proprioslam.atomic import atomic_write_text

_CHILD = r"""
import json, sys, time
from contextlib import contextmanager
import proprioslam.cli as cli
import proprioslam.pipeline as pl
cpu = {"imports": time.process_time()}  # interpreter start-up and imports
mark = {}
orig_map = cli.map_command
@contextmanager
def stage(timing, name, progress):
    if "parsing" not in cpu:
        cpu["parsing"] = time.process_time() - mark["main"]
    if progress is not None:
        progress(name)
    c0, w0 = time.process_time(), time.perf_counter()
    yield
    timing[name] = timing.get(name, 0.0) + time.perf_counter() - w0
    cpu[name] = cpu.get(name, 0.0) + time.process_time() - c0
pl._stage = stage
orig_write = pl.write_outputs
def write_outputs(*a, **k):
    c0 = time.process_time()
    out = orig_write(*a, **k)
    cpu["write_outputs"] = time.process_time() - c0
    return out
pl.write_outputs = write_outputs
log, out = sys.argv[1], sys.argv[2]
sys.argv = ["proprioslam", "map", log, "--out", out, "--force"]
mark["main"] = time.process_time()
code = cli.main()
if code != 0:
    raise SystemExit(code)
cpu["total"] = time.process_time()
sys.stderr.write("CPU-JSON " + json.dumps(cpu) + "\n")
"""


def run_child(log: Path, out: Path) -> tuple[dict[str, float], float, float]:
    """(CPU seconds by stage, child's user + sys seconds, wall seconds) of one fresh map."""
    with tempfile.TemporaryFile() as err:
        start = os.times().elapsed
        proc = subprocess.Popen(
            [sys.executable, "-c", _CHILD, str(log), str(out)],
            stdout=subprocess.DEVNULL,
            stderr=err,
        )
        _, status, usage = os.wait4(proc.pid, 0)
        wall = os.times().elapsed - start
        err.seek(0)
        text = err.read().decode(errors="replace")
    if os.waitstatus_to_exitcode(status) != 0:
        last = (text.strip().splitlines() or ["?"])[-1]
        raise SystemExit(f"error: map of {log} failed: {last}")
    line = next(ln for ln in text.splitlines() if ln.startswith("CPU-JSON "))
    return json.loads(line[len("CPU-JSON ") :]), usage.ru_utime + usage.ru_stime, wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log", type=Path)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", type=Path, default=None, help="write the medians here")
    args = ap.parse_args()
    if not args.log.is_file():
        raise SystemExit(f"error: no such log: {args.log}")
    if args.repeats < 1:
        raise SystemExit("error: --repeats must be at least 1")
    runs = []
    with tempfile.TemporaryDirectory(prefix="map-cpu-") as tmp:
        for _ in range(args.repeats):
            runs.append(run_child(args.log, Path(tmp) / "map"))
    keys = sorted({k for cpu, _, _ in runs for k in cpu})
    med = {k: round(statistics.median(c.get(k, 0.0) for c, _, _ in runs), 3) for k in keys}
    result = {
        "log": str(args.log),
        "repeats": args.repeats,
        "load_average_1min": round(os.getloadavg()[0], 2),
        "cpu_s_median": med,
        "child_cpu_s_median": round(statistics.median(c for _, c, _ in runs), 3),
        "wall_s_median": round(statistics.median(w for _, _, w in runs), 3),
        "wall_s_all": [round(w, 3) for _, _, w in runs],
    }
    stages = {k: v for k, v in med.items() if k not in ("imports", "parsing", "total")}
    print(
        f"{args.log.name}: child CPU {result['child_cpu_s_median']:.2f} s, wall "
        f"{result['wall_s_median']:.2f} s (medians of {args.repeats}, load "
        f"{result['load_average_1min']}); imports {med.get('imports', 0):.2f}, parsing "
        f"{med.get('parsing', 0):.2f}"
    )
    print(
        "  " + ", ".join(f"{k} {v:.3f}" for k, v in sorted(stages.items(), key=lambda kv: -kv[1]))
    )
    if args.json:
        atomic_write_text(args.json, json.dumps(result, indent=2) + "\n")
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
