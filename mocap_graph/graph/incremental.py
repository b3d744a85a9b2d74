"""Incremental solver: one frame at a time, the filtered estimate at every frame, and a final
smoothed result — at a cost per frame that does not grow with the length of the sequence.

Full iSAM2 with the constants touching every frame re-eliminates a clique holding ``W`` at
every update and slows down as the trial grows. This solver is the equivalent
fixed-lag form that keeps ``W``:

- a *window* of the last ``lag + 1`` frames and the constants is solved by Gauss-Newton on the
  factor graph (GTSAM elimination, frames in time order, constants last), relinearising every
  frame in the window; the newest frame's estimate and its marginal covariance with the
  constants are the *filtered* result (data up to that frame only);
- when the window is full, its oldest frame ``X_j`` is *marginalised*: the factors that touch it
  (its prior, its measurement, the Brownian factor to ``X_{j+1}``), linearised at the current
  estimate, are stacked into ``[A_j  A_{j+1}  A_W | b]`` and reduced by QR. The first rows are the
  conditional ``R_j δX_j + S_{j+1} δX_{j+1} + S_W δW = d_j``; the remaining rows are the new prior
  factor on ``(X_{j+1}, W)`` (square-root information form). The conditional is kept.
- :meth:`IncrementalSolver.finish` walks the kept conditionals backwards from the last window
  (Rauch-Tung-Striebel in square-root form): means by back-substitution, covariances with
  :func:`.marginals.chain_covariances`. In the linear-Gaussian case the filtered means and
  covariances equal the Kalman filter's and the final result equals the batch smoother's
  (``tests/test_graph_linear.py``). In the nonlinear case frames older than the lag keep the
  linearisation they had when they left the window; ``polish_iterations`` runs batch
  Gauss-Newton iterations from the result.

With ``lag = 0`` (the default) each frame is marginalised as soon as the next one arrives: the
original's Gauss-Newton filter (``estimate``) in factor-graph form, with its line search and
stopping rule, and with the prior of each frame centred on the previous estimate as the
original does. Larger lags relinearise the recent frames as well (a fixed-lag smoother).

Lag > 0 (unsupported on nonlinear models, :data:`LAG_WARNING`): the prior left by a
marginalised frame is linear in the constants about their estimate at that time, while the
window's factors are relinearised at the constants' current estimate, so the two disagree
about the same directions (the usual fixed-lag inconsistency; first-estimate Jacobians would
fix it and are not implemented). Measured on ``simulate_five_finger_hand(300, seed=0,
ratio=50)``: lag 0 matches the Gauss-Newton filter to 4e-9 standard errors; lag 3 differs from
it by 41 standard errors (median over frames of the largest constant) and 73 at the last frame,
and is further from the truth (median |error| / stderr 2.99 against 2.42). In the
linear-Gaussian case every lag is exact (``tests/test_graph_linear.py``). Using it warns.

Manifold rotations (``IncrementalConfig(rotations="manifold")``): the window's factors are the
problem's (:class:`.factors.GraphProblem`: ``⊖`` differences, local Jacobians, steps by
retraction), and a marginalised prior ``e = Σ_i A_i (v_i ⊖ lin_i) - b`` keeps its linearisation
points, its Jacobian ``A_i J_r⁻¹(v_i ⊖ lin_i)`` on the rotation triplets. The backward pass
retracts each frame's kept linearisation point by its back-substituted step.
"""

from __future__ import annotations

import sys
import time
import warnings
from dataclasses import dataclass

import gtsam
import numpy as np
import scipy.linalg

from .._threads import single_threaded_blas
from ..errors import DataShapeError, MocapGraphWarning, OptionError
from ..kinematics import check_rotations
from ..model import KinematicModel
from ..priors import Priors
from ..residuals import check_measurements
from ..results import Estimate
from .factors import W_KEY, GraphProblem
from .marginals import (
    ConditionalBlock,
    chain_covariances,
    chain_from_blocks,
    conditionals_of,
    upper_covariance,
)

__all__ = ["IncrementalConfig", "IncrementalResult", "IncrementalSolver", "estimate_incremental"]


#: Issued for ``IncrementalConfig(lag > 0)``: see the module docstring, 'Lag > 0'.
LAG_WARNING = ("IncrementalConfig(lag={lag}) is exact only for linear-Gaussian models: on a nonlinear "
               "model the marginalised prior keeps the linearisation of older constants while the "
               "window relinearises them, and the filtered constants drift from the Gauss-Newton "
               "filter's far beyond their standard errors (measured on the five-finger hand); use "
               "lag=0 for filtering and mocap_graph.smooth for smoothing")


@dataclass(frozen=True)
class IncrementalConfig:
    """Options of the incremental solver; the per-frame defaults are the original filter's.

    ``lag`` (0): frames kept in the window besides the newest one (0: marginalise each frame
    as soon as the next arrives — the original's filter in factor-graph form; larger lags
    relinearise recent frames); ``max_iter`` (10) Gauss-Newton steps per frame; ``rel_tol``
    (0.01): stop when the decrease of the window objective is below this fraction of it;
    ``step_factor`` (0.1) backtracking factor, ``min_step`` (1e-10) where the line search gives
    up; ``polish_iterations`` (0): batch Gauss-Newton iterations run by
    :meth:`IncrementalSolver.finish` from the backward pass; ``progress``: print progress to
    stderr every this many frames (0: never); ``rotations``: ``"manifold"`` or ``"additive"``
    (rotation joints on SO(3) or the seed's rotation vector, :mod:`.factors`).
    """

    lag: int = 0
    max_iter: int = 10
    rel_tol: float = 0.01
    step_factor: float = 0.1
    min_step: float = 1e-10
    polish_iterations: int = 0
    progress: int = 0
    rotations: str = "manifold"

    def __post_init__(self) -> None:
        check_rotations(self.rotations)
        for name in ("lag", "max_iter", "polish_iterations", "progress"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise OptionError(f"IncrementalConfig.{name} must be an integer, got {v!r}")
        for name in ("rel_tol", "step_factor", "min_step"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not np.isfinite(v):
                raise OptionError(f"IncrementalConfig.{name} must be a finite number, got {v!r}")
        if self.rel_tol < 0 or self.min_step <= 0:
            raise OptionError(f"IncrementalConfig: rel_tol must be >= 0 and min_step > 0, got {self.rel_tol}, {self.min_step}")
        if self.polish_iterations < 0 or self.progress < 0:
            raise OptionError("IncrementalConfig: polish_iterations and progress must be >= 0, got "
                              f"{self.polish_iterations}, {self.progress}")
        if self.lag < 0:
            raise OptionError(f"lag must be >= 0, got {self.lag}")
        if self.max_iter < 1:
            raise OptionError(f"max_iter must be >= 1, got {self.max_iter}")
        if not (0 < self.step_factor < 1):
            raise OptionError(f"step_factor must be in (0, 1), got {self.step_factor}")


@dataclass(eq=False)
class _PriorFactor:
    """``e = Σ_i A_i (v_i ⊖ lin_i) - b`` on keys (absolute form, so it survives relinearisation);
    ``⊖`` is the problem's (subtraction without manifold rotations)."""

    keys: tuple[int, ...]
    A: tuple[np.ndarray, ...]
    lin: tuple[np.ndarray, ...]
    b: np.ndarray

    def error(self, problem: GraphProblem, values: dict[int, np.ndarray]) -> np.ndarray:
        e = -self.b.copy()
        for k, A, l0 in zip(self.keys, self.A, self.lin):
            e += A @ _minus(problem, k, values[k], l0)
        return e

    def jacobians(self, problem: GraphProblem, values: dict[int, np.ndarray]) -> list[np.ndarray]:
        """``∂e/∂δv_i = A_i D_i`` with ``D_i = ∂(v_i ⊖ lin_i)/∂δv_i``."""
        out = []
        for k, A, l0 in zip(self.keys, self.A, self.lin):
            rot = problem.rot_w if k == W_KEY else problem.rot_p
            if rot.size:
                d = _minus(problem, k, values[k], l0)
                D = problem.minus_jacobians_w(d)[0] if k == W_KEY else problem.minus_jacobians_p(d)[0]
                out.append(A @ D)
            else:
                out.append(A)
        return out


def _minus(problem: GraphProblem, key: int, v: np.ndarray, ref: np.ndarray) -> np.ndarray:
    return problem.minus_w(v, ref) if key == W_KEY else problem.minus_p(v, ref)


@dataclass(frozen=True, eq=False)
class IncrementalResult:
    """``filtered``: per frame the estimate and standard error given the data up to that frame;
    ``smoothed``: the final result given all data; ``frame_seconds`` (T,) wall time of each
    update; ``iterations`` (T,) Gauss-Newton iterations per update; ``W``, ``W_covariance``: the
    final constants (active ones) and their covariance."""

    filtered: Estimate
    smoothed: Estimate
    frame_seconds: np.ndarray
    iterations: np.ndarray
    W: np.ndarray
    W_covariance: np.ndarray


class IncrementalSolver:
    """Add frames with :meth:`add_frame`, read the filtered estimate it returns, then
    :meth:`finish` for the smoothed result. See the module docstring for the method."""

    def __init__(self, model: KinematicModel, priors: Priors, *, mode: int = 3,
                 config: IncrementalConfig | None = None) -> None:
        self.config = config or IncrementalConfig()
        if self.config.lag > 0:
            warnings.warn(LAG_WARNING.format(lag=self.config.lag), MocapGraphWarning, stacklevel=2)
        dummy = np.full((1, model.nY), np.nan)
        self.problem = GraphProblem.create(model, [dummy], priors, mode=mode,
                                           rotations=self.config.rotations)
        p = self.problem
        self.model = model
        self.npa, self.nwa = p.nPa, p.nWa
        # window
        self._keys: list[int] = []
        self._Xw: list[np.ndarray] = []
        self._Yw: list[np.ndarray] = []
        self._Ww: list = []  # per-frame measurement whitening
        self._w = p.x0[p.w_idx].copy()
        self._priors: list[_PriorFactor] = []
        if self.nwa:
            self._priors.append(_PriorFactor((W_KEY,), (p.Lw_inv,), (p.x0[p.w_idx].copy(),), np.zeros(self.nwa)))
        self._kept: list[ConditionalBlock] = []
        self._kept_lin: list[tuple[np.ndarray, np.ndarray | None, np.ndarray]] = []
        self._n = 0
        # per-frame outputs
        self._fX: list[np.ndarray] = []
        self._fErr: list[np.ndarray] = []
        self._fres: list[np.ndarray] = []
        self._fpred: list[np.ndarray] = []
        self._fcost: list[float] = []
        self._secs: list[float] = []
        self._iters: list[int] = []
        self._S_last = np.diag(np.diag(p.priors.S0))
        self._Y_all: list[np.ndarray] = []

    # ------------------------------------------------------------------ window objective
    def _values(self, Xw, w) -> dict[int, np.ndarray]:
        v = {k: x for k, x in zip(self._keys, Xw)}
        if self.nwa:
            v[W_KEY] = w
        return v

    def _window_terms(self, Xw: list[np.ndarray], w: np.ndarray, jacobian: bool):
        p = self.problem
        Y = np.array(self._Yw)
        Xp = np.array(Xw).reshape(len(Xw), self.npa)
        lin = p.evaluate_block(Y, self._stack_whitening(self._Ww), Xp, w, jacobian)
        return lin, Xp

    @staticmethod
    def _stack_whitening(ws):
        if ws[0][1] is None:
            return np.vstack([a for a, _ in ws]), None
        return None, np.concatenate([b for _, b in ws])

    def _objective(self, Xw, w) -> float:
        lin, Xp = self._window_terms(Xw, w, False)
        F = 0.5 * float(np.sum(lin.e_meas**2))
        if self.npa and len(Xw) > 1:
            F += 0.5 * float(np.sum(self.problem.brownian(Xp) ** 2))
        vals = self._values(Xw, w)
        for pf in self._priors:
            e = pf.error(self.problem, vals)
            F += 0.5 * float(e @ e)
        return F

    def _linear_graph(self, Xw, w, lin) -> gtsam.GaussianFactorGraph:
        p = self.problem
        g = gtsam.GaussianFactorGraph()
        vals = self._values(Xw, w)
        for pf in self._priors:
            e = pf.error(p, vals)
            g.add(_jacobian_factor(list(pf.keys), pf.jacobians(p, vals), -e))
        if self.npa and len(Xw) > 1:
            e_b, A_prev, A_next = p.brownian(np.array(Xw).reshape(len(Xw), self.npa), jacobian=True)
        for i, k in enumerate(self._keys):
            keys, blocks = [], []
            if self.npa:
                keys.append(k)
                blocks.append(lin.A_meas[i])
            if self.nwa:
                keys.append(W_KEY)
                blocks.append(lin.B_meas[i])
            g.add(_jacobian_factor(keys, blocks, -lin.e_meas[i]))
            if self.npa and i > 0:
                g.add(_jacobian_factor([self._keys[i - 1], k], [A_prev[i - 1], A_next[i - 1]], -e_b[i - 1]))
        return g

    def _ordering(self) -> gtsam.Ordering:
        o = gtsam.Ordering()
        if self.npa:
            for k in self._keys:
                o.push_back(k)
        if self.nwa:
            o.push_back(W_KEY)
        return o

    def _dims(self) -> dict[int, int]:
        d = {k: self.npa for k in self._keys}
        d[W_KEY] = self.nwa
        return d

    def _covariances(self, blocks: list[ConditionalBlock], frame_keys):
        """Marginals from conditionals of frames ``frame_keys`` (time order) and the constants."""
        wb = [c for c in blocks if c.key == W_KEY]
        Sig_W = upper_covariance(wb[0].R) if wb else np.zeros((0, 0))
        if not self.npa:
            return [], [], Sig_W
        chain = chain_from_blocks([c for c in blocks if c.key != W_KEY], frame_keys, self.npa,
                                  W_KEY if self.nwa else None, self.nwa)
        covs, cross = chain_covariances(chain, Sig_W)
        return covs, cross, Sig_W

    # ------------------------------------------------------------------ one frame
    def add_frame(self, y) -> tuple[np.ndarray, np.ndarray]:
        """Add frame ``y`` (nY,) (NaN where missing); returns its filtered state (nX,) and
        standard error (nX,)."""
        with single_threaded_blas():
            return self._add_frame(y)

    def _add_frame(self, y):
        t0 = time.perf_counter()
        cfg, p = self.config, self.problem
        y = check_measurements(self.model, np.asarray(y, float).reshape(1, -1))[0]
        key = self._n
        self._n += 1
        self._Y_all.append(y)
        # predict: Brownian motion keeps the mean
        x_new = (self._Xw[-1].copy() if self._Xw else p.x0[p.p_idx].copy())
        if key == 0 and self.npa:
            # first frame of the trial: the prior on X_1 given W
            self._priors.append(_PriorFactor((key, W_KEY) if self.nwa else (key,),
                                             (p.Lc_inv, -p.Lc_inv @ p.K) if self.nwa else (p.Lc_inv,),
                                             (p.x0[p.p_idx].copy(), p.x0[p.w_idx].copy()) if self.nwa else (p.x0[p.p_idx].copy(),),
                                             np.zeros(self.npa)))
        self._keys.append(key)
        self._Xw.append(x_new)
        self._Yw.append(y)
        self._Ww.append(p.whitening(y[None, :]))
        # window full: marginalise its oldest frame now that the Brownian factor linking it to
        # the new frame exists (with lag 0 this is the Kalman prediction step)
        if len(self._keys) > cfg.lag + 1:
            self._marginalize_oldest()
        # Gauss-Newton on the window
        Xw, w = self._Xw, self._w
        F = self._objective(Xw, w)
        ordering = self._ordering()
        its = 0
        for _ in range(cfg.max_iter):
            lin, _ = self._window_terms(Xw, w, True)
            g = self._linear_graph(Xw, w, lin)
            delta = g.eliminateSequential(ordering).optimize()
            dX = [delta.at(k) for k in self._keys] if self.npa else [np.zeros(0)] * len(Xw)
            dw = delta.at(W_KEY) if self.nwa else np.zeros(0)
            s, ok = 1.0, False
            while s >= cfg.min_step:
                Xn, wn = p.retract(Xw, w, dX, dw, s)
                Fn = self._objective(Xn, wn)
                if Fn < F:
                    ok = True
                    break
                s *= cfg.step_factor
            if not ok:
                break
            its += 1
            dec = F - Fn
            Xw, w, F = Xn, wn, Fn
            if dec < cfg.rel_tol * F:
                break
        self._Xw, self._w = Xw, w
        # filtered marginals of the newest frame and the constants
        lin, _ = self._window_terms(Xw, w, True)
        bn = self._linear_graph(Xw, w, lin).eliminateSequential(ordering)
        covs, cross, Sig_W = self._covariances(conditionals_of(bn, self._dims()), self._keys)
        cov = {key: covs[-1]} if self.npa else {}
        cov_w = {key: cross[-1]} if self.npa else {}
        x_full = p.full_states(Xw[-1][None, :], w)[0]
        T_now = self._n
        var = np.diag(p.priors.S0) + T_now * np.diag(p.priors.R)
        S_last = np.diag(var).copy()
        if self.npa:
            var[p.p_idx] = np.diag(cov[key])
            S_last[np.ix_(p.p_idx, p.p_idx)] = cov[key]
        if self.nwa:
            var[p.w_idx] = np.diag(Sig_W)
            S_last[np.ix_(p.w_idx, p.w_idx)] = Sig_W
            if self.npa:
                S_last[np.ix_(p.p_idx, p.w_idx)] = cov_w[key]
                S_last[np.ix_(p.w_idx, p.p_idx)] = cov_w[key].T
        err = np.sqrt(np.maximum(var, 0.0))
        self._fX.append(x_full)
        self._fErr.append(err)
        self._fres.append(lin.residual[-1])
        self._fpred.append(lin.prediction[-1])
        self._fcost.append(F)
        self._S_last = S_last
        self._iters.append(its)
        self._secs.append(time.perf_counter() - t0)
        if cfg.progress and self._n % cfg.progress == 0:
            print(f"  incremental: frame {self._n}, {1e3 * np.mean(self._secs[-cfg.progress:]):.2f} ms/frame",
                  file=sys.stderr)
        return x_full, err

    def _marginalize_oldest(self) -> None:
        """QR of the factors touching the oldest window frame (module docstring)."""
        p = self.problem
        kj = self._keys[0]
        has_next = len(self._keys) > 1 and self.npa > 0
        kn = self._keys[1] if has_next else -1  # -1: no next frame (mode 2, or the trial's end)
        npa, nwa = self.npa, self.nwa
        cols = {kj: (0, npa)}
        off = npa
        if has_next:
            cols[kn] = (off, npa)
            off += npa
        if nwa:
            cols[W_KEY] = (off, nwa)
            off += nwa
        ncol = off
        vals = self._values(self._Xw, self._w)
        rows, rhs = [], []
        keep: list[_PriorFactor] = []
        for pf in self._priors:  # every prior touches X_j or W: fold them all into one
            M = np.zeros((pf.b.size, ncol))
            for k, A in zip(pf.keys, pf.jacobians(p, vals)):
                c0, n = cols[k]
                M[:, c0:c0 + n] += A
            rows.append(M)
            rhs.append(-pf.error(p, vals))
        # the oldest frame's measurement rows
        Y = self._Yw[0][None, :]
        lin = p.evaluate_block(Y, self._Ww[0], self._Xw[0][None, :].reshape(1, npa), self._w, True)
        M = np.zeros((self.model.nR, ncol))
        if npa:
            M[:, 0:npa] = lin.A_meas[0]
        if nwa:
            c0, n = cols[W_KEY]
            M[:, c0:c0 + n] = lin.B_meas[0]
        rows.append(M)
        rhs.append(-lin.e_meas[0])
        if has_next:
            e_b, A_prev, A_next = p.brownian(np.vstack([self._Xw[0], self._Xw[1]]), jacobian=True)
            M = np.zeros((npa, ncol))
            M[:, 0:npa] = A_prev[0]
            M[:, npa:2 * npa] = A_next[0]
            rows.append(M)
            rhs.append(-e_b[0])
        Ab = np.hstack([np.vstack(rows), np.concatenate(rhs)[:, None]])
        Rf = scipy.linalg.qr(Ab, mode="r", check_finite=False)[0]
        if Rf.shape[0] < ncol + 1:  # fewer rows than unknowns: pad (zero information)
            Rf = np.vstack([Rf, np.zeros((ncol + 1 - Rf.shape[0], ncol + 1))])
        if npa:
            # copies, not views: a view would keep the whole QR factor alive with the
            # conditional (35 KB a frame on the hand: 0.7 GB at 20 000 frames)
            R = Rf[:npa, :npa].copy()
            seps, S = [], []
            if has_next:
                seps.append(kn)
                S.append(Rf[:npa, npa:2 * npa].copy())
            if nwa:
                c0, n = cols[W_KEY]
                seps.append(W_KEY)
                S.append(Rf[:npa, c0:c0 + n].copy())
            self._kept.append(ConditionalBlock(kj, R, tuple(seps), tuple(S), Rf[:npa, -1].copy()))
            self._kept_lin.append((self._Xw[0].copy(), self._Xw[1].copy() if has_next else None, self._w.copy()))
        # new prior factor on (X_next, W): rows npa .. ncol of R
        rest = Rf[npa:ncol, :]
        pkeys, pA, plin = [], [], []
        if has_next:
            pkeys.append(kn)
            pA.append(rest[:, npa:2 * npa].copy())
            plin.append(self._Xw[1].copy())
        if nwa:
            c0, n = cols[W_KEY]
            pkeys.append(W_KEY)
            pA.append(rest[:, c0:c0 + n].copy())
            plin.append(self._w.copy())
        if pkeys:
            b = rest[:, -1].copy()
            if self.config.lag == 0:
                # Lag 0: re-centre on the reported estimate (b = 0), as the original's filter
                # centres its prior on the previous estimate. The frame's own solve minimised
                # exactly the factors folded here, so at convergence b is zero anyway (the linear
                # tests check it); with a 1% stopping rule this keeps what is reported and what
                # is propagated the same. With a lag the window also holds later frames, b is a
                # real part of the marginal and is kept.
                b[:] = 0.0
            keep.append(_PriorFactor(tuple(pkeys), tuple(pA), tuple(plin), b))
        self._priors = keep
        # drop the frame from the window
        self._keys.pop(0)
        self._Xw.pop(0)
        self._Yw.pop(0)
        self._Ww.pop(0)

    # ------------------------------------------------------------------ the end
    def finish(self) -> IncrementalResult:
        """Backward pass over the kept conditionals -> the smoothed result (module docstring)."""
        with single_threaded_blas():
            return self._finish()

    def _finish(self) -> IncrementalResult:
        if self._n == 0:
            raise DataShapeError("no frames were added")
        p, m = self.problem, self.model
        T = self._n
        window_keys = list(self._keys)
        lin, _ = self._window_terms(self._Xw, self._w, True) if window_keys else (None, None)
        conds = list(self._kept)
        if window_keys:
            bn = self._linear_graph(self._Xw, self._w, lin).eliminateSequential(self._ordering())
            conds += conditionals_of(bn, self._dims())
        covs, cross, Sig_W = self._covariances(conds, list(range(T)))
        cov = dict(enumerate(covs)) if self.npa else {}
        cov_w = dict(enumerate(cross)) if self.npa else {}
        # means: window frames as solved; older frames by back-substitution, newest first
        Xp = np.zeros((T, self.npa))
        for k, x in zip(window_keys, self._Xw):
            Xp[k] = x
        w = self._w
        for c, (xj, xn, wl) in zip(reversed(self._kept), reversed(self._kept_lin)):
            rhs = c.d.copy()
            for sk, S in zip(c.sep, c.S):
                if sk == W_KEY:
                    rhs -= S @ p.minus_w(w, wl)
                else:
                    rhs -= S @ p.minus_p(Xp[sk], xn)
            Xp[c.key] = p.retract_frame(xj, np.linalg.solve(c.R, rhs))
        Y = np.array(self._Y_all)
        filtered = Estimate(model=m, method="incremental (filtered)", X=np.array(self._fX), Err=np.array(self._fErr),
                            residual=np.array(self._fres), prediction=np.array(self._fpred),
                            cost=np.array(self._fcost), S_last=self._S_last, iterations=np.array(self._iters),
                            info={"mode": p.mode, "lag": self.config.lag,
                                      "rotations": p.rotations})
        full = GraphProblem.create(m, [Y], p.priors, mode=p.mode, rotations=p.rotations)
        if self.config.polish_iterations > 0:
            from .smoother import SmootherConfig, solve_problem

            res = solve_problem(full, SmootherConfig(max_iter=self.config.polish_iterations,
                                                     rotations=p.rotations),
                                X_init=[full.full_states(Xp, w)], w_init=w)
            smoothed = res.estimates[0]
            W, Wc = res.W, res.W_covariance
        else:
            var = np.diag(p.priors.S0)[None, :] + np.arange(1, T + 1)[:, None] * np.diag(p.priors.R)[None, :]
            if self.npa:
                var[:, p.p_idx] = np.array([np.diag(cov[k]) for k in range(T)])
            if self.nwa:
                var[:, p.w_idx] = np.diag(Sig_W)[None, :]
            S_last = np.diag(var[-1]).copy()
            if self.npa:
                S_last[np.ix_(p.p_idx, p.p_idx)] = cov[T - 1]
            if self.nwa:
                S_last[np.ix_(p.w_idx, p.w_idx)] = Sig_W
                if self.npa:
                    S_last[np.ix_(p.p_idx, p.w_idx)] = cov_w[T - 1]
                    S_last[np.ix_(p.w_idx, p.p_idx)] = cov_w[T - 1].T
            ev = full.evaluate(0, Xp, w, jacobian=False)
            smoothed = Estimate(model=m, method="incremental (smoothed)", X=full.full_states(Xp, w),
                                Err=np.sqrt(np.maximum(var, 0.0)), residual=ev.residual,
                                prediction=ev.prediction, cost=full.per_frame_cost(0, Xp, w),
                                S_last=S_last, info={"mode": p.mode, "lag": self.config.lag,
                                      "rotations": p.rotations})
            W = w
            Wc = Sig_W if self.nwa else np.zeros((0, 0))
        return IncrementalResult(filtered, smoothed, np.array(self._secs), np.array(self._iters), W, Wc)


def _jacobian_factor(keys: list[int], blocks: list[np.ndarray], b: np.ndarray) -> gtsam.JacobianFactor:
    unit = gtsam.noiseModel.Unit.Create(b.size)
    if len(keys) == 1:
        return gtsam.JacobianFactor(keys[0], blocks[0], b, unit)
    if len(keys) == 2:
        return gtsam.JacobianFactor(keys[0], blocks[0], keys[1], blocks[1], b, unit)
    if len(keys) == 3:
        return gtsam.JacobianFactor(keys[0], blocks[0], keys[1], blocks[1], keys[2], blocks[2], b, unit)
    raise AssertionError(f"factor on {len(keys)} keys")


def estimate_incremental(model: KinematicModel, Y, priors: Priors, *, mode: int = 3,
                         config: IncrementalConfig | None = None) -> IncrementalResult:
    """Run :class:`IncrementalSolver` over all frames of ``Y`` (T, nY)."""
    Y = check_measurements(model, Y)
    solver = IncrementalSolver(model, priors, mode=mode, config=config)
    for y in Y:
        solver.add_frame(y)
    return solver.finish()
