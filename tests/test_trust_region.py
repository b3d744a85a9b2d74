"""Trust regions per frame (mocap_graph.graph.trust_region): the damped linear solve, the
frames' shares of the objective and of its linear model, and the damping's update."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

import mocap_graph as mg
from mocap_graph.graph import smoother as S
from mocap_graph.graph import trust_region as TR
from mocap_graph.graph.factors import W_KEY, GraphProblem


@pytest.fixture(scope="module")
def hand():
    setup, sim, pr = mg.simulate_five_finger_hand(30, seed=4, ratio=5.0)
    Y = sim.Y.copy()
    Y[7:11, 0:6] = np.nan  # missing samples: frames with fewer measurement rows
    p = GraphProblem.create(setup.model, [Y], pr)
    rng = np.random.default_rng(0)
    Xp = [sim.X_true[:, p.p_idx] + 0.02 * rng.standard_normal((Y.shape[0], p.nPa))]
    w = sim.X_true[0, p.w_idx] + 0.3 * rng.standard_normal(p.nWa)
    return p, Xp, w


def _dense(p: GraphProblem, Xp, w):
    """The whole linear system as dense (J, e) in the order (frames..., constants)."""
    g = p.linearize(Xp, w)
    keys = [int(k) for k in p.frame_keys(0)] + [W_KEY]
    o = gtsam.Ordering()
    for k in keys:
        o.push_back(k)
    A, b = g.jacobian(o)
    return np.asarray(A), np.asarray(b)


def test_damped_solve_is_the_levenberg_marquardt_step(hand):
    # chunked elimination with a damping factor per damped frame = the dense normal equations
    # (JᵀJ + Λ) δ = Jᵀb with Λ_t = λ_t D_t, D_t the Marquardt diagonal of frame t's rows
    p, Xp, w = hand
    T, npa = Xp[0].shape
    lam = np.zeros(T)
    lam[[0, 3, 4, 7, 9, 10, 11, 14, 29]] = [1.0, 0.5, 4.0, 3.0, 2.0, 1e-3, 7.0, 0.7, 0.25]  # 7, 14: chunk ends
    dX, dw, chains, Rw = S.solve_linear(p, Xp, w, chunk=7, damping=[lam])  # five chunks
    J, b = _dense(p, Xp, w)
    lin = p.evaluate(0, Xp[0], w)
    links = (np.arange(T) > 0).astype(float) + (np.arange(T) < T - 1)
    Lq = p.LQ_inv
    D = np.einsum("tri,tri->ti", lin.A_meas, lin.A_meas) + links[:, None] * np.sum(Lq**2, axis=0)
    Lam = np.concatenate([lam[:, None] * D, np.zeros((1, p.nWa))], axis=None)
    H = J.T @ J + np.diag(Lam)
    delta = np.linalg.solve(H, J.T @ b)
    assert np.allclose(np.concatenate([dX[0].ravel(), dw]), delta, rtol=1e-7, atol=1e-9 * np.abs(delta).max())
    # undamped it is the Gauss-Newton step
    dX0, dw0, _, _ = S.solve_linear(p, Xp, w, chunk=7)
    delta0 = np.linalg.solve(J.T @ J, J.T @ b)
    assert np.allclose(np.concatenate([dX0[0].ravel(), dw0]), delta0, rtol=1e-7, atol=1e-9 * np.abs(delta0).max())
    assert not np.allclose(delta, delta0, rtol=1e-3)


@pytest.mark.parametrize("chunk", [1000, 7])
def test_frame_shares_add_up_to_the_objective_and_its_model(hand, chunk):
    # Σ_t (c_t(x) - c_t(x ⊕ δ)) plus the constants' prior = F(x) - F(x ⊕ δ), and Σ_t of the
    # predicted decreases plus the prior's = the model decrease of the Gauss-Newton step
    p, Xp, w = hand
    dX, dw, chains, Rw = S.solve_linear(p, Xp, w)
    ((act, pred),) = TR.frame_gains(p, Xp, w, dX, dw, chunk=chunk)
    Xn, wn = p.retract(Xp, w, dX, dw, 1.0)
    e_w0, _ = p.prior_terms(np.zeros(p.nPa), w)
    e_w1, _ = p.prior_terms(np.zeros(p.nPa), wn)
    Jw, _, _ = p.prior_jacobians(Xp[0][0], w)
    e_wl = e_w0 + Jw @ dw
    F0, F1 = p.objective(Xp, w), p.objective(Xn, wn)
    assert np.isclose(act.sum() + 0.5 * (e_w0 @ e_w0 - e_w1 @ e_w1), F0 - F1, rtol=1e-9, atol=1e-9 * F0)
    assert np.isclose(pred.sum() + 0.5 * (e_w0 @ e_w0 - e_wl @ e_wl), S.model_decrease(chains, Rw, dw), rtol=1e-8)


def test_damping_grows_where_the_model_fails_and_shrinks_where_it_holds():
    lam = [np.array([0.0, 0.0, 1.0, 8.0, 1e-6, 0.0])]
    act = np.array([1.0, -2.0, 0.9, 0.1, 1.0, np.nan])
    pred = np.array([1.0, 1.0, 1.0, 1.0, 1.0, 1.0])
    a = [lam[0].copy()]
    TR.update_damping(a, [(act, pred)], full_step_lowers=False, scale=1.0)
    # frame 1 mispredicted: damped from the start value; frame 3 grows x4; frame 5 (not finite) damped;
    # frames 0, 2 good: unchanged at 0, halved; frame 4 halved below the floor: dropped
    assert a[0].tolist() == [0.0, TR.LAMBDA_START, 0.5, 32.0, 0.0, TR.LAMBDA_START]
    b = [lam[0].copy()]
    TR.update_damping(b, [(act, pred)], full_step_lowers=True, scale=1.0)
    # the full step lowered F: frames whose share the model predicted well enough (ρ ≥ ¼) halve,
    # very well (ρ ≥ ¾) quarter, the others keep their damping (none is added)
    assert b[0].tolist() == [0.0, 0.0, 0.25, 8.0, 0.0, 0.0]
    d = [np.array([4.0, 4.0, 4.0])]
    TR.update_damping(d, [(np.array([0.5, 0.8, 0.2]), np.ones(3))], full_step_lowers=True, scale=1.0)
    assert d[0].tolist() == [2.0, 1.0, 4.0]
    # more than half of the frames mispredicting together is a shared failure: none is damped for it
    e = [np.array([0.0, 0.0, 0.0, 2.0])]
    TR.update_damping(e, [(np.array([-1.0, 0.1, 0.2, 1.0]), np.ones(4))], full_step_lowers=False, scale=1.0)
    assert e[0].tolist() == [0.0, 0.0, 0.0, 1.0]
    f = [np.array([0.0, 0.0, 0.0, 2.0])]
    TR.update_damping(f, [(np.array([-1.0, 0.1, 1.0, 1.0]), np.ones(4))], full_step_lowers=False, scale=1.0)
    assert f[0].tolist() == [TR.LAMBDA_START, TR.LAMBDA_START, 0.0, 1.0]
    # a predicted decrease at rounding level says nothing about the model: not damped
    c = [np.zeros(2)]
    TR.update_damping(c, [(np.array([-1e-9, 0.0]), np.array([1e-14, -1.0]))], False, scale=10.0)
    assert c[0].tolist() == [0.0, 0.0]


def test_gains_from_the_solves_jacobians_are_the_gains_evaluated_again(hand):
    # frame_gains(blocks=...) reuses the linearisation solve_linear(keep=...) made at the same
    # point: the same actual and predicted shares, bit for bit, across chunk and piece ends
    p, Xp, w = hand
    lam = np.zeros(Xp[0].shape[0])
    lam[[3, 7, 20]] = [1.0, 0.5, 2.0]
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(S, "PIECE", 4)
        kept: list = []
        dX, dw, _, _ = S.solve_linear(p, Xp, w, chunk=9, damping=[lam], keep=kept)
    assert len(kept) == 1 and len(kept[0]) > 4
    again = TR.frame_gains(p, Xp, w, dX, dw)
    reused = TR.frame_gains(p, Xp, w, dX, dw, blocks=kept)
    for (a1, p1), (a2, p2) in zip(again, reused):
        assert np.array_equal(a1, a2) and np.array_equal(p1, p2)
    assert np.abs(again[0][1]).max() > 0
    # a trial too large to keep: None, and the gains evaluate the Jacobians again
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(S, "KEEP_BYTES", 10)
        kept = []
        S.solve_linear(p, Xp, w, keep=kept)
    assert kept == [None]
    for (a1, p1), (a2, p2) in zip(again, TR.frame_gains(p, Xp, w, dX, dw, blocks=kept)):
        assert np.array_equal(a1, a2) and np.array_equal(p1, p2)
