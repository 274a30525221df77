"""The motion model's start-up shortcut: numba gets scipy's BLAS/LAPACK modules without the
scipy.linalg package being imported, and linear algebra in compiled code still works."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np
import pytest

from proprioslam.motion_model import _load_scipy_blas_lapack

_CHILD = textwrap.dedent(
    """
    import sys
    import numpy as np
    import proprioslam.motion_model  # loads the two modules by file
    assert "scipy.linalg.cython_blas" in sys.modules, "blas not preloaded"
    assert "scipy.linalg.cython_lapack" in sys.modules, "lapack not preloaded"
    from numba import njit

    @njit  # not cached: compiled here, with numba's BLAS check and LAPACK wrappers
    def inv_dot(a, b):
        return np.linalg.inv(a), np.dot(a, b)

    a = np.array([[4.0, 1.0, 0.5], [1.0, 3.0, 0.2], [0.5, 0.2, 2.0]])
    inv, prod = inv_dot(a, a)
    assert np.allclose(inv @ a, np.eye(3), atol=1e-12), inv
    assert np.allclose(prod, a @ a)
    print("linalg-package-imported", "scipy.linalg" in sys.modules)
    blas = sys.modules["scipy.linalg.cython_blas"]
    import scipy.linalg  # a later import of the package still works
    from scipy.linalg import cython_blas
    assert cython_blas is blas
    assert np.allclose(scipy.linalg.solve(a, np.ones(3)), np.linalg.solve(a, np.ones(3)))
    print("ok")
    """
)


def test_numba_linear_algebra_works_without_the_scipy_linalg_package():
    out = subprocess.run(
        [sys.executable, "-c", _CHILD], capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr[-2000:]
    lines = out.stdout.split("\n")
    assert "linalg-package-imported False" in lines  # the ~0.25 s package import was skipped
    assert "ok" in lines


def test_preload_does_nothing_once_scipy_linalg_is_imported():
    import scipy.linalg  # noqa: F401  (this test process may have imported it already)

    assert _load_scipy_blas_lapack() == []
    assert np.isfinite(scipy.linalg.det(np.eye(2)))


def test_reference_points_from_a_given_variance_equal_those_computed_inside():
    from proprioslam.anchors import detect_reference_points, window_variance
    from proprioslam.motion_model import MotionModelConfig, estimate_joint_noise

    rng = np.random.default_rng(7)
    q = np.cumsum(rng.normal(0, 0.004, (400, 9)), axis=0)  # drifting joints: some still
    q[:, 3:6] = rng.normal(0, 0.003, (400, 3))  # still joints (noise only)
    mask = np.ones_like(q)
    cfg = MotionModelConfig(neighbourhood=1)
    var = window_variance(q, cfg.window, centred=cfg.centred_window)
    active = detect_reference_points(q, mask, cfg)
    assert active.any() and not active.all()
    assert np.array_equal(detect_reference_points(q, mask, cfg, variance=var), active)
    assert estimate_joint_noise(q, active, cfg, variance=var) == estimate_joint_noise(
        q, active, cfg
    )
    with pytest.raises(ValueError, match="variance"):
        detect_reference_points(q, mask, cfg, variance=var[:-1])
