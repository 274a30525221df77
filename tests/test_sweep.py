"""The sweep core with a fake "run one" (no physics): grid, workers, resume, CSV, box plots."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from cli_run import run_cli

from proprioslam import sweep
from proprioslam.sweep import RunSpec, SweepError


def fake_run_one(spec: RunSpec, run_dir: Path) -> dict:
    """Deterministic figures from the spec; leaves a call marker so tests count real calls."""
    with open(run_dir.parent.parent / "calls.log", "a") as fh:
        fh.write(spec.name + "\n")
    if spec.value == 0.5 and spec.seed == 1 and not (run_dir / "allow").exists():
        raise RuntimeError("anchor slipped out of the tube\nsecond line")
    return {
        "n_samples": 1000 + spec.seed,
        "n_stable_poses": 10,
        "termination_error_raw_m": spec.value * (spec.seed + 1),
        "termination_error_optimised_m": spec.value * (spec.seed + 1) / 10.0,
        "timing_s": {"motion_model": 0.5, "pose_graph": 0.25},
        "warnings": ["a", "b"],
        "sim_reason": "reached_end",
    }


def calls(out: Path) -> list[str]:
    path = out / "calls.log"
    return path.read_text().split() if path.exists() else []


def read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_parse_values() -> None:
    assert sweep.parse_values("0.1, 0.3,1.2") == [0.1, 0.3, 1.2]
    for bad, msg in [("0.1,x", "not a number"), ("0.1,-1", "positive"), ("1,1", "duplicates")]:
        with pytest.raises(SweepError, match=msg):
            sweep.parse_values(bad)


def test_grid_is_tube_major_and_names_are_unique() -> None:
    specs = sweep.make_grid("wall-friction", [0.1, 0.3], range(3), 20.0)
    assert [(s.value, s.seed) for s in specs][:4] == [(0.1, 0), (0.3, 0), (0.1, 1), (0.3, 1)]
    assert len({s.name for s in specs}) == 6
    assert specs[0].name == "wall-friction_0.1_L20_seed0"
    with pytest.raises(SweepError, match="unknown parameter"):
        sweep.make_grid("gravity", [1.0], [0], 20.0)


def test_sweep_runs_every_spec_in_workers_and_writes_csv_and_plot(tmp_path: Path) -> None:
    specs = sweep.make_grid("wall-friction", [0.25, 1.0], range(3), 3.0)
    seen = []
    rows = sweep.run_sweep(
        specs, tmp_path, jobs=2, run_one=fake_run_one, progress=lambda *a: seen.append(a[:2])
    )
    assert sorted(calls(tmp_path)) == sorted(s.name for s in specs)
    assert seen[-1] == (6, 6) and len(seen) == 6
    table = read_csv(tmp_path / "results.csv")
    assert [(float(r["value"]), int(r["seed"])) for r in table] == [
        (s.value, s.seed) for s in specs
    ]
    header = list(table[0])
    assert header[:6] == list(sweep.LEAD_COLUMNS)
    assert header[6:8] == ["termination_error_raw_m", "termination_error_optimised_m"]
    last = table[-1]  # value 1.0, seed 2 (tube-major order)
    assert float(last["termination_error_raw_m"]) == pytest.approx(3.0)
    assert float(last["timing_s"]) == pytest.approx(0.75)
    assert last["warnings (count)"] == "2" and last["status"] == "ok"
    assert all(float(r["wall_time_s"]) >= 0 for r in table)
    assert rows[-1]["termination_error_optimised_m"] == pytest.approx(0.3)
    png = tmp_path / "fig10_wall-friction.png"
    assert png.read_bytes()[:4] == b"\x89PNG"
    assert (tmp_path / "results.csv").stat().st_mode & 0o044 == 0o044  # readable by all
    leftovers = [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]
    assert leftovers == []


def test_sweep_resumes_skipping_complete_runs(tmp_path: Path) -> None:
    specs = sweep.make_grid("segment-length", [0.12, 0.15], range(2), 3.0)
    sweep.run_sweep(specs, tmp_path, jobs=1, run_one=fake_run_one)
    assert len(calls(tmp_path)) == 4
    first = (tmp_path / "results.csv").read_text()
    skipped = []
    sweep.run_sweep(
        specs, tmp_path, jobs=2, run_one=fake_run_one, progress=lambda *a: skipped.append(a[3])
    )
    assert len(calls(tmp_path)) == 4 and skipped == [True] * 4
    # A run whose outputs are incomplete (no row.json) is done again, and only that one.
    (tmp_path / "runs" / specs[2].name / sweep.ROW_FILE).unlink()
    sweep.run_sweep(specs, tmp_path, jobs=2, run_one=fake_run_one)
    assert calls(tmp_path)[4:] == [specs[2].name]
    table = read_csv(tmp_path / "results.csv")
    before = list(csv.DictReader(first.splitlines()))
    drop = {"wall_time_s"}
    assert [{k: v for k, v in r.items() if k not in drop} for r in table] == [
        {k: v for k, v in r.items() if k not in drop} for r in before
    ]


def test_remap_does_every_finished_run_again(tmp_path: Path) -> None:
    specs = sweep.make_grid("segment-width", [0.04, 0.06], range(2), 3.0)
    sweep.run_sweep(specs, tmp_path, jobs=1, run_one=fake_run_one)
    sweep.run_sweep(specs, tmp_path, jobs=1, run_one=fake_run_one)  # resume: nothing to do
    assert len(calls(tmp_path)) == 4
    skipped = []
    rows = sweep.run_sweep(
        specs,
        tmp_path,
        jobs=2,
        run_one=fake_run_one,
        progress=lambda *a: skipped.append(a[3]),
        remap=True,
    )
    assert sorted(calls(tmp_path)[4:]) == sorted(s.name for s in specs)
    assert skipped == [False] * 4 and all(r["status"] == "ok" for r in rows)
    assert len(read_csv(tmp_path / "results.csv")) == 4


def test_a_run_failing_on_remap_loses_its_old_completion_marker(tmp_path: Path) -> None:
    specs = sweep.make_grid("wall-friction", [0.5], range(2), 3.0)
    (tmp_path / "runs" / specs[1].name).mkdir(parents=True)
    (tmp_path / "runs" / specs[1].name / "allow").touch()  # seed 1 at 0.5 succeeds this time
    sweep.run_sweep(specs, tmp_path, jobs=1, run_one=fake_run_one)
    assert (tmp_path / "runs" / specs[1].name / sweep.ROW_FILE).is_file()
    (tmp_path / "runs" / specs[1].name / "allow").unlink()  # and fails when mapped again
    rows = sweep.run_sweep(specs, tmp_path, jobs=1, run_one=fake_run_one, remap=True)
    assert [r["status"].split(":")[0] for r in rows] == ["ok", "failed"]
    assert not (tmp_path / "runs" / specs[1].name / sweep.ROW_FILE).exists()
    # so a later resume does it again instead of reporting the stale result
    sweep.run_sweep(specs, tmp_path, jobs=1, run_one=fake_run_one)
    assert calls(tmp_path)[-1] == specs[1].name


def test_a_failing_run_is_a_row_and_is_retried_on_resume(tmp_path: Path) -> None:
    specs = sweep.make_grid("segment-width", [0.05, 0.5], range(2), 3.0)
    rows = sweep.run_sweep(specs, tmp_path, jobs=2, run_one=fake_run_one)
    bad = [r for r in rows if r["status"] != "ok"]
    assert len(bad) == 1 and bad[0]["value"] == 0.5 and bad[0]["seed"] == 1
    assert bad[0]["status"] == "failed: RuntimeError: anchor slipped out of the tube"
    table = read_csv(tmp_path / "results.csv")
    assert len(table) == 4 and table[3]["termination_error_raw_m"] == ""
    summary = {s["value"]: s for s in sweep.summarise(rows)}
    assert summary[0.5]["n_failed"] == 1 and summary[0.5]["n_raw"] == 1
    # Resume: only the failed run is attempted again; now it succeeds.
    (tmp_path / "runs" / specs[3].name / "allow").write_text("")
    n = len(calls(tmp_path))
    rows = sweep.run_sweep(specs, tmp_path, jobs=2, run_one=fake_run_one)
    assert calls(tmp_path)[n:] == [specs[3].name]
    assert all(r["status"] == "ok" for r in rows)


def test_summary_gives_median_and_quartiles() -> None:
    rows = [
        {"parameter": "wall-friction", "value": 0.3, "seed": s, "status": "ok",
         "termination_error_raw_m": e, "termination_error_optimised_m": e / 2}
        for s, e in enumerate([1.0, 2.0, 3.0, 4.0, 5.0])
    ]  # fmt: skip
    (s,) = sweep.summarise(rows)
    assert s["median_raw_m"] == 3.0 and s["q1_raw_m"] == 2.0 and s["q3_raw_m"] == 4.0
    assert s["median_optimised_m"] == 1.5 and s["max_optimised_m"] == 2.5
    assert s["n_runs"] == 5 and s["n_failed"] == 0


def test_results_csv_round_trips(tmp_path: Path) -> None:
    rows = [
        {"parameter": "wall-friction", "value": 0.1, "seed": 0, "status": "ok", "x": 1 / 3},
        {"parameter": "wall-friction", "value": 0.3, "seed": 1, "status": "failed: boom"},
    ]
    sweep.write_results(rows, tmp_path / "r.csv")
    back = sweep.read_results(tmp_path / "r.csv")
    assert back[0]["x"] == 1 / 3 and "x" not in back[1]
    assert back[1]["status"] == "failed: boom"


def test_box_plot_has_one_panel_per_parameter(tmp_path: Path) -> None:
    rng = np.random.default_rng(4)
    rows = [
        {"parameter": p, "value": v, "seed": s, "status": "ok",
         "termination_error_raw_m": float(rng.uniform(0, 2)),
         "termination_error_optimised_m": float(rng.uniform(0, 1))}
        for p in ("wall-friction", "segment-length") for v in (0.1, 0.2) for s in range(3)
    ]  # fmt: skip
    rows.append({"parameter": "wall-friction", "value": 0.9, "seed": 0, "status": "failed: x"})
    paths = sweep.plot_sweep(rows, tmp_path)
    assert sorted(p.name for p in paths) == [
        "fig10_segment-length.png",
        "fig10_wall-friction.png",
    ]


@pytest.mark.parametrize(
    "args, message",
    [
        (["--param", "gravity", "--values", "1"], "unknown parameter 'gravity'"),
        (["--param", "wall-friction", "--values", "0.1,abc"], "not a number in --values"),
        (["--param", "wall-friction", "--values", "0.1", "--jobs", "0"], "--jobs must be"),
        (["--param", "wall-friction", "--values", "0.1", "--tubes", "0"], "--tubes must be"),
        (["--param", "wall-friction", "--values", "0.1", "--gait", "fast"], "unknown --gait"),
    ],
)
def test_cli_sweep_bad_arguments_are_one_line(
    tmp_path: Path, args: list, message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    res = run_cli(capsys, "sweep", *args, "--out", tmp_path / "s")
    assert res.exit_code != 0
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], res.output
    assert not (tmp_path / "s").exists()


def test_row_json_is_the_completion_marker(tmp_path: Path) -> None:
    spec = RunSpec("wall-friction", 0.3, 0, 3.0)
    run_dir = tmp_path / "runs" / spec.name
    row = sweep.execute(fake_run_one, spec, run_dir)
    assert json.loads((run_dir / sweep.ROW_FILE).read_text()) == row
    assert sweep.completed_row(run_dir) == row
    (run_dir / sweep.ROW_FILE).write_text("{trunc")
    assert sweep.completed_row(run_dir) is None


def _report_workers_setting(spec: RunSpec, run_dir: Path) -> dict:
    import os

    return {"n_samples": 1, "workers_env": os.environ.get("PROPRIOSLAM_WORKERS", "unset")}


@pytest.mark.parametrize("jobs, env, expected", [(2, None, "1"), (1, None, "unset"), (2, "2", "2")])
def test_parallel_jobs_map_in_one_process_each_unless_told(
    tmp_path: Path, monkeypatch, jobs, env, expected
) -> None:
    """Two sweep jobs on two cores: each job's map must not fork a second worker too."""
    if env is None:
        monkeypatch.delenv("PROPRIOSLAM_WORKERS", raising=False)
    else:
        monkeypatch.setenv("PROPRIOSLAM_WORKERS", env)
    specs = sweep.make_grid("wall-friction", [0.1, 0.3], [0], 20.0)
    rows = sweep.run_sweep(specs, tmp_path, jobs=jobs, run_one=_report_workers_setting)
    assert [r["workers_env"] for r in rows] == [expected, expected]


def test_remap_without_recorded_logs_simulates_nothing(tmp_path: Path, capsys) -> None:
    """`--remap` on the wrong folder must not start hours of simulation: one line, exit 1."""
    out = tmp_path / "not_a_sweep"
    out.mkdir()
    args = ("--param", "wall-friction", "--values", "0.9,0.3", "--tubes", "1", "--length", "1")
    res = run_cli(capsys, "sweep", *args, "--out", out, "--remap")
    assert res.exit_code == 1 and "Traceback" not in res.output
    assert res.output.strip().splitlines() == [
        f"error: --remap maps recorded runs only: 2 of 2 have no log in {out / 'runs'} "
        "(first: wall-friction_0.9_L1_seed0); run the sweep without --remap to record"
    ]
    assert list(out.iterdir()) == []


def test_missing_logs_are_the_runs_without_a_log(tmp_path: Path) -> None:
    specs = sweep.make_grid("wall-friction", [0.9], range(3), 1.0)
    (tmp_path / "runs" / specs[1].name).mkdir(parents=True)
    (tmp_path / "runs" / specs[1].name / sweep.LOG_FILE).write_bytes(b"log")
    (tmp_path / "runs" / specs[2].name).mkdir(parents=True)  # a folder, but no log in it
    assert sweep.missing_logs(specs, tmp_path) == [specs[0], specs[2]]


def test_resuming_a_sweep_with_another_gait_is_refused_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Its new runs would not be comparable with the recorded ones; a remap may (no physics)."""
    out = tmp_path / "s"
    out.mkdir()
    (out / "sweep.json").write_text(json.dumps({"runs": [], "settings": {"gait": "paper"}}))
    args = ["sweep", "--param", "wall-friction", "--values", "0.1", "--out", out]
    res = run_cli(capsys, *args)
    assert res.exit_code == 1
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and "recorded with gait 'paper', not 'stride-matched'" in lines[0]
    assert json.loads((out / "sweep.json").read_text())["settings"] == {"gait": "paper"}
    assert not (out / "runs").exists()


def test_sweep_json_keeps_the_settings(tmp_path: Path) -> None:
    specs = sweep.make_grid("wall-friction", [0.1], [0], 3.0)
    run_sweep, fake_run = sweep.run_sweep, fake_run_one
    run_sweep(specs, tmp_path, run_one=fake_run, settings={"gait": "paper"})
    assert json.loads((tmp_path / "sweep.json").read_text())["settings"] == {"gait": "paper"}
    # a remap with another gait maps the same logs: the record keeps what they were made with
    run_sweep(specs, tmp_path, run_one=fake_run, remap=True, settings={"gait": "stride-matched"})
    assert json.loads((tmp_path / "sweep.json").read_text())["settings"] == {"gait": "paper"}
    with pytest.raises(SweepError, match="recorded with gait 'paper'"):
        run_sweep(specs, tmp_path, run_one=fake_run, settings={"gait": "stride-matched"})
