"""The factor graph of a trial (or of several trials of one subject) and its linearisation.

Variables: ``X_k`` — the active time-varying entries at frame k, one per frame and
trial — and ``W`` — the active constant entries, one for all frames and trials. Entries that
``mode`` does not estimate are fixed at ``x0``.

Factors, each a whitened residual ``e`` with cost ``½‖e‖²``:

- prior on the constants: ``e = L_w⁻¹ (W - x0_w)``, ``L_w L_wᵀ = C_ww``;
- prior on each trial's first frame given the constants:
  ``e = L_c⁻¹ (X_1 - x0_p - K (W - x0_w))`` with ``K = C_pw C_ww⁻¹``,
  ``L_c L_cᵀ = C_pp - K C_wp``; together the two are the joint prior ``N(x0, C)`` with
  ``C = S0 + R`` on the active entries (conditioned on the inactive ones at ``x0``). Splitting it
  lets several trials share one prior on ``W``;
- Brownian motion: ``e = L_Q⁻¹ (X_{k+1} - X_k)``, ``Q = R`` on the active time-varying entries;
- measurement, per frame: ``e = L_V⁻¹ r`` over the rows observed in that frame (the
  missing-data rule of :mod:`..residuals`), ``L_V L_Vᵀ = V`` restricted to those rows.

Rotation joints (``rotations="manifold"``, ``docs/rotations.md``). Their three entries in
``X_k`` / ``W`` are the chart ``v = Log(R)`` (``|v| <= π``); every difference above becomes the
manifold minus ``⊖`` (:mod:`..manifold`: ``v ⊖ v_ref = Log(Exp(v_ref)ᵀ Exp(v))``, plain
subtraction on the other entries), e.g. the Brownian factor ``e = L_Q⁻¹ (X_{k+1} ⊖ X_k)``, and
every Jacobian is with respect to the local right perturbation (``x ⊕ δ``): ``J_r⁻¹(d)`` on the
later / measured value and ``-J_l⁻¹(d)`` on the reference, and the measurement Jacobians from
the kinematics' local form. Steps are applied by :meth:`GraphProblem.retract`; marginal
covariances are tangent-space covariances at the estimate. With ``"additive"`` (the seed's
rotation vector) every ``⊖`` is a subtraction and every ``D`` the identity.

The objective is the negative log posterior up to a constant, ``F = ½ Σ ‖e‖²``.

Two equivalent ways to linearise:

- :func:`build_nonlinear_graph` makes a ``gtsam.NonlinearFactorGraph`` of ``CustomFactor`` s —
  the general, extensible form (add your own factors, robust noise models);
- :meth:`GraphProblem.frame_factors` builds the same linear factors in bulk: Jacobians of a
  block of frames from one compiled call, turned directly into ``JacobianFactor`` s. It avoids
  one Python callback per factor (~10 µs each plus the Jacobian) and is what the solvers use
  (:meth:`GraphProblem.linearize` assembles the whole graph from it). ``tests/test_graph_factors.py`` checks that both give the same
  information matrix.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gtsam
import numpy as np
import scipy.linalg

from ..errors import DataShapeError, ModelError, OptionError
from ..kinematics import check_rotations, column_map, kernel_arrays
from ..manifold import right_jacobian, rotation_triplets, state_minus, state_minus_jacobians, state_retract
from ..model import Category, KinematicModel
from ..priors import Priors, check_priors, check_scales
from ..residuals import batch_residuals, check_measurements

__all__ = ["W_KEY", "GraphProblem", "RobustLoss", "build_nonlinear_graph"]

#: Key of the constants' variable; frame variables are 0 .. (total frames - 1).
W_KEY = 2**62


def _chol_inv(C: np.ndarray, what: str, names) -> np.ndarray:
    """``L⁻¹`` for ``C = L Lᵀ``; a clear error naming the entry when ``C`` is not positive definite."""
    if C.size == 0:
        return np.zeros((0, 0))
    d = np.diag(C)
    if np.any(d <= 0):
        i = int(np.flatnonzero(d <= 0)[0])
        raise OptionError(f"{what} must be positive definite: the variance of {names[i]!r} is {d[i]:g}. "
                          "The smoother needs a positive prior and Brownian variance for every "
                          "estimated entry; give it one, or fix the entry (mode) or make it constant.")
    try:
        L = np.linalg.cholesky(C)
    except np.linalg.LinAlgError:
        raise OptionError(f"{what} is not positive definite") from None
    return scipy.linalg.solve_triangular(L, np.eye(C.shape[0]), lower=True)


@dataclass(frozen=True)
class RobustLoss:
    """A robust loss on each sensor's whitened residual (iteratively reweighted).

    ``kind``: ``"huber"`` or ``"cauchy"``; ``scale``: the threshold ``k`` in units of the noise
    standard deviation, applied to ``|e_s|``, the norm of a sensor's whitened residual.
    Huber ``ρ(u) = u²/2`` for ``u ≤ k``, ``k u - k²/2`` beyond; Cauchy ``ρ(u) = k²/2 log(1 + u²/k²)``.
    """

    kind: str = "huber"
    scale: float = 3.0

    def __post_init__(self) -> None:
        if not isinstance(self.kind, str) or self.kind not in ("huber", "cauchy"):
            raise OptionError(f"robust loss kind must be 'huber' or 'cauchy', got {self.kind!r}")
        if isinstance(self.scale, (bool, np.bool_)) or not isinstance(self.scale, (int, float, np.integer, np.floating)) \
                or not np.isfinite(self.scale):
            raise OptionError(f"robust loss scale must be a finite number, got {self.scale!r}")
        if self.scale <= 0:
            raise OptionError(f"robust loss scale must be positive, got {self.scale}")

    def rho(self, u: np.ndarray) -> np.ndarray:
        k = self.scale
        if self.kind == "huber":
            return np.where(u <= k, 0.5 * u**2, k * u - 0.5 * k**2)
        return 0.5 * k**2 * np.log1p((u / k) ** 2)

    def weight(self, u: np.ndarray) -> np.ndarray:
        """IRLS weight ``ρ'(u)/u``."""
        k = self.scale
        if self.kind == "huber":
            return np.where(u <= k, 1.0, k / np.maximum(u, 1e-300))
        return 1.0 / (1.0 + (u / k) ** 2)


@dataclass(eq=False)
class Linearization:
    """Whitened residuals and Jacobians of every frame at one linearisation point.

    ``e_meas`` (T, nR), ``A_meas`` (T, nR, nPa), ``B_meas`` (T, nR, nWa): measurement rows (zero
    on unobserved rows); ``weights`` (T, nS) robust weights (ones without a robust loss).
    """

    e_meas: np.ndarray
    A_meas: np.ndarray  #: empty when evaluated without Jacobians
    B_meas: np.ndarray
    weights: np.ndarray
    prediction: np.ndarray
    residual: np.ndarray


@dataclass(eq=False)
class FrameBlock:
    """Frames ``start .. stop-1`` of a trial linearised (:meth:`GraphProblem.linearize_frames`):
    the measurement rows ``lin`` and, with frame variables, the Brownian residuals ``e_brown``
    and blocks ``A_prev``, ``A_next`` of the links from frame ``max(start, 1) - 1`` on."""

    trial: int
    start: int
    stop: int
    lin: Linearization
    e_brown: np.ndarray | None
    A_prev: np.ndarray | None
    A_next: np.ndarray | None


@dataclass(eq=False)
class GraphProblem:
    """One subject: a model, priors, ``mode`` and one or more trials sharing the constants.

    ``Ys`` is a list of (T_i, nY) measurement arrays. Frame variables are numbered trial after
    trial (frame j of trial i has key ``offsets[i] + j``); the constants have key :data:`W_KEY`.
    Build with :meth:`create`.
    """

    model: KinematicModel
    priors: Priors
    mode: int
    Ys: list[np.ndarray]
    robust: RobustLoss | None = None
    rotations: str = "additive"
    #: positions of the manifold rotation triplets within X_k (``p_idx``) and W (``w_idx``)
    rot_p: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64), repr=False)
    rot_w: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64), repr=False)
    # computed in create()
    p_idx: np.ndarray = field(default_factory=lambda: np.zeros(0, int), repr=False)  # active tv indices
    w_idx: np.ndarray = field(default_factory=lambda: np.zeros(0, int), repr=False)  # active constants
    offsets: np.ndarray = field(default_factory=lambda: np.zeros(0, int), repr=False)
    Lw_inv: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)), repr=False)
    Lc_inv: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)), repr=False)
    K: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)), repr=False)
    LQ_inv: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)), repr=False)
    x0: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    _whiten: list = field(default_factory=list, repr=False)
    _columns: tuple = field(default=(), repr=False)  # Jacobian column map of the active entries

    # ------------------------------------------------------------------ construction
    @classmethod
    def create(cls, model: KinematicModel, Ys, priors: Priors, *, mode: int = 3,
               robust: RobustLoss | None = None, rotations: str = "manifold") -> GraphProblem:
        """The problem of trials ``Ys`` (list of (T_i, nY)); ``rotations``: ``"manifold"`` or
        ``"additive"`` (module docstring)."""
        check_rotations(rotations)
        if isinstance(Ys, np.ndarray):
            Ys = [Ys]
        Ys = list(Ys)
        many = len(Ys) > 1
        Ys = [check_measurements(model, Y, min_frames=1, what=f"trial {i + 1}" if many else "measurements")
              for i, Y in enumerate(Ys)]
        if not Ys:
            raise DataShapeError("no trials given")
        if model.n_sensors == 0:
            raise ModelError(f"the smoother needs measurements, but {model!r} has no sensors; add a "
                             "position, quaternion or goniometer sensor")
        pr = check_priors(model, priors)
        if model.n_known:  # known entries: prior conditioned on them, zero variance (model.py)
            pr = Priors(pr.x0, model.condition_on_known(pr.S0), model.condition_on_known(pr.R), pr.V)
        active = model.active_mask(mode)
        tv = model.state_type == Category.TIME_VARYING
        p_idx = np.flatnonzero(active & tv)
        w_idx = np.flatnonzero(active & ~tv)
        inact = np.flatnonzero(~active & ~model.known)  # known ones are already conditioned on
        names = model.state_names
        C = pr.S0 + pr.R
        A = np.concatenate([p_idx, w_idx])
        check_scales(model, pr, A)
        C_AA = C[np.ix_(A, A)]
        if inact.size:
            # condition the prior on the inactive entries being exactly at x0 (mean unchanged)
            C_AI = C[np.ix_(A, inact)]
            C_II = C[np.ix_(inact, inact)]
            if np.any(C_AI != 0):
                C_AA = C_AA - C_AI @ np.linalg.solve(C_II, C_AI.T)
        npa = p_idx.size
        C_pp, C_pw, C_ww = C_AA[:npa, :npa], C_AA[:npa, npa:], C_AA[npa:, npa:]
        Lw_inv = _chol_inv(C_ww, "the constants' prior covariance S0 + R", [names[i] for i in w_idx])
        if w_idx.size and npa:
            K = C_pw @ np.linalg.inv(C_ww)
            C_cond = C_pp - K @ C_pw.T
        else:
            K = np.zeros((npa, w_idx.size))
            C_cond = C_pp
        Lc_inv = _chol_inv(0.5 * (C_cond + C_cond.T), "the first frame's prior covariance S0 + R",
                           [names[i] for i in p_idx])
        Q = pr.R[np.ix_(p_idx, p_idx)]
        LQ_inv = _chol_inv(Q, "the Brownian covariance R", [names[i] for i in p_idx])
        if w_idx.size and np.any(pr.R[np.ix_(w_idx, w_idx)] != 0):
            raise OptionError("R must be zero on the constants in the smoother (one variable holds "
                              "them for all frames); make a drifting parameter time-varying instead")
        offsets = np.concatenate([[0], np.cumsum([Y.shape[0] for Y in Ys])[:-1]]).astype(np.int64)
        if rotations == "manifold":
            starts = model.x_start[model.joint == 4]
            rot_p, rot_w = rotation_triplets(p_idx, starts), rotation_triplets(w_idx, starts)
        else:
            rot_p, rot_w = np.zeros(0, np.int64), np.zeros(0, np.int64)
        prob = cls(model=model, priors=pr, mode=int(mode), Ys=Ys, robust=robust,
                   rotations=rotations, rot_p=rot_p, rot_w=rot_w, p_idx=p_idx,
                   w_idx=w_idx, offsets=offsets, Lw_inv=Lw_inv, Lc_inv=Lc_inv, K=K, LQ_inv=LQ_inv,
                   x0=pr.x0.copy())
        prob._whiten = [prob._measurement_whitening(Y) for Y in Ys]
        union = np.union1d(p_idx, w_idx)
        col_of, col_end = column_map(model, union)
        prob._columns = (col_of, col_end, np.searchsorted(union, p_idx), np.searchsorted(union, w_idx))
        return prob

    @property
    def nPa(self) -> int:
        return int(self.p_idx.size)

    @property
    def nWa(self) -> int:
        return int(self.w_idx.size)

    @property
    def n_trials(self) -> int:
        return len(self.Ys)

    def frame_keys(self, trial: int) -> np.ndarray:
        return self.offsets[trial] + np.arange(self.Ys[trial].shape[0])

    def ordering(self) -> gtsam.Ordering:
        """Frames in time order, trial after trial, then the constants last (constants first is
        60x slower; last keeps every clique small)."""
        o = gtsam.Ordering()
        if self.nPa:
            for i in range(self.n_trials):
                for k in self.frame_keys(i):
                    o.push_back(int(k))
        if self.nWa:
            o.push_back(W_KEY)
        return o

    # ------------------------------------------------------------------ whitening of V
    def _measurement_whitening(self, Y: np.ndarray, compact: bool = True):
        """Per frame the whitening matrix of the observed rows, embedded in nR x nR with zero rows
        and columns for unobserved rows. Diagonal ``V`` (the usual case) is a per-row scale.

        Returns ``(scale (T, nR), None)`` for diagonal V, else ``(None, M)``: with ``compact``
        a :class:`BlockWhitening` (O(T · blocks) memory for a V that is block diagonal, e.g.
        per sensor), without it the dense ``M`` (T, nR, nR).
        """
        m = self.model
        V = self.priors.V
        # observed rows do not depend on the state: evaluate the NaN pattern at x0
        obs = _observed_rows(m, Y)
        if np.count_nonzero(V - np.diag(np.diag(V))) == 0:
            sd = np.sqrt(np.diag(V))
            return np.where(obs, 1.0 / sd, 0.0), None
        if compact:
            return None, BlockWhitening.build(V, obs, m.residual_names)
        M = np.zeros((Y.shape[0], m.nR, m.nR))
        cache: dict[bytes, np.ndarray] = {}
        for t in range(Y.shape[0]):
            key = obs[t].tobytes()
            if key not in cache:
                idx = np.flatnonzero(obs[t])
                Mi = np.zeros((m.nR, m.nR))
                if idx.size:
                    Mi[np.ix_(idx, idx)] = _chol_inv(V[np.ix_(idx, idx)], "V", [m.residual_names[i] for i in idx])
                cache[key] = Mi
            M[t] = cache[key]
        return None, M

    # ------------------------------------------------------------------ states
    def full_states(self, Xp: np.ndarray, w: np.ndarray) -> np.ndarray:
        """(T, nX) full states from the active time-varying part Xp (T, nPa) and constants w."""
        T = Xp.shape[0]
        X = np.tile(self.x0, (T, 1))
        X[:, self.p_idx] = Xp
        X[:, self.w_idx] = w
        return X

    def initial_values(self, X_trials: list[np.ndarray] | None = None, w=None):
        """Initial (Xp list, w): from full state trajectories (T_i, nX) if given, else x0."""
        if X_trials is None:
            Xp = [np.tile(self.x0[self.p_idx], (Y.shape[0], 1)) for Y in self.Ys]
        else:
            Xp = [np.ascontiguousarray(X[:, self.p_idx], dtype=float) for X in X_trials]
        w = self.x0[self.w_idx].copy() if w is None else np.asarray(w, float)[...].copy()
        return Xp, w

    def retract(self, Xp_list: list[np.ndarray], w: np.ndarray, dX: list[np.ndarray],
                dw: np.ndarray, scale: float = 1.0) -> tuple[list[np.ndarray], np.ndarray]:
        """The state after a step: ``X ⊕ s·dX`` per trial and ``w ⊕ s·dw``. Every solver moves
        the state through this one function: addition, and on manifold rotation triplets
        ``Log(Exp(v) Exp(s·δ))`` (:func:`..manifold.state_retract`)."""
        if self.rot_p.size:
            Xn = [state_retract(x, scale * d, self.rot_p) for x, d in zip(Xp_list, dX)]
        else:
            Xn = [x + scale * d for x, d in zip(Xp_list, dX)]
        wn = state_retract(w, scale * dw, self.rot_w) if self.rot_w.size else w + scale * dw
        return Xn, wn

    def retract_frame(self, x: np.ndarray, dx: np.ndarray) -> np.ndarray:
        """``x ⊕ dx`` for frame variables (nPa,) or (T, nPa)."""
        return state_retract(x, dx, self.rot_p) if self.rot_p.size else x + dx

    def retract_w(self, w: np.ndarray, dw: np.ndarray) -> np.ndarray:
        """``w ⊕ dw`` for the constants (nWa,)."""
        return state_retract(w, dw, self.rot_w) if self.rot_w.size else w + dw

    def minus_p(self, X: np.ndarray, X_ref: np.ndarray) -> np.ndarray:
        """``X ⊖ X_ref`` for frame variables (..., nPa)."""
        return state_minus(X, X_ref, self.rot_p) if self.rot_p.size else X - X_ref

    def minus_w(self, w: np.ndarray, w_ref: np.ndarray) -> np.ndarray:
        """``w ⊖ w_ref`` for the constants (nWa,)."""
        return state_minus(w, w_ref, self.rot_w) if self.rot_w.size else w - w_ref

    def minus_jacobians_p(self, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(∂d/∂δ_X, ∂d/∂δ_ref)`` (..., nPa, nPa) of ``d = X ⊖ X_ref`` (:mod:`..manifold`)."""
        return state_minus_jacobians(d, self.rot_p)

    def minus_jacobians_w(self, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(∂d/∂δ_w, ∂d/∂δ_ref)`` (nWa, nWa) of ``d = w ⊖ w_ref``."""
        return state_minus_jacobians(d, self.rot_w)

    def brownian(self, Xp: np.ndarray, jacobian: bool = False):
        """Whitened Brownian residuals ``e_k = L_Q⁻¹ (X_{k+1} ⊖ X_k)`` (T-1, nPa) of frames
        ``Xp`` (T, nPa), and with ``jacobian`` the blocks ``(A_prev, A_next)`` (T-1, nPa, nPa)
        on (δX_k, δX_{k+1}) (``-L_Q⁻¹`` and ``L_Q⁻¹`` without manifold rotations)."""
        d = self.minus_p(Xp[1:], Xp[:-1])
        e = d @ self.LQ_inv.T
        if not jacobian:
            return e
        n = d.shape[0]
        if not self.rot_p.size:
            return e, np.broadcast_to(-self.LQ_inv, (n,) + self.LQ_inv.shape), np.broadcast_to(self.LQ_inv, (n,) + self.LQ_inv.shape)
        Dn, Dp = self.minus_jacobians_p(d)
        return e, self.LQ_inv @ Dp, self.LQ_inv @ Dn

    # ------------------------------------------------------------------ evaluation
    def evaluate(self, trial: int, Xp: np.ndarray, w: np.ndarray, jacobian: bool = True) -> Linearization:
        """Whitened measurement residuals (and Jacobians) of one trial at (Xp, w)."""
        return self.evaluate_block(self.Ys[trial], self._whiten[trial], Xp, w, jacobian)

    def whitening(self, Y: np.ndarray):
        """The measurement whitening of frames ``Y`` (T, nY), for :meth:`evaluate_block`
        (dense ``(T, nR, nR)`` for a non-diagonal V: meant for a few frames at a time)."""
        return self._measurement_whitening(check_measurements(self.model, Y), compact=False)

    def evaluate_block(self, Y: np.ndarray, whitening, Xp: np.ndarray, w: np.ndarray,
                       jacobian: bool = True, robust: bool = True) -> Linearization:
        """Whitened residuals e = L_V⁻¹ r (T, nR) (zero on unobserved rows), robust-weighted
        unless ``robust=False``, and Jacobians ``A = ∂e/∂X`` (T, nR, nPa), ``B = ∂e/∂W``
        (T, nR, nWa) of frames ``Y``."""
        m = self.model
        k = kernel_arrays(m, self.rotations)
        X = self.full_states(Xp, w)
        if jacobian:
            # Jacobian columns of the estimated entries only (in state order); the inactive
            # ones (e.g. 186 of the gait model's 209 entries in mode 1) are never computed
            col_of, col_end, pos_p, pos_w = self._columns
            r, pred, J = batch_residuals(k, Y, X, True, (col_of, col_end))
        else:
            r, pred, J = batch_residuals(k, Y, X, False)
        missing = np.isnan(r)
        r0 = np.where(missing, 0.0, r)
        if jacobian and missing.any():
            J[missing] = 0.0  # a missing quaternion's Jacobian rows are NaN (they use y)
        scale, M = whitening
        if M is None:
            e = r0 * scale
        elif isinstance(M, BlockWhitening):
            e = M.apply(r0)
        else:
            e = np.einsum("tij,tj->ti", M, r0)
        weights = np.ones((X.shape[0], m.n_sensors))
        loss = self.robust if robust else None
        if loss is not None:
            u = np.sqrt(np.add.reduceat(e**2, m.r_start, axis=1)) if m.n_sensors else weights
            weights = loss.weight(u)
        if not jacobian:
            return Linearization(e, np.zeros((0, 0, 0)), np.zeros((0, 0, 0)), weights, pred, r)
        A = J[:, :, pos_p]
        B = J[:, :, pos_w]
        if M is None:
            row_scale = scale
        elif isinstance(M, BlockWhitening):
            A, B = M.apply(A), M.apply(B)
            row_scale = np.ones_like(e)
        else:
            A = np.einsum("tij,tjk->tik", M, A)
            B = np.einsum("tij,tjk->tik", M, B)
            row_scale = np.ones_like(e)
        if loss is not None:
            sw = np.sqrt(weights)[:, m.residual_sensor]
            e = e * sw
            row_scale = row_scale * sw
        A *= row_scale[:, :, None]
        B *= row_scale[:, :, None]
        return Linearization(e, A, B, weights, pred, r)

    def prior_terms(self, Xp_first: np.ndarray, w: np.ndarray):
        """Whitened prior residuals: ``e_w = L_w⁻¹ (W ⊖ x0_w)`` (nWa,) and
        ``e_c = L_c⁻¹ (X_1 ⊖ x0_p - K (W ⊖ x0_w))`` (nPa,) at the trial's first frame."""
        dw = self.minus_w(w, self.x0[self.w_idx])
        e_w = self.Lw_inv @ dw
        e_c = (self.Lc_inv @ (self.minus_p(Xp_first, self.x0[self.p_idx]) - self.K @ dw)
               if self.nPa else np.zeros(0))
        return e_w, e_c

    def prior_jacobians(self, Xp_first: np.ndarray, w: np.ndarray):
        """Jacobians of :meth:`prior_terms` with respect to the local perturbations:
        ``(∂e_w/∂δW (nWa, nWa), ∂e_c/∂δX_1 (nPa, nPa), ∂e_c/∂δW (nPa, nWa))``."""
        Dw = self.minus_jacobians_w(self.minus_w(w, self.x0[self.w_idx]))[0] if self.rot_w.size else None
        Dp = (self.minus_jacobians_p(self.minus_p(Xp_first, self.x0[self.p_idx]))[0]
              if self.rot_p.size and self.nPa else None)
        Jw = self.Lw_inv if Dw is None else self.Lw_inv @ Dw
        Jcp = self.Lc_inv if Dp is None else self.Lc_inv @ Dp
        LcK = self.Lc_inv @ self.K
        Jcw = -LcK if Dw is None else -LcK @ Dw
        return Jw, Jcp, Jcw

    def objective_terms(self, Xp_list: list[np.ndarray], w: np.ndarray) -> dict[str, float]:
        """The objective's parts: ``prior``, ``motion`` (Brownian) and ``measurement``, each ½‖e‖²
        (the robust loss ρ replaces ½‖e_s‖² per sensor when set)."""
        m = self.model
        out = {"prior": 0.0, "motion": 0.0, "measurement": 0.0}
        e_w, _ = self.prior_terms(np.zeros(self.nPa), w)
        out["prior"] += 0.5 * float(e_w @ e_w)
        for i, Xp in enumerate(Xp_list):
            if self.nPa:
                _, e_c = self.prior_terms(Xp[0], w)
                out["prior"] += 0.5 * float(e_c @ e_c)
                d = self.brownian(Xp)
                out["motion"] += 0.5 * float(np.sum(d**2))
            lin = self.evaluate(i, Xp, w, jacobian=False)
            if self.robust is None or m.n_sensors == 0:
                out["measurement"] += 0.5 * float(np.sum(lin.e_meas**2))
            else:
                u = np.sqrt(np.add.reduceat(lin.e_meas**2, m.r_start, axis=1))
                out["measurement"] += float(np.sum(self.robust.rho(u)))
        return out

    def objective(self, Xp_list: list[np.ndarray], w: np.ndarray) -> float:
        """``F`` = negative log posterior up to a constant."""
        return float(sum(self.objective_terms(Xp_list, w).values()))

    def per_frame_cost(self, trial: int, Xp: np.ndarray, w: np.ndarray) -> np.ndarray:
        """(T,) each frame's share of ``F``: its measurement term, the Brownian term linking it
        to the previous frame, and (first frame) the prior; the constants' prior goes to the first
        frame of the first trial. Sums to ``F`` over frames and trials (without a robust loss)."""
        lin = self.evaluate(trial, Xp, w, jacobian=False)
        c = 0.5 * np.sum(lin.e_meas**2, axis=1)
        if self.nPa:
            d = self.brownian(Xp)
            c[1:] += 0.5 * np.sum(d**2, axis=1)
        e_w, e_c = self.prior_terms(Xp[0] if self.nPa else np.zeros(0), w)
        c[0] += 0.5 * float(e_c @ e_c) + (0.5 * float(e_w @ e_w) if trial == 0 else 0.0)
        return c

    # ------------------------------------------------------------------ bulk linearisation
    def prior_factor_w(self, w: np.ndarray, rhs: np.ndarray | None = None) -> gtsam.JacobianFactor | None:
        """The constants' prior ``‖L_w⁻¹ δW - b‖²`` linearised at ``w`` (None without constants);
        ``b = -e_w``, or ``-rhs`` when given (same Jacobian, another right-hand side)."""
        if not self.nWa:
            return None
        e_w, _ = self.prior_terms(np.zeros(self.nPa), w)
        if rhs is not None:
            e_w = np.asarray(rhs, float)
        Jw = self.prior_jacobians(np.zeros(self.nPa), w)[0]
        return gtsam.JacobianFactor(W_KEY, np.ascontiguousarray(Jw), -e_w, gtsam.noiseModel.Unit.Create(self.nWa))

    def frame_factors(self, trial: int, Xp: np.ndarray, w: np.ndarray, start: int, stop: int,
                      rhs: dict | None = None, damping: np.ndarray | None = None) -> list:
        """``JacobianFactor`` s of frames ``start .. stop-1`` of a trial, linearised at (Xp, w).

        Frame ``t > 0`` has a Brownian factor ``[-L_Q⁻¹, L_Q⁻¹]`` on (X_{t-1}, X_t) and a
        measurement factor ``[L_V⁻¹ J_p, L_V⁻¹ J_w]`` on (X_t, W); frame 0 has one factor on
        (X_1, W) stacking the prior on X_1 given W over its measurement rows. (Keeping the
        Brownian rows apart from the measurement rows saves storing and eliminating a zero
        block on W: 11% per iteration on the hand.) Only frames ``start-1 .. stop-1`` are
        evaluated, so a trial can be linearised chunk by chunk in bounded memory.

        ``rhs``: the same Jacobians with other right-hand sides ``b = -rhs[...]`` instead of the
        residuals: ``{"meas": (T, nR), "brown": (T-1, nPa), "prior_c": (nPa,)}`` of this trial
        (the smoother's second solve for the geodesic acceleration).

        ``damping``: the trial's per-frame Levenberg-Marquardt damping ``λ`` (T,); each frame
        with ``λ_t > 0`` gets one more factor ``√(λ_t D_t) δX_t = 0``, ``D_t`` the Marquardt
        diagonal of its information (:mod:`.trust_region`).
        """
        return self.factors_of(self.linearize_frames(trial, Xp, w, start, stop), Xp, w, rhs, damping)

    def linearize_frames(self, trial: int, Xp: np.ndarray, w: np.ndarray, start: int, stop: int) -> FrameBlock:
        """The numerical part of :meth:`frame_factors` (no GTSAM objects: compiled kernels and
        NumPy, so it can run in another thread while GTSAM eliminates the previous block)."""
        sc, M = self._whiten[trial]
        wh = (None if sc is None else sc[start:stop], None if M is None else M[start:stop])
        lin = self.evaluate_block(self.Ys[trial][start:stop], wh, Xp[start:stop], w)
        if self.nPa == 0:
            return FrameBlock(trial, start, stop, lin, None, None, None)
        first = max(start, 1)
        return FrameBlock(trial, start, stop, lin, *self.brownian(Xp[first - 1:stop], jacobian=True))

    def factors_of(self, fb: FrameBlock, Xp: np.ndarray, w: np.ndarray, rhs: dict | None = None,
                   damping: np.ndarray | None = None) -> list:
        """The ``JacobianFactor`` s of :meth:`frame_factors` from its :meth:`linearize_frames`."""
        npa, nwa, nR = self.nPa, self.nWa, self.model.nR
        trial, start, stop, lin = fb.trial, fb.start, fb.stop, fb.lin
        keys = self.frame_keys(trial)
        unit_m = gtsam.noiseModel.Unit.Create(nR)
        if npa == 0:
            e_m = lin.e_meas if rhs is None else rhs["meas"][start:stop]
            return [gtsam.JacobianFactor(W_KEY, lin.B_meas[i], -e_m[i], unit_m) for i in range(stop - start)]
        out = []
        b_meas = -lin.e_meas if rhs is None else -rhs["meas"][start:stop]
        first = max(start, 1)
        # frames first..stop-1
        e_brown, A_prev, A_next = fb.e_brown, fb.A_prev, fb.A_next
        assert e_brown is not None and A_prev is not None and A_next is not None  # frame variables
        b_brown = -e_brown if rhs is None else -rhs["brown"][first - 1:stop - 1]
        unit_b = gtsam.noiseModel.Unit.Create(npa)
        if start == 0:
            _, e_c = self.prior_terms(Xp[0], w)
            if rhs is not None:
                e_c = rhs["prior_c"]
            _, Jcp, Jcw = self.prior_jacobians(Xp[0], w)
            A0 = np.vstack([Jcp, lin.A_meas[0]])
            b0 = np.concatenate([-e_c, b_meas[0]])
            unit0 = gtsam.noiseModel.Unit.Create(npa + nR)
            if nwa:
                B0 = np.vstack([Jcw, lin.B_meas[0]])
                out.append(gtsam.JacobianFactor(int(keys[0]), A0, W_KEY, B0, b0, unit0))
            else:
                out.append(gtsam.JacobianFactor(int(keys[0]), A0, b0, unit0))
        for t in range(first, stop):
            i = t - start
            out.append(gtsam.JacobianFactor(int(keys[t - 1]), np.ascontiguousarray(A_prev[t - first]),
                                            int(keys[t]), np.ascontiguousarray(A_next[t - first]),
                                            b_brown[t - first], unit_b))
            if nwa:
                out.append(gtsam.JacobianFactor(int(keys[t]), lin.A_meas[i], W_KEY, lin.B_meas[i], b_meas[i], unit_m))
            else:
                out.append(gtsam.JacobianFactor(int(keys[t]), lin.A_meas[i], b_meas[i], unit_m))
        if damping is not None:
            out += self.damping_factors(fb, Xp.shape[0], damping)
        return out

    def damping_factors(self, fb: FrameBlock, n_frames: int, damping: np.ndarray) -> list:
        """The damping factors ``√(λ_t D_t) δX_t = 0`` of the damped frames of block ``fb`` (of a
        trial of ``n_frames``; :meth:`frame_factors`)."""
        from .trust_region import marquardt_diagonal

        start, stop, keys = fb.start, fb.stop, self.frame_keys(fb.trial)
        damped = start + np.flatnonzero(damping[start:stop] > 0)
        if not damped.size:
            return []
        links = (damped > 0).astype(float) + (damped < n_frames - 1)
        D = marquardt_diagonal(self, fb.lin.A_meas[damped - start], links)
        root = np.sqrt(damping[damped][:, None] * D)
        zero = np.zeros(self.nPa)
        unit_b = gtsam.noiseModel.Unit.Create(self.nPa)
        return [gtsam.JacobianFactor(int(keys[k]), np.diag(r), zero, unit_b) for k, r in zip(damped, root)]

    def linearize(self, Xp_list: list[np.ndarray], w: np.ndarray) -> gtsam.GaussianFactorGraph:
        """The whole Gauss-Newton linear system at (Xp, w) as one ``GaussianFactorGraph`` in the
        deltas: every frame's factor (:meth:`frame_factors`) and the constants' prior. The
        smoother eliminates it chunk by chunk instead (:func:`.smoother.solve_linear`)."""
        g = gtsam.GaussianFactorGraph()
        pw = self.prior_factor_w(w)
        if pw is not None:
            g.add(pw)
        for i, Xp in enumerate(Xp_list):
            for f in self.frame_factors(i, Xp, w, 0, Xp.shape[0]):
                g.add(f)
        return g


@dataclass(frozen=True, eq=False)
class BlockWhitening:
    """The measurement whitening of a non-diagonal ``V`` without a (T, nR, nR) array.

    The residual rows split into ``blocks``: the connected groups of ``V``'s non-zero pattern
    (one per sensor for a per-sensor V; one block for a dense V). ``V`` is block diagonal in
    them, so is its restriction to a frame's observed rows, and so is that restriction's
    whitening ``L⁻¹`` (``L Lᵀ = V_oo``): block ``b`` of a frame depends only on which of the
    block's rows are observed. Per block, ``mats[b]`` (P_b, n_b, n_b) holds the whitening of
    each distinct observed pattern (zero rows and columns for unobserved rows) and
    ``pattern[:, b]`` (T,) the pattern of each frame. Memory O(T · n_blocks + Σ P_b n_b²)
    instead of O(T · nR²) (``bench/bench_memory.py``); the products are those of the dense
    ``M`` without its zero blocks (``tests/test_hostile_inputs.py`` compares them).
    """

    blocks: tuple[np.ndarray, ...]
    mats: tuple[np.ndarray, ...]
    pattern: np.ndarray  #: (T, n_blocks) int

    @classmethod
    def build(cls, V: np.ndarray, obs: np.ndarray, names) -> BlockWhitening:
        from scipy.sparse.csgraph import connected_components

        n_comp, label = connected_components(V != 0, directed=False)
        order = np.argsort([np.flatnonzero(label == c)[0] for c in range(n_comp)], kind="stable")
        blocks, mats = [], []
        pattern = np.zeros((obs.shape[0], n_comp), dtype=np.int64)
        for b, c in enumerate(order):
            rows = np.flatnonzero(label == c)
            ob = obs[:, rows]
            uniq, inv = np.unique(ob, axis=0, return_inverse=True)
            Mb = np.zeros((uniq.shape[0], rows.size, rows.size))
            for p in range(uniq.shape[0]):
                idx = np.flatnonzero(uniq[p])
                if idx.size:
                    Mb[p][np.ix_(idx, idx)] = _chol_inv(V[np.ix_(rows[idx], rows[idx])], "V",
                                                        [names[i] for i in rows[idx]])
            blocks.append(rows)
            mats.append(Mb)
            pattern[:, b] = np.asarray(inv).ravel()
        return cls(tuple(blocks), tuple(mats), pattern)

    def __getitem__(self, frames: slice) -> BlockWhitening:
        """The whitening of a range of frames (``M[start:stop]`` as for the dense array)."""
        return BlockWhitening(self.blocks, self.mats, self.pattern[frames])

    @property
    def n_frames(self) -> int:
        return int(self.pattern.shape[0])

    def apply(self, a: np.ndarray) -> np.ndarray:
        """``M_t a_t`` for every frame: ``a`` (T, nR) or (T, nR, k), rows in the residual layout."""
        out = np.zeros_like(a)
        for rows, Mb, pat in zip(self.blocks, self.mats, self.pattern.T):
            for p in np.unique(pat):
                f = np.flatnonzero(pat == p)
                sub = a[f][:, rows]
                out[np.ix_(f, rows)] = np.einsum("ij,tj...->ti...", Mb[p], sub)
        return out

    def dense(self) -> np.ndarray:
        """The (T, nR, nR) array it stands for (tests, small T)."""
        nR = sum(r.size for r in self.blocks)
        M = np.zeros((self.n_frames, nR, nR))
        for rows, Mb, pat in zip(self.blocks, self.mats, self.pattern.T):
            M[:, rows[:, None], rows[None, :]] = Mb[pat]
        return M


def _observed_rows(model: KinematicModel, Y: np.ndarray) -> np.ndarray:
    """(T, nR) rows observed in each frame: the NaN pattern of the residual (the missing-data
    rule of :mod:`..residuals`), which depends on the measurements only."""
    k = kernel_arrays(model)
    # the NaN pattern of r depends on y only, so any finite state gives it (a writable array:
    # a read-only one would be another numba specialisation)
    X = np.zeros((Y.shape[0], model.nX))
    r, _, _ = batch_residuals(k, Y, X, False)
    return ~np.isnan(r)


# ---------------------------------------------------------------------- the CustomFactor graph
def build_nonlinear_graph(problem: GraphProblem, Xp_list: list[np.ndarray], w: np.ndarray,
                          robust_noise: bool = True) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
    """The problem as a ``gtsam.NonlinearFactorGraph`` of ``CustomFactor`` s plus initial ``Values``.

    One measurement factor per frame (per sensor when a robust loss is set, wrapped in a GTSAM
    robust noise model), Brownian and prior factors as in the module docstring. Useful for
    extending the model with factors of your own and for checking the bulk linearisation;
    solving it with GTSAM's nonlinear optimizers works but pays a Python callback per factor.

    Manifold rotations: the values are the state vectors themselves (GTSAM ``Vector`` values,
    whose retraction is addition), so every factor's Jacobian here is with respect to the chart
    coordinates: ``H_chart = H_local · T(x)`` with ``T(x)`` the identity and ``J_r(v)`` blocks on
    the rotation triplets (``Exp(v + dv) ≈ Exp(v) Exp(J_r(v) dv)``). The residuals are the
    problem's, so GTSAM's optimizers reach the same minimum; its linearisation is the bulk one in
    the coordinates ``δ = T(x) dx`` (``tests/test_graph_factors.py`` checks ``H = Tᵀ H_bulk T``).
    """
    m = problem.model
    npa, nwa = problem.nPa, problem.nWa
    g = gtsam.NonlinearFactorGraph()
    vals = gtsam.Values()
    if nwa:
        vals.insert(W_KEY, np.asarray(w, float))

    def _check(H, shapes):
        for h, s in zip(H, shapes):
            assert h.shape == s, f"Jacobian shape {h.shape}, expected {s}"  # GTSAM would not check

    Tp = lambda x: chart_jacobian(x, problem.rot_p)
    Tw = lambda x: chart_jacobian(x, problem.rot_w)

    if nwa:
        def prior_w(this, v, H):
            wv = v.atVector(W_KEY)
            e, _ = problem.prior_terms(np.zeros(npa), wv)
            if H is not None:
                H[0] = problem.prior_jacobians(np.zeros(npa), wv)[0] @ Tw(wv)
                _check(H, [(nwa, nwa)])
            return e

        g.add(gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(nwa), [W_KEY], prior_w))
    for i, Xp in enumerate(Xp_list):
        keys = [int(k) for k in problem.frame_keys(i)]
        for t, k in enumerate(keys):
            if npa:
                vals.insert(k, np.asarray(Xp[t], float))
        if npa:
            if nwa:
                def prior_c(this, v, H, k0=keys[0]):
                    xv, wv = v.atVector(k0), v.atVector(W_KEY)
                    _, e = problem.prior_terms(xv, wv)
                    if H is not None:
                        _, Jcp, Jcw = problem.prior_jacobians(xv, wv)
                        H[0] = Jcp @ Tp(xv)
                        H[1] = Jcw @ Tw(wv)
                        _check(H, [(npa, npa), (npa, nwa)])
                    return e
                g.add(gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(npa), [keys[0], W_KEY], prior_c))
            else:
                def prior_c1(this, v, H, k0=keys[0]):
                    xv = v.atVector(k0)
                    _, e = problem.prior_terms(xv, np.zeros(0))
                    if H is not None:
                        H[0] = problem.prior_jacobians(xv, np.zeros(0))[1] @ Tp(xv)
                    return e
                g.add(gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(npa), [keys[0]], prior_c1))
            for a, b in zip(keys[:-1], keys[1:]):
                def brown(this, v, H, a=a, b=b):
                    xa, xb = v.atVector(a), v.atVector(b)
                    e, Aa, Ab = problem.brownian(np.vstack([xa, xb]), jacobian=True)
                    if H is not None:
                        H[0] = Aa[0] @ Tp(xa)
                        H[1] = Ab[0] @ Tp(xb)
                        _check(H, [(npa, npa), (npa, npa)])
                    return e[0]
                g.add(gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(npa), [a, b], brown))
        for t, k in enumerate(keys):
            sensors = range(m.n_sensors) if (problem.robust is not None and robust_noise) else [None]
            for s in sensors:
                fk = ([k] if npa else []) + ([W_KEY] if nwa else [])
                rows = slice(None) if s is None else m.sensor_r_rows(s)

                def meas(this, v, H, i=i, t=t, k=k, rows=rows):
                    xp = v.atVector(k)[None, :] if npa else np.zeros((1, 0))
                    wv = v.atVector(W_KEY) if nwa else np.zeros(0)
                    lin = _single_frame(problem, i, t, xp, wv)
                    e = lin.e_meas[0, rows]
                    if H is not None:
                        j = 0
                        if npa:
                            H[j] = lin.A_meas[0, rows] @ Tp(xp[0])
                            j += 1
                        if nwa:
                            H[j] = lin.B_meas[0, rows] @ Tw(wv)
                        _check(H, [(e.size, npa)] * (1 if npa else 0) + [(e.size, nwa)] * (1 if nwa else 0))
                    return e

                nrow = m.nR if s is None else rows.stop - rows.start
                noise: gtsam.noiseModel.Base = gtsam.noiseModel.Unit.Create(nrow)
                if s is not None:
                    assert problem.robust is not None
                    est = (gtsam.noiseModel.mEstimator.Huber.Create(problem.robust.scale)
                           if problem.robust.kind == "huber"
                           else gtsam.noiseModel.mEstimator.Cauchy.Create(problem.robust.scale))
                    noise = gtsam.noiseModel.Robust.Create(est, noise)
                g.add(gtsam.CustomFactor(noise, fk, meas))
    return g, vals


def chart_jacobian(x: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """``T(x) = ∂δ/∂x`` (n, n) of the chart: identity with ``J_r(v)`` blocks on the rotation
    triplets at positions ``rot`` (``Exp(v + dv) ≈ Exp(v) Exp(J_r(v) dv)``)."""
    T = np.eye(x.size)
    for i in rot:
        T[i:i + 3, i:i + 3] = right_jacobian(x[i:i + 3])
    return T


def _single_frame(problem: GraphProblem, trial: int, t: int, xp: np.ndarray, w: np.ndarray) -> Linearization:
    """Unweighted whitened residual of one frame (robust weights are the noise model's job here)."""
    sc, M = problem._whiten[trial]
    wh = (None if sc is None else sc[t:t + 1], None if M is None else M[t:t + 1])
    return problem.evaluate_block(problem.Ys[trial][t:t + 1], wh, xp, w, robust=False)
