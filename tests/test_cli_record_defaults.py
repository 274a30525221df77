"""`record` takes its defaults from the config dataclasses, so the two cannot drift apart."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from cli_run import run_cli


def stopped_recorder(monkeypatch: pytest.MonkeyPatch) -> dict:
    """Replace the recorder by one that keeps the configs it was given and stops there."""
    recorder = pytest.importorskip("sim.recorder")
    seen: dict = {}

    def fake_record(out, tube_cfg, robot, gait_cfg, sim_cfg, **kwargs):
        seen.update(tube=tube_cfg, robot=robot, gait=gait_cfg, sim=sim_cfg, kwargs=kwargs)
        raise ValueError("stop here")

    monkeypatch.setattr(recorder, "record", fake_record)
    return seen


def test_record_passes_only_given_options(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    seen = stopped_recorder(monkeypatch)
    from sim.gait import GaitConfig
    from sim.tube import TubeConfig
    from sim.world import SimConfig

    out = tmp_path / "run.mcap"
    result = run_cli(capsys, "record", "--out", out, "--seed", "4", "--wall-friction", "0.3")
    assert result.exit_code != 0 and "stop here" in result.output
    assert seen["tube"] == TubeConfig(seed=4, wall_friction=0.3)
    assert seen["sim"] == SimConfig()
    assert seen["gait"] == GaitConfig()
    assert "ground_truth_rate_hz" not in seen["kwargs"]


def test_record_takes_the_gait_interval_in_degrees_and_the_peak_distance(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    seen = stopped_recorder(monkeypatch)
    from sim.gait import GaitConfig

    args = ("--gait-interval-deg", "36", "--peak-distance", "30")
    result = run_cli(capsys, "record", "--out", tmp_path / "r.mcap", *args)
    assert "stop here" in result.output
    assert seen["gait"] == GaitConfig(interval=math.radians(36.0), peak_distance=30.0)


def test_record_takes_the_gait_and_the_mask_widths(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    seen = stopped_recorder(monkeypatch)
    from sim.gait import GaitConfig

    out = tmp_path / "r.mcap"
    result = run_cli(capsys, "record", "--out", out, "--gait", "paper", "--mask-sigma2", "7.5")
    assert "stop here" in result.output
    assert seen["gait"] == GaitConfig(sigma2=7.5, stride_matching=None)
    result = run_cli(capsys, "record", "--out", out, "--mask-sigma1", "4")
    assert seen["gait"] == GaitConfig(sigma1=4.0)  # the default gait: stride-matched
    result = run_cli(capsys, "record", "--out", out, "--stride-target-offset", "-0.06")
    assert seen["gait"].stride_matching.target_offset_m == -0.06
    result = run_cli(
        capsys, "record", "--out", out, "--gait", "paper", "--stride-target-offset", "-0.06"
    )
    assert result.exit_code == 1
    assert "--stride-target-offset needs the stride-matched gait" in result.output


def test_record_refuses_an_unknown_gait_in_one_line(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    stopped_recorder(monkeypatch)
    result = run_cli(capsys, "record", "--out", tmp_path / "r.mcap", "--gait", "fast")
    assert result.exit_code == 1
    assert result.output.strip() == (
        "error: unknown gait 'fast': choose from stride-matched, paper"
    )
    assert not (tmp_path / "r.mcap").exists()
