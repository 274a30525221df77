"""Concertina gait: Algorithm 1 and f_mask against hand-computed values (fast)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.gait import GaitConfig, commanded_angles, f_mask, gaussian, joint_values


def test_mask_is_one_outside_the_window_and_clamped_inside() -> None:
    i = np.arange(39)
    m = f_mask(i, 20.0, 36.0, 5.0, 9.0)
    assert np.all(m[i > 20] == 1.0)
    assert np.all((m >= 0) & (m <= 1))
    # Joint 8: G(8, 20, 9) = 1.5 exp(-144/162), G(8, -16, 5) tiny.
    assert m[8] == pytest.approx(1.5 * math.exp(-144 / 162))
    assert m[20] == 1.0  # leading peak clamped


def test_paper_gaussian() -> None:
    assert gaussian(3.0, 3.0, 2.0) == pytest.approx(1.5)
    assert gaussian(5.0, 3.0, 2.0) == pytest.approx(1.5 * math.exp(-0.5))


def test_joint_values_are_algorithm_1() -> None:
    q = joint_values(GaitConfig(), 9)
    expected = np.radians(70.0) * np.sin(np.arange(9) * 2 * np.pi / 8)
    np.testing.assert_allclose(q, expected)


def test_reset_is_seamless_and_full_sinusoid_at_start() -> None:
    cfg = GaitConfig()
    n = 40
    q0, m0 = commanded_angles(cfg, n, 0.0)
    np.testing.assert_allclose(m0, 1.0)
    period = cfg.cycle_time(n)
    assert period == pytest.approx((40 + 36) / 8.0)
    q_end, m_end = commanded_angles(cfg, n, period - 1e-9)
    np.testing.assert_allclose(m_end, 1.0, atol=1e-6)
    np.testing.assert_allclose(q_end, q0, atol=1e-6)


def test_mask_travels_from_head_to_tail() -> None:
    cfg = GaitConfig()
    n = 40
    lows = []
    for t in np.arange(1.0, 8.0, 0.5):
        _, mask = commanded_angles(cfg, n, t)
        lows.append(int(np.argmin(mask)))
    assert lows == sorted(lows) and lows[-1] > lows[0] + 20


def test_gait_metadata_resolves_T() -> None:
    d = GaitConfig().to_dict(40)
    assert d["T"] == pytest.approx(36.0) and d["jointAmp"] == 70.0
    assert d["cycle_time_s"] == pytest.approx(9.5)
