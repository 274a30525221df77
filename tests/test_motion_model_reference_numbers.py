"""The odometry covariance replay gives the numbers of the code before issue 7's speed work,
bit for bit on the machine that wrote them and to summation order on any other.

`tests/data/motion_model_odometry_bits.npz` was written by the code of commit 12a25eb (before
`_propagate`'s block sums ran four entries side by side) from the first 1200 samples of the
bundled log (`motion_model_golden.npz`'s inputs): odometry with covariance between consecutive
nodes every 37 samples, for the default config and one with fixed noise, short averaging and
frequent checkpoints. Only how the same additions are scheduled may change, never their order.

Bit for bit holds on the machine the reference was written on (AMD EPYC). On another CPU
(a fresh-clone CI run on an Intel Xeon machine showed it) numpy's OpenBLAS picks other SIMD
kernels, which sum the small matrix products in another order, and the covariance differs in
its last two or three bits. So the comparison is to a few units in the last place of the
largest entry: far below any change of algorithm (a reordered sum over the run, a dropped
term), far above summation order.

The joint-noise estimate has changed since (second differences instead of the window
variance); the "default" case pins the noise the code then estimated, computed here the old
way, because what is held bit for bit is the covariance replay, not the estimate.
"""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from proprioslam.anchors import detect_reference_points, window_variance
from proprioslam.motion_model import MotionModelConfig, estimate_motion
from proprioslam.robot import RobotModel

DATA = Path(__file__).parent / "data"


def _window_noise_estimate(g: np.lib.npyio.NpzFile, cfg: MotionModelConfig) -> float:
    """The joint noise as 12a25eb estimated it: windowed variance of anchored joints."""
    var = window_variance(g["measured"], cfg.window, centred=cfg.centred_window)
    active = detect_reference_points(g["measured"], g["mask"], cfg, variance=var)
    w = cfg.window
    return max(float(np.sqrt(float(np.mean(var[active])) * w / (w - 1))), cfg.joint_noise_floor_rad)


CONFIGS = {
    "default": None,  # the defaults then: estimated joint noise, no hand-over, no common slide
    "fixed": MotionModelConfig(
        joint_noise_rad=0.002,
        checkpoint_every=64,
        max_average=8,
        continuous_handover=False,
        common_slide_sigma_m=0.0,
        hold="pose",  # the rule then
    ),
}


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_odometry_equals_the_pre_speed_work_numbers(name: str) -> None:
    g = np.load(DATA / "motion_model_golden.npz")
    ref = np.load(DATA / "motion_model_odometry_bits.npz")
    run = SimpleNamespace(t=g["t"], measured=g["measured"], mask=g["mask"], robot=RobotModel())
    cfg = CONFIGS[name] or MotionModelConfig(
        joint_noise_rad=_window_noise_estimate(g, MotionModelConfig()),
        continuous_handover=False,
        common_slide_sigma_m=0.0,  # added after the kernel's propagation, which is held here
        hold="pose",  # the rule then (the log starts with a gap before any anchor)
    )
    m = estimate_motion(run, cfg)
    nodes = ref[f"{name}_nodes"]
    for k, (a, b) in enumerate(zip(nodes[:-1], nodes[1:], strict=True)):
        rel, cov = m.odometry(int(a), int(b))
        _assert_same_up_to_summation_order(rel, ref[f"{name}_rel"][k], (a, b))
        _assert_same_up_to_summation_order(cov, ref[f"{name}_cov"][k], (a, b))


def _assert_same_up_to_summation_order(got: np.ndarray, want: np.ndarray, where: object) -> None:
    """Equal to 16 ulp of the largest entry: what a CPU's BLAS kernel choice can move."""
    scale = float(np.max(np.abs(want)))
    tol = 16 * np.spacing(scale)
    err = float(np.max(np.abs(got - want)))
    ulps = err / np.spacing(scale)
    assert err <= tol, f"{where}: differs by {err:.3g} > {tol:.3g} ({ulps:.1f} ulp)"


def test_the_tolerance_catches_a_change_of_one_part_in_a_billion() -> None:
    """The loosened comparison still fails on anything an algorithm change would do."""
    want = np.load(DATA / "motion_model_odometry_bits.npz")["default_cov"][5]
    _assert_same_up_to_summation_order(want + 3 * np.spacing(want), want, "ulps")
    with pytest.raises(AssertionError):
        _assert_same_up_to_summation_order(want * (1 + 1e-9), want, "changed")
