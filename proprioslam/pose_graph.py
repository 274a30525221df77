"""The pose graph of the reconstruction: the ONLY module in the project that imports gtsam.

The paper chains contour-match corrections onto later poses by hand; we instead put the
self-posture odometry and the contour matches into one factor graph and optimise it. This
module is a thin wrapper so that the rest of the estimator deals only in numpy: poses are
``(x, y, theta)`` arrays, covariances are 3x3 arrays in the (x, y, theta) tangent order of
GTSAM's ``Pose2``, keys are non-negative ints. No gtsam type crosses the module boundary and
every gtsam failure becomes a one-line :class:`PoseGraphError`.

Conventions (GTSAM's): a between-factor measures the pose of ``k2`` in ``k1``'s frame
(``relative(pose_k1, pose_k2)`` of ``robot.py``); its residual is
``Logmap(measured^-1 * predicted)``; covariances, residuals and marginals live in the body
(local) frame of the pose they refer to, unless ``frame="world"`` is asked for.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from proprioslam.atomic import atomic_write_text

__all__ = ["ROBUST_KERNELS", "FactorResidual", "PoseGraph", "PoseGraphError"]


class _LazyGtsam:
    """GTSAM, imported at its first use.

    Why: its import takes ~0.15 s, and `proprioslam map` would pay it at start-up, before the
    log is even read; imported where the first graph is built, it falls in a stretch where a
    second core is busy with the raw map (`pipeline.run`). Any attribute loads the real module
    and puts it in this module's namespace, so later uses are plain attribute lookups.
    """

    def __getattr__(self, name: str) -> object:
        import gtsam as module

        globals()["gtsam"] = module
        return getattr(module, name)


gtsam = _LazyGtsam()

# Name -> GTSAM m-estimator (class in gtsam.noiseModel.mEstimator), each created from its
# tuning constant k.
_KERNELS = {
    "huber": "Huber",
    "cauchy": "Cauchy",
    "tukey": "Tukey",
    "geman_mcclure": "GemanMcClure",
    "dcs": "DCS",
    "welsch": "Welsch",
    "fair": "Fair",
}
ROBUST_KERNELS: tuple[str, ...] = tuple(_KERNELS)


class PoseGraphError(Exception):
    """A pose-graph problem stated in one line (bad input, or GTSAM could not solve)."""


@dataclass(frozen=True)
class FactorResidual:
    """How much the optimised poses disagree with one factor's measurement.

    ``chi2`` is the squared Mahalanobis distance of ``residual`` under the factor's own
    covariance (before any robust kernel): ~chi-square with 3 degrees of freedom for an
    inlier, so ``chi2 > 11.34`` is a 1% outlier. ``weight`` is the robust kernel's weight at
    the solution (1.0 without a kernel): a small weight means the optimiser discounted the
    factor, e.g. a wrong contour match.
    """

    index: int
    kind: str  # "prior" | "between"
    keys: tuple[int, ...]
    tag: str
    residual: np.ndarray  # (3,) local (x, y, theta) of measured^-1 * predicted
    chi2: float
    weight: float


@dataclass
class _Factor:
    kind: str
    keys: tuple[int, ...]
    measured: np.ndarray
    cov: np.ndarray
    robust: str | None
    robust_k: float
    tag: str
    kernel: object | None  # the gtsam m-estimator, for weights


def _one_line(exc: BaseException) -> str:
    """GTSAM messages span many lines; keep the first non-empty one."""
    for line in str(exc).splitlines():
        if line.strip():
            return line.strip()
    return type(exc).__name__


def _check_key(key: object) -> int:
    if isinstance(key, bool) or not isinstance(key, int | np.integer) or int(key) < 0:
        raise PoseGraphError(f"pose keys must be non-negative integers, got {key!r}")
    return int(key)


def _check_pose(pose: object, what: str) -> np.ndarray:
    # plain-Python checks: these run once per factor and numpy's overhead dominated building
    try:
        vals = [float(v) for v in pose]  # type: ignore[union-attr]
    except (TypeError, ValueError):
        raise PoseGraphError(f"{what} must be a finite (x, y, theta), got {pose!r}") from None
    if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
        raise PoseGraphError(f"{what} must be a finite (x, y, theta), got {pose!r}")
    return np.array(vals)


def _check_cov(cov: object, what: str) -> np.ndarray:
    arr = np.asarray(cov, dtype=float)
    if arr.shape != (3, 3):
        raise PoseGraphError(f"{what} covariance must be a finite 3x3 matrix")
    (a, b, c), (d, e, f), (g, h, i) = arr.tolist()
    if not all(math.isfinite(v) for v in (a, b, c, d, e, f, g, h, i)):
        raise PoseGraphError(f"{what} covariance must be a finite 3x3 matrix")
    scale = max(abs(a), abs(e), abs(i))
    if scale == 0.0:
        raise PoseGraphError(f"{what} covariance is not positive definite")
    if max(abs(b - d), abs(c - g), abs(f - h)) > 1e-9 * scale:
        raise PoseGraphError(f"{what} covariance is not symmetric")
    b = d = 0.5 * (b + d)
    c = g = 0.5 * (c + g)
    f = h = 0.5 * (f + h)
    # Sylvester's criterion on the scaled matrix (so tiny covariances do not underflow)
    sa, sb, sc, se, sf, si = (v / scale for v in (a, b, c, e, f, i))
    m2 = sa * se - sb * sb
    m3 = sa * (se * si - sf * sf) - sb * (sb * si - sf * sc) + sc * (sb * sf - se * sc)
    if not (sa > 0 and m2 > 0 and m3 > 1e-15):
        raise PoseGraphError(f"{what} covariance is not positive definite")
    return np.array([[a, b, c], [d, e, f], [g, h, i]])


def _pose2(p: np.ndarray) -> gtsam.Pose2:
    return gtsam.Pose2(float(p[0]), float(p[1]), float(p[2]))


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2.0 * np.pi) - np.pi


class PoseGraph:
    """Nodes (poses with initial guesses) and factors (priors, between-factors) over them.

    Typical use: ``add_pose`` every stable pose with its raw-trajectory guess, ``add_prior``
    on the first, ``add_between`` for each odometry step and each accepted contour match,
    then ``optimise()``, ``marginals()``, ``residuals()`` and ``write_g2o()``.
    """

    def __init__(self) -> None:
        self._initial: dict[int, np.ndarray] = {}
        self._factors: list[_Factor] = []
        self._graph = gtsam.NonlinearFactorGraph()
        self._values = gtsam.Values()
        self._result: dict[int, np.ndarray] | None = None
        self._result_values: gtsam.Values | None = None
        self.method: str | None = None
        self.iterations: int = 0
        self.converged: bool = False  # stopped by its tolerance, not by max_iterations
        # iSAM2 state: the solver and how much of the graph it has already been given.
        self._isam: gtsam.ISAM2 | None = None
        self._isam_n_factors = 0
        self._isam_keys: set[int] = set()
        self._isam_factorization = "CHOLESKY"

    # ------------------------------------------------------------------ building
    @property
    def n_poses(self) -> int:
        return len(self._initial)

    @property
    def n_factors(self) -> int:
        return len(self._factors)

    def keys(self) -> list[int]:
        """Pose keys in insertion order."""
        return list(self._initial)

    def add_pose(self, key: int, pose: np.ndarray) -> None:
        """Add a node with its initial guess (the raw, odometry-only estimate)."""
        k = _check_key(key)
        if k in self._initial:
            raise PoseGraphError(f"pose {k} was already added")
        p = _check_pose(pose, f"initial pose {k}")
        self._initial[k] = p
        self._values.insert(k, _pose2(p))

    def add_prior(self, key: int, pose: np.ndarray, cov: np.ndarray, *, tag: str = "prior") -> int:
        """Anchor a pose in the world frame (at least one per connected part of the graph)."""
        k = _check_key(key)
        p = _check_pose(pose, f"prior on pose {k}")
        c = _check_cov(cov, f"prior on pose {k}")
        model = gtsam.noiseModel.Gaussian.Covariance(c)
        self._graph.add(gtsam.PriorFactorPose2(k, _pose2(p), model))
        self._factors.append(_Factor("prior", (k,), p, c, None, 0.0, tag, None))
        return len(self._factors) - 1

    def add_between(
        self,
        k1: int,
        k2: int,
        rel: np.ndarray,
        cov: np.ndarray,
        robust: str | None = None,
        robust_k: float = 1.345,
        *,
        tag: str = "between",
    ) -> int:
        """Add a measurement of pose ``k2`` in ``k1``'s frame; returns the factor index.

        ``robust`` names an m-estimator (see ``ROBUST_KERNELS``) applied to the whitened
        residual with tuning constant ``robust_k`` (in sigmas), so that one wrong contour
        match cannot drag the whole trajectory. ``tag`` (e.g. "odometry", "match") comes
        back in :meth:`residuals`.
        """
        a, b = _check_key(k1), _check_key(k2)
        if a == b:
            raise PoseGraphError(f"a between-factor needs two different poses, got {a} twice")
        r = _check_pose(rel, f"between {a}->{b} measurement")
        c = _check_cov(cov, f"between {a}->{b}")
        base = gtsam.noiseModel.Gaussian.Covariance(c)
        kernel = None
        if robust is not None:
            name = robust.lower()
            if name not in _KERNELS:
                raise PoseGraphError(
                    f"unknown robust kernel {robust!r}; choose one of {', '.join(ROBUST_KERNELS)}"
                )
            if not (isinstance(robust_k, int | float) and math.isfinite(robust_k) and robust_k > 0):
                raise PoseGraphError(f"robust_k must be a positive number, got {robust_k!r}")
            kernel = getattr(gtsam.noiseModel.mEstimator, _KERNELS[name]).Create(float(robust_k))
            model = gtsam.noiseModel.Robust.Create(kernel, base)
            robust = name
        else:
            model = base
        self._graph.add(gtsam.BetweenFactorPose2(a, b, _pose2(r), model))
        self._factors.append(_Factor("between", (a, b), r, c, robust, robust_k, tag, kernel))
        return len(self._factors) - 1

    # ------------------------------------------------------------------ checks
    def _validate(self) -> None:
        """Catch what GTSAM would report cryptically: missing keys, unanchored parts."""
        if not self._initial:
            raise PoseGraphError("the pose graph has no poses")
        parent = {k: k for k in self._initial}

        def find(k: int) -> int:
            while parent[k] != k:
                parent[k] = parent[parent[k]]
                k = parent[k]
            return k

        anchored: set[int] = set()
        for i, f in enumerate(self._factors):
            for k in f.keys:
                if k not in self._initial:
                    raise PoseGraphError(
                        f"factor {i} ({f.tag}) refers to pose {k}, which was never added"
                    )
            if f.kind == "between":
                ra, rb = find(f.keys[0]), find(f.keys[1])
                if ra != rb:
                    parent[ra] = rb
        for f in self._factors:
            if f.kind == "prior":
                anchored.add(find(f.keys[0]))
        for k in self._initial:
            if find(k) not in anchored:
                raise PoseGraphError(
                    f"pose {k} is not connected to any prior: the system is indeterminate "
                    "(add_prior on the first pose)"
                )

    # ------------------------------------------------------------------ solving
    def optimise(
        self, method: str = "lm", max_iterations: int = 100, tolerance: float = 1e-10
    ) -> dict[int, np.ndarray]:
        """Solve for the most likely poses; returns ``{key: (x, y, theta)}``.

        ``"lm"``: batch Levenberg-Marquardt from the initial guesses. ``"isam2"``: the
        incremental smoother; factors and poses added since its last call are fed in, then it
        is iterated (relinearising everything) until the graph error changes by less than a
        relative ``tolerance`` or no pose moves by ``tolerance``, so on the same graph it
        converges to the same answer as batch. If Cholesky fails on a badly conditioned graph,
        iSAM2 restarts with QR. ``self.converged`` is False when ``max_iterations`` ran out
        (LM on long, strongly nonlinear chains: see bench/results/pose_graph.json).
        """
        self._validate()
        try:
            if method == "lm":
                values, iterations, converged = self._optimise_lm(max_iterations, tolerance)
            elif method == "isam2":
                values, iterations, converged = self._optimise_isam2(max_iterations, tolerance)
            else:
                raise PoseGraphError(f"unknown optimiser {method!r}; use 'lm' or 'isam2'")
        except RuntimeError as exc:
            raise PoseGraphError(
                f"GTSAM could not optimise the pose graph: {_one_line(exc)}"
            ) from None
        self._result_values = values
        poses = gtsam.utilities.extractPose2(values)  # rows in sorted key order
        by_key = dict(zip(sorted(self._initial), poses, strict=True))
        self._result = {k: by_key[k] for k in self._initial}
        self.method = method
        self.iterations = iterations
        self.converged = converged
        return {k: v.copy() for k, v in self._result.items()}

    def _optimise_lm(self, max_iterations: int, tolerance: float) -> tuple[gtsam.Values, int, bool]:
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(int(max_iterations))
        params.setRelativeErrorTol(tolerance)
        params.setAbsoluteErrorTol(tolerance)
        optimizer = gtsam.LevenbergMarquardtOptimizer(self._graph, self._values, params)
        values = optimizer.optimize()
        iterations = int(optimizer.iterations())
        return values, iterations, iterations < max_iterations

    def _optimise_isam2(
        self, max_iterations: int, tolerance: float
    ) -> tuple[gtsam.Values, int, bool]:
        try:
            return self._run_isam2(max_iterations, tolerance)
        except RuntimeError:
            if self._isam_factorization == "QR":
                raise
        # Cholesky gave up (badly conditioned, e.g. a long drifting chain): start a QR-based
        # iSAM2 from scratch on the whole graph, which is slower but copes.
        self._isam_factorization = "QR"
        self._isam = None
        self._isam_n_factors = 0
        self._isam_keys = set()
        return self._run_isam2(max_iterations, tolerance)

    def _run_isam2(self, max_iterations: int, tolerance: float) -> tuple[gtsam.Values, int, bool]:
        if self._isam is None:
            params = gtsam.ISAM2Params()
            params.setFactorization(self._isam_factorization)
            params.setRelinearizeThreshold(0.0)  # relinearise every variable each update
            params.relinearizeSkip = 1
            gauss_newton = gtsam.ISAM2GaussNewtonParams()
            gauss_newton.setWildfireThreshold(0.0)  # propagate every update, however small
            params.setOptimizationParams(gauss_newton)
            self._isam = gtsam.ISAM2(params)
        new_factors = gtsam.NonlinearFactorGraph()
        for i in range(self._isam_n_factors, self._graph.size()):
            new_factors.add(self._graph.at(i))
        new_values = gtsam.Values()
        new_keys = [k for k in self._initial if k not in self._isam_keys]
        for k in new_keys:
            new_values.insert(k, _pose2(self._initial[k]))
        self._isam.update(new_factors, new_values)
        self._isam_n_factors = self._graph.size()
        self._isam_keys.update(new_keys)
        # Iterate Gauss-Newton steps (each relinearises everything) and stop like LM does: when
        # the error changes by less than a relative ``tolerance``, or the poses stop moving
        # (an overshooting step that raises the error a lot does not stop it).
        # Keep the best estimate seen: at the floating-point floor steps jitter (~1e-8 of the
        # path length on long chains) and can raise the error by a hair.
        estimate = self._isam.calculateEstimate()
        best, best_error = estimate, self._graph.error(estimate)
        previous = gtsam.utilities.extractPose2(estimate)
        iterations = 1
        converged = False
        while iterations < max_iterations:
            self._isam.update()
            iterations += 1
            estimate = self._isam.calculateEstimate()
            error = self._graph.error(estimate)
            current = gtsam.utilities.extractPose2(estimate)
            change = np.abs(current - previous)
            change[:, 2] = np.abs(_wrap(current[:, 2] - previous[:, 2]))
            previous = current
            settled = abs(best_error - error) <= tolerance * max(best_error, tolerance)
            if error < best_error:
                best, best_error = estimate, error
            if settled or float(change.max()) < tolerance:
                converged = True
                break
        return best, iterations, converged

    def _require_result(self, what: str) -> gtsam.Values:
        if self._result_values is None:
            raise PoseGraphError(f"call optimise() before {what}")
        return self._result_values

    def error(self) -> float:
        """Total graph error at the solution: 0.5 * sum of (robust) whitened squares."""
        return float(self._graph.error(self._require_result("error()")))

    def marginals(self, frame: str = "body") -> dict[int, np.ndarray]:
        """Marginal covariance of every pose at the solution, ``{key: 3x3}``.

        ``frame="body"`` is GTSAM's: the (x, y) part in the pose's own frame. ``"world"``
        rotates the (x, y) part into the world frame (first order), e.g. to draw ellipses.
        """
        if frame not in ("body", "world"):
            raise PoseGraphError(f"frame must be 'body' or 'world', got {frame!r}")
        values = self._require_result("marginals()")
        try:
            m = gtsam.Marginals(self._graph, values)
            out = {k: np.array(m.marginalCovariance(k)) for k in self._initial}
        except RuntimeError as exc:
            # Cholesky gives up on badly conditioned graphs (a very tight prior at one end of
            # a long, drifting chain); a QR-factorised Bayes tree at the same point copes.
            try:
                out = self._marginals_qr(values)
            except RuntimeError:
                raise PoseGraphError(
                    f"GTSAM could not compute marginals: {_one_line(exc)}"
                ) from None
        if frame == "world":
            for k, cov in out.items():
                th = float(self._result[k][2])
                rot = np.eye(3)
                rot[:2, :2] = [[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]]
                out[k] = rot @ cov @ rot.T
        return out

    def _marginals_qr(self, values: gtsam.Values) -> dict[int, np.ndarray]:
        params = gtsam.ISAM2Params()
        params.setFactorization("QR")
        isam = gtsam.ISAM2(params)
        isam.update(self._graph, values)
        return {k: np.array(isam.marginalCovariance(k)) for k in self._initial}

    def residuals(self, poses: dict[int, np.ndarray] | None = None) -> list[FactorResidual]:
        """Per-factor disagreement at the solution, in the order the factors were added.

        ``poses`` (``{key: (x, y, theta)}`` for every node): the disagreement at those poses
        instead, e.g. at the true poses of a simulated run, to see whether the measurements
        prefer the estimate to the truth by more than chance allows (evaluation code only).
        """
        if poses is None:
            values = self._require_result("residuals()")
        else:
            missing = [k for k in self._initial if k not in poses]
            if missing:
                raise PoseGraphError(f"residuals(poses=...) lacks pose {missing[0]}")
            values = gtsam.Values()
            for k in self._initial:
                values.insert(k, _pose2(_check_pose(poses[k], f"pose {k}")))
        out = []
        for i, f in enumerate(self._factors):
            r = np.array(self._graph.at(i).unwhitenedError(values), dtype=float)
            chi2 = float(r @ np.linalg.solve(f.cov, r))
            weight = 1.0 if f.kernel is None else float(f.kernel.weight(math.sqrt(chi2)))
            out.append(FactorResidual(i, f.kind, f.keys, f.tag, r, chi2, weight))
        return out

    # ------------------------------------------------------------------ output
    def write_g2o(self, path: str | os.PathLike, which: str = "auto") -> Path:
        """Write poses and between-factors as 2-D g2o text (VERTEX_SE2 / EDGE_SE2).

        Readable by ``gtsam.readG2o`` and g2o tools. Poses are the optimised ones
        (``which="auto"`` after optimise, else the initial guesses; or force "initial" /
        "optimised"). Edges carry the information matrix of their Gaussian covariance (robust
        kernels are not part of the format); priors are not written, as in GTSAM's writer.
        Written with full float precision to a temp file in the same folder, then renamed.
        """
        if which not in ("auto", "initial", "optimised"):
            raise PoseGraphError(f"which must be 'auto', 'initial' or 'optimised', got {which!r}")
        if which == "optimised" or (which == "auto" and self._result is not None):
            self._require_result("write_g2o(which='optimised')")
            poses = self._result
        else:
            poses = self._initial
        lines = []
        for k, p in poses.items():
            lines.append(f"VERTEX_SE2 {k} {float(p[0])!r} {float(p[1])!r} {float(p[2])!r}")
        for f in self._factors:
            if f.kind != "between":
                continue
            info = np.linalg.inv(f.cov)
            info = 0.5 * (info + info.T)
            upper = [info[0, 0], info[0, 1], info[0, 2], info[1, 1], info[1, 2], info[2, 2]]
            nums = " ".join(repr(float(v)) for v in (*f.measured, *upper))
            lines.append(f"EDGE_SE2 {f.keys[0]} {f.keys[1]} {nums}")
        target = Path(path)
        if not target.parent.is_dir():
            raise PoseGraphError(f"cannot write {target}: folder {target.parent} does not exist")
        return atomic_write_text(target, "\n".join(lines) + "\n")
