"""The factor graph: the bulk linearisation equals the CustomFactor graph's, GTSAM's own
optimizer on the CustomFactor graph reaches the same MAP and marginals as our solver, and the
O(T) marginals equal gtsam.Marginals."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from helpers import random_segment_matrix

from mocap_graph.errors import OptionError
from mocap_graph.graph import SmootherConfig, smooth, smooth_trials
from mocap_graph.graph.factors import W_KEY, GraphProblem, RobustLoss, build_nonlinear_graph, chart_jacobian
from mocap_graph.graph.smoother import marginals, solve_linear
from mocap_graph.model import KinematicModel
from mocap_graph.priors import Priors, compressed_priors
from mocap_graph.simulate import simulate


def small_problem(seed=0, T=25, n_seg=10, missing=0.1, full_V=False):
    rng = np.random.default_rng(seed)
    m = KinematicModel.from_segment_matrix(random_segment_matrix(rng, n_seg))
    pr = compressed_priors(m, 0.02, [2.0, 5.0], [0.0, 5.0], 0.3, 5.0)
    x_true = rng.normal(size=m.nX) * 0.5
    sim = simulate(m, T, x_base=x_true, motion_std=0.3, dt=0.02, position_noise=0.3,
                   angle_noise=0.06, missing_fraction=missing, seed=rng)
    x0 = x_true + rng.normal(size=m.nX) * 0.2
    V = pr.V
    if full_V:
        A = rng.normal(size=V.shape) * 0.05
        V = V + A @ A.T
    return m, sim, Priors(x0, pr.S0, pr.R, V)


def information(gfg: gtsam.GaussianFactorGraph, ordering) -> np.ndarray:
    H, eta = gfg.hessian(ordering)
    return np.asarray(H), np.asarray(eta)


def chart_transform(prob, Xp_list, w) -> np.ndarray:
    """Block-diagonal ``T = ∂δ/∂x`` over ``prob.ordering()``: the CustomFactor graph's Jacobians
    are with respect to the chart (GTSAM's vector values), the bulk ones to the local
    perturbation, ``H_chart = H_local T`` (identity without manifold rotations)."""
    blocks = []
    if prob.nPa:
        for Xp in Xp_list:
            blocks += [chart_jacobian(x, prob.rot_p) for x in Xp]
    if prob.nWa:
        blocks.append(chart_jacobian(w, prob.rot_w))
    import scipy.linalg
    return scipy.linalg.block_diag(*blocks)


@pytest.mark.parametrize("rotations", ["additive", "manifold"])
@pytest.mark.parametrize("full_V", [False, True])
@pytest.mark.parametrize("mode", [1, 2, 3])
def test_bulk_linearisation_equals_custom_factor_graph(mode, full_V, rotations):
    m, sim, pr = small_problem(1, full_V=full_V)
    prob = GraphProblem.create(m, [sim.Y], pr, mode=mode, rotations=rotations)
    rot_active = m.active_mask(mode)[m.x_start[m.joint == 4]]
    assert prob.rot_p.size + prob.rot_w.size == (rot_active.sum() if rotations == "manifold" else 0)
    Xp, w = prob.initial_values([sim.X_true])
    w = w + 0.05
    Xp = [x + 0.3 * np.sin(np.arange(x.size)).reshape(x.shape) for x in Xp]  # off the prior mean
    graph, values = build_nonlinear_graph(prob, Xp, w)
    o = prob.ordering()
    T = chart_transform(prob, Xp, w)
    H1, g1 = information(graph.linearize(values), o)
    H2, g2 = information(prob.linearize(Xp, w), o)
    H2, g2 = T.T @ H2 @ T, T.T @ g2
    assert H1.shape == H2.shape and H1.shape[0] > 0
    np.testing.assert_allclose(H1, H2, rtol=1e-10, atol=1e-10 * np.abs(H1).max())
    np.testing.assert_allclose(g1, g2, rtol=1e-10, atol=1e-10 * max(1, np.abs(g1).max()))
    # the graph's error is our objective F = ½ Σ ‖e‖²
    assert graph.error(values) == pytest.approx(prob.objective(Xp, w), rel=1e-12)


@pytest.mark.parametrize("rotations", ["additive", "manifold"])
def test_gtsam_optimizer_on_custom_graph_reaches_our_map_and_marginals(rotations):
    """Independent path: GTSAM's Levenberg-Marquardt on the CustomFactor graph (two trials
    sharing the constants) vs our bulk Gauss-Newton and O(T) marginals. With manifold rotations
    GTSAM works in the chart (vector values) and its marginals are chart covariances:
    ``Σ_local = T Σ_chart Tᵀ``."""
    m, sim, pr = small_problem(2, T=20)
    _, sim2, _ = small_problem(2, T=15)
    cfg = SmootherConfig(rel_tol=1e-13, max_iter=100, rotations=rotations)
    ours = smooth_trials(m, [sim.Y, sim2.Y], pr, config=cfg)
    prob = ours.problem
    Xp = [e.X[:, prob.p_idx] for e in ours.estimates]
    w = ours.estimates[0].X[0, prob.w_idx]
    graph, values = build_nonlinear_graph(prob, [x + 0.01 for x in Xp], w + 0.01)
    params = gtsam.LevenbergMarquardtParams()
    params.setRelativeErrorTol(1e-14)
    params.setAbsoluteErrorTol(1e-14)
    params.setMaxIterations(200)
    sol = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
    for i, e in enumerate(ours.estimates):
        for t, k in enumerate(prob.frame_keys(i)):
            np.testing.assert_allclose(sol.atVector(int(k)), e.X[t, prob.p_idx], atol=1e-6)
    np.testing.assert_allclose(sol.atVector(W_KEY), w, atol=1e-6)
    marg = gtsam.Marginals(graph, sol)
    covs, cross, SW = marginals(prob, Xp, w)
    Tw = chart_jacobian(w, prob.rot_w)
    np.testing.assert_allclose(Tw @ marg.marginalCovariance(W_KEY) @ Tw.T, SW, rtol=1e-5, atol=1e-9)
    for trial, t in ((0, 0), (0, 7), (0, 19), (1, 0), (1, 14)):
        k = int(prob.frame_keys(trial)[t])
        Tk = chart_jacobian(Xp[trial][t], prob.rot_p)
        np.testing.assert_allclose(Tk @ marg.marginalCovariance(k) @ Tk.T, covs[trial][t], rtol=1e-5, atol=1e-9)
        joint = marg.jointMarginalCovariance(gtsam.KeyVector([k, W_KEY])).fullMatrix()
        np.testing.assert_allclose(Tk @ joint[:prob.nPa, prob.nPa:] @ Tw.T, cross[trial][t], rtol=1e-5, atol=1e-9)


@pytest.mark.parametrize("chunk", [1, 3, 7, 1000])
def test_chunked_elimination_equals_one_graph(chunk):
    """Eliminating chunk by chunk gives the same step as one GTSAM solve of the whole graph."""
    m, sim, pr = small_problem(5, T=20)
    _, sim2, _ = small_problem(6, T=9)
    prob = GraphProblem.create(m, [sim.Y, sim2.Y], pr, mode=3)
    Xp, w = prob.initial_values([sim.X_true, sim2.X_true])
    w = w + 0.1
    delta = prob.linearize(Xp, w).optimize(prob.ordering())
    dX, dw, _, _ = solve_linear(prob, Xp, w, chunk=chunk)
    np.testing.assert_allclose(dw, delta.at(W_KEY), rtol=1e-9, atol=1e-10)
    for i in range(2):
        ref = np.array([delta.at(int(k)) for k in prob.frame_keys(i)])
        np.testing.assert_allclose(dX[i], ref, rtol=1e-9, atol=1e-10)


def test_shared_constants_are_better_determined_by_two_trials():
    m, sim, pr = small_problem(3, T=30)
    _, sim2, _ = small_problem(3, T=30)
    one = smooth(m, sim.Y, pr)
    two = smooth_trials(m, [sim.Y, sim2.Y], pr)
    c = [int(i) for i in range(len(one.W))]
    assert np.all(two.W_stderr[c] <= one.W_stderr[c] * (1 + 1e-9))
    assert np.mean(two.W_stderr / one.W_stderr) < 0.95
    assert len(two.estimates) == 2 and two.estimates[1].n_frames == 30


def test_robust_loss_resists_outliers():
    rng = np.random.default_rng(4)
    m, sim, pr = small_problem(4, T=60, missing=0.0)
    Y = sim.Y.copy()
    pos_rows = [r for i in range(m.n_sensors) if m.sensor[m.sensor_segments[i]] == 2
                for r in range(m.sensor_y_rows(i).start, m.sensor_y_rows(i).stop)]
    hit = rng.random(Y.shape[0]) < 0.1
    Y[np.ix_(hit, pos_rows[:3])] += 25.0  # gross outliers on one marker in 10% of frames
    # outliers=None: the robust loss alone (the default outlier rejection would set the gross
    # errors aside before either solve)
    plain = smooth(m, Y, pr, config=SmootherConfig(outliers=None))
    robust = smooth(m, Y, pr, config=SmootherConfig(robust=RobustLoss("huber", 2.0), outliers=None))
    tv = m.time_varying_indices
    err = lambda e: np.sqrt(np.mean((e.X[:, tv] - sim.X_true[:, tv]) ** 2))
    assert err(robust.estimate) < 0.7 * err(plain.estimate)


def test_zero_brownian_variance_is_a_clear_error():
    m, sim, pr = small_problem(0)
    R = pr.R.copy()
    i = int(m.time_varying_indices[0])
    R[i, i] = 0.0
    with pytest.raises(OptionError, match=m.state_names[i].replace(".", r"\.")):
        smooth(m, sim.Y, Priors(pr.x0, pr.S0, R, pr.V))
