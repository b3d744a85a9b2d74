"""Linear-Gaussian exactness: with translation/slide joints and position sensors only, the
residuals are linear in the state, so

- the batch smoother equals a Kalman filter followed by a Rauch-Tung-Striebel smoother,
- the incremental solver's filtered means and covariances equal the Kalman filter's,

to 1e-9 relative. The Kalman filter and RTS smoother are written out here from their textbook
equations, on the full state (constants have zero process noise)."""

from __future__ import annotations

import numpy as np
import pytest

from mocap_graph.graph import IncrementalConfig, SmootherConfig, estimate_incremental, smooth
from mocap_graph.model import KinematicModel, Segment
from mocap_graph.priors import Priors
from mocap_graph.residuals import evaluate_residuals


def linear_model() -> KinematicModel:
    return KinematicModel.from_segments([
        Segment("world", None),
        Segment("body", "world", "translation", category="time-varying"),
        Segment("m1", "body", "slide", "x", "constant", "position"),
        Segment("reach", "body", "slide", "y", "time-varying"),
        Segment("m2", "reach", "translation", category="constant", sensor="position"),
        Segment("m3", "body", "translation", category="constant", sensor="position"),
    ])


def problem(seed: int, T: int = 60, missing: float = 0.15):
    rng = np.random.default_rng(seed)
    m = linear_model()
    nX = m.nX
    tv = m.state_type == 1
    # a prior with cross-covariance between entries, including time-varying vs constant
    A = rng.normal(size=(nX, nX)) * 0.3
    S0 = np.diag(np.where(tv, 25.0, 4.0)) + A @ A.T
    q = rng.uniform(0.5, 2.0, size=tv.sum())
    R = np.zeros((nX, nX))
    B = rng.normal(size=(tv.sum(), tv.sum())) * 0.2
    R[np.ix_(tv, tv)] = np.diag(q) + B @ B.T
    C = rng.normal(size=(m.nR, m.nR)) * 0.1
    V = np.diag(rng.uniform(0.2, 1.0, size=m.nR)) + C @ C.T
    x0 = rng.normal(size=nX)
    x = rng.multivariate_normal(x0, S0)
    Y = np.zeros((T, m.nY))
    for t in range(T):
        x = x + rng.multivariate_normal(np.zeros(nX), R)
        Y[t] = evaluate_residuals(m, np.zeros(m.nY), x, jacobian=False).prediction[0] + rng.multivariate_normal(np.zeros(m.nR), V)
    Y[rng.random(Y.shape) < missing] = np.nan  # single rows and whole sensors
    return m, Y, Priors(x0, S0, R, V)


def kalman_rts(m, Y, pr):
    """Textbook KF + RTS on y = H x + c (H, c read off the model; r = y - (H x + c))."""
    nX = m.nX
    c = evaluate_residuals(m, np.zeros(m.nY), np.zeros(nX), jacobian=False).prediction[0]
    H = -evaluate_residuals(m, np.zeros(m.nY), np.zeros(nX)).jacobian[0]
    T = Y.shape[0]
    # observed rows by the missing-data rule (a NaN first component drops the whole sensor)
    observed = evaluate_residuals(m, Y, np.zeros(nX), jacobian=False).observed
    xf, Pf, xp, Pp = [], [], [], []
    x, P = pr.x0.copy(), pr.S0.copy()
    for t in range(T):
        x_pred, P_pred = x, P + pr.R
        obs = observed[t]
        Ho, Vo = H[obs], pr.V[np.ix_(obs, obs)]
        Sy = Ho @ P_pred @ Ho.T + Vo
        K = P_pred @ Ho.T @ np.linalg.inv(Sy)
        x = x_pred + K @ (Y[t, obs] - Ho @ x_pred - c[obs])
        P = (np.eye(nX) - K @ Ho) @ P_pred @ (np.eye(nX) - K @ Ho).T + K @ Vo @ K.T
        xp.append(x_pred); Pp.append(P_pred); xf.append(x); Pf.append(P)
    xs, Ps = [None] * T, [None] * T
    xs[-1], Ps[-1] = xf[-1], Pf[-1]
    for t in range(T - 2, -1, -1):
        G = Pf[t] @ np.linalg.pinv(Pp[t + 1])
        xs[t] = xf[t] + G @ (xs[t + 1] - xp[t + 1])
        Ps[t] = Pf[t] + G @ (Ps[t + 1] - Pp[t + 1]) @ G.T
    return np.array(xf), np.array(Pf), np.array(xs), np.array(Ps)


def rel(a, b):
    return float(np.abs(a - b).max() / max(1.0, np.abs(b).max()))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_batch_smoother_equals_kalman_rts(seed):
    m, Y, pr = problem(seed)
    xf, Pf, xs, Ps = kalman_rts(m, Y, pr)
    res = smooth(m, Y, pr, config=SmootherConfig(init="x0", rel_tol=0.0, max_iter=3))
    est = res.estimate
    assert rel(est.X, xs) <= 1e-9
    assert rel(est.Err, np.sqrt(np.einsum("tii->ti", Ps))) <= 1e-9
    assert rel(est.S_last, Ps[-1]) <= 1e-9
    c = m.constant_indices
    assert rel(res.W_covariance, Ps[-1][np.ix_(c, c)]) <= 1e-9


@pytest.mark.parametrize("lag", [0, 1, 4])
@pytest.mark.parametrize("seed", [0, 3])
def test_incremental_filtered_equals_kalman(seed, lag):
    m, Y, pr = problem(seed)
    xf, Pf, xs, Ps = kalman_rts(m, Y, pr)
    res = estimate_incremental(m, Y, pr, config=IncrementalConfig(lag=lag, rel_tol=0.0, max_iter=3))
    assert rel(res.filtered.X, xf) <= 1e-9
    assert rel(res.filtered.Err, np.sqrt(np.einsum("tii->ti", Pf))) <= 1e-9
    assert rel(res.filtered.S_last, Pf[-1]) <= 1e-9
    # and the final backward pass is the RTS smoother
    assert rel(res.smoothed.X, xs) <= 1e-9
    assert rel(res.smoothed.Err, np.sqrt(np.einsum("tii->ti", Ps))) <= 1e-9


def test_constants_fixed_mode1_matches_kalman_on_time_varying_part():
    """mode 1: constants fixed at x0; the KF on the time-varying entries with the constants as
    known inputs (block-diagonal prior so that 'fixed' is unambiguous)."""
    m, Y, pr = problem(5)
    tv = m.state_type == 1
    S0 = pr.S0.copy()
    S0[np.ix_(tv, ~tv)] = 0
    S0[np.ix_(~tv, tv)] = 0
    pr = Priors(pr.x0, S0, pr.R, pr.V)
    # KF with the constants' prior variance ~0 reproduces "fixed"
    tiny = S0.copy()
    tiny[np.ix_(~tv, ~tv)] = np.eye((~tv).sum()) * 1e-14
    xf, Pf, xs, Ps = kalman_rts(m, Y, Priors(pr.x0, tiny, pr.R, pr.V))
    res = smooth(m, Y, pr, mode=1, config=SmootherConfig(init="x0", rel_tol=0.0, max_iter=3))
    assert rel(res.estimate.X[:, tv], xs[:, tv]) <= 1e-6
    np.testing.assert_array_equal(res.estimate.X[:, ~tv], np.tile(pr.x0[~tv], (Y.shape[0], 1)))
    inc = estimate_incremental(m, Y, pr, mode=1, config=IncrementalConfig(lag=2))
    assert rel(inc.filtered.X[:, tv], xf[:, tv]) <= 1e-6
