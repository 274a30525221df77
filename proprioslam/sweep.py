"""The paper's Fig. 10 experiments in one call: the library behind `proprioslam sweep`.

For each value of one swept parameter (wall friction, segment length or segment width) and
each random tube, record a run in simulation and map it. Runs go to worker processes; a run
whose outputs are complete (its `row.json`, written last and atomically) is skipped, so an
interrupted sweep resumes where it stopped. `results.csv` (one row a run) is rewritten
atomically as runs finish, and a box plot per swept parameter shows the raw and optimised
termination error per value, like the paper's Fig. 10.

The sweep core takes the "run one" function as an argument, so it is tested without physics
and never imports `sim` itself (DESIGN.md layering); the real one, `sim.experiment.record_and_map`,
is handed in by the CLI.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from proprioslam.atomic import atomic_write_text, make_parent
from proprioslam.compare import REPORT_KEYS, flatten_report, save_figure

# Swept parameter -> (config it belongs to, field name). The paper's Fig. 10 a-c.
PARAMETERS: dict[str, tuple[str, str]] = {
    "wall-friction": ("tube", "wall_friction"),
    "segment-length": ("robot", "segment_length"),
    "segment-width": ("robot", "segment_width"),
}
PARAMETER_LABELS = {
    "wall-friction": "wall static friction coefficient",
    "segment-length": "segment length (m)",
    "segment-width": "segment width (m)",
}
ROW_FILE = "row.json"
RESULTS_FILE = "results.csv"
LOG_FILE = "run.mcap"  # each run's log in its folder: what `--remap` maps again
LEAD_COLUMNS = ("parameter", "value", "seed", "length_m", "status", "wall_time_s")


class SweepError(ValueError):
    """A sweep request that cannot run; the message is one line, for the user."""


@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep: the swept parameter's value and the tube seed."""

    parameter: str
    value: float
    seed: int
    length: float  # random part of the tube (m)

    @property
    def name(self) -> str:
        """Folder name; it holds every field so a resumed sweep never mixes runs."""
        return f"{self.parameter}_{self.value:g}_L{self.length:g}_seed{self.seed}"


RunOne = Callable[[RunSpec, Path], dict[str, Any]]
"""Do one run into a folder; return its report figures (report.json keys) and extras."""


def parse_values(text: str) -> list[float]:
    """`0.1,0.3,0.6` -> [0.1, 0.3, 0.6]; positive finite numbers only, no duplicates."""
    values = []
    for part in text.split(","):
        part = part.strip()
        try:
            v = float(part)
        except ValueError:
            raise SweepError(f"not a number in --values: {part!r}") from None
        if not (math.isfinite(v) and v > 0):
            raise SweepError(f"--values must be positive numbers, got {part}")
        values.append(v)
    if len(set(values)) != len(values):
        raise SweepError("--values has duplicates")
    return values


def make_grid(
    parameter: str, values: Sequence[float], seeds: Iterable[int], length: float
) -> list[RunSpec]:
    """Every (value, seed) pair, tube-major: an interrupted sweep has every value on some tubes."""
    if parameter not in PARAMETERS:
        raise SweepError(f"unknown parameter {parameter!r} (choose from {', '.join(PARAMETERS)})")
    if not (math.isfinite(length) and length > 0):
        raise SweepError(f"--length must be a positive number of metres, got {length}")
    seeds = list(seeds)
    if not seeds:
        raise SweepError("--tubes must be at least 1")
    return [RunSpec(parameter, float(v), int(s), float(length)) for s in seeds for v in values]


# ---------------------------------------------------------------------------- the core
def write_json(path: Path, data: Any) -> None:
    atomic_write_text(path, json.dumps(data, indent=2, sort_keys=True) + "\n")


def _spec_row(spec: RunSpec) -> dict[str, Any]:
    return {
        "parameter": spec.parameter,
        "value": spec.value,
        "seed": spec.seed,
        "length_m": spec.length,
    }


def execute(run_one: RunOne, spec: RunSpec, run_dir: Path) -> dict[str, Any]:
    """Do one run in a worker and return its results row; a failure is a row, not a crash.

    Only a successful run writes `row.json` (its completion marker), so failed runs are
    attempted again when the sweep resumes.
    """
    run_dir.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    try:
        figures = run_one(spec, run_dir)
    except Exception as exc:  # one bad run must not stop a night-long sweep
        message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        # a marker left by an earlier run (before `--remap`) no longer says this run is done
        (run_dir / ROW_FILE).unlink(missing_ok=True)
        return {
            **_spec_row(spec),
            "status": f"failed: {type(exc).__name__}: {message}",
            "wall_time_s": time.perf_counter() - start,
        }
    row = {
        **_spec_row(spec),
        "status": "ok",
        "wall_time_s": time.perf_counter() - start,
        **flatten_report(figures),
    }
    write_json(run_dir / ROW_FILE, row)
    return row


def completed_row(run_dir: Path) -> dict[str, Any] | None:
    """The saved row of a finished run, or None when the run must be done (again)."""
    path = run_dir / ROW_FILE
    if not path.is_file():
        return None
    try:
        row = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    return row if isinstance(row, dict) and row.get("status") == "ok" else None


def results_columns(rows: Sequence[dict[str, Any]]) -> list[str]:
    """Spec columns, then the fixed report figures (DESIGN.md order), then the rest sorted."""
    present: set[str] = set()
    for r in rows:
        present.update(r)
    lead = [c for c in LEAD_COLUMNS]
    fixed = [k for k in REPORT_KEYS if k in present and k not in lead]
    rest = sorted(present - set(lead) - set(fixed))
    return lead + fixed + rest


def write_results(rows: Sequence[dict[str, Any]], path: Path) -> Path:
    """Write results.csv atomically, rows in grid order; missing figures are empty cells."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=results_columns(rows), restval="")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: _csv_value(v) for k, v in row.items()})
    atomic_write_text(path, buf.getvalue())
    return path


def _csv_value(v: Any) -> Any:
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, dict | list):
        return json.dumps(v, sort_keys=True)
    return v


def read_results(path: Path) -> list[dict[str, Any]]:
    """Read results.csv back; numbers become floats, empty cells are absent."""
    rows = []
    with open(path, newline="") as fh:
        for raw in csv.DictReader(fh):
            row: dict[str, Any] = {}
            for k, v in raw.items():
                if v == "" or v is None:
                    continue
                try:
                    row[k] = float(v)
                except ValueError:
                    row[k] = v
            rows.append(row)
    return rows


Progress = Callable[[int, int, dict[str, Any], bool], None]
"""progress(done, total, row, skipped) after each run finishes or is found complete."""


def _one_map_worker() -> None:
    """Sweep job initialiser: this job's maps use one process (see `run_sweep`)."""
    os.environ["PROPRIOSLAM_WORKERS"] = "1"


def missing_logs(specs: Sequence[RunSpec], out: str | Path) -> list[RunSpec]:
    """The runs of ``specs`` that have no recorded log under ``out``: a `--remap` of them
    would simulate, which is what the user asked not to do."""
    return [s for s in specs if not (Path(out) / "runs" / s.name / LOG_FILE).is_file()]


def check_resume(out: Path, settings: dict[str, Any], remap: bool) -> dict[str, Any]:
    """The settings an earlier run of the sweep in ``out`` kept in sweep.json ({} if none);
    SweepError if a resume (not a remap) would record new runs with other settings."""
    try:
        data = json.loads((Path(out) / "sweep.json").read_text())
    except (OSError, ValueError):
        return {}
    previous = data.get("settings") if isinstance(data, dict) else None
    previous = dict(previous) if isinstance(previous, dict) else {}
    for key, value in settings.items():
        if not remap and key in previous and previous[key] != value:
            raise SweepError(
                f"{out} was recorded with {key} {previous[key]!r}, not {value!r}: resume it "
                f"with the same {key} or give another --out"
            )
    return previous


def run_sweep(
    specs: Sequence[RunSpec],
    out: str | Path,
    *,
    jobs: int = 1,
    run_one: RunOne,
    progress: Progress | None = None,
    remap: bool = False,
    settings: dict[str, Any] | None = None,
) -> list[dict[str, Any]]:
    """Run every spec not yet complete in `jobs` worker processes; return all rows.

    results.csv is rewritten after every finished run and the box plots at the end, so an
    interrupted sweep leaves a consistent table of what is done. With ``remap`` finished runs
    are done again too: the real `run_one` reuses a run's complete log, so this maps every
    recorded run with the current estimator and config without simulating again.
    ``settings`` (e.g. the gait) are kept in sweep.json; resuming a sweep recorded with other
    settings is an error, as its new runs would not be comparable with the old ones (a remap
    simulates nothing, so it may).
    """
    if jobs < 1:
        raise SweepError(f"--jobs must be at least 1, got {jobs}")
    out = Path(out)
    settings = dict(settings or {})
    previous = check_resume(out, settings, remap)
    make_parent(out / "sweep.json")
    record = {"runs": [asdict(s) for s in specs], "n_runs": len(specs)}
    # a remap keeps what the logs were recorded with; a resume has checked they agree
    merged = {**settings, **previous} if remap else {**previous, **settings}
    if merged:
        record["settings"] = merged
    write_json(out / "sweep.json", record)
    rows: list[dict[str, Any] | None] = [None] * len(specs)
    pending: list[int] = []
    done = 0
    for i, spec in enumerate(specs):
        row = None if remap else completed_row(out / "runs" / spec.name)
        if row is None:
            pending.append(i)
            continue
        rows[i] = row
        done += 1
        if progress is not None:
            progress(done, len(specs), row, True)

    def save() -> None:
        write_results([r for r in rows if r is not None], out / RESULTS_FILE)

    save()
    if pending:
        n_jobs = min(jobs, len(pending))
        # Each job's map would fork its own worker process (`proprioslam.parallel`); with
        # several jobs the cores are taken already, so each maps in one process unless the
        # user chose otherwise (PROPRIOSLAM_WORKERS).
        one_each = n_jobs > 1 and not os.environ.get("PROPRIOSLAM_WORKERS", "").strip()
        with ProcessPoolExecutor(
            max_workers=n_jobs, initializer=_one_map_worker if one_each else None
        ) as pool:
            futures: dict[Future, int] = {
                pool.submit(execute, run_one, specs[i], out / "runs" / specs[i].name): i
                for i in pending
            }
            try:
                remaining = set(futures)
                while remaining:
                    finished, remaining = wait(remaining, return_when=FIRST_COMPLETED)
                    for fut in finished:
                        i = futures[fut]
                        try:
                            row = fut.result()
                        except Exception as exc:  # the worker process itself died
                            row = {
                                **_spec_row(specs[i]),
                                "status": f"failed: worker: {type(exc).__name__}: {exc}",
                            }
                        rows[i] = row
                        done += 1
                        save()
                        if progress is not None:
                            progress(done, len(specs), row, False)
            except BaseException:
                for fut in futures:
                    fut.cancel()
                raise
    final = [r for r in rows if r is not None]
    plot_sweep(final, out)
    return final


# ---------------------------------------------------------------------------- summaries
def _numbers(rows: Iterable[dict[str, Any]], key: str) -> np.ndarray:
    vals = [r.get(key) for r in rows]
    return np.array([float(v) for v in vals if isinstance(v, int | float) and math.isfinite(v)])


def summarise(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (parameter, value): runs, failures, median and quartiles of both termination errors."""
    groups: dict[tuple[str, float], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((str(r["parameter"]), float(r["value"])), []).append(r)
    out = []
    for (param, value), group in sorted(groups.items()):
        entry: dict[str, Any] = {
            "parameter": param,
            "value": value,
            "n_runs": len(group),
            "n_failed": sum(1 for r in group if r.get("status") != "ok"),
        }
        for which in ("raw", "optimised"):
            v = _numbers(group, f"termination_error_{which}_m")
            entry[f"n_{which}"] = int(v.size)
            if v.size:
                q1, med, q3 = np.percentile(v, [25, 50, 75])
                entry[f"median_{which}_m"] = float(med)
                entry[f"q1_{which}_m"] = float(q1)
                entry[f"q3_{which}_m"] = float(q3)
                entry[f"max_{which}_m"] = float(v.max())
        out.append(entry)
    return out


def plot_sweep(rows: Sequence[dict[str, Any]], out: str | Path) -> list[Path]:
    """One box plot per swept parameter (Fig. 10 style): termination error per value."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    out = Path(out)
    written = []
    for param in sorted({str(r["parameter"]) for r in rows}):
        prow = [r for r in rows if r["parameter"] == param]
        values = sorted({float(r["value"]) for r in prow})
        fig, ax = plt.subplots(figsize=(max(5.0, 1.2 * len(values) + 2), 4.0))
        pos = np.arange(len(values), dtype=float)
        for shift, which, colour in ((-0.18, "raw", "tab:red"), (0.18, "optimised", "tab:blue")):
            data = [
                _numbers(
                    [r for r in prow if float(r["value"]) == v], f"termination_error_{which}_m"
                )
                for v in values
            ]
            keep = [k for k, d in enumerate(data) if d.size]
            if keep:
                ax.boxplot(
                    [data[k] for k in keep],
                    positions=pos[keep] + shift,
                    widths=0.3,
                    patch_artist=True,
                    boxprops={"facecolor": colour, "alpha": 0.5},
                    medianprops={"color": "k"},
                    flierprops={"marker": ".", "markersize": 4},
                )
        counts = [sum(1 for r in prow if float(r["value"]) == v) for v in values]
        ax.set_xticks(pos, [f"{v:g}\n(n={c})" for v, c in zip(values, counts, strict=True)])
        ax.set_xlim(-0.6, len(values) - 0.4)
        ax.set_xlabel(PARAMETER_LABELS.get(param, param))
        ax.set_ylabel("termination error (m)")
        ax.set_title(f"termination error vs {PARAMETER_LABELS.get(param, param)}")
        ax.grid(True, axis="y", lw=0.3)
        ax.legend(
            handles=[
                Patch(facecolor="tab:red", alpha=0.5, label="raw (self-posture motion model)"),
                Patch(facecolor="tab:blue", alpha=0.5, label="optimised (contour matches)"),
            ],
            fontsize=8,
        )
        fig.tight_layout()
        written.append(save_figure(fig, out / f"fig10_{param}.png"))
        plt.close(fig)
    return written
