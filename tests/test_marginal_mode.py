"""SmootherConfig(constants="marginal"): the constants at the mode of their Laplace marginal
(mocap_graph/graph/marginal_mode.py). The trace formula of the log-determinant's gradient is
checked against differences of the log-determinant itself; the bias it removes and the coverage
it restores against seeded simulations of the 3-link arm."""

from __future__ import annotations

import dataclasses
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

import mocap_graph as mg
from mocap_graph.errors import MocapGraphWarning, OptionError
from mocap_graph.graph import marginal_mode as mm
from mocap_graph.graph.smoother import SmootherConfig, solve_linear
from mocap_graph.model import KinematicModel, Segment
from mocap_graph.noise import add_sensor_noise, simulate_noise_model
from mocap_graph.priors import Priors
from mocap_graph.validation import state_errors

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "bench"))

PLAIN = SmootherConfig(outliers=None, warn=False)
MARGINAL = dataclasses.replace(PLAIN, constants="marginal")


def arm_family(seed: int, frames: int = 300):
    """The 3-link arm family of bench/bench_noise.py's study (markers 2 and 0.5, orientation
    sensors 0.01 and 0.02 rad, drift 0.3 (base), 0.02 (shoulder), 0.1 and 0.01 rad (hinges) per
    frame, the constants' prior mean 0.3 prior std from the truth), with the true noise in the
    priors: (model, simulation, sensor std, priors)."""
    import bench_noise

    m, sim, drift, ss, pr = bench_noise.synthetic("arm", frames, seed)
    V = np.zeros_like(pr.V)
    for i, s in enumerate(ss):
        r = m.sensor_r_rows(i)
        V[r, r] = np.eye(r.stop - r.start) * s**2
    return m, sim, ss, dataclasses.replace(pr, V=V, R=np.diag(drift**2))


def _log_det_frames(problem, Xp, w) -> float:
    """log det H_XX at (Xp, w): the frame chain's triangular factors, constants held fixed."""
    _, _, chains, _ = solve_linear(problem, Xp, w)
    return sum(2.0 * float(np.sum(np.log(np.abs(np.einsum("tii->ti", ch.R))))) for ch in chains)


def test_log_det_gradient_matches_differences_of_the_log_determinant():
    """c_k = Σ_t tr(Σ_t|W A_tᵀ ∂A_t/∂w_k) against ½ (log det H_XX(w + h e_k) - log det H_XX(w - h e_k)) / 2h
    at fixed frames, on the arm (slides and rotation constants on the manifold; a rotation joint
    among the frames' coordinates), by both routes of the mixed second derivative."""
    m, sim, _, pr = arm_family(3, frames=80)
    res = mg.smooth(m, sim.Y, pr, config=dataclasses.replace(PLAIN, marginals=False))
    prob = res.problem
    Xp = [res.estimate.X[:, prob.p_idx]]
    w = res.estimate.X[0, prob.w_idx]
    _, _, chains, _ = solve_linear(prob, Xp, w)
    routes = {r: mm.log_det_gradient(prob, Xp, w, chains, route=r) for r in ("w", "x")}
    ref = np.zeros(prob.nWa)
    for k in range(prob.nWa):
        h = 1e-4 * max(1.0, abs(w[k]))
        e = np.zeros(prob.nWa)
        e[k] = h
        ref[k] = 0.25 * (_log_det_frames(prob, Xp, prob.retract_w(w, e)) - _log_det_frames(prob, Xp, prob.retract_w(w, -e))) / h
    assert np.max(np.abs(ref)) > 1e-2  # the arm's log-determinant does depend on its constants
    for route, c in routes.items():  # differences over the constants, or over the frames' coordinates
        np.testing.assert_allclose(c, ref, rtol=1e-4, atol=1e-6 * np.max(np.abs(ref)), err_msg=route)


def test_linear_model_marginal_mode_is_the_map():
    """Jacobians that do not depend on the constants: c = 0, and the answer is the MAP."""
    m = KinematicModel.from_segments([
        Segment("world", None),
        Segment("body", "world", "translation", category="time-varying"),
        Segment("m1", "body", "slide", "x", "constant", "position"),
        Segment("m2", "body", "translation", category="constant", sensor="position"),
    ])
    tv = m.state_type == 1
    sim = simulate_noise_model(m, 60, x_first=np.arange(m.nX, dtype=float), drift_std=np.where(tv, 1.0, 0.0),
                               sensor_std=np.array([0.5, 1.0]), seed=1)
    pr = Priors(np.zeros(m.nX), np.diag(np.where(tv, 100.0, 9.0)), np.diag(np.where(tv, 1.0, 0.0)), np.eye(m.nR))
    a = mg.smooth(m, sim.Y, pr, config=PLAIN)
    b = mg.smooth(m, sim.Y, pr, config=MARGINAL)
    assert b.info["constants"]["method"] == "marginal" and b.info["constants"]["converged"]
    np.testing.assert_allclose(b.estimate.X, a.estimate.X, atol=1e-7)
    assert a.info["constants"] == {"method": "map"}


def test_marginal_mode_removes_the_maps_bias_on_one_arm_trajectory():
    """One 300-frame arm motion, 12 noise draws: the joint MAP's upper-sensor mounting about z is
    off by more than 1.5 of its standard errors on average (measured over 20 draws: -2.3; the
    bias grows with the noise squared), the marginal mode's by less than 1 (measured +0.11)."""
    m, sim, ss, pr = arm_family(7)
    k = m.state_index("upper_imu.rotvec.z")
    rng = np.random.default_rng(1007)
    z_map, z_marg = [], []
    for _ in range(12):
        Y = add_sensor_noise(m, sim.Y_clean, ss, rng)
        for cfg, out in ((PLAIN, z_map), (MARGINAL, z_marg)):
            e = mg.smooth(m, Y, pr, config=cfg).estimate
            out.append(state_errors(e.X[:1], sim.X_true[:1], model=m)[0, k] / e.Err[0, k])
    assert abs(np.mean(z_map)) > 1.5, z_map
    assert abs(np.mean(z_marg)) < 1.0, z_marg


def test_marginal_mode_restores_the_coverage_of_the_time_varying_entries():
    """20 seeded 300-frame arm trials at the true noise: the 95% intervals of the time-varying
    entries cover the truth 0.873 of the time at the MAP and 0.931 at the marginal mode
    (measured); here at least 0.03 more and at least 0.92."""
    cover = {"map": [], "marginal": []}
    for seed in range(20):
        m, sim, _, pr = arm_family(seed)
        for name, cfg in (("map", PLAIN), ("marginal", MARGINAL)):
            res = mg.smooth(m, sim.Y, pr, config=cfg)
            p = res.problem.p_idx
            z = state_errors(res.estimate, sim.X_true)[:, p] / res.estimate.Err[:, p]
            cover[name].append(float(np.mean(np.abs(z) < 1.959964)))
    a, b = np.mean(cover["map"]), np.mean(cover["marginal"])
    assert b >= a + 0.03 and b >= 0.92, (a, b)


def test_constants_option_is_checked_and_a_failed_mode_keeps_the_map(monkeypatch):
    with pytest.raises(OptionError, match="constants"):
        SmootherConfig(constants="mean")
    m, sim, _, pr = arm_family(0, frames=60)
    ref = mg.smooth(m, sim.Y, pr, config=PLAIN)

    def stuck(problem, Xp, w, **kw):
        return mm.MarginalMode([x + 1.0 for x in Xp], w + 1.0, 20, False, np.zeros(problem.nWa), [5.0] * 20)

    monkeypatch.setattr(mm, "marginal_mode", stuck)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = mg.smooth(m, sim.Y, pr, config=dataclasses.replace(MARGINAL, warn=True))
    assert any("marginal mode did not converge" in str(w.message) and issubclass(w.category, MocapGraphWarning)
               for w in caught)
    assert res.info["constants"]["method"] == "map"
    np.testing.assert_allclose(res.estimate.X, ref.estimate.X, atol=1e-9)


def test_estimate_noise_applies_the_marginal_mode_to_its_final_result_only():
    from mocap_graph.noise import estimate_noise

    m, sim, _, pr = arm_family(1, frames=150)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MocapGraphWarning)
        est = estimate_noise(m, sim.Y, pr, config=MARGINAL, uncertainty="none", max_iterations=3)
        ref = estimate_noise(m, sim.Y, pr, config=PLAIN, uncertainty="none", max_iterations=3)
    assert est.result.info["constants"]["method"] == "marginal"
    assert ref.result.info["constants"]["method"] == "map"
    np.testing.assert_allclose(est.log_likelihood, ref.log_likelihood, rtol=1e-10)  # the same E-steps
