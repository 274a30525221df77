"""A real tiny sweep (physics + mapping): 2 friction values x 2 tubes x 3 m, then a resume."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import pytest
from cli_run import run_cli


@pytest.mark.slow
def test_tiny_wall_friction_sweep_end_to_end(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    pytest.importorskip("sim.recorder", reason="sim.recorder (the run recorder) not there yet")
    out = tmp_path / "sweep"
    args = ["sweep", "--param", "wall-friction", "--values", "0.3,0.9", "--tubes", "2"]
    args += ["--length", "3", "--jobs", "2", "--out", str(out)]
    res = run_cli(capsys, *args)
    assert res.exit_code == 0, res.output
    with open(out / "results.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [(float(r["value"]), int(r["seed"])) for r in rows] == [
        (0.3, 0),
        (0.9, 0),
        (0.3, 1),
        (0.9, 1),
    ]
    assert all(r["status"] == "ok" for r in rows), [r["status"] for r in rows]
    assert all(r["sim_gait"] == "stride-matched" for r in rows)  # the default gait
    assert all(4.0 <= float(r["sim_sigma2_median"]) <= 12.0 for r in rows)
    for r in rows:
        for key in ("termination_error_raw_m", "termination_error_optimised_m"):
            assert math.isfinite(float(r[key])) and float(r[key]) >= 0.0
        assert int(r["n_samples"]) > 0 and float(r["wall_time_s"]) > 0
    for r in rows:
        run_dir = out / "runs" / f"wall-friction_{float(r['value']):g}_L3_seed{r['seed']}"
        assert (run_dir / "run.mcap").is_file() and (run_dir / "map" / "report.json").is_file()
    assert (out / "fig10_wall-friction.png").stat().st_size > 10_000
    # Different tubes must give different runs (the seed reaches the tube generator).
    assert rows[0]["n_samples"] != rows[2]["n_samples"] or (
        rows[0]["termination_error_raw_m"] != rows[2]["termination_error_raw_m"]
    )
    # Resume: nothing is simulated or mapped again, the table is unchanged.
    logs = sorted((out / "runs").glob("*/run.mcap"))
    stamps = [
        (p.stat().st_mtime_ns, (p.parent / "map" / "report.json").stat().st_mtime_ns) for p in logs
    ]
    res = run_cli(capsys, *args)
    assert res.exit_code == 0, res.output
    assert stamps == [
        (p.stat().st_mtime_ns, (p.parent / "map" / "report.json").stat().st_mtime_ns) for p in logs
    ]
    with open(out / "results.csv", newline="") as fh:
        assert list(csv.DictReader(fh)) == rows
    # Remap with another estimator config: the logs stay, every map is made again with it.
    cfg = tmp_path / "cfg.json"
    cfg.write_text('{"graph": {"method": "isam2"}}')
    res = run_cli(capsys, *args, "--remap", "--config", cfg)
    assert res.exit_code == 0, res.output
    assert [p.stat().st_mtime_ns for p in logs] == [s[0] for s in stamps]
    for p in logs:
        assert (p.parent / "map" / "report.json").stat().st_mtime_ns > stamps[logs.index(p)][1]
        used = json.loads((p.parent / "map" / "config.json").read_text())
        assert used["graph"]["method"] == "isam2"
    res = run_cli(capsys, *args, "--config", tmp_path / "missing.json")
    assert res.exit_code != 0 and "config file not found" in res.output
    assert "Traceback" not in res.output
