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
``Σ_W = 0``, :mod:`.marginals`) and ``∂A_t/∂w_k = ∂B_t[:, k]/∂X_t`` by central differences
over the constants or over the frame coordinates, whichever are fewer (on the manifold for
rotations). The derivative is taken at fixed ``X``; the dependence through ``X*(W)``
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
                     step: float = 1e-5, route: str = "auto") -> np.ndarray:
    """``c`` (nWa,) of the module docstring at (Xp, w): ``c_k = ½ ∂/∂w_k log det H_XX`` at fixed
    ``X``; ``chains`` the frame chains of a Gauss-Newton solve at (Xp, w)
    (:func:`.smoother.solve_linear`); ``step`` the relative difference step.

    ``∂A_t/∂w_k = ∂B_t[:, k]/∂X_t`` (mixed second derivatives of the whitened residual ``e_t``),
    so the differences can run over either side: ``route="w"`` differences ``A`` over each
    constant (``2 nW`` evaluations of the trial), ``"x"`` differences ``B`` over each frame
    coordinate, every frame at once (``2 nP`` evaluations), ``"auto"`` the cheaper one (gait2354
    with its constants: 2 x 23 instead of 2 x 180)."""
    nwa, npa = problem.nWa, problem.nPa
    if route == "auto":
        route = "x" if npa < nwa else "w"
    if route not in ("w", "x"):
        raise ValueError(f"route must be 'auto', 'w' or 'x', got {route!r}")
    c = np.zeros(nwa)
    hw = step * np.maximum(1.0, np.abs(w))
    shifted = []
    if route == "w":
        for k in range(nwa):
            e = np.zeros(nwa)
            e[k] = hw[k]
            shifted.append((problem.retract_w(w, e), problem.retract_w(w, -e)))
    for i, (ch, X) in enumerate(zip(chains, Xp)):
        if ch is None:
            continue
        cond, _ = chain_covariances(ch, np.zeros((nwa, nwa)))
        Y = problem.Ys[i]
        for a in range(0, X.shape[0], CHUNK):
            b = min(a + CHUNK, X.shape[0])
            Yc, Xc = Y[a:b], X[a:b]
            wh = problem.whitening(Yc)
            A = problem.evaluate_block(Yc, wh, Xc, w).A_meas
            M = np.einsum("tri,tij->trj", A, cond[a:b])  # A_t Σ_{t|W}
            if route == "w":
                for k, (wp, wm) in enumerate(shifted):
                    dA = problem.evaluate_block(Yc, wh, Xc, wp).A_meas
                    dA -= problem.evaluate_block(Yc, wh, Xc, wm).A_meas
                    c[k] += float(np.sum(M * dA)) / (2.0 * hw[k])
            else:
                # Σ_t Σ_{r,j} M_t[r, j] ∂B_t[r, k]/∂X_tj, with X_t ⊕ ±h e_j on every frame at once
                hx = step * np.maximum(1.0, np.abs(Xc))  # (T, nP)
                for j in range(npa):
                    d = np.zeros_like(Xc)
                    d[:, j] = hx[:, j]
                    dB = problem.evaluate_block(Yc, wh, problem.retract_frame(Xc, d), w).B_meas
                    dB -= problem.evaluate_block(Yc, wh, problem.retract_frame(Xc, -d), w).B_meas
                    c += np.einsum("tr,trk->k", M[:, :, j] / (2.0 * hx[:, j:j + 1]), dB)
    return c


def marginal_mode(problem: GraphProblem, Xp: list[np.ndarray], w: np.ndarray, *, max_iter: int = 20,
                  tol: float = 1e-3, step: float = 1e-5, max_step: float = 1.0,
                  max_shift: float = 5.0, overlap: bool = True) -> MarginalMode:
    """Newton iterations from (Xp, w) (normally the joint MAP) to the constants' marginal mode
    (module docstring). Needs frame variables and constants (``problem.nPa``, ``nWa`` > 0).

    Safeguards: a step whose largest ``|ΔW| / se`` exceeds ``max_step`` is scaled down to it
    (the Gauss-Newton Hessian ignores the curvature of the log-determinant); a constant that
    ends more than ``max_shift`` standard errors from the start stops the iterations, not
    converged: the correction is a second-order one, and that far from the MAP the Laplace
    approximation it rests on is not to be trusted (on gait2354 with its 180 constants, many
    determined by the prior only, the plain iteration ran off by 50 standard errors).
    ``overlap``: as in :func:`.smoother.solve_linear`."""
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
        _, dw, chains, Rw = solve_linear(problem, Xp, w, overlap=overlap)
        Sig_W = upper_covariance(Rw)
        se = np.sqrt(np.diag(Sig_W))
        if se0 is None:
            se0 = se
        c = log_det_gradient(problem, Xp, w, chains, step)
        dW = dw - Sig_W @ c
        dX = [back_substitute(ch, dW) for ch in chains]
        size = float(np.max(np.abs(dW) / se))
        steps.append(size)
        if not np.isfinite(size):
            break
        Xp, w = problem.retract(Xp, w, dX, dW, min(1.0, max_step / size) if size > 0 else 1.0)
        if size < tol:
            converged = True
            break
        if np.max(np.abs(problem.minus_w(w, w_start)) / se0) > max_shift:
            break
    assert se0 is not None
    return MarginalMode(Xp, w, len(steps), converged, problem.minus_w(w, w_start) / se0, steps)
