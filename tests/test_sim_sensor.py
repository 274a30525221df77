"""Sensor model and run-config validation (fast, no physics)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.world import SimConfig, _Sensor, joint_bias, sim_metadata


def test_exact_by_default() -> None:
    q = np.linspace(-1, 1, 39)
    np.testing.assert_array_equal(_Sensor(SimConfig())(q), q)


def test_bias_and_quantisation_in_degrees() -> None:
    sensor = _Sensor(SimConfig(joint_bias_deg=1.0, joint_quantisation_deg=0.5))
    q = np.radians(np.array([0.0, 10.1, -3.3]))
    out = np.degrees(sensor(q))
    np.testing.assert_allclose(out, [1.0, 11.0, -2.5], atol=1e-9)


def test_noise_is_seeded_and_has_the_requested_spread() -> None:
    cfg = SimConfig(joint_noise_std_deg=2.0, seed=5)
    q = np.zeros(20000)
    a, b = _Sensor(cfg)(q), _Sensor(cfg)(q)
    np.testing.assert_array_equal(a, b)
    assert math.degrees(a.std()) == pytest.approx(2.0, rel=0.03)
    c = _Sensor(SimConfig(joint_noise_std_deg=2.0, seed=6))(q)
    assert not np.array_equal(a, c)


def test_control_period_must_be_whole_physics_steps() -> None:
    assert SimConfig().steps_per_tick == 10
    with pytest.raises(ValueError, match="whole number"):
        SimConfig(dt=1 / 500, control_rate_hz=48.0)


def test_per_joint_bias_is_seeded_fixed_per_joint_and_has_the_requested_spread() -> None:
    cfg = SimConfig(joint_bias_std_deg=2.0, seed=3)
    q = np.zeros(2000)  # 2000 "joints": enough for the spread
    sensor = _Sensor(cfg, q.size)
    a = sensor(q)
    np.testing.assert_array_equal(sensor(q), a)  # a bias, not noise: the same every sample
    np.testing.assert_array_equal(_Sensor(cfg, q.size)(q), a)  # seeded
    assert math.degrees(a.std()) == pytest.approx(2.0, rel=0.08)
    assert abs(math.degrees(a.mean())) < 0.2
    assert not np.array_equal(_Sensor(SimConfig(joint_bias_std_deg=2.0, seed=4), q.size)(q), a)
    np.testing.assert_array_equal(joint_bias(cfg, q.size), a)


def test_per_joint_bias_adds_to_constant_bias_and_leaves_noise_unchanged() -> None:
    q = np.radians(np.linspace(-30, 30, 39))
    per_joint = joint_bias(SimConfig(joint_bias_std_deg=1.0, seed=2), 39)
    both = _Sensor(SimConfig(joint_bias_deg=0.5, joint_bias_std_deg=1.0, seed=2), 39)(q)
    np.testing.assert_allclose(both, q + math.radians(0.5) + per_joint, atol=1e-15)
    # Noise draws come from their own stream: adding a per-joint bias does not change them.
    noisy = _Sensor(SimConfig(joint_noise_std_deg=1.0, seed=2), 39)(q)
    noisy_biased = _Sensor(SimConfig(joint_noise_std_deg=1.0, joint_bias_std_deg=1.0, seed=2), 39)
    np.testing.assert_allclose(noisy_biased(q) - per_joint, noisy, atol=1e-15)
    with pytest.raises(ValueError, match="joints"):
        _Sensor(SimConfig(), 39)(np.zeros(10))
    with pytest.raises(ValueError, match="joint_bias_std_deg"):
        SimConfig(joint_bias_std_deg=-1.0)


def test_sim_metadata_records_the_drawn_per_joint_bias() -> None:
    cfg = SimConfig(joint_bias_std_deg=1.5, seed=7)
    meta = sim_metadata(cfg, 39)
    assert meta["joint_bias_std_deg"] == 1.5 and meta["joint_bias_deg"] == 0.0
    np.testing.assert_allclose(
        meta["joint_bias_per_joint_deg"], np.degrees(joint_bias(cfg, 39)), atol=1e-8
    )
    assert "joint_bias_per_joint_deg" not in sim_metadata(SimConfig(), 39)  # exact by default
    assert meta["stepping"] == "per_tick_substeps"  # provenance: how the physics was stepped


def test_recorded_log_carries_the_per_joint_bias_it_applied(tmp_path) -> None:
    """A short recorded run: the `sim` record holds the sensor config and the drawn biases, and
    measured minus true joint angles (from the ground-truth segment poses) is that bias."""
    from proprioslam.evaluation.ground_truth import read_ground_truth
    from proprioslam.robot import RobotModel
    from proprioslam.runlog import read_run, run_info
    from sim.gait import GaitConfig
    from sim.recorder import record
    from sim.tube import TubeConfig

    sim = SimConfig(
        max_time=0.5, ramp_time=0.3, hold_time=0.1, joint_bias_deg=0.3, joint_bias_std_deg=1.0
    )
    tube = TubeConfig(seed=1, length=1.0, entrance_canal_length=6.5)
    path, _ = record(tmp_path / "bias.mcap", tube, RobotModel(), GaitConfig(), sim)
    meta = run_info(path).sim
    assert meta["joint_bias_std_deg"] == 1.0 and meta["joint_bias_deg"] == 0.3
    bias_deg = np.array(meta["joint_bias_per_joint_deg"])
    np.testing.assert_allclose(bias_deg, np.degrees(joint_bias(sim, 39)), atol=1e-8)
    run, gt = read_run(path), read_ground_truth(path)
    heading = gt.segment_poses[..., 2]
    q_true = np.angle(np.exp(1j * (heading[:, :-1] - heading[:, 1:])))
    rows = np.searchsorted(run.t, gt.t - 1e-9)
    err = np.degrees(run.measured[rows] - q_true)
    np.testing.assert_allclose(np.median(err, axis=0), bias_deg, atol=0.01)
