"""Bench: wall-clock time and peak memory of `proprioslam map` against tube length.

Why: the goal is a 20 m run mapped in < 3 s and < 500 MB on a laptop-class core, so that a
whole Fig. 10 sweep is dominated by simulation, not by mapping. Each measurement is the real
command in a child process (interpreter start-up and imports included, as a user sees it);
peak memory is that child's own maximum resident set size (`os.wait4` rusage), so repeats do
not contaminate each other. The child's CPU time (user + system, same rusage) is kept too: on a
shared machine it moves far less than the wall time. Start-up (importing what `map` imports)
is measured on its own the same way.

Logs are recorded once (`proprioslam record`) into bench/results/logs/ and reused.

    .venv/bin/python bench/map_speed.py [--lengths 5,10,20] [--repeats 3] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from datetime import UTC, datetime
from pathlib import Path

from proprioslam.atomic import atomic_write_text

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
GOAL = {"length_m": 20.0, "wall_s": 3.0, "peak_rss_mb": 500.0}


def machine() -> dict:
    """What the numbers were measured on."""
    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem_gb = None
    try:
        mem_gb = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 1e9
    except (ValueError, OSError):
        pass
    return {
        "platform": platform.platform(),
        "python": platform.python_version(),
        "cpu": cpu,
        "n_cpus": os.cpu_count(),
        "memory_gb": None if mem_gb is None else round(mem_gb, 1),
        "load_average_1min": round(os.getloadavg()[0], 2),
    }


def tool(name: str) -> str:
    """The venv's console script next to this interpreter (falls back to PATH)."""
    path = Path(sys.executable).parent / name
    return str(path) if path.exists() else shutil.which(name) or name


def _tree(pid: int) -> list[int]:
    """`pid` and all its descendants (Linux /proc)."""
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        try:
            for task in os.listdir(f"/proc/{p}/task"):
                kids = Path(f"/proc/{p}/task/{task}/children").read_text().split()
                todo.extend(int(k) for k in kids)
        except OSError:
            pass
    return out


def _pss_mb(pids: list[int]) -> float:
    """Summed proportional set size of `pids` in MB: shared pages counted once in all."""
    total = 0
    for p in pids:
        try:
            for line in Path(f"/proc/{p}/smaps_rollup").read_text().splitlines():
                if line.startswith("Pss:"):
                    total += int(line.split()[1])
                    break
        except OSError:
            pass
    return total / 1024.0


class PssSampler(threading.Thread):
    """Peak summed PSS of a process and its workers, sampled every 20 ms.

    Why: `map` forks workers, and each one's RSS counts the pages it shares with its parent,
    so ru_maxrss (the largest single process) is not the memory the run holds; the sum of
    PSS over the process tree is (pages shared by k processes count 1/k in each).
    """

    def __init__(self, pid: int) -> None:
        super().__init__(daemon=True)
        self.pid, self.peak_mb, self._halt = pid, 0.0, threading.Event()

    def run(self) -> None:
        while not self._halt.is_set():
            self.peak_mb = max(self.peak_mb, _pss_mb(_tree(self.pid)))
            self._halt.wait(0.02)

    def stop(self) -> float:
        self._halt.set()
        self.join()
        return self.peak_mb


def measure(cmd: list[str], pss: bool = False) -> tuple[float, float, float, float | None]:
    """Run `cmd` as a child: (wall seconds, its peak RSS in MB, its CPU seconds, and with
    ``pss`` the peak summed PSS of it and its workers in MB). Workers are reaped by the child,
    so its rusage includes their CPU time and the largest RSS of any of them."""
    with tempfile.TemporaryFile() as err_file:  # a file, not a pipe: no deadlock on chatter
        start = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err_file)
        sampler = PssSampler(proc.pid) if pss and Path("/proc/self/smaps_rollup").exists() else None
        if sampler is not None:
            sampler.start()
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - start
        peak_pss = sampler.stop() if sampler is not None else None
        proc.returncode = os.waitstatus_to_exitcode(status)
        err_file.seek(0)
        err = err_file.read().decode(errors="replace")
    if proc.returncode != 0:
        last = (err.strip().splitlines() or ["?"])[-1]
        raise SystemExit(f"error: {' '.join(cmd)} failed: {last}")
    # ru_maxrss is in KiB on Linux
    return wall, usage.ru_maxrss / 1024.0, usage.ru_utime + usage.ru_stime, peak_pss


def ensure_log(length: float, seed: int, logs: Path) -> tuple[Path, float | None]:
    """The bench log for one tube length, recorded now if missing (returns record seconds)."""
    log = logs / f"tube_L{length:g}_seed{seed}.mcap"
    if log.is_file():
        return log, None
    logs.mkdir(parents=True, exist_ok=True)
    cmd = [tool("proprioslam"), "record", "--seed", str(seed), "--length", f"{length:g}"]
    start = time.perf_counter()
    res = subprocess.run([*cmd, "--out", str(log)], capture_output=True, text=True)
    if res.returncode != 0:
        last = (res.stderr.strip().splitlines() or ["?"])[-1]
        raise SystemExit(f"error: recording {log.name} failed: {last}")
    return log, time.perf_counter() - start


def bench_one(log: Path, repeats: int) -> dict:
    """Map `log` `repeats` times; medians, all samples, and the pipeline's stage timings."""
    walls, rss, cpus, stages = [], [], [], []
    report: dict = {}
    with tempfile.TemporaryDirectory(prefix="map-speed-") as tmp:
        out = Path(tmp) / "map"
        for _ in range(repeats):
            cmd = [tool("proprioslam"), "map", str(log), "--out", str(out), "--force"]
            wall, peak, cpu, _ = measure(cmd)
            walls.append(wall)
            rss.append(peak)
            cpus.append(cpu)
            report = json.loads((out / "report.json").read_text())
            stages.append(report.get("timing_s", {}))
        # one more run for the memory of the whole process tree (its sampling costs CPU, so
        # it is kept out of the timed runs)
        _, peak, _, pss = measure(cmd, pss=True)
        rss.append(peak)
    stage_names = sorted({k for s in stages for k in s})
    return {
        "log": str(log.relative_to(HERE.parent)) if log.is_relative_to(HERE.parent) else str(log),
        "log_size_mb": round(log.stat().st_size / 1e6, 2),
        "n_samples": report.get("n_samples"),
        "duration_s": report.get("duration_s"),
        "path_length_raw_m": report.get("path_length_raw_m"),
        "n_stable_poses": report.get("n_stable_poses"),
        "n_matches": report.get("n_matches"),
        "wall_s_median": round(statistics.median(walls), 3),
        "wall_s_all": [round(w, 3) for w in walls],
        "cpu_s_median": round(statistics.median(cpus), 3),
        "cpu_s_all": [round(c, 3) for c in cpus],
        "peak_rss_mb_max": round(max(rss), 1),
        "peak_pss_tree_mb": None if pss is None else round(pss, 1),
        "pipeline_timing_s_median": {
            k: round(statistics.median(s.get(k, 0.0) for s in stages), 4) for k in stage_names
        },
    }


STARTUP_IMPORTS = (
    "import proprioslam.cli, proprioslam.pipeline, proprioslam.export, "
    "proprioslam.evaluation.report"
)


def bench_startup(repeats: int) -> dict:
    """Wall and CPU seconds of a child that only imports what `proprioslam map` imports."""
    walls, cpus = [], []
    for _ in range(repeats):
        wall, _, cpu, _ = measure([sys.executable, "-c", STARTUP_IMPORTS])
        walls.append(wall)
        cpus.append(cpu)
    return {
        "what": f"python -c {STARTUP_IMPORTS!r}",
        "wall_s_median": round(statistics.median(walls), 3),
        "cpu_s_median": round(statistics.median(cpus), 3),
        "wall_s_all": [round(w, 3) for w in walls],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lengths", default="5,10,20", help="tube lengths (m), comma-separated")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0, help="tube seed of every bench log")
    ap.add_argument("--logs", type=Path, default=RESULTS / "logs")
    ap.add_argument("--out", type=Path, default=RESULTS / "map_speed.json")
    args = ap.parse_args()
    try:
        lengths = [float(v) for v in args.lengths.split(",")]
    except ValueError:
        raise SystemExit(f"error: --lengths must be numbers, got {args.lengths!r}") from None
    if args.repeats < 1:
        raise SystemExit("error: --repeats must be at least 1")
    startup = bench_startup(max(3, args.repeats))
    print(
        f"start-up (imports): {startup['wall_s_median']:.2f} s wall, "
        f"{startup['cpu_s_median']:.2f} s CPU"
    )
    rows = []
    for length in lengths:
        log, record_s = ensure_log(length, args.seed, args.logs)
        row = {"length_m": length, **bench_one(log, args.repeats)}
        if record_s is not None:
            row["record_wall_s"] = round(record_s, 1)
        rows.append(row)
        print(
            f"{length:g} m: map {row['wall_s_median']:.2f} s wall, "
            f"{row['cpu_s_median']:.2f} s CPU (medians of {args.repeats}), "
            f"peak RSS {row['peak_rss_mb_max']:.0f} MB (one process), whole tree "
            f"{row['peak_pss_tree_mb'] or float('nan'):.0f} MB PSS, {row['n_samples']} samples"
        )
    goal_rows = [r for r in rows if r["length_m"] == GOAL["length_m"]]
    result = {
        "bench": "map_speed",
        "date_utc": datetime.now(UTC).isoformat(timespec="seconds"),
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "machine": machine(),
        "what": "`proprioslam map LOG --out DIR --force` in a child process: wall time "
        "(start-up included), the child's CPU time (user + sys, its workers included) and peak "
        "RSS (ru_maxrss: the largest single process), and in one more run the peak summed PSS "
        "of the child and its forked workers (the memory the run holds)",
        "workers": os.environ.get("PROPRIOSLAM_WORKERS", "default (min(2, CPUs))"),
        "goal": GOAL,
        "goal_met": (
            None
            if not goal_rows
            else goal_rows[0]["wall_s_median"] < GOAL["wall_s"]
            and max(goal_rows[0]["peak_rss_mb_max"], goal_rows[0]["peak_pss_tree_mb"] or 0.0)
            < GOAL["peak_rss_mb"]
        ),
        "startup": startup,
        "results": rows,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out, json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
