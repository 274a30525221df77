"""`proprioslam record`'s blocky-wall and per-joint-bias options reach the sim configs."""

from __future__ import annotations

from pathlib import Path

import pytest
from cli_run import run_cli


def _capture(monkeypatch: pytest.MonkeyPatch) -> dict:
    recorder = pytest.importorskip("sim.recorder")
    seen: dict = {}

    def fake_record(out, tube_cfg, robot, gait_cfg, sim_cfg, **kwargs):
        seen.update(tube=tube_cfg, sim=sim_cfg)
        raise ValueError("stop here")

    monkeypatch.setattr(recorder, "record", fake_record)
    return seen


def test_wall_style_block_length_and_per_joint_bias_options(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from sim.tube import TubeConfig
    from sim.world import SimConfig

    seen = _capture(monkeypatch)
    args = ["record", "--out", str(tmp_path / "r.mcap"), "--wall-style", "blocky"]
    args += ["--block-length", "0.2", "--joint-bias-std-deg", "1.5", "--noise-seed", "3"]
    result = run_cli(capsys, *args)
    assert "stop here" in result.output
    assert seen["tube"] == TubeConfig(wall_style="blocky", block_length=0.2)
    assert seen["sim"] == SimConfig(joint_bias_std_deg=1.5, seed=3)


def test_bad_wall_style_is_one_clear_line(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    seen = _capture(monkeypatch)
    out = tmp_path / "r.mcap"
    result = run_cli(capsys, "record", "--out", out, "--wall-style", "bricks")
    assert result.exit_code != 0 and not seen
    assert "wall_style must be one of" in result.output
    assert "Traceback" not in result.output and not out.exists()
