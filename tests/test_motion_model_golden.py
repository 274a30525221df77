"""The compiled motion model reproduces the numbers of the original pure-Python implementation.

`tests/data/motion_model_golden.npz` holds the first 1200 samples of the bundled log (times,
measured angles, mask) and what the pure-Python `_trace` / covariance replay (commit 0f85e9a,
before the numba kernels) computed from them for two configurations: poses, fit residuals,
anchor flags, reference points, odometry with covariance for five spans and pose covariances at
five samples. The kernels only change how the same arithmetic is scheduled, so the numbers must
agree to rounding. The joint-noise estimate has changed since (second differences, not the
window variance): the "default" case is given the noise that code estimated (``sigma``), so
what is compared is the trace and the covariance replay.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from proprioslam.motion_model import MotionModelConfig, estimate_motion
from proprioslam.robot import RobotModel

GOLDEN = Path(__file__).parent / "data" / "motion_model_golden.npz"
CONFIGS = {
    # the defaults when the file was made
    "default": MotionModelConfig(
        slip_sigma_m=0.0005,
        neighbourhood=4,
        slip_reject_m=math.inf,
        slip_sigma_per_fit_residual=0.0,
        continuous_handover=False,
        common_slide_sigma_m=0.0,
        hold="pose",  # the rule then
    ),
    "fixed": MotionModelConfig(
        joint_noise_rad=0.002,
        checkpoint_every=64,
        max_average=8,
        slip_sigma_m=0.0005,
        neighbourhood=4,
        slip_reject_m=math.inf,
        slip_sigma_per_fit_residual=0.0,
        continuous_handover=False,
        common_slide_sigma_m=0.0,
        hold="pose",  # the rule then
    ),
}


@pytest.fixture(scope="module")
def golden():
    return dict(np.load(GOLDEN))


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_trace_and_covariance_match_the_python_implementation(golden, name: str) -> None:
    g = {k.removeprefix(f"{name}_"): v for k, v in golden.items() if k.startswith(f"{name}_")}
    run = SimpleNamespace(
        t=golden["t"], measured=golden["measured"], mask=golden["mask"], robot=RobotModel()
    )
    cfg = CONFIGS[name]
    if cfg.joint_noise_rad is None:
        cfg = dataclasses.replace(cfg, joint_noise_rad=float(g["sigma"]))
    m = estimate_motion(run, cfg)
    np.testing.assert_allclose(m.poses, g["poses"], rtol=0, atol=1e-11)
    np.testing.assert_allclose(m.fit_rms, g["fit_rms"], rtol=0, atol=1e-12)
    for key in ("established", "gap", "single", "n_anchors"):
        np.testing.assert_array_equal(getattr(m, key), g[key], err_msg=key)
    refs = np.array(
        [[r.joint, r.i_on, r.i_off, r.t_on, r.t_off, *r.xy] for r in m.reference_points]
    )
    assert refs.shape == g["refs"].shape
    np.testing.assert_allclose(refs, g["refs"], rtol=0, atol=1e-11)
    assert m.joint_noise_rad == pytest.approx(float(g["sigma"]), rel=1e-12)
    # odometry spans in an order that forces restarts from checkpoints and the cursor
    for (a, b), rel, cov in zip(g["pairs"], g["odo_rel"], g["odo_cov"], strict=True):
        got_rel, got_cov = m.odometry(int(a), int(b))
        np.testing.assert_allclose(got_rel, rel, rtol=0, atol=1e-11)
        np.testing.assert_allclose(got_cov, cov, rtol=1e-8, atol=1e-10 * np.abs(cov).max())
    for i, cov in zip(g["samples"], g["pose_cov"], strict=True):
        got = m.pose_covariance(int(i))
        np.testing.assert_allclose(got, cov, rtol=1e-8, atol=1e-10 * max(np.abs(cov).max(), 1e-30))


def test_single_anchor_gap_and_promotion_match_the_python_implementation(golden) -> None:
    """A hand-made reference-point pattern with a single-anchor phase, a gap and promotions
    (the simulated logs never hold on one anchor, so this is where that branch is checked)."""
    from proprioslam.motion_model import _Propagator, _trace

    act = golden["crafted_active"]
    n = act.shape[0]
    t = golden["t"][:n]
    body = RobotModel().joint_positions(golden["measured"][:n])
    cfg = MotionModelConfig(
        joint_noise_rad=0.003,
        checkpoint_every=32,
        slip_sigma_m=0.0005,
        slip_sigma_per_fit_residual=0.0,
    )
    tr = _trace(t, body, act, cfg.max_average)
    assert tr.single.sum() == 10 and tr.gap.sum() == 51  # the branches this case is for
    np.testing.assert_array_equal(tr.single, golden["crafted_single"])
    np.testing.assert_array_equal(tr.gap, golden["crafted_gap"])
    np.testing.assert_allclose(tr.poses, golden["crafted_poses"], rtol=0, atol=1e-11)
    prop = _Propagator(t, tr, body, 0.003, cfg)
    prop.forward()
    for (a, b), cov in zip(golden["crafted_pairs"], golden["crafted_joint_cov"], strict=True):
        got = prop.joint_pose_covariance(int(a), int(b))
        np.testing.assert_allclose(got, cov, rtol=1e-8, atol=1e-10 * np.abs(cov).max())
