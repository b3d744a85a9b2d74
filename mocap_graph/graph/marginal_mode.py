"""The constants at the mode of their marginal posterior (``SmootherConfig(constants="marginal")``).

The smoother's default answer is the joint MAP ``(X*, W*) = argmin F(X, W)``. Along directions
of the constants ``W`` that the data determine weakly and nonlinearly (on the 3-link arm: the
shoulder's turn about z traded against the upper-arm hinge and the upper sensor's mounting), the
joint MAP's constants are biased: the bias grows with the noise squared while their standard
error grows with the noise, so on short trials it reaches several standard errors, and every
frame's interval misses by the same offset (docs/noise.md, 'Why the arm's intervals missed').
The mode of the *marginal* posterior of ``W`` (the frames integrated out) is not biased this way.

With Laplace's approximation over the frames (Gauss-Newton Hessian
``H_XX = Σ_t A_tᵀ A_t + Brownian + first-frame prior``, ``A_t = ∂e_t/∂X_t`` the whitened
measurement Jacobian of frame ``t``):

    -log p(W | Y) ≈ F(X*(W), W) + ½ log det H_XX(X*(W), W) + const

whose gradient in the constants is ``g_W + c`` with

    c_k = ½ tr(H_XX⁻¹ ∂H_XX/∂w_k) = Σ_t tr(Σ_{t|W} A_tᵀ ∂A_t/∂w_k),

``Σ_{t|W}`` frame ``t``'s covariance given the constants (the frame chain's marginals with
``Σ_W = 0``, :mod:`.marginals`) and ``∂A_t/∂w_k`` by central differences (on the manifold for
rotation constants). The derivative is taken at fixed ``X``; the dependence through ``X*(W)``
is dropped (on the arm, the mode with it, found by differences of the whole profile, gave the
same coverage: docs/noise.md). Each iteration is one Newton step of the joint system with the
extra gradient,

    (ΔX, ΔW) = -H⁻¹ (g + [0; c]):   ΔW = δW_GN - Σ_W c,   ΔX = back-substitution with ΔW,

(``δW_GN`` the Gauss-Newton step, so ``X`` stays at ``X*(W)``), until ``max |ΔW| / se(W)`` is
below ``tol``. No new elimination is needed: the step reuses the chain of the Gauss-Newton
solve. The objective ``F`` at the answer is a little above the MAP's (by about
``½ cᵀ Σ_W c``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .factors import GraphProblem
from .marginals import back_substitute, chain_covariances, upper_covariance

__all__ = ["MarginalMode", "marginal_mode", "log_det_gradient"]

#: frames evaluated at a time (the Jacobians of a chunk are (frames, nR, nPa) arrays)
CHUNK = 1000


@dataclass
class MarginalMode:
    """``Xp`` (per trial (T, nPa)), ``w`` (nWa,): the answer; ``iterations``; ``converged``
    (the last step below ``tol`` standard errors); ``shift_se`` (nWa,): ``(W ⊖ W_start) / se``,
    the move of each constant in its standard errors; ``steps``: the largest ``|ΔW| / se`` of
    each iteration."""

    Xp: list[np.ndarray]
    w: np.ndarray
    iterations: int
    converged: bool
    shift_se: np.ndarray
    steps: list[float]


def log_det_gradient(problem: GraphProblem, Xp: list[np.ndarray], w: np.ndarray, chains,
                     step: float = 1e-5) -> np.ndarray:
    """``c`` (nWa,) of the module docstring at (Xp, w): ``c_k = ½ ∂/∂w_k log det H_XX`` at fixed
    ``X``; ``chains`` the frame chains of a Gauss-Newton solve at (Xp, w) (:func:`.smoother.solve_linear`);
    ``step`` the relative difference step (``h_k = step * max(1, |w_k|)``)."""
    nwa = problem.nWa
    c = np.zeros(nwa)
    h = step * np.maximum(1.0, np.abs(w))
    shifted = []
    for k in range(nwa):
        e = np.zeros(nwa)
        e[k] = h[k]
        shifted.append((problem.retract_w(w, e), problem.retract_w(w, -e)))
    for i, (ch, X) in enumerate(zip(chains, Xp)):
        if ch is None:
            continue
        cond, _ = chain_covariances(ch, np.zeros((nwa, nwa)))
        Y = problem.Ys[i]
        for a in range(0, X.shape[0], CHUNK):
            b = min(a + CHUNK, X.shape[0])
            wh = problem.whitening(Y[a:b])
            A = problem.evaluate_block(Y[a:b], wh, X[a:b], w).A_meas
            M = np.einsum("tri,tij->trj", A, cond[a:b])  # A_t Σ_{t|W}
            for k, (wp, wm) in enumerate(shifted):
                dA = problem.evaluate_block(Y[a:b], wh, X[a:b], wp).A_meas
                dA -= problem.evaluate_block(Y[a:b], wh, X[a:b], wm).A_meas
                c[k] += float(np.sum(M * dA)) / (2.0 * h[k])
    return c


def marginal_mode(problem: GraphProblem, Xp: list[np.ndarray], w: np.ndarray, *, max_iter: int = 20,
                  tol: float = 1e-3, step: float = 1e-5) -> MarginalMode:
    """Newton iterations from (Xp, w) (normally the joint MAP) to the constants' marginal mode
    (module docstring). Needs frame variables and constants (``problem.nPa``, ``nWa`` > 0)."""
    from .smoother import solve_linear

    if not (problem.nPa and problem.nWa):
        raise ValueError("marginal_mode needs time-varying entries and constants")
    w_start = np.asarray(w, float).copy()
    Xp = [np.asarray(x, float).copy() for x in Xp]
    w = w_start.copy()
    steps: list[float] = []
    converged = False
    se0 = None
    for _ in range(max_iter):
        _, dw, chains, Rw = solve_linear(problem, Xp, w)
        Sig_W = upper_covariance(Rw)
        se = np.sqrt(np.diag(Sig_W))
        if se0 is None:
            se0 = se
        c = log_det_gradient(problem, Xp, w, chains, step)
        dW = dw - Sig_W @ c
        dX = [back_substitute(ch, dW) for ch in chains]
        Xp, w = problem.retract(Xp, w, dX, dW)
        steps.append(float(np.max(np.abs(dW) / se)))
        if not np.isfinite(steps[-1]):
            break
        if steps[-1] < tol:
            converged = True
            break
    assert se0 is not None
    return MarginalMode(Xp, w, len(steps), converged, problem.minus_w(w, w_start) / se0, steps)
