"""The per-candidate ``reassign_blame`` (the algorithm before it was vectorised), kept as a test
oracle: one frame, one set of samples left out, one start and one line-search trial at a time.
``tests/test_contamination.py`` compares :func:`mocap_graph.graph.smoother.reassign_blame` with
it. ``frames``: per trial the frames to re-solve (default: those where a non-marker sensor is
flagged, as ``reassign_blame``); an explicit list reaches models without orientation sensors
(the five-finger hand)."""

from __future__ import annotations

from itertools import combinations

import numpy as np
from scipy.stats import chi2 as _chi2

from mocap_graph.graph.smoother import MAX_HYPOTHESES, OutlierRejection, _sample_chi2
from mocap_graph.model import SensorType


def frame_data(problem, i: int, t: int, drop: tuple[int, ...]):
    """Frame t of trial i without the sensors ``drop`` (1, nY) and its measurement whitening."""
    m = problem.model
    Y = problem.Ys[i][t:t + 1].copy()
    for s in drop:
        Y[0, m.sensor_y_rows(s)] = np.nan
    return Y, problem.whitening(Y)


def frame_cost(problem, i: int, t: int, x: np.ndarray, Xp: np.ndarray, w: np.ndarray, data, jacobian: bool):
    """Whitened residuals (and Jacobian on δx) of frame t alone at state x (nPa,): its
    measurements, the Brownian links to its neighbours (held at Xp), the prior on frame 0."""
    Y, whitening = data
    lin = problem.evaluate_block(Y, whitening, x[None, :], w, jacobian, robust=False)
    es = [lin.e_meas[0]]
    As = [lin.A_meas[0]] if jacobian else []
    T = Xp.shape[0]
    if problem.nPa and t > 0:
        out = problem.brownian(np.stack([Xp[t - 1], x]), jacobian)
        es.append(out[0][0] if jacobian else out[0])
        if jacobian:
            As.append(out[2][0])
    if problem.nPa and t < T - 1:
        out = problem.brownian(np.stack([x, Xp[t + 1]]), jacobian)
        es.append(out[0][0] if jacobian else out[0])
        if jacobian:
            As.append(out[1][0])
    if problem.nPa and t == 0:
        es.append(problem.prior_terms(x, w)[1])
        if jacobian:
            As.append(problem.prior_jacobians(x, w)[1])
    e = np.concatenate(es)
    return (e, np.concatenate(As, axis=0)) if jacobian else (e, None)


def solve_frame(problem, i: int, t: int, Xp: np.ndarray, w: np.ndarray, drop: tuple[int, ...],
                iterations: int = 15) -> tuple[np.ndarray, float]:
    """Gauss-Newton with backtracking on :func:`frame_cost` from the current state and from each
    neighbour's; the lowest (state, ½‖e‖²)."""
    T = Xp.shape[0]
    data = frame_data(problem, i, t, drop)
    best_x, best_F = Xp[t], np.inf
    for x in [Xp[t]] + [Xp[k] for k in (t - 1, t + 1) if 0 <= k < T]:
        with np.errstate(all="ignore"):
            e, _ = frame_cost(problem, i, t, x, Xp, w, data, False)
            F = 0.5 * float(e @ e)
            for _ in range(iterations):
                e, A = frame_cost(problem, i, t, x, Xp, w, data, True)
                dx = np.linalg.lstsq(A, -e, rcond=None)[0]
                s, moved = 1.0, False
                for _ in range(20):
                    xn = problem.retract_frame(x, s * dx)
                    en, _ = frame_cost(problem, i, t, xn, Xp, w, data, False)
                    Fn = 0.5 * float(en @ en)
                    if np.isfinite(Fn) and Fn <= F:
                        moved = True
                        break
                    s *= 0.5
                if not moved:
                    break
                done = F - Fn <= 1e-9 * max(1.0, F)
                x, F = xn, Fn
                if done:
                    break
        if F < best_F:
            best_x, best_F = x, F
    return best_x, best_F


def reassign_blame(problem, Xp_list: list[np.ndarray], w: np.ndarray, masks: list[np.ndarray],
                   rule: OutlierRejection, prune: bool = True,
                   frames: list[np.ndarray] | None = None) -> tuple[list[np.ndarray], int, list]:
    """(new masks, frames changed, the (trial, frame, set) solved, in order): the per-candidate
    algorithm."""
    m = problem.model
    is_pos = np.array([m.sensor[s] == SensorType.POSITION for s in m.sensor_segments], dtype=bool)
    rows = np.diff(np.append(m.r_start, m.nR))
    gate = _chi2.isf(rule.tail, rows)
    out = [mk.copy() for mk in masks]
    changed = 0
    solved = []
    for i, (Xp, mk) in enumerate(zip(Xp_list, masks)):
        observed = _sample_chi2(problem, i, Xp, w)[1]
        todo = np.flatnonzero((mk & ~is_pos[None, :]).any(axis=1)) if frames is None else frames[i]
        for t in (int(f) for f in todo):
            cur = tuple(int(s) for s in np.flatnonzero(mk[t]))
            obs = [int(s) for s in np.flatnonzero(observed[t])]
            hyps = [S for k in range(1, len(cur) + 1) for S in combinations(obs, k)]
            if len(hyps) > MAX_HYPOTHESES or not hyps:
                continue
            best, best_score = None, np.inf
            for S in hyps:
                penalty = 0.5 * float(np.sum(gate[list(S)]))
                if prune and penalty >= best_score:
                    continue
                x, F = solve_frame(problem, i, t, Xp, w, S)
                solved.append((i, t, S))
                lin = problem.evaluate_block(problem.Ys[i][t:t + 1], problem.whitening(problem.Ys[i][t:t + 1]),
                                             x[None, :], w, False, robust=False)
                u2 = np.add.reduceat(lin.e_meas[0] ** 2, m.r_start)
                kept = [s for s in obs if s not in S]
                if kept and np.any(u2[kept] > gate[kept]):
                    continue
                score = F + penalty
                if score < best_score:
                    best, best_score = S, score
            if best is not None and set(best) != set(cur):
                out[i][t] = False
                out[i][t, list(best)] = True
                changed += 1
    return out, changed, solved
