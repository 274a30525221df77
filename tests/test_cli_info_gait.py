"""`proprioslam info` on the gait record: the stride-matching controller's settings and record."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from cli_run import run_cli

from proprioslam.robot import RobotModel
from proprioslam.runlog import RunWriter

ROBOT = RobotModel()
PRIOR = {"width_min": 0.4, "width_max": 0.45}


def _log(path: Path, gait: dict, outcome: dict) -> Path:
    nj = ROBOT.n_joints
    with RunWriter(path, robot=ROBOT, gait=gait, prior=PRIOR, tube={}, sim={}) as w:
        for k in range(3):
            w.write_sample(0.1 * k, np.zeros(nj), np.zeros(nj), np.ones(nj))
        w.close(outcome)
    return path


def test_info_shows_the_stride_matching_record(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    outcome = {
        "reason": "reached_end",
        "progress_m": 2.0,
        "cycles": 4,
        "cycle_sigma2": [9.0, 7.9, 7.4, 7.2],
        "cycle_apex_offset_m": [-0.15, -0.05, 0.02, -0.01],
    }
    log = _log(tmp_path / "s.mcap", {"sigma2": 9.0, "stride_matching": {"gain": 0.6}}, outcome)
    res = run_cli(capsys, "info", log)
    assert res.exit_code == 0, res.output
    assert "stride_matching=on (gain 0.6)" in res.output
    # last half of the cycles: |0.02|, |-0.01| -> the median of the two sorted is the upper one
    assert (
        "stride matching: sigma2 9 -> 7.20 (median 7.90); median |offset| 20 mm over the last "
        "half of the cycles" in res.output
    )


def test_info_on_a_paper_gait_log(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    outcome = {"reason": "stall", "progress_m": 1.0, "cycles": 2, "cycle_sigma2": []}
    log = _log(tmp_path / "p.mcap", {"sigma2": 9.0, "stride_matching": None}, outcome)
    res = run_cli(capsys, "info", log)
    assert res.exit_code == 0, res.output
    assert "stride_matching=off (the paper's fixed mask)" in res.output
    assert "stride matching:" not in res.output
