"""PoseGraph on synthetic graphs whose true poses and noise are known (seeded)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from proprioslam.pose_graph import ROBUST_KERNELS, PoseGraph, PoseGraphError
from proprioslam.robot import compose, relative

ODO_SIGMA = np.array([0.02, 0.01, 0.01])  # odometry: metres, metres, radians
MATCH_SIGMA = np.array([0.004, 0.004, 0.002])  # contour matches: better than odometry
PRIOR_COV = np.diag([1e-8, 1e-8, 1e-10])


def true_poses(n: int) -> np.ndarray:
    """A gently curving path, 0.3 m between nodes, like stable poses along a tube."""
    s = np.arange(n) * 0.3
    theta = 0.4 * np.sin(s / 2.0)
    x = np.concatenate([[0.0], np.cumsum(0.3 * np.cos(theta[:-1]))])
    y = np.concatenate([[0.0], np.cumsum(0.3 * np.sin(theta[:-1]))])
    return np.stack([x, y, theta], axis=1)


def noisy(rel: np.ndarray, sigma: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    return compose(rel, rng.normal(0.0, sigma))


def chain(n: int, seed: int, match_step: int | None = 2, outlier: tuple[int, float] | None = None):
    """Truth, odometry-only trajectory and a graph (odometry + matches i -> i + step)."""
    rng = np.random.default_rng(seed)
    truth = true_poses(n)
    odo_cov = np.diag(ODO_SIGMA**2)
    raw = [truth[0]]
    odometry = []
    for i in range(n - 1):
        meas = noisy(relative(truth[i], truth[i + 1]), ODO_SIGMA, rng)
        odometry.append(meas)
        raw.append(compose(raw[-1], meas))
    raw = np.array(raw)
    graph = PoseGraph()
    for i in range(n):
        graph.add_pose(i, raw[i])
    graph.add_prior(0, truth[0], PRIOR_COV)
    for i, meas in enumerate(odometry):
        graph.add_between(i, i + 1, meas, odo_cov, tag="odometry")
    match_ids = []
    if match_step:
        for i in range(n - match_step):
            meas = noisy(relative(truth[i], truth[i + match_step]), MATCH_SIGMA, rng)
            if outlier is not None and i == outlier[0]:
                meas = meas + np.array([outlier[1], -outlier[1], 0.3])
            match_ids.append(
                graph.add_between(i, i + match_step, meas, np.diag(MATCH_SIGMA**2), tag="match")
            )
    return truth, raw, graph, match_ids


def position_rmse(est: np.ndarray, truth: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((est[:, :2] - truth[:, :2]) ** 2, axis=1))))


def as_array(result: dict[int, np.ndarray], n: int) -> np.ndarray:
    return np.array([result[k] for k in range(n)])


def test_matches_make_the_trajectory_better_than_odometry_alone() -> None:
    # one noise draw can favour raw odometry by luck, so judge over many seeded draws
    n, seeds = 60, range(20)
    raw_err, opt_err, nees = [], [], []
    for seed in seeds:
        truth, raw, graph, _ = chain(n, seed)
        est = as_array(graph.optimise(), n)
        raw_err.append(position_rmse(raw, truth))
        opt_err.append(position_rmse(est, truth))
        # the error at the last node, weighed by its marginal covariance (body frame)
        e = relative(est[-1], truth[-1])
        nees.append(float(e @ np.linalg.solve(graph.marginals()[n - 1], e)))
    raw_err, opt_err = np.array(raw_err), np.array(opt_err)
    assert opt_err.mean() < 0.3 * raw_err.mean()
    assert np.sum(opt_err < raw_err) >= 16
    # covariance sanity: the sum of 20 NEES values is ~chi-square with 60 dof (mean 60, sd 11)
    assert 30.0 < sum(nees) < 100.0


def test_odometry_only_chain_returns_the_odometry() -> None:
    truth, raw, graph, _ = chain(20, seed=7, match_step=None)
    est = as_array(graph.optimise(), 20)
    np.testing.assert_allclose(est, raw, atol=1e-7)


@pytest.mark.parametrize("robust", [None, "huber"])
def test_isam2_gives_the_same_answer_as_batch(robust: str | None) -> None:
    n = 40
    _, _, graph, _ = chain(n, seed=11)
    # one extra robust loop closure so the kernel path is exercised too
    graph.add_between(
        0,
        n - 1,
        relative(true_poses(n)[0], true_poses(n)[-1]),
        np.diag(MATCH_SIGMA**2),
        robust=robust,
    )
    lm = as_array(graph.optimise("lm"), n)
    assert graph.converged
    lm_error = graph.error()
    isam = as_array(graph.optimise("isam2"), n)
    assert graph.method == "isam2" and graph.converged
    assert graph.error() == pytest.approx(lm_error, rel=1e-9)
    np.testing.assert_allclose(isam, lm, atol=1e-6)


def test_isam2_fed_incrementally_ends_where_batch_does() -> None:
    n = 30
    truth, raw, full, _ = chain(n, seed=5)
    rng = np.random.default_rng(5)
    # rebuild the same factors in pieces, optimising with iSAM2 after each piece
    factors = full._factors  # the measurements the batch graph used
    inc = PoseGraph()
    done = 0
    for upto in (10, 20, 30):
        for k in range(done, upto):
            inc.add_pose(k, raw[k] + rng.normal(0, 0.01, 3))
        for f in factors:
            if done <= max(f.keys) < upto:
                if f.kind == "prior":
                    inc.add_prior(f.keys[0], f.measured, f.cov)
                else:
                    inc.add_between(f.keys[0], f.keys[1], f.measured, f.cov)
        done = upto
        inc.optimise("isam2")
    assert inc.n_factors == full.n_factors
    np.testing.assert_allclose(
        as_array(inc.optimise("isam2"), n), as_array(full.optimise("lm"), n), atol=1e-6
    )


@pytest.mark.parametrize("kernel", ["huber", "cauchy"])
def test_robust_kernel_down_weights_an_injected_outlier(kernel: str) -> None:
    n, bad = 40, 17
    truth, _, plain, ids = chain(n, seed=3, outlier=(bad, 0.5))
    est_plain = as_array(plain.optimise(), n)

    robust = PoseGraph()  # same measurements, now with a kernel on the matches
    for f_i, f in enumerate(plain._factors):
        if f.kind == "prior":
            robust.add_prior(f.keys[0], f.measured, f.cov)
        else:
            use = kernel if f_i in ids else None
            robust.add_between(
                f.keys[0],
                f.keys[1],
                f.measured,
                f.cov,
                robust=use,
                tag="match" if f_i in ids else "odometry",
            )
    for k in range(n):
        robust.add_pose(k, plain._initial[k])
    est_robust = as_array(robust.optimise(), n)
    assert position_rmse(est_robust, truth) < 0.5 * position_rmse(est_plain, truth)

    res = robust.residuals()
    matches = [r for r in res if r.tag == "match"]
    worst = max(matches, key=lambda r: r.chi2)
    assert worst.index == ids[bad]
    assert worst.weight < 0.1
    others = [r.weight for r in matches if r.index != ids[bad]]
    assert min(others) > 10 * worst.weight
    # without a kernel every weight is one: plain least squares spreads the outlier out
    assert all(r.weight == 1.0 for r in plain.residuals())


def adjoint_inverse(rel: np.ndarray) -> np.ndarray:
    """Adjoint of rel^-1 for Pose2 tangent (x, y, theta): moves body-frame noise along."""
    inv = np.array(
        [
            -rel[0] * math.cos(rel[2]) - rel[1] * math.sin(rel[2]),
            rel[0] * math.sin(rel[2]) - rel[1] * math.cos(rel[2]),
            -rel[2],
        ]
    )
    c, s = math.cos(inv[2]), math.sin(inv[2])
    return np.array([[c, -s, inv[1]], [s, c, -inv[0]], [0.0, 0.0, 1.0]])


def test_marginals_of_an_odometry_chain_follow_covariance_propagation() -> None:
    n = 15
    truth = true_poses(n)
    odo_cov = np.diag([0.02, 0.01, 0.005]) ** 2
    graph = PoseGraph()
    for i in range(n):
        graph.add_pose(i, truth[i])
    graph.add_prior(0, truth[0], PRIOR_COV)
    for i in range(n - 1):
        graph.add_between(i, i + 1, relative(truth[i], truth[i + 1]), odo_cov)
    graph.optimise()
    marg = graph.marginals()
    expected = PRIOR_COV.copy()
    np.testing.assert_allclose(marg[0], expected, rtol=1e-4, atol=1e-14)
    for i in range(n - 1):
        ad = adjoint_inverse(relative(truth[i], truth[i + 1]))
        expected = ad @ expected @ ad.T + odo_cov
        np.testing.assert_allclose(marg[i + 1], expected, rtol=1e-4, atol=1e-12)
    traces = [np.trace(marg[k]) for k in range(n)]
    assert all(b > a for a, b in zip(traces, traces[1:], strict=False))
    for k in range(n):
        assert np.all(np.linalg.eigvalsh(marg[k]) > 0)
    # world frame: the same ellipse rotated by the pose heading
    world = graph.marginals(frame="world")
    th = truth[-1, 2]
    rot = np.array([[math.cos(th), -math.sin(th), 0], [math.sin(th), math.cos(th), 0], [0, 0, 1]])
    np.testing.assert_allclose(world[n - 1], rot @ marg[n - 1] @ rot.T, rtol=1e-9)


def test_matches_shrink_the_uncertainty_of_the_last_pose() -> None:
    _, _, odo_only, _ = chain(30, seed=1, match_step=None)
    _, _, with_matches, _ = chain(30, seed=1)
    odo_only.optimise()
    with_matches.optimise()
    assert np.trace(with_matches.marginals()[29]) < 0.5 * np.trace(odo_only.marginals()[29])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_chi2_of_residuals_matches_the_degrees_of_freedom(seed: int) -> None:
    n = 60
    _, _, graph, _ = chain(n, seed)
    graph.optimise()
    res = graph.residuals()
    total = sum(r.chi2 for r in res)
    assert total == pytest.approx(2.0 * graph.error(), rel=1e-6)
    dof = 3 * (len(res) - n)  # 3 per factor minus 3 per pose
    assert abs(total - dof) < 4.0 * math.sqrt(2.0 * dof)
    assert all(isinstance(r.residual, np.ndarray) and r.residual.shape == (3,) for r in res)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_residuals_at_the_true_poses_follow_the_noise(seed: int) -> None:
    # honest measurements: at the truth every between-factor's chi2 is chi-square (3 dof),
    # and the optimum fits them better by about one chi-square of the poses' dof (3 per pose
    # but the prior's); a larger gap would mean the measurements share an error
    n = 60
    truth, _, graph, _ = chain(n, seed)
    graph.optimise()
    at_solution = [r.chi2 for r in graph.residuals()]
    at_truth = graph.residuals(poses={k: truth[k] for k in range(n)})
    assert [r.tag for r in at_truth] == [r.tag for r in graph.residuals()]
    betweens = [r for r in at_truth if r.kind == "between"]
    chi2_truth = sum(r.chi2 for r in betweens)
    dof = 3 * len(betweens)
    assert abs(chi2_truth - dof) < 4.0 * math.sqrt(2.0 * dof)
    gap = chi2_truth - sum(r.chi2 for r in graph.residuals() if r.kind == "between")
    assert abs(gap - 3 * (n - 1)) < 4.0 * math.sqrt(2.0 * 3 * (n - 1))
    # asking about other poses leaves the solution's residuals as they were
    assert [r.chi2 for r in graph.residuals()] == at_solution


def test_residuals_at_given_poses_need_every_pose() -> None:
    truth, _, graph, _ = chain(5, seed=0)
    graph.optimise()
    with pytest.raises(PoseGraphError, match="lacks pose 4"):
        graph.residuals(poses={k: truth[k] for k in range(4)})
    with pytest.raises(PoseGraphError, match="pose 2"):
        graph.residuals(poses={k: (truth[k] if k != 2 else [0.0, np.nan, 0.0]) for k in range(5)})


def test_g2o_is_readable_by_gtsam_and_exact(tmp_path) -> None:
    import gtsam  # only to prove outside tools read the file

    n = 12
    _, _, graph, _ = chain(n, seed=9)
    graph.add_between(0, 5, [1.0, 0.2, 0.1], np.diag(MATCH_SIGMA**2), robust="cauchy")
    est = graph.optimise()
    path = graph.write_g2o(tmp_path / "pose_graph.g2o")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pose_graph.g2o"]
    read_graph, read_values = gtsam.readG2o(str(path), False)
    assert read_values.size() == n
    for k in range(n):
        p = read_values.atPose2(k)
        np.testing.assert_allclose([p.x(), p.y(), p.theta()], est[k], atol=1e-12)
    betweens = [f for f in graph._factors if f.kind == "between"]
    assert read_graph.size() == len(betweens)
    for i, f in enumerate(betweens):
        g = read_graph.at(i)
        m = g.measured()
        np.testing.assert_allclose([m.x(), m.y(), m.theta()], f.measured, atol=1e-12)
        np.testing.assert_allclose(g.noiseModel().covariance(), f.cov, rtol=1e-6, atol=1e-15)
    # overwriting replaces the file whole, with the initial guesses when asked
    graph.write_g2o(path, which="initial")
    again = gtsam.readG2o(str(path), False)[1]
    np.testing.assert_allclose(again.atPose2(3).x(), graph._initial[3][0], atol=1e-12)


def test_g2o_into_a_missing_folder_is_a_clear_error(tmp_path) -> None:
    _, _, graph, _ = chain(5, seed=0)
    with pytest.raises(PoseGraphError, match="does not exist"):
        graph.write_g2o(tmp_path / "nope" / "g.g2o")


def one_line(exc: pytest.ExceptionInfo) -> str:
    msg = str(exc.value)
    assert "\n" not in msg and msg
    return msg


def test_bad_input_becomes_one_line_errors() -> None:
    g = PoseGraph()
    g.add_pose(0, [0, 0, 0])
    with pytest.raises(PoseGraphError) as e:
        g.add_pose(0, [1, 0, 0])
    assert "already" in one_line(e)
    for bad_key in (-1, 1.5, "a", True):
        with pytest.raises(PoseGraphError):
            g.add_pose(bad_key, [0, 0, 0])
    with pytest.raises(PoseGraphError):
        g.add_pose(3, [0, np.nan, 0])
    with pytest.raises(PoseGraphError) as e:
        g.add_between(0, 1, [1, 0, 0], -np.eye(3))
    assert "positive definite" in one_line(e)
    with pytest.raises(PoseGraphError):
        g.add_between(0, 1, [1, 0, 0], np.ones((2, 2)))
    with pytest.raises(PoseGraphError) as e:
        g.add_between(0, 1, [1, 0, 0], np.eye(3), robust="l7")
    assert "huber" in one_line(e)
    with pytest.raises(PoseGraphError):
        g.add_between(0, 0, [1, 0, 0], np.eye(3))
    with pytest.raises(PoseGraphError):
        g.add_between(0, 1, [1, 0, 0], np.eye(3), robust="huber", robust_k=0.0)
    with pytest.raises(PoseGraphError) as e:
        g.marginals()
    assert "optimise" in one_line(e)


def test_missing_pose_and_missing_prior_are_reported_before_gtsam() -> None:
    g = PoseGraph()
    g.add_pose(0, [0, 0, 0])
    g.add_pose(1, [1, 0, 0])
    g.add_between(0, 1, [1, 0, 0], np.eye(3) * 0.01)
    with pytest.raises(PoseGraphError) as e:
        g.optimise()
    assert "prior" in one_line(e)
    g.add_prior(0, [0, 0, 0], np.eye(3) * 1e-6)
    g.add_pose(2, [2, 0, 0])  # a node nobody constrains
    with pytest.raises(PoseGraphError) as e:
        g.optimise()
    assert "pose 2" in one_line(e)
    g.add_between(1, 3, [1, 0, 0], np.eye(3) * 0.01)
    with pytest.raises(PoseGraphError) as e:
        g.optimise("isam2")
    assert "never added" in one_line(e)
    with pytest.raises(PoseGraphError) as e:
        g.optimise("gauss-newton")


def test_gtsam_failures_become_pose_graph_errors() -> None:
    # switch our own checks off so GTSAM itself meets an unanchored graph and throws
    g = PoseGraph()
    g.add_pose(0, [0, 0, 0])
    g.add_pose(1, [1, 0, 0])
    g.add_between(0, 1, [1, 0, 0], np.eye(3) * 0.01)
    g._validate = lambda: None
    g.optimise()  # LM's damping copes with the gauge freedom ...
    with pytest.raises(PoseGraphError) as e:
        g.marginals()  # ... but the marginals are indeterminate
    assert "Indeterminate" in one_line(e)
    g.add_between(1, 9, [1, 0, 0], np.eye(3) * 0.01)
    with pytest.raises(PoseGraphError) as e:
        g.optimise()
    assert "GTSAM" in one_line(e)


def test_outputs_are_plain_numpy() -> None:
    _, _, graph, _ = chain(6, seed=2)
    est = graph.optimise()
    marg = graph.marginals()
    for k in range(6):
        assert type(est[k]) is np.ndarray and est[k].shape == (3,)
        assert type(marg[k]) is np.ndarray and marg[k].shape == (3, 3)
        assert -math.pi <= est[k][2] <= math.pi
    assert graph.keys() == list(range(6))
    assert set(ROBUST_KERNELS) >= {"huber", "cauchy", "tukey"}


def test_marginals_fall_back_to_qr_when_cholesky_gives_up(monkeypatch) -> None:
    # Cholesky fails on very long drifting chains (5000 nodes in bench/pose_graph.py); force
    # that failure here and check the QR Bayes tree gives the same covariances
    import proprioslam.pose_graph as pg

    _, _, graph, _ = chain(30, seed=4)
    graph.optimise()
    cholesky = graph.marginals()

    def indeterminate(*args, **kwargs):
        raise RuntimeError("\nIndeterminate linear system detected while working near variable")

    monkeypatch.setattr(pg.gtsam, "Marginals", indeterminate)
    qr = graph.marginals()
    for k in range(30):
        np.testing.assert_allclose(qr[k], cholesky[k], rtol=1e-6, atol=1e-14)


def test_running_out_of_iterations_is_reported() -> None:
    _, _, graph, _ = chain(30, seed=6)
    graph.optimise("lm", max_iterations=1)
    assert not graph.converged and graph.iterations == 1
    graph.optimise("lm")
    assert graph.converged and graph.iterations > 1


def test_isam2_restarts_with_qr_when_cholesky_gives_up(monkeypatch) -> None:
    # the 5000-node "hard" bench chain makes iSAM2's Cholesky throw; simulate that here
    n = 25
    _, _, graph, _ = chain(n, seed=12)
    lm = as_array(graph.optimise("lm"), n)
    real = PoseGraph._run_isam2

    def cholesky_fails(self, max_iterations, tolerance):
        if self._isam_factorization == "CHOLESKY":
            real(self, max_iterations, tolerance)  # feeds part of the state, then "fails"
            raise RuntimeError("\nIndeterminate linear system detected")
        return real(self, max_iterations, tolerance)

    monkeypatch.setattr(PoseGraph, "_run_isam2", cholesky_fails)
    isam = as_array(graph.optimise("isam2"), n)
    assert graph._isam_factorization == "QR" and graph.converged
    np.testing.assert_allclose(isam, lm, atol=1e-6)
