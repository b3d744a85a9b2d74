"""The smoother's stopping rule and line search on the synthetic five-finger hand (issue 9,
"Converge").

What these tests hold (docs/method.md, 'Convergence'): the model decrease the stopping rule uses
is the Gauss-Newton model's (``-½ gᵀδ``, against the gradient of the whole linear system); a
reported convergence is real — when the smoother stops on ``rel_tol``, the full Gauss-Newton
step from its answer changes the objective by at most ``rel_tol`` of it (with frames damped:
no step along the undamped direction lowers it by more), and the answer is the optimum of a
long plain (monotone) run; the nonmonotone line search returns the lowest iterate; a
descent that has not converged says so (``stop_reason``, ``converged``, a warning); at ratio 1,
where plain Gauss-Newton needs 225 iterations on the 200-frame hand, the trust regions per frame
converge within 50 iterations per descent (half the default cap). They do not hold that every trial converges within the cap: on
seed 1 (ratio 50) the smoother stops on ``rel_tol`` at a flat
stretch 2.8e-3 above a long plain run's objective (measured; docs/method.md, 'Convergence'), so
the optimum test holds for seed 0 only.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import mocap_graph as mg
from mocap_graph.errors import MocapGraphWarning, OptionError
from mocap_graph.graph import smoother as S
from mocap_graph.graph.factors import W_KEY, GraphProblem

FRAMES = 200


@pytest.fixture(scope="module")
def hand50():
    setup, sim, pr = mg.simulate_five_finger_hand(FRAMES, seed=0, ratio=50.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MocapGraphWarning)
        res = mg.smooth(setup.model, sim.Y, pr, config=S.SmootherConfig(marginals=False))
    return setup, sim, pr, res


def _full_step_change(res: S.SmootherResult) -> tuple[float, float]:
    """(F(answer ⊕ full Gauss-Newton step) - F(answer), F(answer)), on the problem the answer
    solved."""
    p = res.problem
    Xp = [e.X[:, p.p_idx] for e in res.estimates]
    w = res.W[[list(res.model.constant_indices).index(j) for j in p.w_idx]]
    F0 = p.objective(Xp, w)
    dX, dw, _, _ = S.solve_linear(p, Xp, w)
    Xn, wn = p.retract(Xp, w, dX, dw, 1.0)
    return float(p.objective(Xn, wn) - F0), float(F0)


def test_reported_fields(hand50):
    _, _, _, res = hand50
    assert res.stop_reason in (S.STOP_REL_TOL, S.STOP_NO_DESCENT, S.STOP_MAX_ITER)
    assert res.iterations == len(res.history) >= 1
    assert np.isfinite(res.gradient_norm) and res.gradient_norm >= 0.0
    assert res.converged == (res.stop_reason != S.STOP_MAX_ITER)


def test_rel_tol_stop_means_the_full_step_is_irrelevant(hand50):
    # the old rule (decrease of one iteration below rel_tol) stopped this trial after a cut
    # step with the gradient norm at 85 and F 2.3e-4 above the optimum
    _, _, _, res = hand50
    assert res.stop_reason == S.STOP_REL_TOL
    assert res.iterations <= S.SmootherConfig().max_iter
    change, F0 = _full_step_change(res)
    assert np.isclose(F0, res.objective, rtol=1e-12)
    assert change <= S.SmootherConfig().rel_tol * F0


def test_same_optimum_as_a_long_plain_run(hand50):
    setup, sim, pr, res = hand50
    long = mg.smooth(setup.model, sim.Y, pr,
                     config=S.SmootherConfig(marginals=False, outliers=None, init=res.start,
                                             max_iter=400, rel_tol=0.0, warn=False, nonmonotone=1,
                                             frame_damping=False))
    assert res.info["n_outliers"] == 0  # clean data: the same problem as the plain run's
    # measured: 5.1e-6 relative above the long monotone run (287 iterations, gradient norm 5e-6)
    # after 33 iterations of plain Gauss-Newton (the monotone search with the decrease-only rule:
    # 42); with the trust regions per frame (the default) 39 iterations
    assert long.objective <= res.objective <= long.objective * (1 + 1e-5)
    assert long.gradient_norm < 1e-2 * res.gradient_norm + 1e-6


def test_ratio_one_converges_within_the_cap_to_the_long_plain_runs_optimum():
    # the original's settings: plain Gauss-Newton (frame_damping=False) needs far more than the
    # default cap of 100 iterations here (measured: 225); with a trust region per frame the
    # default converges within 50 per descent, and no higher than the long plain run
    setup, sim, pr = mg.simulate_five_finger_hand(FRAMES, seed=0, ratio=1.0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", MocapGraphWarning)
        res = mg.smooth(setup.model, sim.Y, pr, config=S.SmootherConfig(marginals=False, max_iter=50))
    assert res.converged and res.stop_reason == S.STOP_REL_TOL
    assert not any("did not converge" in str(w.message) for w in caught)
    assert any(h.damped_frames > 0 for h in res.history)
    plain = mg.smooth(setup.model, sim.Y, pr, config=S.SmootherConfig(marginals=False, frame_damping=False,
                                                                       max_iter=400, warn=False))
    assert plain.iterations > S.SmootherConfig().max_iter
    # the same optimum (as test_same_optimum_as_a_long_plain_run; measured: 3e-8 relative above
    # the 400-iteration plain run, after 46 + 28 + 13 iterations in three descents between which
    # hinge angles were unwrapped)
    assert res.objective <= plain.objective * (1 + 1e-5)
    tol = S.SmootherConfig().rel_tol
    # the stopping rule's own guarantee with frames damped: no step along the undamped
    # Gauss-Newton direction from the answer lowers F by more than rel_tol of it
    p = res.problem
    Xp = [e.X[:, p.p_idx] for e in res.estimates]
    w = res.W[[list(res.model.constant_indices).index(j) for j in p.w_idx]]
    F0 = p.objective(Xp, w)
    dX, dw, _, _ = S.solve_linear(p, Xp, w)
    lowest = min(p.objective(*p.retract(Xp, w, dX, dw, 0.5**k)) for k in range(31))
    assert lowest >= F0 - tol * F0


def test_model_decrease_is_the_gauss_newton_models():
    # ½ (Σ‖d_k‖² + ‖R_w δW‖²) from the chunked elimination equals -½ gᵀδ with g = Jᵀe the
    # gradient of the whole linear system (one GTSAM graph), and is positive away from the optimum
    setup, sim, pr = mg.simulate_five_finger_hand(40, seed=3, ratio=50.0)
    p = GraphProblem.create(setup.model, [sim.Y], pr)
    Xp = [sim.X_true[:, p.p_idx] + 0.01]
    w = sim.X_true[0, p.w_idx] + 0.5
    dX, dw, chains, Rw = S.solve_linear(p, Xp, w, chunk=15)  # three chunks
    g = p.linearize(Xp, w).gradientAtZero()
    g_dot = sum(float(np.asarray(g.at(int(k))) @ dX[0][t]) for t, k in enumerate(p.frame_keys(0)))
    g_dot += float(np.asarray(g.at(W_KEY)) @ dw)
    pred = S.model_decrease(chains, Rw, dw)
    assert pred > 0
    assert np.isclose(pred, -0.5 * g_dot, rtol=1e-8)


def test_nonmonotone_search_returns_the_lowest_iterate():
    setup, sim, pr = mg.simulate_five_finger_hand(60, seed=2, ratio=50.0)
    res = mg.smooth(setup.model, sim.Y, pr,
                    config=S.SmootherConfig(marginals=False, outliers=None, init="filter", max_iter=15,
                                            rel_tol=0.0, warn=False))
    assert len(res.history) >= 2
    assert res.objective <= min(h.objective for h in res.history) + 1e-9 * abs(res.objective)
    assert res.objective < res.info["start_objectives"]["filter"]


@pytest.mark.parametrize("bad", [0, -1, 2.5, float("nan"), True])
def test_nonmonotone_option_checked(bad):
    with pytest.raises(OptionError, match="nonmonotone"):
        S.SmootherConfig(nonmonotone=bad)


def test_integer_options_reject_nan():
    # a NaN integer option was a bare ValueError from int(nan)
    with pytest.raises(OptionError, match="max_iter"):
        S.SmootherConfig(max_iter=float("nan"))


def test_an_answer_the_last_unwrapping_moved_is_not_converged(monkeypatch):
    # every unwrapping "moves" the answer: descents are repeated UNWRAP_ROUNDS times, then the
    # result says it did not converge (the unwrapped answer was not descended from)
    setup, sim, pr = mg.simulate_five_finger_hand(30, seed=1, ratio=50.0)
    calls = []

    def always_moved(problem, Xp_list):
        calls.append(1)
        return Xp_list, True

    monkeypatch.setattr(S, "_unwrap", always_moved)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", MocapGraphWarning)
        res = mg.smooth(setup.model, sim.Y, pr, config=S.SmootherConfig(marginals=False, outliers=None,
                                                                         init="filter"))
    assert res.stop_reason == S.STOP_UNWRAPPED and not res.converged
    assert len(calls) == 1 + S.UNWRAP_ROUNDS  # before the first descent, after each
    assert any("2π" in str(w.message) and "did not converge" in str(w.message) for w in caught)


def test_the_nonmonotone_search_does_not_cycle_on_a_real_c3d_trial(data_dir):
    """The watchdog of the nonmonotone line search (docs/method.md, 'Nonmonotone line search').
    On the upper-limb C3D trial (``fit wu.osim markers_analogs.c3d``: 580 frames, 72 marker
    offsets estimated) the search without it cycled with period 3 (two full steps raising ``F``,
    one quarter step lowering it), every rise allowed by the earlier rises in its window: 100
    iterations without converging, the lowest ``F`` (7854.1) reached at iteration 3 and never
    lowered again (measured). With it the smoother goes back to its lowest iterate, converges
    within the cap, and ends within ``rel_tol`` of the plain monotone search's answer."""
    from mocap_graph.fit import fit

    u = data_dir / "upper_limb"
    runs = {}
    for name, nonmonotone in (("default", 5), ("monotone", 1)):
        hist: list = []
        cfg = mg.SmootherConfig(nonmonotone=nonmonotone, callback=hist.append)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", MocapGraphWarning)
            res = fit(u / "wu.osim", u / "markers_analogs.c3d", config=cfg)
        runs[name] = (res.smoother, hist)
    s, hist = runs["default"]
    mono, mono_hist = runs["monotone"]
    cap, rel_tol = mg.SmootherConfig().max_iter, mg.SmootherConfig().rel_tol
    assert s.converged and s.stop_reason == S.STOP_REL_TOL and len(s.history) < cap
    assert any(r.restored for r in hist) and not any(r.restored for r in mono_hist)
    # after a restore the next iterate continues from the lowest one, not from the rise
    k = next(i for i, r in enumerate(hist) if r.restored)
    assert hist[k].objective > min(r.objective for r in hist[:k])
    assert mono.converged
    assert s.objective <= mono.objective + rel_tol * abs(mono.objective)
    assert s.objective == min(r.objective for r in hist)
