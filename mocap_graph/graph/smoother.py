"""Batch smoothing: the MAP of all frames (and the shared constants) given all the data, with
marginal covariances of every frame and of the constants.

Solve: Gauss-Newton on the factor graph of :mod:`.factors` — linearise in bulk, eliminate with
GTSAM (frames in time order, constants last), back-substitute, then a backtracking line search on
the true objective ``F`` (halving until ``F`` decreases). Stops when the relative decrease of
``F`` is below ``rel_tol`` or after ``max_iter`` iterations. GTSAM's own nonlinear optimizers
would copy all values on every Python callback (about 30x slower here; docs/method.md, 'Factor graph').

Initialisation (``init``):

- ``"filter"`` (default): the Gauss-Newton filter on the first trial gives the constants (its
  last frame, where they have converged); then the EKF with those constants fixed gives every
  trial's motion. This is the paper's two-pass procedure, used only as a starting point.
- ``"x0"``: every frame at the prior mean (needs more iterations; fine for mild problems).
- or an explicit list of (T_i, nX) state trajectories via ``smooth(..., X_init=...)``.

Linear solves eliminate each trial :data:`CHUNK` frames at a time (:func:`solve_linear`);
marginals come from the kept conditionals (:func:`.marginals.chain_covariances`).
In the linear-Gaussian case the result equals a Kalman filter followed by a Rauch-Tung-Striebel
smoother (``tests/test_graph_linear.py``).
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field

import gtsam
import numpy as np

from .._threads import single_threaded_blas
from ..errors import OptionError
from ..filters import run_filter
from ..model import KinematicModel
from ..priors import Priors
from ..results import Estimate
from .factors import W_KEY, GraphProblem, RobustLoss
from .marginals import (
    ConditionalChain,
    back_substitute,
    chain_covariances,
    chain_from_blocks,
    conditionals_of,
    upper_covariance,
)

__all__ = [
    "IterationRecord",
    "SmootherConfig",
    "SmootherResult",
    "marginals",
    "smooth",
    "smooth_trials",
    "solve_linear",
    "solve_problem",
]

#: Frames linearised and eliminated per GTSAM call. Memory stays bounded and the cost per frame
#: flat (one graph over 20 000 frames costs 1.8x per frame and 2.4 GB; README "Performance").
CHUNK = 1000


@dataclass(frozen=True)
class SmootherConfig:
    """Options of the batch smoother.

    ``max_iter`` (50) Gauss-Newton iterations at most; ``rel_tol`` (1e-6): stop when
    ``(F_old - F_new) <= rel_tol * max(1, F_new)`` (GTSAM's own optimizers default to 1e-5; on the
    hand recording the iterations past 1e-6 move states by ~0.01 mm, 1% of their standard error); ``max_halvings`` (30) line-search halvings;
    ``init``: ``"filter"`` or ``"x0"``; ``marginals`` (True): compute standard errors;
    ``robust``: a :class:`RobustLoss` per sensor, or None; ``restart`` (True) and
    ``divergence_chi2`` (4.0): with the filter initialisation, when the solution fits the data
    much worse than the noise model predicts (measurement ``χ²`` per observed row above
    ``divergence_chi2``, i.e. residuals twice the assumed noise), solve again from a filter run
    backwards in time and keep the lower objective (the paper's filter diverged on 8% of its
    3-link runs; this is the "restart on divergence" it names as future work);
    ``verbose``: print one line per iteration to stderr; ``callback(IterationRecord)`` called
    after each iteration.
    """

    max_iter: int = 50
    rel_tol: float = 1e-6
    max_halvings: int = 30
    init: str = "filter"
    marginals: bool = True
    robust: RobustLoss | None = None
    restart: bool = True
    divergence_chi2: float = 4.0
    verbose: bool = False
    callback: object = None

    def __post_init__(self) -> None:
        if self.init not in ("filter", "x0"):
            raise OptionError(f"init must be 'filter' or 'x0', got {self.init!r}")
        if self.max_iter < 0:
            raise OptionError(f"max_iter must be >= 0, got {self.max_iter}")


@dataclass(frozen=True)
class IterationRecord:
    """One Gauss-Newton iteration: objective after it, accepted step scale, largest state
    change, and wall-clock seconds since the solve started."""

    iteration: int
    objective: float
    step_scale: float
    max_change: float
    seconds: float


@dataclass(frozen=True, eq=False)
class SmootherResult:
    """Smoothed trajectories and the calibration they share.

    ``estimates``: one :class:`~mocap_graph.results.Estimate` per trial (``X``, ``Err`` (T, nX),
    residuals, predictions, per-frame share of the objective, ``S_last``);
    ``W`` (nW,) the constants (all of the model's constant entries, in state order; fixed ones at
    ``x0``) and ``W_covariance`` (nW, nW) their marginal covariance (prior covariance for fixed
    ones); ``objective`` the final ``F``; ``history`` the iterations; ``converged``;
    ``timings`` seconds for ``init``, ``solve``, ``marginals``.
    """

    model: KinematicModel
    priors: Priors
    estimates: list[Estimate]
    W: np.ndarray
    W_covariance: np.ndarray
    objective: float
    history: list[IterationRecord]
    converged: bool
    timings: dict[str, float]
    problem: GraphProblem = field(repr=False)
    info: dict = field(default_factory=dict)

    @property
    def estimate(self) -> Estimate:
        """The first (or only) trial's estimate."""
        return self.estimates[0]

    @property
    def constant_names(self) -> tuple[str, ...]:
        return tuple(self.model.state_names[i] for i in self.model.constant_indices)

    @property
    def W_stderr(self) -> np.ndarray:
        return np.sqrt(np.maximum(np.diag(self.W_covariance), 0.0))

    def calibration(self) -> dict[str, tuple[float, float]]:
        """``{constant name: (value, standard error)}``."""
        return {n: (float(v), float(s)) for n, v, s in zip(self.constant_names, self.W, self.W_stderr)}

    def summary(self) -> str:
        lines = [f"batch smoother: {len(self.estimates)} trial(s), "
                 f"{sum(e.n_frames for e in self.estimates)} frames, objective {self.objective:.6g}, "
                 f"{len(self.history)} iterations, {'converged' if self.converged else 'NOT converged'}, "
                 f"{sum(self.timings.values()):.2f} s"]
        if self.W.size:
            lines.append(f"  {'constant':<28} {'value':>11} {'stderr':>10}")
            for n, (v, s) in self.calibration().items():
                lines.append(f"  {n:<28} {v:>11.5g} {s:>10.3g}")
        return "\n".join(lines)


def _filter_init(problem: GraphProblem, reverse: bool = False) -> tuple[list[np.ndarray], np.ndarray]:
    """The paper's two passes as a starting point: the Gauss-Newton filter on the first trial
    for the constants (at its last frame, where they have converged), then the EKF with the
    constants fixed for each trial's motion. ``reverse``: run the first pass backwards in time
    (a different path through the early, poorly-determined frames)."""
    m, pr = problem.model, problem.priors
    w = pr.x0[problem.w_idx].copy()
    if problem.nWa:
        Y0 = problem.Ys[0][::-1] if reverse else problem.Ys[0]
        first = run_filter(m, np.ascontiguousarray(Y0), pr, mode=problem.mode)
        w = first.X[-1, problem.w_idx]
    if problem.nPa == 0:
        return [np.zeros((Y.shape[0], 0)) for Y in problem.Ys], w
    x0 = pr.x0.copy()
    x0[problem.w_idx] = w
    pr1 = Priors(x0, pr.S0, pr.R, pr.V)
    Xp = [np.ascontiguousarray(run_filter(m, Y, pr1, mode=1, ekf=True).X[:, problem.p_idx]) for Y in problem.Ys]
    return Xp, w


def measurement_chi2(problem: GraphProblem, Xp: list[np.ndarray], w: np.ndarray) -> float:
    """``Σ ‖e‖² / n_observed`` of the measurement factors: about 1 when the residuals match the
    noise model ``V``, much larger when the solution is wrong (diverged) or ``V`` too small."""
    tot, n = 0.0, 0
    for i, x in enumerate(Xp):
        lin = problem.evaluate(i, x, w, jacobian=False)
        tot += float(np.sum(lin.e_meas**2))
        n += int(np.count_nonzero(~np.isnan(lin.residual)))
    return tot / max(n, 1)


def solve_problem(problem: GraphProblem, config: SmootherConfig | None = None,
                  X_init: list[np.ndarray] | None = None, w_init=None) -> SmootherResult:
    """Gauss-Newton on ``problem`` then marginals; see the module docstring."""
    cfg = config or SmootherConfig()
    with single_threaded_blas():
        t0 = time.perf_counter()
        if X_init is not None:
            Xp, w = problem.initial_values(X_init, w_init)
            if w_init is None and problem.nWa:
                w = np.asarray(X_init[0])[-1, problem.w_idx].copy()
        elif cfg.init == "filter":
            Xp, w = _filter_init(problem)
        else:
            Xp, w = problem.initial_values()
        t_init = time.perf_counter() - t0
        t1 = time.perf_counter()
        Xp, w, F, history, converged = _gauss_newton(problem, cfg, Xp, w)
        restarts = []
        chi2 = measurement_chi2(problem, Xp, w)
        if X_init is None and cfg.init == "filter" and cfg.restart and chi2 > cfg.divergence_chi2:
            Xr, wr = _filter_init(problem, reverse=True)
            Xr, wr, Fr, hist_r, conv_r = _gauss_newton(problem, cfg, Xr, wr)
            restarts.append({"init": "reverse filter", "objective": Fr, "first_objective": F,
                             "first_chi2": chi2})
            if cfg.verbose:
                print(f"  smoother: chi2 per row {chi2:.3g} > {cfg.divergence_chi2:g}: restarted from a "
                      f"reverse-time filter, objective {F:.6g} -> {Fr:.6g}", file=sys.stderr)
            if Fr < F:
                Xp, w, F, history, converged = Xr, wr, Fr, history + hist_r, conv_r
                chi2 = measurement_chi2(problem, Xp, w)
        t_solve = time.perf_counter() - t1
        t2 = time.perf_counter()
        result = _finish(problem, Xp, w, F, cfg, history, converged)
        result.timings.update({"init": t_init, "solve": t_solve, "marginals": time.perf_counter() - t2})
        result.info["restarts"] = restarts
        result.info["measurement_chi2"] = chi2
        return result


def _gauss_newton(problem: GraphProblem, cfg: SmootherConfig, Xp, w):
    """Gauss-Newton with backtracking on ``F``; returns (Xp, w, F, history, converged)."""
    t1 = time.perf_counter()
    F = problem.objective(Xp, w)
    history: list[IterationRecord] = []
    converged = cfg.max_iter == 0
    for it in range(1, cfg.max_iter + 1):
        dX, dw, _, _ = solve_linear(problem, Xp, w)
        s = 1.0
        accepted = False
        for _ in range(cfg.max_halvings + 1):
            Xn, wn = problem.retract(Xp, w, dX, dw, s)
            Fn = problem.objective(Xn, wn)
            if Fn <= F:
                accepted = True
                break
            s *= 0.5
        if not accepted:
            converged = True  # no descent along the Gauss-Newton direction: a (local) minimum
            break
        change = max([float(np.abs(d).max()) if d.size else 0.0 for d in dX] + [float(np.abs(dw).max()) if dw.size else 0.0]) * s
        dec = F - Fn
        Xp, w, F = Xn, wn, Fn
        rec = IterationRecord(it, F, s, change, time.perf_counter() - t1)
        history.append(rec)
        if cfg.verbose:
            print(f"  smoother iteration {it:3d}: objective {F:.10g}  step {s:.3g}  max change {change:.3g}  "
                  f"{rec.seconds:.2f} s", file=sys.stderr)
        if callable(cfg.callback):
            cfg.callback(rec)
        if dec <= cfg.rel_tol * max(1.0, abs(F)):
            converged = True
            break
    return Xp, w, F, history, converged


def _summary_on_w(g: gtsam.GaussianFactorGraph) -> gtsam.GaussianFactorGraph:
    """Factors on the constants only, squashed into one ``‖R_w δW - d_w‖²`` (square-root form)."""
    o = gtsam.Ordering()
    o.push_back(W_KEY)
    bn = g.eliminateSequential(o)
    c = bn.at(0)
    R, d = np.array(c.R(), copy=True), np.array(c.d(), copy=True)  # views into bn's storage
    out = gtsam.GaussianFactorGraph()
    out.add(gtsam.JacobianFactor(W_KEY, R, d, gtsam.noiseModel.Unit.Create(R.shape[0])))
    return out


def solve_linear(problem: GraphProblem, Xp: list[np.ndarray], w: np.ndarray, chunk: int = CHUNK):
    """One Gauss-Newton linear solve at (Xp, w), eliminating chunk by chunk.

    Per trial, frames are linearised ``chunk`` at a time and eliminated in time order with
    GTSAM (``eliminatePartialSequential``); what is left — a factor on the next frame and the
    constants — is carried into the next chunk. The factors left on the constants by every trial
    and the constants' prior are eliminated last. Back-substitution runs over the kept
    conditionals (:mod:`.marginals`).

    Returns ``(dX list of (T_i, nPa), dW (nWa,), chains (one ConditionalChain per trial, None
    without frame variables), R_w (nWa, nWa))``.
    """
    npa, nwa = problem.nPa, problem.nWa
    dims = {W_KEY: nwa}
    w_graph = gtsam.GaussianFactorGraph()
    pw = problem.prior_factor_w(w)
    if pw is not None:
        w_graph.add(pw)
    chains: list[ConditionalChain | None] = []
    for i, X in enumerate(Xp):
        T = X.shape[0]
        keys = problem.frame_keys(i)
        if npa == 0:  # constants only: fold each chunk's factors into the constants' summary
            for a in range(0, T, chunk):
                g = gtsam.GaussianFactorGraph()
                g.push_back(w_graph)
                for f in problem.frame_factors(i, X, w, a, min(a + chunk, T)):
                    g.add(f)
                w_graph = _summary_on_w(g)
            chains.append(None)
            continue
        blocks = []
        boundary = None
        dims.update({int(k): npa for k in keys})
        for a in range(0, T, chunk):
            b = min(a + chunk, T)
            g = gtsam.GaussianFactorGraph()
            if boundary is not None:
                g.push_back(boundary)
            # frame a's factor was consumed with X_{a-1} in the previous chunk; frame b's factor
            # is needed here because it holds the Brownian link from X_{b-1}
            for f in problem.frame_factors(i, X, w, 0 if a == 0 else a + 1, min(b + 1, T)):
                g.add(f)
            o = gtsam.Ordering()
            for t in range(a, b):
                o.push_back(int(keys[t]))
            bn, boundary = g.eliminatePartialSequential(o)
            blocks += conditionals_of(bn, dims)
        if nwa and boundary is not None and boundary.size():
            w_graph.push_back(boundary)  # what the trial says about the constants
        chains.append(chain_from_blocks(blocks, keys, npa, W_KEY if nwa else None, nwa))
    if nwa:
        o = gtsam.Ordering()
        o.push_back(W_KEY)
        bn = w_graph.eliminateSequential(o)
        c = bn.at(0)
        Rw = np.array(c.R(), copy=True)  # views into bn's storage: copy before it goes
        dw = np.linalg.solve(Rw, np.array(c.d(), copy=True))
    else:
        Rw, dw = np.zeros((0, 0)), np.zeros(0)
    dX = [back_substitute(ch, dw) if ch is not None else np.zeros((X.shape[0], 0))
          for ch, X in zip(chains, Xp)]
    return dX, dw, chains, Rw


def marginals(problem: GraphProblem, Xp: list[np.ndarray], w: np.ndarray):
    """Marginal covariances at (Xp, w): ``(covs, cross, Sigma_W)`` with, per trial, ``covs[i]``
    (T_i, nPa, nPa) and ``cross[i]`` (T_i, nPa, nWa) = Cov(X_k, W); ``Sigma_W`` (nWa, nWa)."""
    _, _, chains, Rw = solve_linear(problem, Xp, w)
    Sig_W = upper_covariance(Rw)
    covs, cross = [], []
    for ch, X in zip(chains, Xp):
        if ch is None:
            covs.append(np.zeros((X.shape[0], 0, 0)))
            cross.append(np.zeros((X.shape[0], 0, problem.nWa)))
        else:
            c, cw = chain_covariances(ch, Sig_W)
            covs.append(c)
            cross.append(cw)
    return covs, cross, Sig_W


def _inactive_variance(problem: GraphProblem, T: int) -> np.ndarray:
    """(T, nX) variances of entries that are not estimated: the prior's, grown by R per frame as
    in the filter (they receive no data)."""
    pr = problem.priors
    k = np.arange(1, T + 1)[:, None]
    return np.diag(pr.S0)[None, :] + k * np.diag(pr.R)[None, :]


def _finish(problem: GraphProblem, Xp, w, F, cfg: SmootherConfig, history, converged) -> SmootherResult:
    m = problem.model
    p, c = problem.p_idx, problem.w_idx
    if cfg.marginals:
        covs, cross, Sig_W = marginals(problem, Xp, w)
    estimates = []
    for i in range(problem.n_trials):
        T = problem.Ys[i].shape[0]
        X = problem.full_states(Xp[i], w)
        var = _inactive_variance(problem, T)
        S_last = np.diag(var[-1])
        if cfg.marginals:
            if p.size:
                var[:, p] = np.einsum("tii->ti", covs[i])
            if c.size:
                var[:, c] = np.diag(Sig_W)[None, :]
            S_last = np.diag(var[-1]).copy()
            if p.size:
                S_last[np.ix_(p, p)] = covs[i][-1]
            if c.size:
                S_last[np.ix_(c, c)] = Sig_W
                if p.size:
                    S_last[np.ix_(p, c)] = cross[i][-1]
                    S_last[np.ix_(c, p)] = cross[i][-1].T
        else:
            var[:] = np.nan
        lin = problem.evaluate(i, Xp[i], w, jacobian=False)
        est = Estimate(model=m, method="batch smoother", X=X, Err=np.sqrt(np.maximum(var, 0.0)),
                       residual=lin.residual, prediction=lin.prediction,
                       cost=problem.per_frame_cost(i, Xp[i], w), S_last=S_last,
                       iterations=None, info={"mode": problem.mode, "trial": i})
        estimates.append(est)
    ci = m.constant_indices
    W_full = problem.x0[ci].copy()
    Wcov = (problem.priors.S0 + problem.priors.R)[np.ix_(ci, ci)].copy()
    pos = {int(j): n for n, j in enumerate(ci)}
    sel = np.array([pos[int(j)] for j in c], dtype=int)
    if sel.size:
        W_full[sel] = w
        if cfg.marginals:
            Wcov[np.ix_(sel, sel)] = Sig_W
            others = np.setdiff1d(np.arange(ci.size), sel)
            Wcov[np.ix_(sel, others)] = 0.0
            Wcov[np.ix_(others, sel)] = 0.0
        else:
            Wcov[np.ix_(sel, sel)] = np.nan
    return SmootherResult(model=m, priors=problem.priors, estimates=estimates, W=W_full,
                          W_covariance=Wcov, objective=F, history=history, converged=converged,
                          timings={}, problem=problem)


def smooth(model: KinematicModel, Y, priors: Priors, *, mode: int = 3,
           config: SmootherConfig | None = None, X_init=None) -> SmootherResult:
    """Batch-smooth one trial ``Y`` (T, nY): MAP of all frames and the constants, with standard
    errors from the marginal covariances. ``X_init`` (T, nX) optionally replaces the filter
    initialisation."""
    cfg = config or SmootherConfig()
    problem = GraphProblem.create(model, [Y], priors, mode=mode, robust=cfg.robust)
    return solve_problem(problem, cfg, None if X_init is None else [np.asarray(X_init, float)])


def smooth_trials(model: KinematicModel, Ys, priors: Priors, *, mode: int = 3,
                  config: SmootherConfig | None = None) -> SmootherResult:
    """Several trials of one subject (e.g. a static calibration trial and movement trials) in one
    graph sharing the constants. ``Ys``: list of (T_i, nY). Each trial's first frame gets the
    prior of ``priors`` on the time-varying entries; the constants' prior counts once."""
    cfg = config or SmootherConfig()
    problem = GraphProblem.create(model, list(Ys), priors, mode=mode, robust=cfg.robust)
    return solve_problem(problem, cfg)
