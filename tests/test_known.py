"""Known parameters (``KinematicModel.with_known``): a known entry never moves in any estimator,
its standard error is exactly zero, the other entries are estimated as if it were exact (the
prior conditioned on it), and the observability tests and the identifiability reports leave it
out."""

from __future__ import annotations

import numpy as np
import pytest

import mocap_graph as mg
from mocap_graph.errors import ModelError
from mocap_graph.graph import IncrementalConfig, SmootherConfig, estimate_incremental, smooth
from mocap_graph.model import KinematicModel
from mocap_graph.observability import observability, recording_identifiability
from mocap_graph.priors import Priors, compressed_priors
from mocap_graph.simulate import simulate, three_link_arm

KNOWN_CONST = "elbow.length.x"  # the upper-arm length (true value 20)
KNOWN_TV = "forearm.angle"  # the elbow hinge: locked when known
PARTNER = "hand_marker.length.x"  # coupled to the known constant in the prior below


def _filters(m, Y, pr, mode=3):
    cfg = mg.FilterConfig(warn=False)
    return {"gauss-newton": mg.gauss_newton_filter(m, Y, pr, mode=mode, config=cfg),
            "ekf": mg.extended_kalman_filter(m, Y, pr, mode=mode, config=cfg)}


def _graph(m, Y, pr, mode=3):
    s = smooth(m, Y, pr, mode=mode, config=SmootherConfig(warn=False))
    inc = estimate_incremental(m, Y, pr, mode=mode)
    inc2 = estimate_incremental(m, Y, pr, mode=mode, config=IncrementalConfig(lag=3))
    return s, {"smoother": s.estimates[0], "incremental filtered": inc.filtered,
               "incremental smoothed": inc.smoothed, "incremental lag 3 smoothed": inc2.smoothed}


def _hostile_priors(m, pr, known):
    """The arm's priors with the known entries' prior variance nonzero, coupled to PARTNER in S0,
    and a nonzero Brownian variance R on them (a user may set any of these)."""
    S0, R = pr.S0.copy(), pr.R.copy()
    j = m.state_index(PARTNER)
    for k in known:
        S0[k, k] += 4.0
        S0[k, j] = S0[j, k] = 0.5 * np.sqrt(S0[k, k] * S0[j, j])
        R[k, k] = 0.5
    assert np.linalg.eigvalsh(S0).min() > 0
    return Priors(pr.x0, S0, R, pr.V)


@pytest.fixture(scope="module")
def arm_known():
    """The 3-link arm with the upper-arm length known at a wrong value (true 20, known 21), the
    elbow hinge locked at 0.4 rad (true motion locked too), 150 frames."""
    arm = three_link_arm()
    m0 = arm.model
    k_tv = m0.state_index(KNOWN_TV)
    x_base = arm.x_true_base.copy()
    x_base[k_tv] = 0.4
    pr0 = arm.priors()
    std = np.sqrt(np.diag(pr0.S0)) * 0.3
    std[k_tv] = 0.0
    sim = simulate(m0, 150, x_base=x_base, motion_std=std, dt=arm.dt, position_noise=arm.datV,
                   angle_noise=arm.datV / arm.ratio, seed=5)
    rng = np.random.default_rng(6)
    x0 = np.zeros(m0.nX)
    c = m0.constant_indices
    x0[c] = x_base[c] + np.sqrt(np.diag(pr0.S0))[c] * 0.3 * rng.standard_normal(c.size)
    x0[m0.state_index(KNOWN_CONST)] = 21.0
    x0[k_tv] = 0.4
    m = m0.with_known([KNOWN_CONST, KNOWN_TV])
    known = np.flatnonzero(m.known)
    pr = _hostile_priors(m, arm.priors(x0=x0), known)
    return m0, m, sim, pr, known


def _conditioned_reference_priors(m, pr, known, eps):
    """Independent construction of the prior given the known entries (Gaussian conditioning
    written out), the known entries then given a tiny variance ``eps`` (prior, and Brownian for
    the time-varying ones) and no correlation."""
    u = np.setdiff1d(np.arange(m.nX), known)

    def cond(C):
        out = C.copy()
        Cuk = C[np.ix_(u, known)]
        Ckk = C[np.ix_(known, known)]
        safe = np.where(np.diag(Ckk) > 0, 1.0, 0.0)
        inv = np.zeros_like(Ckk)
        nz = np.flatnonzero(safe)
        if nz.size:
            inv[np.ix_(nz, nz)] = np.linalg.inv(Ckk[np.ix_(nz, nz)])
        out[np.ix_(u, u)] = C[np.ix_(u, u)] - Cuk @ inv @ Cuk.T
        out[known, :] = 0.0
        out[:, known] = 0.0
        return out

    S0, R = cond(pr.S0), cond(pr.R)
    S0[known, known] = eps
    tv = known[m.state_type[known] == 1]
    R[tv, tv] = eps  # the smoother needs a Brownian variance on time-varying entries
    return Priors(pr.x0, S0, R, pr.V)


# --------------------------------------------------------------------------- the model API
def test_with_known_by_name_segment_index_and_clear():
    m = three_link_arm().model
    assert m.known.shape == (m.nX,) and not m.known.any() and m.n_known == 0
    a = m.with_known(["elbow.length.x", "upper_imu", 2])
    expect = {"elbow.length.x", "upper_imu.rotvec.x", "upper_imu.rotvec.y", "upper_imu.rotvec.z",
              m.state_names[2]}
    assert set(a.known_names) == expect and a.n_known == 5
    assert not a.known.flags.writeable
    assert "5 known" in repr(a)
    rows = {ln.split()[1]: ln for ln in a.describe().splitlines()[1:]}
    assert rows["elbow"].endswith("known") and rows["upper_imu"].endswith("known")
    assert "known" not in rows["forearm"]
    # the layout is the same model
    assert a.state_names == m.state_names
    np.testing.assert_array_equal(a.to_segment_matrix(), m.to_segment_matrix())
    # with_known replaces, unknown() / with_known([]) clear; the original is unchanged
    assert a.with_known("forearm.angle").known_names == ("forearm.angle",)
    assert a.unknown().n_known == 0 and a.with_known([]).n_known == 0 and m.n_known == 0
    # active_mask leaves known entries out in every mode
    for mode in (1, 2, 3):
        np.testing.assert_array_equal(a.active_mask(mode), m.active_mask(mode) & ~a.known)
    assert set(a.free_constant_indices) == set(m.constant_indices) - set(np.flatnonzero(a.known))
    assert set(a.free_time_varying_indices) == set(m.time_varying_indices) - set(np.flatnonzero(a.known))


def test_with_known_errors_name_the_item():
    m = three_link_arm().model
    with pytest.raises(ModelError, match="'nope'"):
        m.with_known(["nope"])
    with pytest.raises(ModelError, match=f"index {m.nX} is out of range"):
        m.with_known([m.nX])
    with pytest.raises(ModelError, match="root"):
        m.with_known(["world"])
    with pytest.raises(ModelError, match="True"):
        m.with_known([True])


def test_segment_matrix_models_have_no_known_entries():
    m = KinematicModel.from_segment_matrix([[0, 0, 0, 0, 0], [1, 3, 0, 3, 1], [2, 1, 2, 1, 1]])
    assert not m.known.any()


def test_condition_on_known_is_the_gaussian_conditional():
    m = three_link_arm().model.with_known(["elbow.length.x", "hand_imu"])
    rng = np.random.default_rng(0)
    A = rng.standard_normal((m.nX, m.nX))
    C = A @ A.T + np.eye(m.nX)
    out = m.condition_on_known(C)
    k, u = np.flatnonzero(m.known), np.flatnonzero(~m.known)
    assert np.all(out[k, :] == 0) and np.all(out[:, k] == 0)
    # the conditional covariance is the inverse of the information's U block
    np.testing.assert_allclose(out[np.ix_(u, u)], np.linalg.inv(np.linalg.inv(C)[np.ix_(u, u)]),
                               rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(m.unknown().condition_on_known(C), C)


# --------------------------------------------------------------------------- every estimator
def _assert_fixed(name, est, m, pr, known):
    np.testing.assert_array_equal(est.X[:, known], np.broadcast_to(pr.x0[known], (est.n_frames, known.size)),
                                  err_msg=f"{name}: a known entry moved")
    assert np.all(est.Err[:, known] == 0.0), f"{name}: standard error of a known entry is not 0"
    assert np.all(est.S_last[known, :] == 0.0) and np.all(est.S_last[:, known] == 0.0), name
    for n in m.known_names:
        if n in est.constants:
            assert est.constants[n] == (float(pr.x0[m.state_index(n)]), 0.0)
    # the other entries are estimated: they move and have positive standard errors
    free = np.flatnonzero(~m.known)
    assert np.all(est.Err[-1, free] > 0), name


def test_known_entries_fixed_with_zero_stderr_in_the_filters(arm_known):
    m0, m, sim, pr, known = arm_known
    for mode in (1, 2, 3):
        for name, est in _filters(m, sim.Y, pr, mode).items():
            if mode == 3:
                _assert_fixed(name, est, m, pr, known)
            else:
                np.testing.assert_array_equal(est.X[:, known], np.broadcast_to(pr.x0[known], (est.n_frames, 2)))
                assert np.all(est.Err[:, known] == 0.0), (name, mode)
                # an inactive (by mode) unknown entry still grows by its R from its prior
                # variance given the known entries (PARTNER's: 9 (1 - 2 x 0.5²) = 4.5)
                other = np.flatnonzero(~m.active_mask(mode) & ~m.known)
                T = est.n_frames
                cond = _conditioned_reference_priors(m, pr, known, 0.0)
                np.testing.assert_allclose(est.Err[-1, other] ** 2,
                                           np.diag(cond.S0)[other] + T * np.diag(cond.R)[other], rtol=1e-12)


def test_known_filters_equal_the_conditioned_prior_with_a_tiny_variance(arm_known):
    """The unknown model with the prior conditioned by hand and a tiny variance (1e-10) on the
    known entries gives the same estimates of the other entries: known means exact."""
    m0, m, sim, pr, known = arm_known
    ref_pr = _conditioned_reference_priors(m, pr, known, 1e-10)
    free = np.flatnonzero(~m.known)
    got, ref = _filters(m, sim.Y, pr), _filters(m0, sim.Y, ref_pr)
    for name in got:
        g, r = got[name], ref[name]
        # (the reference itself barely moves its known entries: a variance of 1e-10 per frame)
        np.testing.assert_allclose(r.X[:, known], g.X[:, known], atol=1e-4)
        np.testing.assert_allclose(g.X[:, free], r.X[:, free], atol=1e-5 * np.abs(r.X).max())
        np.testing.assert_allclose(g.Err[:, free], r.Err[:, free], rtol=1e-4, atol=1e-8)


def test_known_entries_fixed_with_zero_stderr_in_the_graph_estimators(arm_known):
    m0, m, sim, pr, known = arm_known
    s, ests = _graph(m, sim.Y, pr)
    for name, est in ests.items():
        _assert_fixed(name, est, m, pr, known)
    k = m.state_index(KNOWN_CONST)
    ci = list(m.constant_indices)
    assert s.W[ci.index(k)] == 21.0
    assert np.all(s.W_covariance[ci.index(k), :] == 0) and np.all(s.W_covariance[:, ci.index(k)] == 0)
    assert s.calibration()[KNOWN_CONST] == (21.0, 0.0)
    assert s.converged


def test_known_graph_estimators_equal_the_conditioned_prior(arm_known):
    m0, m, sim, pr, known = arm_known
    ref_pr = _conditioned_reference_priors(m, pr, known, 1e-10)
    free = np.flatnonzero(~m.known)
    s, _ = _graph(m, sim.Y, pr)
    r, _ = _graph(m0, sim.Y, ref_pr)
    g, e = s.estimates[0], r.estimates[0]
    np.testing.assert_allclose(g.X[:, free], e.X[:, free], atol=1e-4 * np.abs(e.X).max())
    np.testing.assert_allclose(g.Err[:, free], e.Err[:, free], rtol=1e-3, atol=1e-8)


def test_known_constant_mode_1_and_2_in_the_smoother(arm_known):
    m0, m, sim, pr, known = arm_known
    pr2 = Priors(pr.x0, pr.S0, np.where(np.eye(m.nX, dtype=bool) & (m.state_type == 2), 0.0, pr.R), pr.V)
    for mode in (1, 2):
        s = smooth(m, sim.Y, pr2, mode=mode, config=SmootherConfig(warn=False))
        est = s.estimates[0]
        np.testing.assert_array_equal(est.X[:, known], np.broadcast_to(pr.x0[known], (est.n_frames, 2)))
        assert np.all(est.Err[:, known] == 0.0)


# --------------------------------------------------------------------------- observability
@pytest.fixture(scope="module")
def hand(load_ref):
    return KinematicModel.from_segment_matrix(load_ref("ref_hand")["segment"])


def test_observability_leaves_known_constants_out(hand):
    """The hand's full-SysID null space is the two distal single markers' offsets (seg17 on the
    hinge seg9, seg22 on seg16) turned about their hinges: knowing seg17's offset removes that
    direction and names it nowhere."""
    rng = np.random.default_rng(7)
    parms = rng.normal(0, 20, hand.nW)
    base = observability(hand, parms=parms, seed=11)
    assert base.full.dimension == 2 and base.one_sample.dimension == 5
    k = hand.with_known(["seg17"])
    rep = observability(k, parms=parms, seed=11)
    names = set(k.known_names)
    assert names == {"seg17.offset.x", "seg17.offset.y", "seg17.offset.z"}
    for t in rep.tests:
        assert not names & set(t.parameter_names)
        for d in t.directions:
            assert not names & set(d.names) and not names & set(d.compensation_names)
    assert rep.full.dimension == 1 and rep.full.null_space.shape == (hand.nW - 3, 1)
    (d,) = rep.full.directions
    assert set(d.names) == {"seg22.offset.y", "seg22.offset.z"}
    # test 2 (one sample) loses the directions that moved only seg17's offset
    assert rep.one_sample.dimension < base.one_sample.dimension


def test_observability_with_a_locked_hinge(hand):
    """Locking the hinge seg9 (a known time-varying entry) removes it from test 1 and leaves
    nothing to absorb seg17's turned offset: that null direction disappears."""
    rng = np.random.default_rng(7)
    parms = rng.normal(0, 20, hand.nW)
    k = hand.with_known(["seg9.angle"])
    rep = observability(k, parms=parms, seed=11)
    assert "seg9.angle" not in rep.estimation.parameter_names
    assert len(rep.estimation.parameter_names) == hand.nP - 1
    assert rep.full.dimension == 1
    (d,) = rep.full.directions
    assert set(d.names) == {"seg22.offset.y", "seg22.offset.z"}
    assert d.compensation_names == ("seg16.angle",)


@pytest.fixture(scope="module")
def hand_recording(hand):
    from mocap_graph.data import load_mat

    Y = load_mat("seed/hand_data.mat")["data"].T
    pr = compressed_priors(hand, 1 / 66, [10, 50], [0, 50], 1, 1)
    return Y, pr


def test_recording_identifiability_leaves_known_constants_out(hand, hand_recording):
    Y, pr = hand_recording
    k = hand.with_known(["seg17"])
    rep = recording_identifiability(k, Y, pr, method="independent-frames")
    free = tuple(hand.state_names[i] for i in k.free_constant_indices)
    assert rep.names == free and len(free) == 44
    assert not any(n in str(rep) for n in k.known_names)
    # one data-null direction left (seg22's), instead of two without the known marker
    assert np.count_nonzero(rep.spectrum < 1e-8 * rep.spectrum.max()) == 1
    base = recording_identifiability(hand, Y, pr, method="independent-frames")
    assert np.count_nonzero(base.spectrum < 1e-8 * base.spectrum.max()) == 2


def test_recording_identifiability_smoother_with_known(hand, hand_recording):
    Y, pr = hand_recording
    k = hand.with_known(["seg17"])
    Ys = Y[:300]
    res = smooth(k, Ys, pr, config=SmootherConfig(warn=False))
    ci = list(hand.constant_indices)
    kn = [ci.index(i) for i in np.flatnonzero(k.known)]
    assert np.all(res.W_covariance[kn, :] == 0) and np.all(res.W_covariance[:, kn] == 0)
    rep = recording_identifiability(k, Ys, pr, method="smoother", smoothed=res)
    keep = [j for j in range(hand.nW) if j not in kn]
    assert len(rep.names) == 44
    np.testing.assert_allclose(rep.posterior_std, np.sqrt(np.diag(res.W_covariance))[keep], rtol=1e-9)


def test_known_entries_in_the_filters_full_matrix_path(arm_known):
    """Mode 1 with a prior coupling an estimated entry to a constant that mode 1 leaves out:
    the filters then run the original's full-matrix algebra (inactive columns zeroed); the known
    entries stay out of it, fixed with zero standard error, and the rest equals the
    conditioned-prior reference."""
    m0, m, sim, pr, known = arm_known
    S0 = pr.S0.copy()
    a, c = m.state_index("upper_arm.angle"), m.state_index("upper_marker.length.x")
    S0[a, c] = S0[c, a] = 0.3 * np.sqrt(S0[a, a] * S0[c, c])
    pr1 = Priors(pr.x0, S0, pr.R, pr.V)
    ref_pr = _conditioned_reference_priors(m, pr1, known, 1e-10)
    free = np.flatnonzero(~m.known)
    got, ref = _filters(m, sim.Y, pr1, mode=1), _filters(m0, sim.Y, ref_pr, mode=1)
    for name in got:
        g, r = got[name], ref[name]
        np.testing.assert_array_equal(g.X[:, known], np.broadcast_to(pr.x0[known], (g.n_frames, 2)))
        assert np.all(g.Err[:, known] == 0.0) and np.all(g.S_last[known] == 0.0)
        # the coupled constant moves through the cross-covariance, as in the original
        assert np.ptp(g.X[:, c]) > 0
        np.testing.assert_allclose(g.X[:, free], r.X[:, free], atol=1e-5 * np.abs(r.X).max())
        np.testing.assert_allclose(g.Err[:, free], r.Err[:, free], rtol=1e-4, atol=1e-8)


def test_design_ranking_leaves_known_constants_out(hand, hand_recording):
    """rank_candidates on a model with seg17's offset known ranks by the other constants only,
    and equals the ranking of the unknown model whose seg17 offset has a tiny prior (1e-10 mm²)."""
    from mocap_graph.observability import Goniometer, filter_linearisation, rank_candidates

    Y, pr = hand_recording
    k = hand.with_known(["seg17"])
    X, obs = filter_linearisation(hand, Y[:300], pr)
    cands = [Goniometer("seg9", noise_std=0.01), Goniometer("seg16", noise_std=0.01)]
    r = rank_candidates(k, cands, pr, X, observed=obs)
    assert r.names == tuple(hand.state_names[i] for i in k.free_constant_indices)
    assert all(s.posterior_std.shape == (hand.nW - 3,) for s in r.scores)
    S0 = pr.S0.copy()
    idx = np.flatnonzero(k.known)
    S0[idx, idx] = 1e-10
    ref = rank_candidates(hand, cands, Priors(pr.x0, S0, pr.R, pr.V), X, observed=obs)
    keep = [ref.names.index(n) for n in r.names]
    np.testing.assert_allclose(r.base_posterior_std, ref.base_posterior_std[keep], rtol=1e-6)
    for a, b in zip(r.scores, ref.scores):
        assert a.label == b.label
        np.testing.assert_allclose(a.posterior_std, b.posterior_std[keep], rtol=1e-6)
