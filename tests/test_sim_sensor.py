"""Sensor model and run-config validation (fast, no physics)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.world import SimConfig, _Sensor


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
