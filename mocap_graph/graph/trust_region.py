"""Trust regions per frame for the smoother's Gauss-Newton iterations.

Where a frame's local quadratic model is poor (a phalanx whose marker is missing, held only by a
weak motion prior: the Gauss-Newton step asks for a radian while its markers move at second
order), one such frame makes the global line search cut the step of every frame, and frames
that need many full steps (angles held only by the prior) crawl. Instead each frame ``t`` gets
its own Levenberg-Marquardt damping ``λ_t``: the step solves

    min_δ  ½ ‖J δ + e‖²  +  ½ Σ_t λ_t δ_tᵀ D_t δ_t,

``D_t`` the diagonal of frame t's Gauss-Newton information (its measurement rows and its two
Brownian links: Marquardt's scaling, so ``λ_t`` has no units), as one more factor per damped
frame in the same chunked elimination. The damping follows each frame's gain ratio

    ρ_t = (c_t(x) - c_t(x ⊕ δ)) / (c_t(x) - m_t(δ)),

``c_t`` frame t's share of the objective (its measurement cost, half of each Brownian link it is
in, the prior at the first frame) and ``m_t`` the same share in the linear model (the robust
loss's reweighted residuals): :func:`frame_gains`. The update (:func:`update_damping`): when the
full step lowers ``F``, frames with ``ρ_t ≥ ¼`` halve their damping (``ρ_t ≥ ¾``: quarter it;
the others keep theirs); when it does not, frames
whose share the model mispredicted (``ρ_t < ¼``) are damped (``λ_t ← max(4 λ_t, 1)``) and
frames with ``ρ_t ≥ ¾`` halve theirs — unless more than half of a trial's frames mispredict
together: such a failure is shared (the constants, or a valley that couples every frame, as
with the hand's weakly determined constants at ratio 50), damping each frame would only slow
the shared motion, and the line search handles it as before. Damping below 1e-6 is dropped, so
on a well-modelled problem no frame is damped and the iterations are plain Gauss-Newton
(docs/method.md, 'Convergence').
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from .factors import GraphProblem

__all__ = ["LAMBDA_START", "LAMBDA_MIN", "frame_gains", "update_damping", "marquardt_diagonal"]

#: damping of a frame the first time its share is mispredicted (then ×4 each time again)
LAMBDA_START = 1.0
#: damping below this is dropped (the frame is plain Gauss-Newton again)
LAMBDA_MIN = 1e-6
#: gain ratios: below LOW a frame's model is not trusted, above HIGH it is good
LOW, HIGH = 0.25, 0.75
UP, DOWN = 4.0, 2.0
#: when more than this fraction of a trial's frames mispredict together, the failure is shared
#: (the constants, a valley coupling every frame): no frame is damped for it. Measured at the
#: first cut steps: 5-18% of the frames at ratio 1 with the constants known (the frames with a
#: missing marker), 65-100% at ratio 50 with them estimated (the constants' valley)
SHARED = 0.5


def marquardt_diagonal(problem: GraphProblem, A_meas: np.ndarray, links: np.ndarray) -> np.ndarray:
    """``D_t`` (n, nPa): the column sums of squares of frames' measurement Jacobians ``A_meas``
    (n, nR, nPa) plus ``links`` (n,) (0-2) times those of the Brownian whitening ``L_Q⁻¹``,
    floored at 1e-12 of each frame's largest entry."""
    Lq = problem.LQ_inv
    D = np.einsum("tri,tri->ti", A_meas, A_meas) + links[:, None] * np.sum(Lq * Lq, axis=0)[None, :]
    top = D.max(axis=1, keepdims=True) if D.size else D
    return np.maximum(D, 1e-12 * np.maximum(top, 1e-300))


def _measurement_cost(problem: GraphProblem, e: np.ndarray) -> np.ndarray:
    """Per-frame measurement cost of whitened residuals ``e`` (n, nR): ½‖e‖², or Σ_s ρ(u_s)."""
    m = problem.model
    if problem.robust is None or m.n_sensors == 0:
        return 0.5 * np.sum(e**2, axis=1)
    u = np.sqrt(np.add.reduceat(e**2, m.r_start, axis=1))
    return np.sum(problem.robust.rho(u), axis=1)


def _add_links(out: np.ndarray, half: np.ndarray, lo: int, a: int, b: int) -> None:
    """Add ``half[j]`` (the half of link ``(k, k+1)``, ``k = lo + j``) to both of its frames that
    lie in ``a..b-1`` (``out[t - a]``)."""
    k = np.arange(lo, lo + half.size)
    for t in (k, k + 1):
        inside = (t >= a) & (t < b)
        np.add.at(out, t[inside] - a, half[inside])


def _shares(problem: GraphProblem, i: int, X: np.ndarray, w: np.ndarray, a: int, b: int) -> np.ndarray:
    """Frames a..b-1's shares ``c_t`` of the objective at (X, w) (X: the trial's frames)."""
    sc, M = problem._whiten[i]
    wh = (None if sc is None else sc[a:b], None if M is None else M[a:b])
    lin = problem.evaluate_block(problem.Ys[i][a:b], wh, X[a:b], w, jacobian=False)
    c = _measurement_cost(problem, lin.e_meas)
    lo, hi = max(a - 1, 0), min(b + 1, X.shape[0])
    if hi - lo > 1:
        _add_links(c, 0.25 * np.sum(problem.brownian(X[lo:hi]) ** 2, axis=1), lo, a, b)
    if a == 0:
        _, e_c = problem.prior_terms(X[0], w)
        c[0] += 0.5 * float(e_c @ e_c)
    return c


def _predicted(problem: GraphProblem, X: np.ndarray, w: np.ndarray, dX: np.ndarray, dw: np.ndarray,
               blocks) -> np.ndarray:
    """Each frame's predicted decrease ``c_t(x) - m_t(δ)`` (T,) in the (reweighted) linear model,
    from a trial's linearisation at (X, w): :class:`~.factors.FrameBlock` s that partition its
    frames and links, in time order (any iterable: the solve's, or made one by one)."""
    T = X.shape[0]
    pred = np.zeros(T)
    halves = []  # the links' halves, in link order (each link is in exactly one block)
    for fb in blocks:
        a, b, lin = fb.start, fb.stop, fb.lin
        if b > a:
            el = lin.e_meas + np.einsum("tri,ti->tr", lin.A_meas, dX[a:b])
            if dw.size:
                el = el + lin.B_meas @ dw
            pred[a:b] = 0.5 * (np.sum(lin.e_meas**2, axis=1) - np.sum(el**2, axis=1))
        if fb.e_brown is not None and fb.e_brown.shape[0]:
            lo = max(a, 1) - 1
            hi = lo + fb.e_brown.shape[0] + 1
            eb = fb.e_brown
            ebl = eb + np.einsum("tri,ti->tr", fb.A_prev, dX[lo:hi - 1]) + np.einsum("tri,ti->tr", fb.A_next, dX[lo + 1:hi])
            halves.append(0.25 * (np.sum(eb**2, axis=1) - np.sum(ebl**2, axis=1)))
    if halves:
        _add_links(pred, np.concatenate(halves), 0, 0, T)
    _, e_c = problem.prior_terms(X[0], w)
    _, Jcp, Jcw = problem.prior_jacobians(X[0], w)
    ecl = e_c + Jcp @ dX[0] + (Jcw @ dw if dw.size else 0.0)
    pred[0] += 0.5 * float(e_c @ e_c - ecl @ ecl)
    return pred


def frame_gains(problem: GraphProblem, Xp_list: list[np.ndarray], w: np.ndarray, dX: list[np.ndarray],
                dw: np.ndarray, chunk: int = 1000, blocks: list | None = None) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per trial ``(actual, predicted)`` (T,): each frame's share of ``F`` lowered by the full
    step ``(dX, dw)`` and the decrease the linear model predicts for it (module docstring),
    ``chunk`` frames at a time. ``blocks``: per trial, the solve's linearisation at (Xp, w)
    (:func:`~.smoother.solve_linear`'s ``keep``) or None; the predictions then reuse its
    Jacobians instead of evaluating them again."""
    Xn, wn = problem.retract(Xp_list, w, dX, dw, 1.0)
    out = []
    for i, (X, d, Y) in enumerate(zip(Xp_list, dX, Xn)):
        T = X.shape[0]
        act = np.zeros(T)
        for a in range(0, T, chunk):
            b = min(a + chunk, T)
            with np.errstate(all="ignore"):
                act[a:b] = _shares(problem, i, X, w, a, b) - _shares(problem, i, Y, wn, a, b)
        kept = None if blocks is None else blocks[i]
        if kept is None:  # linearise again, a chunk at a time
            kept = (problem.linearize_frames(i, X, w, a, min(a + chunk, T)) for a in range(0, T, chunk))
        out.append((act, _predicted(problem, X, w, d, dw, kept)))
    return out


def update_damping(lam: list[np.ndarray], gains: list[tuple[np.ndarray, np.ndarray]], full_step_lowers: bool,
                   scale: float) -> None:
    """Update the frames' damping ``lam`` (per trial, (T,)) in place from their gains (module
    docstring); ``scale``: ``max(1, |F|)``, below ``1e-12 · scale`` a predicted decrease carries
    no information about the model."""
    for L, (act, pred) in zip(lam, gains):
        informative = pred > 1e-12 * scale
        with np.errstate(invalid="ignore", divide="ignore"):
            rho = np.where(informative, act / np.where(informative, pred, 1.0), 1.0)
        rho[~np.isfinite(act)] = -np.inf
        if full_step_lowers:
            L[rho >= LOW] /= DOWN
            L[rho >= HIGH] /= DOWN  # a very good model: quartered
        else:
            bad = rho < LOW
            if np.count_nonzero(bad & informative) <= SHARED * np.count_nonzero(informative):
                L[bad] = np.maximum(L[bad] * UP, LAMBDA_START)
            L[rho >= HIGH] /= DOWN
        L[L < LAMBDA_MIN] = 0.0
