"""Heavy contamination (the trust issue's acceptance): 5% of the marker samples replaced by gross
errors (10x the noise to 50 units) and two 1 s label swaps of neighbouring markers, on the 3-link
arm (here) and the five-finger hand (``bench/bench_contamination.py``: its 400-frame case took
220 s of a 15-minute CI). The default smoother's joint-angle RMSE stays within 1.5x of its RMSE
on the clean data; the plain Gaussian smoother's is far off (the contrast). Seeded, small."""

from __future__ import annotations

import warnings
from dataclasses import replace

import numpy as np
import pytest

import mocap_graph as mg
from mocap_graph import validation as val
from mocap_graph.graph import SmootherConfig
from mocap_graph.graph.smoother import prescreen, spike_mask, swapped_stretches

GAUSSIAN = SmootherConfig(outliers=None, warn=False)


def _quiet_smooth(model, Y, priors, config=None):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", mg.MocapGraphWarning)
        return mg.smooth(model, Y, priors, config=config)


def _case(problem: str, seed: int, frames: int, swaps: int = 2, fraction: float = 0.05):
    if problem == "arm":
        setup, sim, priors = mg.simulate_three_link(frames, seed=seed)
        noise = setup.datV
    else:
        setup, sim, priors = mg.simulate_five_finger_hand(frames, seed=seed, ratio=50.0)
        noise = setup.position_noise
    m = setup.model
    Y_bad, truth = val.corrupt(m, sim.Y, dt=setup.dt, fraction=fraction, noise=noise, swaps=swaps,
                               swap_duration=1.0, seed=20_000 + seed)
    return m, sim, priors, Y_bad, truth


# ---------------------------------------------------------------- the model-free screen
def _smooth_path(T: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.arange(T) / 100.0
    P = np.stack([30 * np.sin(2 * np.pi * 0.7 * t + rng.uniform(0, 6)) for _ in range(3)], axis=1)
    return P + rng.normal(0.0, 1.0, P.shape)


def test_spike_mask_finds_spikes_and_nothing_on_clean_motion():
    P = _smooth_path(600, 0)
    assert not spike_mask(P).any()
    rng = np.random.default_rng(1)
    frames = rng.choice(np.arange(2, 598), 20, replace=False)
    Q = P.copy()
    u = rng.standard_normal((20, 3))
    Q[frames] += 20.0 * u / np.linalg.norm(u, axis=1, keepdims=True)  # 20x the noise
    found = spike_mask(Q)
    assert set(np.flatnonzero(found)) == set(frames.tolist())


def test_swapped_stretches_finds_the_exchanged_frames():
    a, b = _smooth_path(800, 2), _smooth_path(800, 3) + 40.0
    A, B = a.copy(), b.copy()
    A[300:400], B[300:400] = b[300:400], a[300:400]
    st = swapped_stretches(A, B)
    assert np.array_equal(np.flatnonzero(st), np.arange(300, 400))
    assert not swapped_stretches(a, b).any()


def _viterbi_reference(keep, flip, switch, stay_cost):
    """The swap search's two-state recursion (mocap_graph/graph/viterbi.py) in plain Python:
    cost of each state so far, the previous state kept on a tie, then back-tracking."""
    n = len(keep)
    cost = [0.0, 0.0]
    back = [(0, 1)]
    for t in range(1, n):
        c00, c10 = cost[0] + keep[t], cost[1] + flip[t] + switch[t]
        c11, c01 = cost[1] + keep[t] + stay_cost, cost[0] + flip[t] + switch[t] + stay_cost
        back.append((0 if c00 <= c10 else 1, 1 if c11 <= c01 else 0))
        cost = [min(c00, c10), min(c11, c01)]
    path = [0 if cost[0] <= cost[1] else 1]
    for t in range(n - 1, 0, -1):
        path.append(back[t][path[-1]])
    return path[::-1]


def test_two_state_viterbi_matches_the_plain_recursion():
    from mocap_graph.graph.viterbi import two_state_viterbi

    rng = np.random.default_rng(7)
    for n in (1, 2, 3, 5, 17, 200):
        for trial in range(12):
            if trial % 2:  # exact ties: costs on a coarse grid, one switch cost
                keep = rng.integers(0, 3, n) / 2.0
                flip = rng.integers(0, 3, n) / 2.0
                switch = np.where(rng.random(n) < 0.6, 0.5, np.inf)
                stay = float(rng.choice([0.0, 0.5]))
            else:
                keep, flip = rng.random(n), rng.random(n)
                switch = np.where(rng.random(n) < 0.3, rng.random(n) * 0.5, np.inf)
                stay = 0.005
            if trial == 4:
                switch[:] = np.inf  # no switch anywhere: all kept
            state = two_state_viterbi(keep, flip, switch, stay)
            assert state.dtype == np.int8 and state.shape == (n,)
            assert state.tolist() == _viterbi_reference(keep, flip, switch, stay), (n, trial)
    # all equal costs: every comparison a tie, the path stays kept
    assert two_state_viterbi(np.zeros(4), np.zeros(4), np.zeros(4), 0.0).tolist() == [0, 0, 0, 0]


def test_prescreen_on_hand_finds_the_swaps():
    m, sim, pr, Y_bad, truth = _case("hand", 0, 1000, fraction=0.0)
    mask, swaps = prescreen(m, Y_bad)
    assert len(swaps) == 2
    for a, b, n in swaps:  # the two markers of each swap exchanged over the same 100 frames
        assert truth[:, a].any() and np.array_equal(truth[:, a], truth[:, b]) and abs(n - 100) <= 2
    assert (mask & truth).sum() >= 0.98 * truth.sum() and (mask & ~truth).sum() <= 8
    clean_mask, clean_swaps = prescreen(m, sim.Y)
    assert not clean_mask.any() and not clean_swaps


# ---------------------------------------------------------------- the acceptance, seeded
@pytest.mark.parametrize("seed", [0, 1])
def test_arm_heavy_contamination_within_1_5x_of_clean(seed):
    """3-link arm, 400 frames: 5% gross errors + two 1 s swaps of its two markers. Seed 0 misses
    one swap in the model-free screen; the stretch test (orientation sensors flagged over a
    stretch -> the markers left out instead) recovers it."""
    m, sim, pr, Y_bad, truth = _case("arm", seed, 400)
    clean = _quiet_smooth(m, sim.Y, pr)
    bad = _quiet_smooth(m, Y_bad, pr)
    e_clean = val.joint_angle_rmse(clean.estimate, sim.X_true)
    e_bad = val.joint_angle_rmse(bad.estimate, sim.X_true)
    assert e_bad <= 1.5 * e_clean, (e_bad, e_clean)
    assert bad.converged and not clean.outliers[0].any()
    flagged = bad.outliers[0]
    assert (flagged & truth).sum() >= 0.9 * truth.sum()
    # the orientation sensors (1, 3) are not blamed for the markers' errors
    assert flagged[:, [1, 3]].sum() <= 3
    gauss = _quiet_smooth(m, Y_bad, pr, GAUSSIAN)
    assert val.joint_angle_rmse(gauss.estimate, sim.X_true) > 5 * e_bad


def test_blame_pruning_gives_the_answer_of_trying_every_set(monkeypatch):
    """``reassign_blame`` skips a set of samples whose penalty alone reaches the best score so
    far: on a contaminated arm (200 frames, 5% gross errors, one swap) every call made by the
    smoother returns the same masks as trying every set (``prune=False``), with fewer
    one-frame solves (sets solved, counted where the vectorised solve receives them)."""
    from mocap_graph.graph import smoother as sm

    m, sim, pr, Y_bad, truth = _case("arm", 1, 200, swaps=1)
    real_reassign, real_solve = sm.reassign_blame, sm._solve_sets
    solves = {True: 0, False: 0}
    seen = []
    mode = [True]

    def counting_solve(problem, Xp_list, w, sets):
        solves[mode[0]] += sets.frame.size
        return real_solve(problem, Xp_list, w, sets)

    def checked(problem, Xp_list, w, masks, rule, prune=True):
        mode[0] = False
        full = real_reassign(problem, Xp_list, w, masks, rule, prune=False)
        mode[0] = True
        got = real_reassign(problem, Xp_list, w, masks, rule, prune=True)
        seen.append(got[1])
        assert got[1] == full[1]
        assert all(np.array_equal(a, b) for a, b in zip(got[0], full[0]))
        return got

    monkeypatch.setattr(sm, "_solve_sets", counting_solve)
    monkeypatch.setattr(sm, "reassign_blame", checked)
    _quiet_smooth(m, Y_bad, pr)
    assert seen, "the smoother never reassigned blame on this case"
    assert 0 < solves[True] < solves[False], solves


# ---------------------------------------------------------------- the vectorised blame vs one at a time
def _same_masks(a, b) -> bool:
    return len(a) == len(b) and all(np.array_equal(x, y) for x, y in zip(a, b))


def _vectorised_solved(monkeypatch, sm):
    """Record every (trial, frame, set) the vectorised ``reassign_blame`` solves."""
    solved: list = []
    real = sm._solve_sets

    def recording(problem, Xp_list, w, sets):
        solved.extend(zip(sets.trial.tolist(), sets.frame.tolist(), sets.drops))
        return real(problem, Xp_list, w, sets)

    monkeypatch.setattr(sm, "_solve_sets", recording)
    return solved


def test_vectorised_blame_matches_the_one_at_a_time_search_on_the_arm(monkeypatch):
    """Contaminated 3-link arm (200 frames, 5% gross errors, one swap) at a wrong noise (motion
    prior 30x too loose, V halved: many orientation samples flagged, as at EM's start): every
    ``reassign_blame`` call the smoother makes gives, vectorised, the masks and counts of the
    per-candidate search (``tests/blame_reference.py``), solves the same sets, and
    ``prune=False`` (every set, of one and of two samples) gives the same answer. Each set's
    one-frame solve: the same cost to 1e-12
    (relative) and the same state to 1e-6 (the starts can converge to costs equal to round-off,
    with states apart by the Gauss-Newton tolerance: 4e-8 measured)."""
    import blame_reference as ref

    from mocap_graph.graph import smoother as sm

    m, sim, pr, Y_bad, truth = _case("arm", 0, 200, swaps=1)
    wrong = mg.Priors(pr.x0, pr.S0, 30.0 * pr.R, 0.5 * pr.V)
    real_reassign = sm.reassign_blame
    calls: list = []
    solved = _vectorised_solved(monkeypatch, sm)

    def checked(problem, Xp_list, w, masks, rule, prune=True):
        solved.clear()
        got = real_reassign(problem, Xp_list, w, masks, rule, prune)
        mine = sorted(solved, key=repr)
        want = ref.reassign_blame(problem, Xp_list, w, masks, rule, prune)
        solved.clear()
        full = real_reassign(problem, Xp_list, w, masks, rule, prune=False)
        calls.append((problem, [x.copy() for x in Xp_list], w.copy(), list(solved), got[1],
                      len(sm._blame_frames(problem, masks)[0])))
        assert got[1] == want[1] == full[1]
        assert _same_masks(got[0], want[0]) and _same_masks(full[0], want[0])
        assert mine == sorted(want[2], key=repr)
        return got

    monkeypatch.setattr(sm, "reassign_blame", checked)
    _quiet_smooth(m, Y_bad, wrong)
    assert calls, "the smoother never reassigned blame on this case"
    assert sum(c[4] for c in calls) > 0  # some frames changed their outliers
    assert max(c[5] for c in calls) >= 20  # many frames re-solved at once
    assert any(len(S) >= 2 for c in calls for _, _, S in c[3])  # sets of several samples too
    # the one-frame solves themselves, on every set of the first call (prune=False)
    problem, Xp, w, tried, _, _ = calls[0]
    sets = sm._BlameSets(np.array([s[0] for s in tried]), np.array([s[1] for s in tried]),
                         [s[2] for s in tried], np.zeros(len(tried)))
    x, F = sm._solve_sets(problem, Xp, w, sets)
    for r, (i, t, S) in enumerate(tried):
        x_ref, F_ref = ref.solve_frame(problem, i, t, Xp[i], w, S)
        assert abs(F[r] - F_ref) <= 1e-12 * max(1.0, F_ref), (t, S, F[r], F_ref)
        assert np.max(np.abs(problem.minus_p(x[r], x_ref))) <= 1e-6, (t, S)


def test_vectorised_blame_matches_the_one_at_a_time_search_on_the_hand(monkeypatch):
    """Contaminated five-finger hand (40 frames, 5% gross errors): markers only, so the smoother
    never calls ``reassign_blame``; its frame-by-frame search (``_reassign``) is run on frames
    with flagged markers: 6 frames with one flagged (every single marker tried: up to 21 sets)
    and 2 with two flagged, where all but 9 markers are made missing (9 + 36 sets, so the second
    size is reached and pruned across sets). Same masks, counts and sets solved as the
    per-candidate search; without pruning, more sets solved and the same answer."""
    import blame_reference as ref

    from mocap_graph.graph import GraphProblem
    from mocap_graph.graph import smoother as sm

    m, sim, pr, Y_bad, truth = _case("hand", 0, 40, swaps=0)
    res = _quiet_smooth(m, Y_bad, pr, replace(GAUSSIAN, marginals=False))
    problem = GraphProblem.create(m, Y_bad, pr)
    Xp, w = [res.estimate.X[:, problem.p_idx]], res.estimate.X[0, problem.w_idx]
    rule = sm.OutlierRejection()
    masks = sm.detect_outliers(problem, Xp, w, rule)
    n_flagged = masks[0].sum(axis=1)
    ones, twos = np.flatnonzero(n_flagged == 1)[:6], np.flatnonzero(n_flagged == 2)[:2]
    assert ones.size == 6 and twos.size == 2, np.bincount(n_flagged)
    Y = Y_bad.copy()
    for t in twos:  # keep the two flagged markers and 7 others
        keep = set(np.flatnonzero(masks[0][t]).tolist()) | set(np.flatnonzero(~masks[0][t])[:7].tolist())
        for s in set(range(m.n_sensors)) - keep:
            Y[t, m.sensor_y_rows(s)] = np.nan
    problem = GraphProblem.create(m, Y, pr)
    frames = [np.sort(np.concatenate([ones, twos]))]
    solved = _vectorised_solved(monkeypatch, sm)
    got = sm._reassign(problem, Xp, w, masks, frames, rule, prune=True)
    mine = sorted(solved, key=repr)
    want = ref.reassign_blame(problem, Xp, w, masks, rule, prune=True, frames=frames)
    assert got[1] == want[1]
    assert _same_masks(got[0], want[0])
    assert mine == sorted(want[2], key=repr)
    assert {len(S) for _, _, S in want[2]} == {1, 2}
    assert np.bincount([t for _, t, _ in want[2]])[ones].min() >= 15  # several sets in each frame
    solved.clear()
    full = sm._reassign(problem, Xp, w, masks, frames, rule, prune=False)
    assert full[1] == want[1] and _same_masks(full[0], want[0])
    from math import comb

    observed = sm._sample_chi2(problem, 0, Xp[0], w)[1]
    every = sum(comb(int(observed[t].sum()), k) for t in frames[0] for k in range(1, int(n_flagged[t]) + 1))
    assert len(solved) == every  # without pruning: every set of every frame


@pytest.mark.parametrize("correlated", [False, True])
def test_vectorised_one_frame_solves_match_the_reference_at_the_ends(correlated, monkeypatch):
    """The vectorised one-frame solves (``_solve_sets``) against the per-candidate ones on the
    arm's first frame (prior, no previous link), last frame (no next link), a single-frame
    trial (prior only) and inner frames, for several sets left out, with a diagonal ``V`` and
    with one correlating a marker's rows (the dense whitening): the same cost to 1e-12
    (relative), the same state to 1e-6; solved 7 candidates per batch, the same answer."""
    import blame_reference as ref

    from mocap_graph.graph import GraphProblem
    from mocap_graph.graph import smoother as sm

    setup, sim, pr = mg.simulate_three_link(40, seed=3)
    m = setup.model
    V = pr.V.copy()
    if correlated:
        r = m.sensor_y_rows(0)
        V[r.start, r.start + 1] = V[r.start + 1, r.start] = 0.5 * V[r.start, r.start]
    pr = mg.Priors(pr.x0, pr.S0, pr.R, V)
    Y_bad, _ = val.corrupt(m, sim.Y, dt=setup.dt, fraction=0.1, noise=setup.datV, swaps=0, seed=7)
    problem = GraphProblem.create(m, [Y_bad, Y_bad[5:6]], pr)
    rng = np.random.default_rng(4)
    X = sim.X_true[:, problem.p_idx] + 0.05 * rng.standard_normal((40, problem.nPa))
    Xp = [X, X[5:6].copy()]
    w = sim.X_true[0, problem.w_idx] + 0.1
    cases = [(i, t, S) for i, t in ((0, 0), (0, 1), (0, 20), (0, 39), (1, 0))
             for S in ((0,), (1,), (3,), (0, 2), (1, 3))]
    sets = sm._BlameSets(np.array([c[0] for c in cases]), np.array([c[1] for c in cases]),
                         [c[2] for c in cases], np.zeros(len(cases)))
    x, F = sm._solve_sets(problem, Xp, w, sets)
    for r, (i, t, S) in enumerate(cases):
        x_ref, F_ref = ref.solve_frame(problem, i, t, Xp[i], w, S)
        assert np.isfinite(F_ref)
        assert abs(F[r] - F_ref) <= 1e-12 * max(1.0, F_ref), (i, t, S, F[r], F_ref)
        assert np.max(np.abs(problem.minus_p(x[r], x_ref))) <= 1e-6, (i, t, S)
    monkeypatch.setattr(sm, "BLAME_BATCH", 7)  # batches cut across a set's starts
    x7, F7 = sm._solve_sets(problem, Xp, w, sets)
    assert np.allclose(F7, F, rtol=1e-12, atol=0.0) and np.allclose(x7, x, rtol=0.0, atol=1e-6)
