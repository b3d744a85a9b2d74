"""Heavy contamination (the trust issue's acceptance): 5% of the marker samples replaced by gross
errors (10x the noise to 50 units) and two 1 s label swaps of neighbouring markers, on the 3-link
arm (here) and the five-finger hand (``bench/bench_contamination.py``: its 400-frame case took
220 s of a 15-minute CI). The default smoother's joint-angle RMSE stays within 1.5x of its RMSE
on the clean data; the plain Gaussian smoother's is far off (the contrast). Seeded, small."""

from __future__ import annotations

import warnings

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
    one-frame solves."""
    from mocap_graph.graph import smoother as sm

    m, sim, pr, Y_bad, truth = _case("arm", 1, 200, swaps=1)
    real_reassign, real_solve = sm.reassign_blame, sm._solve_frame
    solves = {True: 0, False: 0}
    seen = []
    mode = [True]

    def counting_solve(*args, **kw):
        solves[mode[0]] += 1
        return real_solve(*args, **kw)

    def checked(problem, Xp_list, w, masks, rule, prune=True):
        mode[0] = False
        full = real_reassign(problem, Xp_list, w, masks, rule, prune=False)
        mode[0] = True
        got = real_reassign(problem, Xp_list, w, masks, rule, prune=True)
        seen.append(got[1])
        assert got[1] == full[1]
        assert all(np.array_equal(a, b) for a, b in zip(got[0], full[0]))
        return got

    monkeypatch.setattr(sm, "_solve_frame", counting_solve)
    monkeypatch.setattr(sm, "reassign_blame", checked)
    _quiet_smooth(m, Y_bad, pr)
    assert seen, "the smoother never reassigned blame on this case"
    assert 0 < solves[True] < solves[False], solves
