"""Cross-check of the trajectory metrics against evo itself, where evo happens to be importable.

evo is not a dependency (GPL, heavy); this test is skipped without it. To run it:
``pip install --no-deps --target /tmp/evo_check evo`` then
``PYTHONPATH=/tmp/evo_check .venv/bin/pytest tests/test_metrics_evo.py``.
"""

from __future__ import annotations

import numpy as np
import pytest

from proprioslam.evaluation.metrics import ate, rpe
from proprioslam.robot import compose

evo_metrics = pytest.importorskip("evo.core.metrics")
evo_trajectory = pytest.importorskip("evo.core.trajectory")


def to_evo(t: np.ndarray, p: np.ndarray):
    zeros = np.zeros(len(p))
    xyz = np.column_stack([p[:, 0], p[:, 1], zeros])
    wxyz = np.column_stack([np.cos(p[:, 2] / 2), zeros, zeros, np.sin(p[:, 2] / 2)])
    return evo_trajectory.PoseTrajectory3D(
        positions_xyz=xyz, orientations_quat_wxyz=wxyz, timestamps=t
    )


def trajectories(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    n = 800
    steps = np.column_stack([np.full(n, 0.03), rng.normal(0, 0.003, n), rng.normal(0, 0.02, n)])
    gt, est = [np.array([2.0, -1.0, 0.7])], [np.zeros(3)]
    for s in steps:
        gt.append(compose(gt[-1], s))
        est.append(compose(est[-1], s + rng.normal(0, [0.003, 0.002, 0.004])))
    return np.arange(n + 1) * 0.1, np.array(est), np.array(gt)


@pytest.mark.parametrize("seed", [1, 2])
def test_ate_matches_evo(seed: int) -> None:
    t, est, gt = trajectories(seed)
    rmse = evo_metrics.StatisticsType.rmse
    for alignment in ("first_pose", "se2"):
        ref, e = to_evo(t, gt), to_evo(t, est)
        if alignment == "se2":
            e.align(ref, correct_scale=False)
        else:
            e.align_origin(ref)
        m = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
        m.process_data((ref, e))
        assert ate(est, gt, alignment).rmse == pytest.approx(m.get_statistic(rmse), rel=1e-9)


@pytest.mark.parametrize("seed", [1])  # evo's all-pairs search is slow
@pytest.mark.parametrize("all_pairs", [False, True])
@pytest.mark.parametrize("from_reference", [False, True])
def test_rpe_matches_evo(seed: int, all_pairs: bool, from_reference: bool) -> None:
    t, est, gt = trajectories(seed)
    ours = rpe(est, gt, 1.0, "reference" if from_reference else "estimate", all_pairs)
    for relation, values in (
        (evo_metrics.PoseRelation.translation_part, ours.translation),
        (evo_metrics.PoseRelation.rotation_angle_rad, ours.rotation),
    ):
        m = evo_metrics.RPE(
            relation,
            delta=1.0,
            delta_unit=evo_metrics.Unit.meters,
            all_pairs=all_pairs,
            pairs_from_reference=from_reference,
        )
        m.process_data((to_evo(t, gt), to_evo(t, est)))
        np.testing.assert_allclose(values, m.error, rtol=1e-9, atol=1e-12)
