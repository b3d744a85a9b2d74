"""EM noise estimation (mocap_graph/noise.py).

Exactness on the linear-Gaussian model (translation/slide joints, position sensors): the Laplace
log-likelihood equals the dense Gaussian log p(Y) and the lag-one covariances equal the dense
inverse of the information matrix. Recovery on data drawn from the model itself
(:func:`mocap_graph.noise.simulate_noise_model`, seeded): the 3-link arm with markers of 0.5 and
2 mm and drift rates 10x apart between joints. Coverage of the time-varying entries' 95%
intervals, outliers kept out of V, the loose-sensor warning, several trials, and the
withheld-marker error with estimated noise against a hand-tuned grid. The full acceptance
(20 seeds, the five-finger hand, 1000 frames) is bench/bench_noise.py --study.
"""

from __future__ import annotations

import warnings

import gtsam
import numpy as np
import pytest

import mocap_graph as mg
from mocap_graph.errors import MocapGraphWarning, OptionError
from mocap_graph.graph.factors import GraphProblem
from mocap_graph.graph.marginals import chain_lag_covariances, upper_covariance
from mocap_graph.graph.smoother import SmootherConfig, solve_linear, solve_problem
from mocap_graph.model import KinematicModel, Segment
from mocap_graph.noise import _e_step, _em_stop_test, estimate_noise, simulate_noise_model
from mocap_graph.priors import Priors
from mocap_graph.residuals import evaluate_residuals
from mocap_graph.validation import prediction_errors, withhold

PLAIN = SmootherConfig(outliers=None, warn=False)


# ----------------------------------------------------------------------------- linear model
def linear_model() -> KinematicModel:
    return KinematicModel.from_segments([
        Segment("world", None),
        Segment("body", "world", "translation", category="time-varying"),
        Segment("m1", "body", "slide", "x", "constant", "position"),
        Segment("reach", "body", "slide", "y", "time-varying"),
        Segment("m2", "reach", "translation", category="constant", sensor="position"),
        Segment("m3", "body", "translation", category="constant", sensor="position"),
    ])


def _draw(m, rng, x0, S0, R, V, T: int) -> np.ndarray:
    """Measurements (T, nY) of the model's Brownian motion: x_1 ~ N(x0, S0), increments ~ N(0, R),
    measurement noise ~ N(0, V)."""
    x = rng.multivariate_normal(x0, S0)
    Y = np.zeros((T, m.nY))
    for t in range(T):
        x = x + rng.multivariate_normal(np.zeros(m.nX), R)
        Y[t] = (evaluate_residuals(m, np.zeros(m.nY), x, jacobian=False).prediction[0]
                + rng.multivariate_normal(np.zeros(m.nR), V))
    return Y


def linear_trial(seed: int, T: int = 40, missing: float = 0.1):
    """A trial drawn from the model with diagonal S0, R, V (known noise), and those priors."""
    rng = np.random.default_rng(seed)
    m = linear_model()
    tv = m.state_type == 1
    S0 = np.diag(np.where(tv, 25.0, 4.0))
    R = np.diag(np.where(tv, rng.uniform(0.3, 3.0, m.nX), 0.0))
    V = np.diag(np.repeat(rng.uniform(0.3, 1.5, m.n_sensors), 3))
    x0 = rng.normal(size=m.nX)
    Y = _draw(m, rng, x0, S0, R, V, T)
    Y[rng.random(Y.shape) < missing] = np.nan
    return m, Y, Priors(x0, S0, R, V)


def dense_log_likelihood(m, Y, pr) -> float:
    """log N(y_obs; H E[x] + c, H Cov(x) Hᵀ + V) over every observed row of every frame."""
    nX = m.nX
    c = evaluate_residuals(m, np.zeros(m.nY), np.zeros(nX), jacobian=False).prediction[0]
    H = -evaluate_residuals(m, np.zeros(m.nY), np.zeros(nX)).jacobian[0]
    obs = evaluate_residuals(m, Y, np.zeros(nX), jacobian=False).observed
    idx = [(t, r) for t in range(Y.shape[0]) for r in range(m.nR) if obs[t, r]]
    mu = np.array([H[r] @ pr.x0 + c[r] for t, r in idx])
    y = np.array([Y[t, r] for t, r in idx])
    C = np.empty((len(idx), len(idx)))
    for a, (t, r) in enumerate(idx):
        for b, (s, q) in enumerate(idx):
            # x_t = x0 + e0 + w_0 + ... + w_t: Cov(x_s, x_t) = S0 + (min(s, t) + 1) R
            C[a, b] = H[r] @ (pr.S0 + (min(s, t) + 1) * pr.R) @ H[q] + (pr.V[r, q] if s == t else 0.0)
    _, ld = np.linalg.slogdet(2 * np.pi * C)
    return float(-0.5 * ld - 0.5 * (y - mu) @ np.linalg.solve(C, y - mu))


@pytest.mark.parametrize("seed", [0, 1])
def test_laplace_log_likelihood_is_exact_on_the_linear_model(seed):
    m, Y, pr = linear_trial(seed, T=25)
    # a wrong noise model too: the identity holds for any parameters
    for p in (pr, Priors(pr.x0, pr.S0, 3.0 * pr.R, 0.2 * pr.V)):
        prob = GraphProblem.create(m, [Y], p, mode=3)
        res = solve_problem(prob, PLAIN)
        X = res.estimate.X
        st = _e_step(prob, [X[:, prob.p_idx]], X[0, prob.w_idx], res.objective)
        assert st.loglik == pytest.approx(dense_log_likelihood(m, Y, p), rel=1e-9, abs=1e-8)


def test_lag_one_covariances_equal_the_dense_inverse():
    m, Y, pr = linear_trial(3, T=12)
    prob = GraphProblem.create(m, [Y], pr, mode=3)
    Xp, w = prob.initial_values()
    _, _, chains, Rw = solve_linear(prob, Xp, w)
    cov, cw, lag = chain_lag_covariances(chains[0], upper_covariance(Rw))
    A, _ = prob.linearize(Xp, w).jacobian(prob.ordering())
    Sigma = np.linalg.inv(A.T @ A)
    n = prob.nPa
    for k in range(Y.shape[0] - 1):
        np.testing.assert_allclose(lag[k], Sigma[k * n:(k + 1) * n, (k + 1) * n:(k + 2) * n], rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(cov[k], Sigma[k * n:(k + 1) * n, k * n:(k + 1) * n], rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(cw[0], Sigma[:n, -prob.nWa:], rtol=1e-8, atol=1e-10)


def test_em_on_the_linear_model_never_lowers_the_likelihood():
    m, Y, pr = linear_trial(5, T=60)
    start = Priors(pr.x0, pr.S0, 10.0 * pr.R, 10.0 * pr.V)  # 10x too loose in variance
    plain = estimate_noise(m, Y, start, config=PLAIN, uncertainty="none", accelerate=False, max_iterations=300,
                           starts=1)
    fast = estimate_noise(m, Y, start, config=PLAIN, uncertainty="none", max_iterations=300, starts=1)
    for est in (plain, fast):
        assert est.converged
        assert np.all(np.diff(est.log_likelihood) >= 0)
    # exact EM on a linear-Gaussian model needs no safeguard
    assert max(plain.info["halvings"]) == 0
    # both reach the same maximum; SQUAREM in fewer E-steps
    assert fast.log_likelihood[-1] == pytest.approx(plain.log_likelihood[-1], abs=0.05)
    assert fast.iterations < plain.iterations
    # the likelihood at the estimate is at least that at the true noise (it is the maximum)
    assert fast.log_likelihood[-1] >= dense_log_likelihood(m, Y, pr) - 1e-6


def test_em_stop_test_projects_the_gain_still_to_come():
    """EM's stopping rule (``_em_stop_test``): a gain above ``eps`` never stops; with the rate
    ``c`` of two consecutive EM gains, the rest of the way ``gain · c / (1 - c)`` must be at
    most ``eps`` too; no rate (first EM step, or one after an extrapolation): no verdict."""
    eps = 1.0
    assert _em_stop_test(1.5, 3.0, eps) is False
    assert _em_stop_test(0.5, None, eps) is None
    assert _em_stop_test(1.5, None, eps) is False
    assert _em_stop_test(0.0, None, eps) is True
    assert _em_stop_test(0.5, 1.0, eps) is True  # c = 0.5: 0.5 still to come
    assert _em_stop_test(0.5, 0.5 / 0.9, eps) is False  # c = 0.9: 4.5 still to come
    assert _em_stop_test(0.5, 0.4, eps) is False  # gains growing


def slow_drift_trial(seed: int, T: int):
    """The linear model with one weakly determined drift: the ``reach`` slide drifts 0.1 per
    frame against unit marker noise (the body's translation 1), so EM's step in that drift
    keeps most of its start and converges slowly."""
    rng = np.random.default_rng(seed)
    m = linear_model()
    tv = m.state_type == 1
    r = np.where(tv, 1.0, 0.0)
    r[m.state_names.index("reach.length.y")] = 0.01
    S0, R, V = np.diag(np.where(tv, 25.0, 4.0)), np.diag(r), np.eye(m.nR)
    x0 = rng.normal(size=m.nX)
    Y = _draw(m, rng, x0, S0, R, V, T)
    return m, Y, Priors(x0, S0, R, V)


def test_em_stops_near_the_maximum_when_it_converges_slowly():
    """Plain EM (no extrapolation) from drift 30x and noise 10x too loose in variance, on a
    drift the data barely determine: when EM says it has converged, the log p(Y) still to gain
    (to the maximum, EM run on with tol=0) is within 2x tol nats per observed row (the rule
    projects the rest from the gains: an estimate). Stopping at the first EM step that gains
    less than tol (the rule before) left 0.112 nats here, 12x tol's 0.009 (docs/noise.md,
    'Measured', gait2354)."""
    for seed in (0,):
        m, Y, pr = slow_drift_trial(seed, 100)
        start = Priors(pr.x0, pr.S0, 30.0 * pr.R, 10.0 * pr.V)
        est = estimate_noise(m, Y, start, config=PLAIN, uncertainty="none", accelerate=False, max_iterations=500,
                             starts=1)
        top = estimate_noise(m, Y, start, config=PLAIN, uncertainty="none", tol=0.0, max_iterations=500, starts=1)
        assert est.converged
        eps = 1e-5 * est.info["n_observed_rows"]
        gap = max(top.log_likelihood) - est.log_likelihood[-1]
        assert -1e-6 <= gap <= 2 * eps, (seed, gap, eps)


# ----------------------------------------------------------------------------- 3-link arm
ARM_MARKER_STD = {"upper_marker": 2.0, "hand_marker": 0.5, "upper_imu": 0.01, "hand_imu": 0.02}
#: per-frame drift std: the hinges 10x apart (upper arm 0.1 rad, forearm 0.01 rad)
ARM_DRIFT = {"base": 0.3, "shoulder": 0.02, "upper_arm": 0.1, "forearm": 0.01}


def arm_family(seed: int, T: int):
    """The 3-link arm driven by the random walk the smoother assumes, with known noise; the
    priors are the arm's compressed ones (ratio 10) with the constants' mean off by 0.3 of their
    prior std."""
    arm = mg.three_link_arm()
    m = arm.model
    rng = np.random.default_rng(seed)
    drift = np.array([ARM_DRIFT[n.split(".")[0]] if m.state_type[i] == 1 else 0.0
                      for i, n in enumerate(m.state_names)])
    ss = np.array([ARM_MARKER_STD[n] for n in m.sensor_names()])
    sim = simulate_noise_model(m, T, x_first=arm.x_true_base, drift_std=drift, sensor_std=ss, seed=rng)
    x0 = arm.x_true_base.copy()
    c = m.constant_indices
    x0[c] += 0.3 * np.sqrt(np.diag(arm.priors().S0))[c] * rng.standard_normal(c.size)
    return m, sim, drift, ss, arm.priors(x0=x0)


@pytest.fixture(scope="module")
def arm_runs():
    out = []
    for seed in range(3):
        m, sim, drift, ss, pr = arm_family(seed, 300)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", MocapGraphWarning)
            # one start: these seeds end at the maximum near the truth from the given noise (the
            # other starts, and a seed where they matter, are tests/test_noise_starts.py)
            est = estimate_noise(m, sim.Y, pr, uncertainty="none", tol=1e-4, starts=1)
        out.append((m, sim, drift, ss, pr, est))
    return out


def test_arm_noise_recovered(arm_runs):
    v_ratio, r_ratio = [], []
    for m, sim, drift, ss, pr, est in arm_runs:
        p = est.result.problem.p_idx
        v_ratio.append(np.array([est.sensor_std[n] for n in m.sensor_names()]) / ss)
        r_ratio.append(np.array([est.drift_std[m.state_names[i]] for i in p]) / drift[p])
        assert est.converged
    v_med = np.median(np.array(v_ratio), axis=0)
    r_med = np.median(np.array(r_ratio), axis=0)
    # marker (and orientation sensor) std within 10% of the truth, median over seeds
    assert np.all(np.abs(v_med - 1) < 0.10), v_med
    # drift std within 25%: the 10x apart hinges both
    assert np.all(np.abs(r_med - 1) < 0.25), r_med


def test_arm_likelihood_never_decreases_and_residuals_standardised(arm_runs):
    for m, sim, drift, ss, pr, est in arm_runs:
        L = np.array(est.log_likelihood)
        rounds = np.array(est.info["round"])
        for r in np.unique(rounds):
            assert np.all(np.diff(L[rounds == r]) >= 0)
        # EM moved a long way from the arm's compressed priors (V 0.2, R 20 / 0.2 per frame)
        assert L[-1] > L[0] + 100
        for name, (mu, sd) in est.standardized.items():
            assert abs(mu) < 0.1 and abs(sd - 1) < 0.1, (name, mu, sd)
        # the priors to reuse hold the estimate
        V = np.diag(est.priors.V)
        for s, n in enumerate(m.sensor_names()):
            assert np.sqrt(V[m.r_start[s]]) == pytest.approx(est.sensor_std[n], rel=1e-12)


def test_options_are_checked():
    m, Y, pr = linear_trial(0, T=10)
    for kw in ({"per": "marker"}, {"drift": "segment"}, {"uncertainty": "bootstrap"},
               {"max_iterations": 0}, {"tol": -1.0}, {"starts": 0}, {"starts": 1.5}, {"start_spread": 0.0},
               {"start_spread": float("nan")}):
        with pytest.raises(OptionError):
            estimate_noise(m, Y, pr, config=PLAIN, **kw)


# ----------------------------------------------------------------------------- linear: statistics
def _quiet(f, *a, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MocapGraphWarning)
        return f(*a, **kw)


def test_coverage_of_time_varying_entries_with_estimated_noise():
    """95% intervals of the time-varying entries at the estimated noise cover the truth 93-97%
    of the time: 12 seeds x 80 frames x 4 entries (the frames of a trial are correlated; the
    band is about ±3 binomial standard errors of the effective sample)."""
    hits = []
    for seed in range(12):
        rng = np.random.default_rng(100 + seed)
        m = linear_model()
        tv = m.state_type == 1
        drift = np.where(tv, rng.uniform(0.3, 1.5, m.nX), 0.0)
        ss = rng.uniform(0.5, 2.0, m.n_sensors)
        x_first = rng.normal(size=m.nX) * 3
        sim = simulate_noise_model(m, 80, x_first=x_first, drift_std=drift, sensor_std=ss, seed=rng)
        # prior: the first frame within its prior, the constants' prior as given (std 2)
        S0 = np.diag(np.where(tv, 100.0, 4.0))
        x0 = x_first + np.where(tv, 0.0, 2.0 * rng.standard_normal(m.nX))
        start = Priors(x0, S0, np.diag(np.where(tv, 1.0, 0.0)), np.eye(m.nR))
        est = estimate_noise(m, sim.Y, start, config=PLAIN, uncertainty="none", starts=1)  # the intervals, not the starts
        e = est.result.estimate
        p = est.result.problem.p_idx
        hits.append(np.abs(e.X[:, p] - sim.X_true[:, p]) < 1.959964 * e.Err[:, p])
    cover = float(np.mean(hits))
    assert 0.93 <= cover <= 0.97, cover


def test_curvature_standard_errors_match_the_spread_over_seeds():
    """(σ̂ - σ) / se over 8 seeds x 7 parameters: about N(0, 1) (here: |z| < 2 for >= 85%)."""
    z = []
    for seed in range(8):
        rng = np.random.default_rng(200 + seed)
        m = linear_model()
        tv = m.state_type == 1
        drift = np.where(tv, 1.0, 0.0)
        ss = np.array([0.5, 1.0, 2.0])
        sim = simulate_noise_model(m, 120, x_first=np.zeros(m.nX), drift_std=drift, sensor_std=ss, seed=rng)
        start = Priors(np.zeros(m.nX), np.diag(np.where(tv, 100.0, 4.0)), np.diag(np.where(tv, 4.0, 0.0)),
                       np.eye(m.nR))
        est = estimate_noise(m, sim.Y, start, config=PLAIN, starts=1)  # the curvature, not the starts
        assert est.uncertainty == "curvature"
        for n, s in zip(m.sensor_names(), ss):
            z.append((est.sensor_std[n] - s) / est.sensor_std_se[n])
        for i in np.flatnonzero(tv):
            n = m.state_names[i]
            z.append((est.drift_std[n] - drift[i]) / est.drift_std_se[n])
    z = np.array(z)
    assert np.all(np.isfinite(z))
    assert np.mean(np.abs(z) < 2.0) >= 0.85, z
    assert 0.6 < np.std(z) < 1.5, np.std(z)


def test_outliers_do_not_inflate_V():
    m, Y, pr = linear_trial(7, T=120, missing=0.0)
    clean = estimate_noise(m, Y, pr, uncertainty="none", config=SmootherConfig(warn=False))
    Yg = Y.copy()
    frames = [10, 40, 70, 100]
    rows = m.sensor_y_rows(1)
    Yg[frames, rows.start] += 60.0  # 60 units on m2's x in 4 frames (noise std about 1)
    plain = estimate_noise(m, Yg, pr, uncertainty="none", config=PLAIN)
    robust = _quiet(estimate_noise, m, Yg, pr, uncertainty="none", config=SmootherConfig(warn=False))
    assert robust.info["outliers"][0][frames, 1].all()
    assert robust.result.outliers[0][frames, 1].all()
    assert robust.sensor_std["m2"] == pytest.approx(clean.sensor_std["m2"], rel=0.05)
    # without rejection the same glitches inflate m2's noise (the check above would fail)
    assert plain.sensor_std["m2"] > 1.5 * clean.sensor_std["m2"]


def test_a_given_initial_smoother_result_stands_in_for_the_first_solve():
    """``initial=smooth(...)`` at the starting noise: the same outliers, the same EM, the same
    answer as EM's own first solve; a result of other data or other priors is refused."""
    m, Y, pr = linear_trial(7, T=120, missing=0.0)
    Yg = Y.copy()
    Yg[[10, 40, 70, 100], m.sensor_y_rows(1).start] += 60.0
    cfg = SmootherConfig(warn=False)
    first = mg.smooth(m, Yg, pr, config=cfg)
    assert first.outliers[0][[10, 40, 70, 100], 1].all()
    own = _quiet(estimate_noise, m, Yg, pr, uncertainty="none", config=cfg)
    given = _quiet(estimate_noise, m, Yg, pr, uncertainty="none", config=cfg, initial=first)
    np.testing.assert_allclose(given.log_likelihood, own.log_likelihood, rtol=1e-12)
    for n, v in own.sensor_std.items():
        assert given.sensor_std[n] == pytest.approx(v, rel=1e-10), n
    np.testing.assert_array_equal(given.info["em_outliers"][0], own.info["em_outliers"][0])
    np.testing.assert_allclose(given.result.estimate.X, own.result.estimate.X, rtol=1e-10, atol=1e-12)
    with pytest.raises(OptionError, match="other data"):
        estimate_noise(m, Yg + 0.1, pr, config=cfg, initial=first)
    with pytest.raises(OptionError, match="other priors: its R"):
        estimate_noise(m, Yg, Priors(pr.x0, pr.S0, 2.0 * pr.R, pr.V), config=cfg, initial=first)
    with pytest.raises(OptionError, match="SmootherResult"):
        estimate_noise(m, Yg, pr, config=cfg, initial=own)


def test_a_loose_sensor_is_named_in_a_warning():
    rng = np.random.default_rng(9)
    m = linear_model()
    tv = m.state_type == 1
    sim = simulate_noise_model(m, 100, x_first=np.zeros(m.nX), drift_std=np.where(tv, 1.0, 0.0),
                               sensor_std=np.array([0.5, 0.6, 8.0]), seed=rng)
    start = Priors(np.zeros(m.nX), np.diag(np.where(tv, 100.0, 4.0)), np.diag(np.where(tv, 1.0, 0.0)), np.eye(m.nR))
    with pytest.warns(MocapGraphWarning, match="'m3'"):
        est = estimate_noise(m, sim.Y, start, config=SmootherConfig(outliers=None), uncertainty="none")
    assert any("'m3'" in w for w in est.warnings)
    assert not any("'m1'" in w or "'m2'" in w for w in est.warnings)


def test_a_sensor_fitted_almost_exactly_is_named_in_a_warning():
    """The rule on its own (on the gait tutorial's static + walk trials EM drove markers the model
    fits almost exactly to 0.01-0.1 mm against a 2.6 mm median): one warning names every sensor
    under 1/20 of its kind's median, and only those."""
    from mocap_graph.noise import _Layout, _odd_sensors

    m, _, pr = linear_trial(0, T=10)
    lay = _Layout(m, pr, np.flatnonzero(m.state_type == 1), "sensor", "entry")
    assert list(lay.v_names) == list(m.sensor_names())
    out = _odd_sensors(m, lay, np.array([0.5, 0.6, 0.01]))
    assert len(out) == 1 and "almost exactly" in out[0]
    assert "m3 (" in out[0] and "m1 (" not in out[0] and "m2 (" not in out[0]
    assert _odd_sensors(m, lay, np.array([0.5, 0.6, 0.4])) == []
    assert _odd_sensors(m, lay, np.array([0.5, 0.6, 0.5 / 19])) == []  # the factor is 20


def test_several_trials_share_the_noise():
    rng = np.random.default_rng(11)
    m = linear_model()
    tv = m.state_type == 1
    drift, ss = np.where(tv, 0.8, 0.0), np.array([0.5, 1.0, 2.0])
    sims = [simulate_noise_model(m, 60, x_first=np.zeros(m.nX), drift_std=drift, sensor_std=ss, seed=rng)
            for _ in range(3)]
    start = Priors(np.zeros(m.nX), np.diag(np.where(tv, 100.0, 4.0)), np.diag(np.where(tv, 4.0, 0.0)), np.eye(m.nR))
    # one start: the pooling, not the starts (tests/test_noise_starts.py)
    est = estimate_noise(m, [s.Y for s in sims], start, config=PLAIN, per="axis", drift="joint", starts=1)
    assert len(est.result.estimates) == 3
    assert np.all(np.diff(est.log_likelihood) >= 0)
    # per axis: 9 rows; per joint: body.translation (3 entries) and reach.translation (1)
    assert len(est.sensor_std) == 9 and set(est.drift_std) == {"body.translation", "reach.translation"}
    # within 3 of their own standard errors (m2's y row trades off against reach's drift: its
    # se is the largest)
    for n, v in est.sensor_std.items():
        assert abs(v - ss[m.residual_sensor[m.residual_names.index(n)]]) < 3 * est.sensor_std_se[n], n
    for n, v in est.drift_std.items():
        assert abs(v - 0.8) < 3 * est.drift_std_se[n], n
    # the pooled statistics count every trial's frames: 3 x 59 Brownian links per entry
    single = estimate_noise(m, sims[0].Y, start, config=PLAIN, uncertainty="none", per="axis", drift="joint", starts=1)
    assert est.info["n_observed_rows"] == pytest.approx(3 * single.info["n_observed_rows"], rel=0.02)


# ----------------------------------------------------------------------------- withheld markers
def test_withheld_marker_error_with_estimated_noise_near_the_best_hand_tuned_setting():
    """The 3-link arm (smooth motion, not the smoother's random walk): 10% of the samples
    withheld; the RMS error at the withheld marker samples of the smoother with the noise
    estimated from the original-style settings (ratio 1) and from settings 10x too loose
    (datR, datV x10) is within 10% of the best of a grid of ratio x datV. EM from the given noise
    alone: the estimate, not the starts (tests/test_noise_starts.py; measured: 0.913x the grid's
    best from either setting with 1, 2 or 4 starts)."""
    arm, sim, pr_true = mg.simulate_three_link(300, seed=3)
    m = arm.model
    Y_train, mask = withhold(m, sim.Y, 0.10, seed=3)
    pos = np.array([m.sensor[s] == mg.SensorType.POSITION for s in m.sensor_segments])
    mask = mask & pos[None, :]
    x0 = pr_true.x0

    def rms(result) -> float:
        return prediction_errors(result.estimate, sim.Y, mask).rms

    grid = {}
    for ratio in (1.0, 10.0, 100.0):
        for datV in (0.1, 0.2, 0.4):
            pr = mg.compressed_priors(m, arm.dt, arm.datS, arm.datR, datV, ratio, x0=x0)
            grid[(ratio, datV)] = rms(_quiet(mg.smooth, m, Y_train, pr))
    best = min(grid.values())
    for datR, datV, ratio in ((arm.datR, arm.datV, 1.0), ((0.0, 10 * arm.datR[1]), 10 * arm.datV, arm.ratio)):
        start = mg.compressed_priors(m, arm.dt, arm.datS, datR, datV, ratio, x0=x0)
        est = _quiet(estimate_noise, m, Y_train, start, uncertainty="none", tol=1e-4, starts=1)
        assert rms(est.result) <= 1.10 * best, (rms(est.result), best, grid)


def test_smooth_noise_estimate_hook():
    m, Y, pr = linear_trial(4, T=40)
    r = mg.smooth(m, Y, pr, config=PLAIN, noise="estimate")
    est = r.info["noise"]
    assert isinstance(est, mg.NoiseEstimate) and r is est.result
    np.testing.assert_array_equal(r.priors.V, est.priors.V)
    assert not np.allclose(np.diag(r.priors.V), np.diag(pr.V))
    with pytest.raises(OptionError):
        mg.smooth(m, Y, pr, noise="guess")


# ----------------------------------------------------------------------------- gait2354
def test_gait2354_noise_recovered(data_dir):
    """The gait2354 model imported from OpenSim (39 markers, 21 estimated coordinates; the
    constants known, mtp angles known: no marker on the toes) driven by Brownian motion with
    drift rates 10x apart between joints (bench/bench_noise.py ``GAIT_DRIFT``) and per-marker
    noise 0.5-5 mm, 2 seeds x 100 frames (cost), EM from physical_priors (10 mm markers): median
    over the seeds of estimated / true std within 10% for every marker, and within 25% for the
    drift of every coordinate but the slow ones (lumbar and subtalar, 0.002 rad per frame), left
    out here: weakly determined (their increments are far below the marker noise), on 2 seeds x
    100 frames their median ratios scatter beyond 25% (subtalar 1.30 and 1.61 measured); the
    20-seed x 200-frame study (``bench/bench_noise.py --study 20 --study-model
    gait_calibrated``, docs/noise.md) holds them: subtalar 1.09 / 1.02, lumbar rotation 0.98."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "bench"))
    import bench_noise as bn

    imp = bn.gait_model()
    v_ratio, r_ratio = [], []
    for seed in range(2):
        m, sim, drift, ss, pr = bn.synthetic("gait_calibrated", 100, seed, imp=imp)
        est = _quiet(estimate_noise, m, sim.Y, pr, uncertainty="none", starts=1)  # the recovery, not the starts
        assert est.converged
        assert np.all(np.diff(est.log_likelihood) >= 0)
        p = est.result.problem.p_idx
        assert p.size == 21
        v_ratio.append(np.array([est.sensor_std[n] for n in m.sensor_names()]) / ss)
        r_ratio.append(np.array([est.drift_std[m.state_names[i]] for i in p]) / drift[p])
    v_med = np.median(np.array(v_ratio), axis=0)
    r_med = np.median(np.array(r_ratio), axis=0)
    assert np.all(np.abs(v_med - 1) < 0.10), v_med
    slow = np.array([m.state_names[i].startswith(("torso.lumbar", "calcn")) for i in p])
    fast = ~slow  # pelvis (2 mm, 0.005 rad), hips, knees (0.02 rad), ankles (0.01 rad)
    assert fast.sum() == 16 and np.all(drift[p][slow] == 0.002)
    assert np.all(np.abs(r_med[fast] - 1) < 0.25), r_med


def test_five_finger_hand_noise_recovered_with_a_calibrated_model():
    """The five-finger hand with its 82 constants known (a calibrated model; bench/bench_noise.py
    family ``hand_calibrated``): 21 markers with noise 0.5-5 mm, drift 0.002 rad per frame on the
    abduction and first flexion hinges and 0.02 on the others, 300 frames, EM from the hand's
    compressed priors with ratio 1 (markers 1 mm, angles free to jump). One seed (cost, about
    40 s): every marker within 10% of its true std, log p(Y) never falls, and the 95% intervals
    of the 26 time-varying entries cover the truth 0.90-0.98 of the time. (The 20-seed study in
    docs/noise.md: mean coverage 0.939 with the noise term, drift within 25% on 25 of 26 entries.)"""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "bench"))
    import bench_noise as bn

    m, sim, drift, ss, pr = bn.synthetic("hand_calibrated", 300, 0)
    assert m.nX - int(m.known.sum()) == 26 and np.all(drift[m.state_type == 1] > 0)
    est = _quiet(estimate_noise, m, sim.Y, pr, uncertainty="none", starts=1)  # the recovery, not the starts
    assert est.converged
    assert np.all(np.diff(est.log_likelihood) >= 0)
    v_ratio = np.array([est.sensor_std[n] for n in m.sensor_names()]) / ss
    assert np.all(np.abs(v_ratio - 1) < 0.10), v_ratio
    cover = float(np.mean(np.abs(bn.coverage_z(est.result, sim.X_true)) < 1.959964))
    assert 0.90 <= cover <= 0.98, cover


def test_standard_errors_include_the_noise_estimate_own_uncertainty():
    """With ``uncertainty="curvature"`` the result's standard errors are the plug-in ones plus the
    first-order term of the noise estimate's error, ``G Cov(u) Gᵀ`` with ``G_j`` the change of the
    smoother's answer per unit of the log-std ``u_j`` (Kass and Steffey 1989): recomputed here
    from the public API (one smoother per parameter at its std times e^h) and
    ``info["log_std_covariance"]``, on the linear model where every solve is exact."""
    from mocap_graph.noise import CURVATURE_STEP as h

    m, Y, pr = linear_trial(3, T=40)
    est = _quiet(estimate_noise, m, Y, pr, config=PLAIN, starts=1)
    assert est.uncertainty == "curvature"
    cov_u, names = est.info["log_std_covariance"], est.info["log_std_names"]
    assert cov_u.shape == (len(names), len(names)) and np.all(np.linalg.eigvalsh(cov_u) > 0)
    res = est.result
    e, plug = res.estimate, res.info["plugin_stderr"][0]
    idx = np.concatenate([res.problem.p_idx, res.problem.w_idx])
    G = []
    for name in names:
        V, R = np.diag(est.priors.V).copy(), np.diag(est.priors.R).copy()
        if name in m.sensor_names():
            s = m.sensor_names().index(name)
            V[m.r_start[s]:m.r_start[s] + 3] *= np.exp(2 * h)
        else:
            R[m.state_index(name)] *= np.exp(2 * h)
        r_j = mg.smooth(m, Y, Priors(est.priors.x0, est.priors.S0, np.diag(R), np.diag(V)), config=PLAIN)
        G.append((r_j.estimate.X[:, idx] - e.X[:, idx]) / h)
    G = np.array(G)  # (P, T, n)
    expected = np.sqrt(plug[:, idx] ** 2 + np.einsum("jti,jk,kti->ti", G, cov_u, G))
    assert np.allclose(e.Err[:, idx], expected, rtol=1e-4, atol=1e-9)
    assert np.all(e.Err[:, idx] > plug[:, idx])  # the noise is never known exactly
    assert np.allclose(res.W_stderr, expected[-1, res.problem.p_idx.size:], rtol=1e-4)
    # with uncertainty="none" the intervals are the plug-in ones
    est0 = _quiet(estimate_noise, m, Y, pr, config=PLAIN, starts=1, uncertainty="none")
    assert "plugin_stderr" not in est0.result.info
    assert np.allclose(est0.result.estimate.Err[:, idx], plug[:, idx], rtol=1e-6)


def test_a_study_run_in_parts_merges_into_the_study_run_at_once(tmp_path):
    """``bench_noise --study-first-seed`` parts joined by ``merge_studies`` give the same medians,
    coverage and acceptance as the study's seeds summarised together; parts with different study
    settings, or a seed measured twice, are refused (naming the file, or the seeds)."""
    import json
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "bench"))
    import bench_noise as bn

    rng = np.random.default_rng(3)
    rows = [{"seed": s, "sensor_ratio": list(1 + 0.05 * rng.standard_normal(4)),
             "drift_ratio": list(1 + 0.2 * rng.standard_normal(3)), "coverage95": float(0.9 + 0.1 * rng.random()),
             "coverage95_plugin": 0.9, "likelihood_fell": s == 4} for s in range(5)]
    settings = {"study_model": "arm", "study_frames": 100, "study_noise_scale": 1.0, "study_constants": "map",
                "study_starts": 1, "study_uncertainty": "none"}
    files = []
    for k, part in enumerate((rows[3:], rows[:3])):  # out of order on purpose
        f = tmp_path / f"part{k}.json"
        f.write_text(json.dumps({"settings": settings, "rows": [bn.summarize_study("study_arm_100x{n}_starts1", part)]}))
        files.append(str(f))
    merged, merged_settings = bn.merge_studies(files)
    assert merged_settings == settings
    whole = bn.summarize_study("study_arm_100x{n}_starts1", rows)
    assert merged["problem"] == whole["problem"] == "study_arm_100x5_starts1"
    assert [r["seed"] for r in merged["per_seed"]] == list(range(5))
    np.testing.assert_allclose(merged["median_sensor_ratio"], whole["median_sensor_ratio"])
    np.testing.assert_allclose(merged["median_drift_ratio"], whole["median_drift_ratio"])
    assert merged["coverage95"] == pytest.approx(whole["coverage95"])
    assert merged["acceptance"] == whole["acceptance"] and not merged["acceptance"]["likelihood_never_fell"]
    with pytest.raises(ValueError, match="more than one part"):
        bn.merge_studies([files[0], files[0]])
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"settings": {**settings, "study_frames": 300},
                                 "rows": [bn.summarize_study("study_arm_300x{n}_starts1", rows[:1])]}))
    with pytest.raises(ValueError, match="other.json"):
        bn.merge_studies([files[0], str(other)])
