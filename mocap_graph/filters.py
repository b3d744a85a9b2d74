"""The original toolbox's two filters, reproduced exactly (DESIGN §5).

Gauss-Newton filter (``estimate``), per frame k:

1. prior ``P = S_{k-1} + R`` and prior mean ``x̃ = x_{k-1}`` (``x0, S0`` for the first frame);
2. minimise ``ℓ(x) = ½ rᵀ V⁻¹ r + ½ (x - x̃)ᵀ P⁻¹ (x - x̃)`` over the rows observed at ``x̃``
   (the observed set is fixed once per frame, so the cost is one function during the search);
3. Gauss-Newton: ``g = P⁻¹ (x - x̃) + Jᵀ V⁻¹ r``, ``H = P⁻¹ + Jᵀ V⁻¹ J`` (data terms only in the
   active columns), step ``-H⁻¹ g``; backtracking from scale 1, times 0.1 until the cost decreases,
   giving up below 1e-10; at most ``max_iter`` (10) steps; stop when the decrease is below
   ``rel_tol`` (1%) of the cost;
4. ``S_k = H⁻¹`` at the final ``x``, ``Err = sqrt(diag S_k)``.

EKF (``estimate_ekf``): one Gauss-Newton step from ``x̃`` without line search; ``S_k = H⁻¹`` at
``x̃``; residuals, predictions and cost at the updated state with the observed rows of ``x̃``.

Inactive entries (``mode`` 1 or 2) have zero Jacobian columns: no data term, so with a prior
that does not couple them to active entries they keep their value and their variance grows by
``R`` each frame. A prior that does couple them (example 2's second pass, ``S1``) moves them
once, in the first frame, through the cross-covariance: the original does the same, and the
reference outputs ``X_fixed`` show it.

The per-frame loop is compiled with numba: a frame of the 61-entry hand model costs tens of
microseconds instead of milliseconds of Python (README, "Performance").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from .errors import OptionError
from .kinematics import column_map, kernel_arrays
from .model import KinematicModel
from .priors import Priors, check_priors
from .residuals import _residual_into, check_measurements

__all__ = ["FilterConfig", "FilterOutput", "extended_kalman_filter", "gauss_newton_filter", "run_filter"]


@dataclass(frozen=True)
class FilterConfig:
    """Options of the Gauss-Newton filter; defaults are the original's.

    ``max_iter``: Gauss-Newton steps per frame (10). ``rel_tol``: stop when the cost decrease is
    below this fraction of the cost (0.01). ``min_step``: the line search gives up below this
    scale (1e-10). ``step_factor``: backtracking factor (0.1).
    """

    max_iter: int = 10
    rel_tol: float = 0.01
    min_step: float = 1e-10
    step_factor: float = 0.1

    def __post_init__(self) -> None:
        if self.max_iter < 1:
            raise OptionError(f"max_iter must be >= 1, got {self.max_iter}")
        if not (0 < self.step_factor < 1):
            raise OptionError(f"step_factor must be in (0, 1), got {self.step_factor}")
        if self.rel_tol < 0 or self.min_step <= 0:
            raise OptionError("rel_tol must be >= 0 and min_step > 0")


@dataclass(frozen=True)
class FilterOutput:
    """Raw filter outputs, frames first: X, Err (T, nX); residual (T, nR) NaN where unobserved;
    prediction (T, nY) for every sensor; cost (T,); S_last (nX, nX); iterations (T,) int;
    observed (T, nR) bool (the rows fitted in each frame)."""

    X: np.ndarray
    Err: np.ndarray
    residual: np.ndarray
    prediction: np.ndarray
    cost: np.ndarray
    S_last: np.ndarray
    iterations: np.ndarray
    observed: np.ndarray


@njit(cache=True)
def _quad(a, M):
    """½ aᵀ M a."""
    return 0.5 * (np.ascontiguousarray(a) @ (np.ascontiguousarray(M) @ np.ascontiguousarray(a)))


@njit(cache=True)
def _filter_kernel(Y, x0, S0, Rn, V, block, zero_cols, parent, joint, axis, x_start, x_end,
                   col_of, col_end, sens_seg, sens_type, y_start, r_start, ekf, max_iter, rel_tol,
                   min_step, step_factor):
    """The per-frame loop. The algebra (prior, Hessian, inverses) lives on the state entries
    ``block`` (nb,); every other entry keeps its value from ``x0`` (see :func:`run_filter`).
    ``zero_cols`` lists positions within ``block`` of inactive entries whose Jacobian columns are
    zeroed (the original's full-matrix algebra; empty when ``block`` holds the active entries).
    ``col_of``, ``col_end``: the kinematics' column map of ``block``
    (:func:`.kinematics.column_map`), so Jacobians are computed for the block's columns only.

    Returns X (T, nX), Err (T, nb) of the block, residuals, predictions, costs, S (nb, nb) of the
    last frame, iterations, observed rows.
    """
    T, nY = Y.shape
    nX = x0.size
    nR = V.shape[0]
    n = parent.size
    nb = block.size
    X = np.empty((T, nX))
    Err = np.empty((T, nb))
    Res = np.empty((T, nR))
    Pred = np.empty((T, nY))
    Cost = np.empty(T)
    Iters = np.zeros(T, dtype=np.int64)
    Obs = np.zeros((T, nR), dtype=np.bool_)
    # workspaces
    p = np.empty((n, 3))
    q = np.empty((n, 4))
    Rw = np.empty((n, 3, 3))
    Jp = np.zeros((n, 3, nb))
    Jw = np.zeros((n, 3, nb))
    r = np.empty(nR)
    pred = np.empty(nY)
    J = np.zeros((nR, nb))
    Rb = np.ascontiguousarray(Rn[block][:, block])
    x_prev = x0.copy()
    S_prev = np.ascontiguousarray(S0[block][:, block])
    S = S_prev.copy()
    # V⁻¹ of the observed rows is recomputed only when the observed set changes (with complete
    # data: once per trial instead of an nR x nR inversion per frame)
    obs_prev = np.zeros(nR, dtype=np.bool_)
    Vinv = np.zeros((0, 0))
    have_vinv = False
    for t in range(T):
        y = Y[t]
        P = S_prev + Rb
        Pinv = np.linalg.inv(P)
        Pinv = 0.5 * (Pinv + Pinv.T)
        xt = x_prev.copy()
        xt_b = xt[block]
        _residual_into(y, xt, parent, joint, axis, x_start, x_end, col_of, col_end, sens_seg,
                       sens_type, y_start, r_start, True, r, pred, J, p, q, Rw, Jp, Jw)
        obs = ~np.isnan(r)
        idx = np.flatnonzero(obs)
        Obs[t] = obs
        if not have_vinv or not np.array_equal(obs, obs_prev):
            if idx.size > 0:
                Vinv = np.ascontiguousarray(np.linalg.inv(V[idx][:, idx]))
            else:  # nothing observed in this frame: the prior alone
                Vinv = np.zeros((0, 0))
            obs_prev = obs
            have_vinv = True
        Jo = _observed_block(J, idx, zero_cols)
        ro = r[idx]
        if ekf:
            JtV = np.ascontiguousarray(Jo.T) @ Vinv
            H = Pinv + JtV @ Jo
            S = np.linalg.inv(H)
            x = xt.copy()
            x[block] = xt_b - S @ (JtV @ ro)
            _residual_into(y, x, parent, joint, axis, x_start, x_end, col_of, col_end, sens_seg,
                           sens_type, y_start, r_start, False, r, pred, J, p, q, Rw, Jp, Jw)
            ro = r[idx].copy()
            d = x[block] - xt_b
            c = _quad(ro, Vinv) + _quad(d, Pinv)
            Iters[t] = 1
        else:
            x = xt.copy()
            c = _quad(ro, Vinv)
            it = 0
            fresh = True  # r, pred hold the values at x (J always does)
            while it < max_iter:
                JtV = np.ascontiguousarray(Jo.T) @ Vinv
                g = Pinv @ (x[block] - xt_b) + JtV @ ro
                H = Pinv + JtV @ Jo
                dx = -np.linalg.solve(H, g)
                s = 1.0
                accepted = False
                cn = c
                xn = x.copy()
                while s >= min_step:
                    xn[block] = x[block] + s * dx
                    _residual_into(y, xn, parent, joint, axis, x_start, x_end, col_of,
                                   col_end, sens_seg, sens_type, y_start, r_start, False, r, pred,
                                   J, p, q, Rw, Jp, Jw)
                    fresh = False
                    rn = r[idx]
                    cn = _quad(rn, Vinv) + _quad(xn[block] - xt_b, Pinv)
                    if cn < c:
                        accepted = True
                        break
                    s *= step_factor
                if not accepted:
                    break
                it += 1
                dec = c - cn
                x = xn
                c = cn
                _residual_into(y, x, parent, joint, axis, x_start, x_end, col_of, col_end, sens_seg,
                               sens_type, y_start, r_start, True, r, pred, J, p, q, Rw, Jp, Jw)
                fresh = True
                Jo = _observed_block(J, idx, zero_cols)
                ro = r[idx]
                if dec < rel_tol * c:
                    break
            Iters[t] = it
            # Covariance at the final x. J (and Jo) are those of x: only accepted points get a
            # Jacobian. A rejected trial step has overwritten r and pred: recompute them, without
            # a Jacobian (the seed recomputes everything; saves one Jacobian per frame).
            if not fresh:
                _residual_into(y, x, parent, joint, axis, x_start, x_end, col_of, col_end,
                               sens_seg, sens_type, y_start, r_start, False, r, pred, J, p, q, Rw,
                               Jp, Jw)
            H = Pinv + np.ascontiguousarray(Jo.T) @ Vinv @ Jo
            S = np.linalg.inv(H)
        S = 0.5 * (S + S.T)
        X[t] = x
        for i in range(nb):
            Err[t, i] = np.sqrt(max(S[i, i], 0.0))
        for i in range(nR):
            Res[t, i] = r[i] if Obs[t, i] else np.nan
        Pred[t] = pred
        Cost[t] = c
        x_prev = x
        S_prev = S
    return X, Err, Res, Pred, Cost, S, Iters, Obs


@njit(cache=True)
def _observed_block(J, idx, zero_cols):
    """``J[idx]`` (the observed rows), contiguous, with the columns ``zero_cols`` set to zero."""
    out = np.empty((idx.size, J.shape[1]))
    for a in range(idx.size):
        out[a] = J[idx[a]]
    for c in zero_cols:
        out[:, c] = 0.0
    return out


def run_filter(model: KinematicModel, Y, priors: Priors, *, mode: int = 3, ekf: bool = False,
               config: FilterConfig | None = None) -> FilterOutput:
    """Run the Gauss-Newton filter (``ekf=False``) or the EKF on measurements ``Y`` (T, nY).

    ``mode``: 1 time-varying entries only, 2 constants only, 3 both (inactive entries keep their
    value from ``x0``).

    Active-block reduction (performance, exact). Inactive entries have zero Jacobian columns.
    When neither ``S0`` nor ``R`` couples them to the active entries (zero cross-covariance), the
    prior ``P``, the Hessian ``H = P⁻¹ + JᵀV⁻¹J`` and hence ``S = H⁻¹`` stay block diagonal in
    every frame: the active block is updated as usual, the inactive entries keep their value and
    their covariance block is ``S0_ii + k R_ii`` after k frames. The kernel then does its
    algebra on the active block only (nA x nA instead of nX x nX: for the whole-body model in
    mode 1, 23 x 23 instead of 209 x 209). When the prior does couple them (example 2's second
    pass, ``S1``), the full-matrix algebra of the original is kept, inactive columns zeroed.
    """
    cfg = config or FilterConfig()
    Y = check_measurements(model, Y)
    pr = check_priors(model, priors)
    active = model.active_mask(mode)
    a_idx = np.flatnonzero(active)
    i_idx = np.flatnonzero(~active)
    coupled = bool(np.any(pr.S0[np.ix_(a_idx, i_idx)] != 0) or np.any(pr.R[np.ix_(a_idx, i_idx)] != 0)
                   or np.any(pr.S0[np.ix_(i_idx, a_idx)] != 0) or np.any(pr.R[np.ix_(i_idx, a_idx)] != 0))
    if coupled or i_idx.size == 0:
        block, zero_cols = np.arange(model.nX), i_idx
    else:
        block, zero_cols = a_idx, np.zeros(0, np.int64)
    block = np.ascontiguousarray(block, dtype=np.int64)
    zero_cols = np.ascontiguousarray(zero_cols, dtype=np.int64)
    k = kernel_arrays(model)
    col_of, col_end = column_map(model, block)
    X, Err_b, Res, Pred, Cost, S_b, Iters, Obs = _filter_kernel(
        Y, pr.x0, pr.S0, pr.R, pr.V, block, zero_cols, k.parent, k.joint, k.axis, k.x_start,
        k.x_end, col_of, col_end, k.sensor_segments, k.sensor_type, k.y_start, k.r_start, bool(ekf),
        int(cfg.max_iter), float(cfg.rel_tol), float(cfg.min_step), float(cfg.step_factor))
    if block.size == model.nX:
        return FilterOutput(X, Err_b, Res, Pred, Cost, S_b, Iters, Obs)
    # reassemble the full covariance: the inactive block grew by R each frame, no cross terms
    T = Y.shape[0]
    S = pr.S0 + T * pr.R
    S[np.ix_(a_idx, i_idx)] = 0.0
    S[np.ix_(i_idx, a_idx)] = 0.0
    S[np.ix_(a_idx, a_idx)] = S_b
    Err = np.empty((T, model.nX))
    Err[:, a_idx] = Err_b
    frames = np.arange(1, T + 1)[:, None]
    Err[:, i_idx] = np.sqrt(np.maximum(np.diag(pr.S0)[i_idx] + frames * np.diag(pr.R)[i_idx], 0.0))
    return FilterOutput(X, Err, Res, Pred, Cost, S, Iters, Obs)


def _to_estimate(model: KinematicModel, out: FilterOutput, method: str, mode: int, priors: Priors):
    from .results import Estimate

    return Estimate(model=model, method=method, X=out.X, Err=out.Err, residual=out.residual,
                    prediction=out.prediction, cost=out.cost, S_last=out.S_last,
                    iterations=out.iterations, info={"mode": mode, "priors": priors,
                                                     "observed": out.observed})


def gauss_newton_filter(model: KinematicModel, Y, priors: Priors, *, mode: int = 3,
                        config: FilterConfig | None = None):
    """The original's Gauss-Newton filter (``estimate``) on ``Y`` (T, nY) -> :class:`Estimate`."""
    out = run_filter(model, Y, priors, mode=mode, ekf=False, config=config)
    return _to_estimate(model, out, "gauss-newton filter", mode, priors)


def extended_kalman_filter(model: KinematicModel, Y, priors: Priors, *, mode: int = 3):
    """The original's EKF (``estimate_ekf``) on ``Y`` (T, nY) -> :class:`Estimate`."""
    out = run_filter(model, Y, priors, mode=mode, ekf=True)
    return _to_estimate(model, out, "extended Kalman filter", mode, priors)
