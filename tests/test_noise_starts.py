"""EM from several starts (``estimate_noise(starts=...)``, mocap_graph/noise.py, 'Several maxima').

On seed 4 of the 3-link arm family (300 frames, drift drawn from the model's own random walk),
EM from the arm's compressed priors alone climbs to a maximum of log p(Y) where the upper-arm
hinge's drift and the elbow's are swapped (the elbow about 10x its true rate) and the constants
sit in another basin; its 95% intervals cover under half of the truth. The default starts find
a maximum about 100 nats higher, with every drift rate near the truth.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_noise import _quiet, arm_family, linear_trial

from mocap_graph.noise import DEFAULT_STARTS, _spread_starts, _Theta, estimate_noise
from mocap_graph.validation import state_errors


def _coverage(est, X_true) -> float:
    e = est.result.estimate
    p = est.result.problem.p_idx
    z = state_errors(e, X_true)[:, p] / e.Err[:, p]
    return float(np.mean(np.abs(z) < 1.959964))


def test_several_starts_find_the_higher_maximum_of_the_likelihood():
    m, sim, drift, ss, pr = arm_family(4, 300)
    one = _quiet(estimate_noise, m, sim.Y, pr, uncertainty="none", tol=1e-4, starts=1)
    many = _quiet(estimate_noise, m, sim.Y, pr, uncertainty="none", tol=1e-4)
    log = many.info["starts"]
    assert len(log) == DEFAULT_STARTS
    assert all(isinstance(r["stalled"], bool) for r in log)
    assert all(r["converged"] for r in log if r["stalled"])  # a stall ends EM: reported as converged too
    # start 1 is the given noise: the single-start run, step for step
    assert log[0]["log_likelihood"] == pytest.approx(one.log_likelihood[-1], rel=1e-12)
    # the kept start is the highest maximum, and the estimate returned is its
    L = np.array([r["log_likelihood"] for r in log])
    assert [r["kept"] for r in log] == list(L == np.nanmax(L))
    assert many.log_likelihood[-1] == pytest.approx(np.nanmax(L), rel=1e-12)
    assert many.log_likelihood[-1] > one.log_likelihood[-1] + 50
    assert np.all(np.diff(many.log_likelihood) >= 0)
    text = many.summary()
    assert f"reached from {DEFAULT_STARTS} starts" in text and text.count("(kept)") == 1
    assert "starts" not in one.summary()
    p = many.result.problem.p_idx
    r_one = np.array([one.drift_std[m.state_names[i]] for i in p]) / drift[p]
    r_many = np.array([many.drift_std[m.state_names[i]] for i in p]) / drift[p]
    elbow = list(p).index(m.state_names.index("forearm.angle"))
    assert r_one[elbow] > 3.0, r_one  # the swapped maximum
    assert np.all(np.abs(r_many - 1) < 0.4), r_many
    assert _coverage(one, sim.X_true) < 0.5
    assert _coverage(many, sim.X_true) > 0.75


def test_spread_starts_scale_every_std_within_the_spread_and_repeat():
    th = _Theta(np.log([1.0, 4.0]), np.log([0.01, 0.25, 1.0]), np.zeros(3), np.ones(3))
    a, b = _spread_starts(th, 5, 1.0), _spread_starts(th, 5, 1.0)
    assert len(a) == 5
    for s, t in zip(a, b):
        np.testing.assert_array_equal(s.uV, t.uV)  # the same starts every run
        # log-variance moves by at most 2 ln 10 (a factor 10 in std), prior of frame 1 unchanged
        d = np.concatenate([s.uV - th.uV, s.uR - th.uR])
        assert np.all(np.abs(d) <= 2 * np.log(10.0) + 1e-12)
        np.testing.assert_array_equal(s.x0p, th.x0p)
    spread = np.concatenate([np.concatenate([s.uV - th.uV, s.uR - th.uR]) for s in a])
    assert spread.min() < -np.log(10.0) and spread.max() > np.log(10.0)  # both ways, not a cluster
    assert _spread_starts(th, 0, 1.0) == []


def test_the_last_start_is_every_std_looser_by_the_spread():
    """The loose corner (module docstring, 'Several maxima'): every std times 10^spread, the
    first frame's prior unchanged; with one further start it is the only one."""
    th = _Theta(np.log([1.0, 4.0]), np.log([0.01, 0.25, 1.0]), np.zeros(3), np.ones(3))
    for n, spread in ((1, 1.0), (3, 1.0), (4, 0.5)):
        last = _spread_starts(th, n, spread)[-1]
        np.testing.assert_allclose(np.exp(0.5 * last.uV), 10.0**spread * np.exp(0.5 * th.uV), rtol=1e-12)
        np.testing.assert_allclose(np.exp(0.5 * last.uR), 10.0**spread * np.exp(0.5 * th.uR), rtol=1e-12)
        np.testing.assert_array_equal(last.s0p, th.s0p)
    # the others are the Sobol points: not a scaled copy of the given noise
    others = _spread_starts(th, 3, 1.0)[:-1]
    assert all(np.ptp(np.concatenate([s.uV - th.uV, s.uR - th.uR])) > 0.1 for s in others)


def test_a_start_the_smoother_cannot_solve_is_dropped_not_raised():
    """Starts 8 decades off leave double precision (the smoother refuses them): they are
    recorded as failed, and the given start's estimate is returned."""
    m, Y, pr = linear_trial(2, T=40)
    one = estimate_noise(m, Y, pr, uncertainty="none", starts=1)
    wild = _quiet(estimate_noise, m, Y, pr, uncertainty="none", starts=3, start_spread=8.0)
    failed = [r for r in wild.info["starts"] if "failed" in r]
    assert failed, wild.info["starts"]
    assert all(not r["kept"] for r in failed)
    best = max(r["log_likelihood"] for r in wild.info["starts"] if "failed" not in r)
    assert wild.log_likelihood[-1] == pytest.approx(best, rel=1e-12)
    assert wild.log_likelihood[-1] >= one.log_likelihood[-1] - 1e-9
