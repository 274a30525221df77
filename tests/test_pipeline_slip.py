"""Issue 7 end to end: on a simulated run with slip, the contour matches reduce the error.

Wall friction 0.3 lets anchors creep (a few mm per cycle), so the raw self-posture trajectory
drifts. In a straight tube that drift runs along the tube, where two overlapping stable poses'
contours look the same and a match cannot see it, so the run is a short tube that keeps turning
(4 m of bends up to 90 deg after the entrance canal). Measured with
``bench/sim_slip_search.py --friction 0.3 --seeds 0 1 2 3 4 --length 4`` (results in
bench/results/sim_slip_search.json): raw -> optimised termination error 19.8 -> 13.1 mm (seed 0),
17.9 -> 8.5 (1), 24.7 -> 22.4 (2), 24.4 -> 15.0 (3), 16.9 -> 15.3 (4): better on all five.
Seed 0 (a median improvement, -34%) is the one tested here.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from proprioslam.pipeline import run as map_run
from proprioslam.robot import RobotModel

sim_recorder = pytest.importorskip("sim.recorder")


@pytest.mark.slow
def test_contour_matches_reduce_termination_error_with_slip(tmp_path: Path) -> None:
    from sim.gait import GaitConfig
    from sim.tube import TubeConfig
    from sim.world import SimConfig

    tube = TubeConfig(
        seed=0,
        length=4.0,
        entrance_canal_length=6.5,
        turn_max_deg=90.0,
        bend_length=2.0,
        straight_max=0.5,
        wall_friction=0.3,
    )
    log, sim = sim_recorder.record(
        tmp_path / "slip.mcap", tube, RobotModel(), GaitConfig(), SimConfig(max_time=150.0)
    )
    assert sim.reason == "reached_end"
    report = map_run(log).report()
    raw, optimised = report["termination_error_raw_m"], report["termination_error_optimised_m"]
    assert raw > 0.005  # the anchors really slipped: there is drift to correct
    assert report["n_matches"] >= 3
    assert optimised < raw, (raw, optimised)
