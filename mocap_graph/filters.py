"""The original toolbox's two filters, reproduced exactly (``rotations="additive"``).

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

Rotation joints on the manifold (``FilterConfig(rotations="manifold")``, ``docs/rotations.md``).
The rotation triplets of ``x`` are a chart ``v = Log(R)``; the prior term becomes
``½ dᵀ P⁻¹ d`` with ``d = x ⊖ x̃`` and Gauss-Newton works on the local perturbation ``δ`` at the
current ``x``: with ``D = ∂d/∂δ`` (identity with ``J_r⁻¹(d_v)`` blocks, :mod:`.manifold`),
``g = Dᵀ P⁻¹ d + Jᵀ V⁻¹ r``, ``H = Dᵀ P⁻¹ D + Jᵀ V⁻¹ J`` (``J`` the local Jacobian), and the
state moves by retraction ``x ⊕ s·δ``. ``S_k = H⁻¹`` is the covariance in the tangent space at
``x_k`` and the next prior ``P = S_k + R`` lives in that tangent space (the on-manifold EKF's
convention). The EKF is the same single step from ``x̃`` (where ``D = I``). Line search, stopping
rule and everything else are unchanged; with ``"additive"`` (or no rotation joint among the
estimated entries) the kernel runs the original's arithmetic exactly.

The per-frame loop is compiled with numba: a frame of the 61-entry hand model costs tens of
microseconds instead of milliseconds of Python (README, "Performance").
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

from ._signals import _DeferredInterrupt, raise_if_cancelled
from ._threads import single_threaded_blas
from .errors import DataShapeError, ModelError, OptionError
from .kinematics import check_rotations, column_map, kernel_arrays
from .manifold import _nb_minus_jacobian, _nb_state_minus, _nb_state_retract, rotation_triplets
from .model import KinematicModel
from .priors import Priors, check_priors, check_scales
from .residuals import _residual_into, check_measurements

__all__ = ["FilterConfig", "FilterOutput", "extended_kalman_filter", "gauss_newton_filter", "run_filter"]


@dataclass(frozen=True)
class FilterConfig:
    """Options of the Gauss-Newton filter; defaults are the original's.

    ``max_iter``: Gauss-Newton steps per frame (10). ``rel_tol``: stop when the cost decrease is
    below this fraction of the cost (0.01). ``min_step``: the line search gives up below this
    scale (1e-10). ``step_factor``: backtracking factor (0.1). ``rotations``: ``"manifold"``
    (rotation joints updated on SO(3), module docstring) or ``"additive"`` (the seed's
    rotation vector, singular at ``|v| = 2π``; what ``compat`` uses). ``gate`` (1e-6): innovation
    gating — a sensor whose innovation at the prior mean is less likely than this under the
    predicted covariance, ``r_sᵀ (J_s P J_sᵀ + V_ss)⁻¹ r_s > χ²_{n_s}(1 - gate)``, is left out of
    that frame and reported (``Estimate.info["outliers"]``, (T, n_sensors)); after ``max_gated``
    (20) rejected frames in a row the sensor is trusted again (the state, not the sensor, is then
    wrong). ``gate=None`` is the original's filter, which fits every sample (``compat``).
    ``warn`` (True): a :class:`~mocap_graph.errors.MocapGraphWarning` when samples were gated or
    the fit is far worse than the noise model (also in ``Estimate.info["warnings"]``).
    """

    max_iter: int = 10
    rel_tol: float = 0.01
    min_step: float = 1e-10
    step_factor: float = 0.1
    rotations: str = "manifold"
    gate: float | None = 1e-6
    max_gated: int = 20
    warn: bool = True

    def __post_init__(self) -> None:
        check_rotations(self.rotations)
        for name in ("max_iter", "max_gated"):
            v = getattr(self, name)
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)):
                raise OptionError(f"FilterConfig.{name} must be an integer, got {v!r}")
        for name in ("rel_tol", "min_step", "step_factor"):
            v = getattr(self, name)
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)) \
                    or not np.isfinite(v):
                raise OptionError(f"FilterConfig.{name} must be a finite number, got {v!r}")
        if self.max_iter < 1:
            raise OptionError(f"max_iter must be >= 1, got {self.max_iter}")
        if not (0 < self.step_factor < 1):
            raise OptionError(f"step_factor must be in (0, 1), got {self.step_factor}")
        if self.rel_tol < 0 or self.min_step <= 0:
            raise OptionError("rel_tol must be >= 0 and min_step > 0")
        if self.gate is not None and not (isinstance(self.gate, (int, float, np.integer, np.floating))
                                          and not isinstance(self.gate, (bool, np.bool_)) and 0 < self.gate < 1):
            raise OptionError(f"gate must be a tail probability in (0, 1) or None, got {self.gate!r}")
        if not (isinstance(self.max_gated, (int, np.integer)) and self.max_gated >= 0):
            raise OptionError(f"max_gated must be an integer >= 0, got {self.max_gated!r}")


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
    gated: np.ndarray | None = None


@njit(cache=True)
def _quad(a, M):
    """½ aᵀ M a."""
    return 0.5 * (np.ascontiguousarray(a) @ (np.ascontiguousarray(M) @ np.ascontiguousarray(a)))


@njit(cache=True, nogil=True)
def _filter_kernel(Y, t0, t1, Rn, V, block, zero_cols, parent, joint, axis, x_start, x_end,
                   cpl, cpl_tab, col_of, col_end, sens_seg, sens_type, y_start, r_start, ekf, max_iter, rel_tol,
                   min_step, step_factor, rot_b, gate, gate_median, max_gated, x_state, S_state,
                   gated_run, recent, n_recent, X, Err, Res, Pred, Cost, Iters, Obs, Gated):
    """The per-frame loop. The algebra (prior, Hessian, inverses) lives on the state entries
    ``block`` (nb,); every other entry keeps its value from ``x0`` (see :func:`run_filter`).
    ``zero_cols`` lists positions within ``block`` of inactive entries whose Jacobian columns are
    zeroed (the original's full-matrix algebra; empty when ``block`` holds the active entries).
    ``col_of``, ``col_end``: the kinematics' column map of ``block``
    (:func:`.kinematics.column_map`), so Jacobians are computed for the block's columns only.
    ``rot_b``: positions within ``block`` of manifold rotation triplets (empty: the original's
    additive algebra, unchanged).

    Runs frames ``t0 .. t1-1`` (chunks: see :func:`_run_kernel`) and writes them into the outputs
    X (T, nX), Err (T, nb) of the block, Res (T, nR), Pred (T, nY), Cost (T,), Iters (T,),
    Obs (T, nR), Gated (T, n_sensors). What one frame hands to the next is carried in
    ``x_state`` (nX,: the previous frame's state, ``x0`` before the first), ``S_state``
    (nb, nb: its covariance, ``S0`` of the block before the first) and the gate's memory
    ``gated_run``, ``recent``, ``n_recent``, all updated in place, so running the frames in
    chunks gives bit for bit the numbers of one call. (V⁻¹ of the observed rows, cached while
    the observed set stays the same, is recomputed at a chunk's first frame: the same inversion
    of the same matrix.)
    """
    nY = Y.shape[1]
    nR = V.shape[0]
    n = parent.size
    nb = block.size
    nrot = rot_b.size
    n_sens = r_start.size
    # runtime flags, not the literals True/False: a literal argument makes numba compile the
    # kinematics once per value (first-run compile time, docs/method.md 'Compiled kernels')
    JAC = nR >= 0
    NOJAC = nR < 0
    gating = False
    for si in range(n_sens):
        if np.isfinite(gate[si]):
            gating = True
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
    x_prev = x_state.copy()
    S_prev = S_state.copy()
    S = S_prev.copy()
    # V⁻¹ of the observed rows is recomputed only when the observed set changes (with complete
    # data: once per trial instead of an nR x nR inversion per frame)
    obs_prev = np.zeros(nR, dtype=np.bool_)
    Vinv = np.zeros((0, 0))
    have_vinv = False
    for t in range(t0, t1):
        y = Y[t]
        P = S_prev + Rb
        Pinv = np.linalg.inv(P)
        Pinv = 0.5 * (Pinv + Pinv.T)
        xt = x_prev.copy()
        xt_b = xt[block]
        _residual_into(y, xt, parent, joint, axis, x_start, x_end, cpl, cpl_tab, col_of, col_end,
                       sens_seg, sens_type, y_start, r_start, JAC, r, pred, J, p, q, Rw, Jp, Jw)
        obs = ~np.isnan(r)
        if gating:
            _gate_sensors(r, J, P, V, obs, r_start, zero_cols, gate, gate_median, max_gated, gated_run,
                          recent, n_recent, Gated[t])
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
            if nrot == 0:
                x[block] = xt_b - S @ (JtV @ ro)
            else:  # at x̃ the prior's D is the identity: the same step, applied by retraction
                x[block] = _nb_state_retract(xt_b, -(S @ (JtV @ ro)), rot_b)
            _residual_into(y, x, parent, joint, axis, x_start, x_end, cpl, cpl_tab, col_of,
                           col_end, sens_seg, sens_type, y_start, r_start, NOJAC, r, pred, J, p, q, Rw, Jp, Jw)
            ro = r[idx].copy()
            if nrot == 0:
                d = x[block] - xt_b
            else:
                d = _nb_state_minus(x[block], xt_b, rot_b)
            c = _quad(ro, Vinv) + _quad(d, Pinv)
            Iters[t] = 1
        else:
            x = xt.copy()
            c = _quad(ro, Vinv)
            it = 0
            fresh = True  # r, pred hold the values at x (J always does)
            while it < max_iter:
                JtV = np.ascontiguousarray(Jo.T) @ Vinv
                if nrot == 0:
                    g = Pinv @ (x[block] - xt_b) + JtV @ ro
                    H = Pinv + JtV @ Jo
                else:
                    d = _nb_state_minus(x[block], xt_b, rot_b)
                    Hp, gp = _prior_on_manifold(Pinv, d, rot_b)
                    g = gp + JtV @ ro
                    H = Hp + JtV @ Jo
                dx = -np.linalg.solve(H, g)
                s = 1.0
                accepted = False
                cn = c
                xn = x.copy()
                while s >= min_step:
                    if nrot == 0:
                        xn[block] = x[block] + s * dx
                    else:
                        xn[block] = _nb_state_retract(x[block], s * dx, rot_b)
                    _residual_into(y, xn, parent, joint, axis, x_start, x_end, cpl, cpl_tab, col_of,
                                   col_end, sens_seg, sens_type, y_start, r_start, NOJAC, r, pred,
                                   J, p, q, Rw, Jp, Jw)
                    fresh = False
                    rn = r[idx]
                    if nrot == 0:
                        cn = _quad(rn, Vinv) + _quad(xn[block] - xt_b, Pinv)
                    else:
                        cn = _quad(rn, Vinv) + _quad(_nb_state_minus(xn[block], xt_b, rot_b), Pinv)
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
                _residual_into(y, x, parent, joint, axis, x_start, x_end, cpl, cpl_tab, col_of,
                               col_end, sens_seg, sens_type, y_start, r_start, JAC, r, pred, J, p, q, Rw, Jp, Jw)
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
                _residual_into(y, x, parent, joint, axis, x_start, x_end, cpl, cpl_tab, col_of,
                               col_end, sens_seg, sens_type, y_start, r_start, NOJAC, r, pred, J, p, q, Rw,
                               Jp, Jw)
            if nrot == 0:
                H = Pinv + np.ascontiguousarray(Jo.T) @ Vinv @ Jo
            else:  # the tangent-space covariance at the final x
                Hp, _ = _prior_on_manifold(Pinv, _nb_state_minus(x[block], xt_b, rot_b), rot_b)
                H = Hp + np.ascontiguousarray(Jo.T) @ Vinv @ Jo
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
    x_state[:] = x_prev
    S_state[:, :] = S_prev


#: Frames of recent innovations per sensor whose median scales the gate (see _gate_sensors).
_GATE_WINDOW = 25


@njit(cache=True)
def _median_of_first(a, k):
    """``np.median(a[:k])`` for the gate's short windows (k <= _GATE_WINDOW), by insertion sort
    of a copy: the same number, without compiling numba's general median (partition/select
    kernels, ~3 s of the first run's compilation)."""
    b = np.empty(k)
    for i in range(k):
        v = a[i]
        j = i - 1
        while j >= 0 and b[j] > v:
            b[j + 1] = b[j]
            j -= 1
        b[j + 1] = v
    h = k // 2
    if k % 2 == 1:
        return b[h]
    return 0.5 * (b[h - 1] + b[h])


@njit(cache=True)
def _gate_sensors(r, J, P, V, obs, r_start, zero_cols, gate, gate_median, max_gated, gated_run,
                  recent, n_recent, gated_t):
    """Innovation gating at the prior mean: sensor s is left out of this frame when

        d² = r_sᵀ (J_s P J_sᵀ + V_ss)⁻¹ r_s > c_s · gate[s],
        c_s = max(1, median(d² over the sensor's last _GATE_WINDOW frames) / gate_median[s])

    (over its observed rows; ``gate`` = the χ² quantile of its rows at the tail probability,
    ``gate_median`` the χ² median), so a gross error cannot drag the state away, while a motion
    or noise model that is simply too tight (innovations persistently larger than predicted)
    scales the gate up instead of rejecting good data. A sensor rejected for more than
    ``max_gated`` frames in a row is accepted again: then it is the state that is wrong."""
    nR = r.size
    nb = J.shape[1]
    n_sens = r_start.size
    for si in range(n_sens):
        if not np.isfinite(gate[si]):
            continue
        r0 = r_start[si]
        r1 = r_start[si + 1] if si + 1 < n_sens else nR
        rows = np.empty(r1 - r0, dtype=np.int64)
        m = 0
        for a in range(r0, r1):
            if obs[a]:
                rows[m] = a
                m += 1
        if m == 0:
            continue
        Js = np.empty((m, nb))
        rs = np.empty(m)
        for a in range(m):
            Js[a] = J[rows[a]]
            rs[a] = r[rows[a]]
        for c in zero_cols:
            Js[:, c] = 0.0
        Sinn = Js @ P @ np.ascontiguousarray(Js.T)
        for a in range(m):
            for b in range(m):
                Sinn[a, b] += V[rows[a], rows[b]]
        d2 = rs @ np.linalg.solve(Sinn, rs)
        c = 1.0
        k = min(n_recent[si], recent.shape[1])
        if k > 0:
            c = max(1.0, _median_of_first(recent[si], k) / gate_median[si])
        if np.isfinite(d2):
            recent[si, n_recent[si] % recent.shape[1]] = d2
            n_recent[si] += 1
        if d2 > c * gate[si] or not np.isfinite(d2):
            if gated_run[si] < max_gated:
                for a in range(m):
                    obs[rows[a]] = False
                gated_t[si] = True
                gated_run[si] += 1
            else:
                gated_run[si] = 0
        else:
            gated_run[si] = 0


@njit(cache=True)
def _prior_on_manifold(Pinv, d, rot):
    """``(Dᵀ P⁻¹ D, Dᵀ P⁻¹ d)`` with ``D = ∂(x ⊖ x̃)/∂δ``: the identity but for the 3 x 3 blocks
    ``J_r⁻¹(d_v)`` of the rotation triplets at ``rot``. Only those rows and columns change, so
    this costs O(n · n_rot) instead of the O(n³) of dense products (the five-finger hand's
    filter: 116 entries, 10 Gauss-Newton steps a frame)."""
    n = d.size
    M = Pinv.copy()  # becomes P⁻¹ D: columns of the blocks times J
    Jb = np.zeros((3, 3))
    blocks = np.empty((rot.size, 3, 3))
    for k in range(rot.size):
        Jb[:, :] = 0.0
        _nb_minus_jacobian_block(d, rot[k], Jb)
        blocks[k] = Jb
        i = rot[k]
        M[:, i:i + 3] = np.ascontiguousarray(Pinv[:, i:i + 3]) @ Jb
    H = M.copy()  # becomes Dᵀ P⁻¹ D: rows of the blocks times Jᵀ
    v = Pinv @ d
    g = v.copy()
    for k in range(rot.size):
        i = rot[k]
        JbT = np.ascontiguousarray(blocks[k].T)
        H[i:i + 3, :] = JbT @ np.ascontiguousarray(M[i:i + 3, :])
        g[i:i + 3] = JbT @ v[i:i + 3]
    for a in range(n):  # symmetric up to rounding
        for b in range(a + 1, n):
            h = 0.5 * (H[a, b] + H[b, a])
            H[a, b] = h
            H[b, a] = h
    return H, g


@njit(cache=True)
def _nb_minus_jacobian_block(d, i, out):
    """The 3 x 3 block J_r⁻¹(d[i:i+3]) of :func:`.manifold._nb_minus_jacobian`."""
    tmp = _nb_minus_jacobian(d[i:i + 3].copy(), np.zeros(1, np.int64))
    out[:, :] = tmp


@njit(cache=True)
def _observed_block(J, idx, zero_cols):
    """``J[idx]`` (the observed rows), contiguous, with the columns ``zero_cols`` set to zero."""
    out = np.empty((idx.size, J.shape[1]))
    for a in range(idx.size):
        out[a] = J[idx[a]]
    for c in zero_cols:
        out[:, c] = 0.0
    return out


#: Seconds of compiled work between two returns to Python: the filter loop runs in chunks of
#: frames sized to about this much time, so Ctrl-C stops it within a fraction of a second.
CHUNK_SECONDS = 0.1
#: Frames of the first chunk (then sized by the time the previous chunk took).
_FIRST_CHUNK = 8
_MAX_CHUNK = 20000


def kernels_ready() -> bool:
    """Whether the filters' compiled loop is loaded in this process (so a call in a worker
    thread compiles nothing: Ctrl-C in numba's compiler is only handled in the main thread)."""
    return bool(_filter_kernel.signatures)


def _run_kernel(Y, x0, S0, block, args):
    """:func:`_filter_kernel` over all frames of ``Y``, in chunks of frames that each take about
    :data:`CHUNK_SECONDS`, returning to Python in between (where Ctrl-C is raised,
    :class:`_DeferredInterrupt`). The frame-to-frame state is carried by the kernel's in-place
    arrays, so the result is bit for bit that of a single call (``tests/test_interrupts.py``).
    Returns X, Err (of the block), Res, Pred, Cost, S (of the block, last frame), Iters, Obs,
    Gated."""
    import time

    T, nY = Y.shape
    nb = block.size
    V, gate = args[1], args[-3]  # (R, V, ..., gate, gate_median, max_gated): one gate per sensor
    nR, n_sens = V.shape[0], gate.size
    x_state = np.array(x0, dtype=float, copy=True)
    S_state = np.ascontiguousarray(S0[np.ix_(block, block)])
    gated_run = np.zeros(n_sens, dtype=np.int64)
    recent = np.zeros((n_sens, _GATE_WINDOW))  # last normalised innovations d² of each sensor
    n_recent = np.zeros(n_sens, dtype=np.int64)
    out = (np.empty((T, x_state.size)), np.empty((T, nb)), np.empty((T, nR)), np.empty((T, nY)),
           np.empty(T), np.zeros(T, dtype=np.int64), np.zeros((T, nR), dtype=np.bool_),
           np.zeros((T, n_sens), dtype=np.bool_))
    state = (x_state, S_state, gated_run, recent, n_recent)
    # compile (or load from the cache) with Ctrl-C raised at once in numba's compiler (Python
    # code); a zero-frame call changes nothing
    with _DeferredInterrupt(immediate=True):
        _filter_kernel(Y, 0, 0, *args, *state, *out)
    t, n = 0, _FIRST_CHUNK
    with _DeferredInterrupt() as interrupt:
        while t < T:
            t1 = min(T, t + n)
            tic = time.perf_counter()
            saved = tuple(a.copy() for a in state)
            try:
                _filter_kernel(Y, t, t1, *args, *state, *out)
            except np.linalg.LinAlgError as exc:  # a singular P, H or V block in some frame
                raise _singular_frame(Y, t, t1, args, saved, out, exc) from None
            elapsed = time.perf_counter() - tic
            interrupt.check()
            raise_if_cancelled()  # in a worker thread whose caller stopped (graph.overlap)
            n = int(min(_MAX_CHUNK, max(1, (t1 - t) * CHUNK_SECONDS / max(elapsed, 1e-6))))
            t = t1
    X, Err, Res, Pred, Cost, Iters, Obs, Gated = out
    return X, Err, Res, Pred, Cost, S_state, Iters, Obs, Gated


def _singular_frame(Y, t0, t1, args, saved, out, exc) -> DataShapeError:
    """The error for a LinAlgError in frames ``t0 .. t1-1``: re-runs them one at a time from the
    saved state to name the frame."""
    state = tuple(a.copy() for a in saved)
    t = t0
    try:
        for t in range(t0, t1):
            _filter_kernel(Y, t, t + 1, *args, *state, *out)
    except np.linalg.LinAlgError:
        pass
    return DataShapeError(
        f"frame {t + 1}: the filter's matrices became numerically singular ({exc}); the prior or "
        "noise scales are too far apart for float64 (e.g. a datV of 1e-12 against a datS of 1e10): "
        "give S0, R and V variances within about 1e12 of each other, or use smooth()")


def check_has_sensors(model: KinematicModel, what: str) -> None:
    """A :class:`~mocap_graph.errors.ModelError` for a model without sensors (nothing to
    estimate from; a model of only a root has no entries either)."""
    if model.n_sensors == 0:
        raise ModelError(f"the {what} needs measurements, but {model!r} has no sensors; add a "
                         "position, quaternion or goniometer sensor")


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

    ``config.rotations`` chooses how rotation joints are updated (module docstring); with
    ``"manifold"``, ``Err`` and ``S_last`` of rotation joints are tangent-space quantities
    (radians about the segment's own axes).
    """
    cfg = config or FilterConfig()
    Y = check_measurements(model, Y, min_frames=1)
    check_has_sensors(model, "filter")
    pr = check_priors(model, priors)
    if model.n_known:  # known entries: prior conditioned on them, zero variance (model.py)
        pr = Priors(pr.x0, model.condition_on_known(pr.S0), model.condition_on_known(pr.R), pr.V)
    active = model.active_mask(mode)
    a_idx = np.flatnonzero(active)
    i_idx = np.flatnonzero(~active)
    coupled = bool(np.any(pr.S0[np.ix_(a_idx, i_idx)] != 0) or np.any(pr.R[np.ix_(a_idx, i_idx)] != 0)
                   or np.any(pr.S0[np.ix_(i_idx, a_idx)] != 0) or np.any(pr.R[np.ix_(i_idx, a_idx)] != 0))
    if coupled or i_idx.size == 0:  # known entries stay out of the algebra (zero prior variance)
        block = np.flatnonzero(~model.known)
        zero_cols = np.flatnonzero(~active[block])
    else:
        block, zero_cols = a_idx, np.zeros(0, np.int64)
    block = np.ascontiguousarray(block, dtype=np.int64)
    # the filter inverts P = S + R every frame: an entry of the block with no prior variance
    # makes the first P singular (S0 = R = 0 gave a LinAlgError from the compiled loop)
    c_diag = np.diag(pr.S0)[block] + np.diag(pr.R)[block]
    if np.any(c_diag <= 0):
        i = int(block[np.flatnonzero(c_diag <= 0)[0]])
        raise DataShapeError(
            f"S0 + R must be positive on every entry the filter estimates: entry {i + 1} "
            f"({model.state_names[i]}) has prior variance S0 + R = {np.diag(pr.S0)[i] + np.diag(pr.R)[i]:g} "
            "(the filter inverts P = S + R every frame); give it a positive variance, or make it "
            "known in the model, or leave it out with mode")
    check_scales(model, pr, block)
    zero_cols = np.ascontiguousarray(zero_cols, dtype=np.int64)
    k = kernel_arrays(model, cfg.rotations)
    col_of, col_end = column_map(model, block)
    rot_b = (rotation_triplets(block, model.x_start[model.joint == 4]) if cfg.rotations == "manifold"
             else np.zeros(0, np.int64))
    gate = np.full(model.n_sensors, np.inf)
    gate_median = np.ones(model.n_sensors)
    if cfg.gate is not None and model.n_sensors:
        from scipy.stats import chi2

        rows = np.diff(np.append(model.r_start, model.nR))
        gate[:] = chi2.isf(cfg.gate, rows)
        gate_median[:] = chi2.ppf(0.5, rows)
    with single_threaded_blas():
        X, Err_b, Res, Pred, Cost, S_b, Iters, Obs, Gated = _run_kernel(
            Y, pr.x0, pr.S0, block,
            (pr.R, pr.V, block, zero_cols, k.parent, k.joint, k.axis, k.x_start, k.x_end, k.coupling,
             k.coupling_table, col_of, col_end, k.sensor_segments, k.sensor_type, k.y_start, k.r_start, bool(ekf),
             int(cfg.max_iter), float(cfg.rel_tol), float(cfg.min_step), float(cfg.step_factor),
             rot_b, gate, gate_median, int(cfg.max_gated)))
    if block.size == model.nX:
        return FilterOutput(X, Err_b, Res, Pred, Cost, S_b, Iters, Obs, Gated)
    # reassemble the full covariance: the entries outside the block grew by R each frame (known
    # entries: 0), no cross terms
    T = Y.shape[0]
    out_idx = np.setdiff1d(np.arange(model.nX), block)
    S = pr.S0 + T * pr.R
    S[np.ix_(block, out_idx)] = 0.0
    S[np.ix_(out_idx, block)] = 0.0
    S[np.ix_(block, block)] = S_b
    Err = np.empty((T, model.nX))
    Err[:, block] = Err_b
    frames = np.arange(1, T + 1)[:, None]
    Err[:, out_idx] = np.sqrt(np.maximum(np.diag(pr.S0)[out_idx] + frames * np.diag(pr.R)[out_idx], 0.0))
    return FilterOutput(X, Err, Res, Pred, Cost, S, Iters, Obs, Gated)


#: Measurement χ² per observed row above which a fit is reported as far worse than the noise
#: model (residuals twice the assumed noise); the smoother's ``divergence_chi2`` default.
MISFIT_CHI2 = 4.0


def filter_doubts(model: KinematicModel, out: FilterOutput, V: np.ndarray, method: str) -> list[str]:
    """What a filter run should warn about: samples gated as outliers, and a fit far worse than
    the noise model (measurement χ² per observed row, ``Σ r²/V_ii / n``, above
    :data:`MISFIT_CHI2`)."""
    notes = []
    with np.errstate(invalid="ignore"):
        z2 = out.residual**2 / np.diag(V)[None, :]
    n = int(np.count_nonzero(~np.isnan(z2)))
    chi2 = float(np.nansum(z2)) / max(n, 1)
    if n and chi2 > MISFIT_CHI2:
        notes.append(f"the {method} fits the data far worse than the noise model: measurement χ² per "
                     f"observed row {chi2:.3g} > {MISFIT_CHI2:g} (residuals about {np.sqrt(chi2):.2g}x the "
                     "assumed noise): check the model, the noise levels V and the data")
    if out.gated is not None and out.gated.any():
        per = out.gated.sum(axis=0)
        names = model.sensor_names()
        worst = ", ".join(f"{names[s]} ({int(per[s])})" for s in np.argsort(-per)[:3] if per[s])
        notes.append(f"the {method} left out {int(per.sum())} sensor samples as outliers (innovation "
                     f"gate; most: {worst}); see Estimate.info['outliers']; FilterConfig(gate=None) "
                     "fits every sample")
    return notes


def _to_estimate(model: KinematicModel, out: FilterOutput, method: str, mode: int, priors: Priors,
                 cfg: FilterConfig):
    import warnings

    from .errors import MocapGraphWarning
    from .results import Estimate

    notes = filter_doubts(model, out, priors.V, method)
    if cfg.warn:
        for msg in notes:
            warnings.warn(msg, MocapGraphWarning, stacklevel=3)
    return Estimate(model=model, method=method, X=out.X, Err=out.Err, residual=out.residual,
                    prediction=out.prediction, cost=out.cost, S_last=out.S_last,
                    iterations=out.iterations, info={"mode": mode, "priors": priors,
                                                     "observed": out.observed,
                                                     "outliers": out.gated,
                                                     "warnings": notes,
                                                     "rotations": cfg.rotations})


def gauss_newton_filter(model: KinematicModel, Y, priors: Priors, *, mode: int = 3,
                        config: FilterConfig | None = None):
    """The original's Gauss-Newton filter (``estimate``) on ``Y`` (T, nY) -> :class:`Estimate`."""
    cfg = config or FilterConfig()
    out = run_filter(model, Y, priors, mode=mode, ekf=False, config=cfg)
    return _to_estimate(model, out, "gauss-newton filter", mode, priors, cfg)


def extended_kalman_filter(model: KinematicModel, Y, priors: Priors, *, mode: int = 3,
                           config: FilterConfig | None = None):
    """The original's EKF (``estimate_ekf``) on ``Y`` (T, nY) -> :class:`Estimate`. Of
    ``config`` only ``rotations`` applies (the EKF takes one step per frame, no line search)."""
    cfg = config or FilterConfig()
    out = run_filter(model, Y, priors, mode=mode, ekf=True, config=cfg)
    return _to_estimate(model, out, "extended Kalman filter", mode, priors, cfg)
