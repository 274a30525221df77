"""Reference-point activation (paper, section IV): which joints are anchored to the world.

A joint is an *active reference point* at sample ``i`` while

1. the control mask at the joint is at least ``cfg.mask_threshold`` (the gait holds that part of
   the body in its anchoring posture), and
2. every joint within ``+-cfg.neighbourhood`` of it is stable: its joint-angle variance over a
   sliding window of ``cfg.window`` samples is below ``cfg.variance_threshold`` (rad^2),

and both have held for at least ``cfg.min_hold`` consecutive samples. It is deactivated as soon
as either condition fails. Everything is vectorised over time and joints: no loop over samples.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

if TYPE_CHECKING:  # the config lives with the motion model (one config object per stage)
    from proprioslam.motion_model import MotionModelConfig

__all__ = ["detect_reference_points", "window_variance", "neighbourhood_max", "held_for"]


def window_variance(values: np.ndarray, window: int, centred: bool = True) -> np.ndarray:
    """Sliding-window variance of every column over time, shape ``(N, J)``.

    ``centred`` uses samples ``[i - window//2, i - window//2 + window)`` (offline: the estimator
    sees a joint start to move before it has moved far); otherwise the ``window`` samples ending
    at ``i`` (what an online robot could do). Windows are truncated at the ends of the log.
    Computed from cumulative sums of the mean-removed signal, so it costs O(N J).
    """
    x = np.asarray(values, dtype=float)
    if x.ndim != 2:
        raise ValueError(f"expected (N, J) joint angles, got shape {x.shape}")
    if window < 1:
        raise ValueError(f"window must be >= 1 sample, got {window}")
    n = x.shape[0]
    x = x - x.mean(axis=0, keepdims=True)
    zero = np.zeros((1, x.shape[1]))
    s1 = np.concatenate([zero, np.cumsum(x, axis=0)])
    s2 = np.concatenate([zero, np.cumsum(x * x, axis=0)])
    idx = np.arange(n)
    start = idx - window // 2 if centred else idx - window + 1
    lo = np.clip(start, 0, n)
    hi = np.clip(start + window, 0, n)
    count = (hi - lo)[:, None].astype(float)
    mean = (s1[hi] - s1[lo]) / count
    var = (s2[hi] - s2[lo]) / count - mean * mean
    return np.maximum(var, 0.0)


def neighbourhood_max(values: np.ndarray, k: int) -> np.ndarray:
    """Maximum over joints ``j - k .. j + k`` (truncated at the body's ends), shape ``(N, J)``."""
    x = np.asarray(values, dtype=float)
    if k <= 0:
        return x.copy()
    # a window wider than the body covers all of it from every joint: the same maxima, and no
    # (N, J + 2k) padding for a huge k
    k = min(k, max(x.shape[1] - 1, 0))
    if k == 0:
        return x.copy()
    padded = np.pad(x, ((0, 0), (k, k)), constant_values=-np.inf)
    return sliding_window_view(padded, 2 * k + 1, axis=1).max(axis=-1)


def held_for(condition: np.ndarray, samples: int) -> np.ndarray:
    """True where ``condition`` has been true for at least ``samples`` consecutive samples.

    Run lengths come from the index of the last false sample (a running maximum), so a long
    log costs one pass of numpy per call.
    """
    cond = np.asarray(condition, dtype=bool)
    if samples <= 1:
        return cond.copy()
    idx = np.arange(cond.shape[0])[:, None]
    last_false = np.maximum.accumulate(np.where(cond, -1, idx), axis=0)
    return (idx - last_false) >= samples


def detect_reference_points(
    measured: np.ndarray,
    mask: np.ndarray,
    cfg: MotionModelConfig,
    variance: np.ndarray | None = None,
) -> np.ndarray:
    """Active reference points per sample and joint, ``(N, n - 1)`` bool (see module doc).

    ``variance``: the `window_variance` of ``measured`` under ``cfg`` when the caller has it
    (the motion model needs it again for its noise estimate).
    """
    q = np.asarray(measured, dtype=float)
    m = np.asarray(mask, dtype=float)
    if q.shape != m.shape or q.ndim != 2:
        raise ValueError(f"measured {q.shape} and mask {m.shape} must both be (N, n - 1)")
    if variance is None:
        var = window_variance(q, cfg.window, centred=cfg.centred_window)
    else:
        var = np.asarray(variance, dtype=float)
        if var.shape != q.shape:
            raise ValueError(f"variance {var.shape} must match measured {q.shape}")
    stable = neighbourhood_max(var, cfg.neighbourhood) < cfg.variance_threshold
    condition = stable & (m >= cfg.mask_threshold)
    return held_for(condition, cfg.min_hold)
