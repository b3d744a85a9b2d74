"""Noise levels from the data: expectation-maximisation of the measurement noise ``V`` and the
Brownian drift ``R`` on the batch smoother (docs/noise.md).

Model (docs/priors.md): ``X_{k+1} = X_k ⊕ w_k``, ``w_k ~ N(0, R)`` on the estimated
time-varying entries; ``y_k = h(X_k, W) + v_k``, ``v_k ~ N(0, V)`` on the observed rows; the
first frame ``N(x0, S0 + R)``; the constants ``W`` keep the user's prior (it encodes anatomy,
not noise). The parameters ``θ`` are diagonal: one variance per *group* of residual rows (a
sensor, or with ``per="axis"`` a row) and per group of time-varying entries (an entry, or with
``drift="joint"`` a joint's translational or rotational entries).

**E-step** at ``θ_n``: the smoother's MAP ``(X̂, Ŵ)`` and, from the conditionals of the same
elimination (:mod:`.graph.marginals`), the marginal covariance ``Σ_k`` of each frame, ``C_k =
Cov(X_k, W)``, ``Σ_W`` and the lag-one cross covariance ``L_k = Cov(X_k, X_{k+1})``. With the
model linearised at the MAP — residual ``r̂_k`` (nR,), Jacobian ``J_k = [J_X  J_W]`` (nR, nPa+nWa),
Brownian increment ``d̂_k = X̂_{k+1} ⊖ X̂_k`` with Jacobians ``D⁺_k, D⁻_k`` (identity and minus
identity without manifold rotations):

    E[r_k,ρ²] = r̂_k,ρ² + (J_k Σ_{k,W} J_kᵀ)_ρρ,        Σ_{k,W} = [[Σ_k, C_k], [C_kᵀ, Σ_W]]
    E[d_k,i²] = d̂_k,i² + (D⁺ Σ_{k+1} D⁺ᵀ + D⁻ Σ_k D⁻ᵀ + D⁻ L_k D⁺ᵀ + D⁺ L_kᵀ D⁻ᵀ)_ii

**M-step** (closed form; ``O_g`` the observed, non-outlier (frame, row) pairs of group g, ``B_g``
the (frame link, entry) pairs of a drift group over every trial):

    V_g = (1 / |O_g|) Σ_{(k,ρ)∈O_g} E[r_k,ρ²]          R_g = (1 / |B_g|) Σ_{(k,i)∈B_g} E[d_k,i²]

and with ``estimate_x0`` on the estimated time-varying entries (``μ_1``, ``Σ_1`` the first
frame's mean and covariance in each of the ``n`` trials):
``x0 = mean μ_1``, ``S0_ii = max(mean (Σ_1,ii + (μ_1,i - x0_i)²) - R_ii, floor)``.

**Marginal likelihood** (Laplace approximation at the MAP; exact in the linear-Gaussian case):

    log p(Y | θ) ≈ -F(X̂, Ŵ) - ½ Σ_{observed rows} log(2π V_ρρ) - ½ (T - n) log det R_p
                   - ½ n log det C_{p|w} - ½ log det C_w - ½ log det H

with ``F`` the smoother's objective, ``R_p`` the drift on the estimated entries, ``C_{p|w}``
and ``C_w`` the first frame's and the constants' prior covariances, and ``H`` the Gauss-Newton
Hessian (``log det H = 2 Σ log |diag R|`` over every conditional of the elimination); the
``2π`` terms of the states cancel. It is reported after every iteration. In the
linear-Gaussian case EM cannot decrease it; with the model linearised at a moving MAP it might,
so an M-step that would lower it is halved in log-variance (``θ ← θ^{1-α} θ_EM^α``, α = 1, ½,
…) until it does not, and EM stops when no halving helps. The history therefore never
decreases; ``NoiseEstimate.info["halvings"]`` says how often the safeguard acted.

**Outliers.** With the smoother's :class:`~mocap_graph.graph.smoother.OutlierRejection`
(default), the samples the smoother flags at the starting noise are treated as missing data
during EM (``info["em_outliers"]``; so they never inflate ``V``). After EM the gate
(:func:`~mocap_graph.graph.smoother.detect_outliers`) is tested once at the estimated noise and
EM's answer, and the samples failing it are left out of the final smoother
(``result.outliers``, ``info["outliers"]``), which runs without outlier rounds of its own: the
smoother's rounds at the estimated, smaller noise flagged fast motion that the Brownian prior
does not follow and the withheld-marker error rose (docs/noise.md, 'Outliers'). With
``outlier_rounds`` > 1 EM runs again on a changed set; the likelihood of a new data set is a
new series, recorded in ``info["round"]``.

**Uncertainty** of the estimated standard deviations (``uncertainty="curvature"``): the
observed information in ``u = log σ`` is the negative Hessian of ``log p(Y | θ)``; its gradient
is exact by Fisher's identity (``∂/∂u_g log p(Y|θ) = E[∂/∂u_g log p(Y, X|θ)] = -|O_g| + Σ E[r²]
/ V_g``, likewise for drift groups), and its Hessian is the finite difference of that gradient
(one extra E-step per parameter, step 0.05 in ``u``). ``se(σ) = σ · sqrt([I⁻¹]_gg)``. It is the
curvature at the optimum, not a bootstrap: it assumes the model (Brownian motion, Gaussian
noise) is right. The same E-steps give the smoother's sensitivity to each parameter, and the
result's standard errors then include the noise estimate's own uncertainty,
``Cov(x | Y, θ̂) + G I⁻¹ Gᵀ`` (:func:`with_noise_uncertainty`; the plug-in ones stay in
``result.info["plugin_stderr"]``).

**Several maxima.** ``log p(Y | θ)`` can have more than one maximum, and EM climbs to the one
above its start. On the 3-link arm, whose upper-arm hinge and elbow both swing the hand, EM from
the original's settings ends on 3 of 60 seeded 300-frame trials with the two hinges' drift rates
swapped (the upper arm's 0.07x, the elbow's 10x the truth), 400 nats below the maximum near the
true noise, and the intervals cover 0.1-0.3 instead of 0.9 (docs/noise.md, 'Several maxima').
So EM runs from the given noise and from ``starts - 1`` others, all on the data and outlier set
of the given start, and keeps the highest ``log p(Y)``: ``starts - 2`` with every std times
``10^u``, ``u`` from a scrambled Sobol sequence on ``[-start_spread, start_spread]`` (a factor of
10 either way by default), and last the *loose corner*, every std times ``10^start_spread``.
From a loose noise the smoother's posterior is broad, so its first solve does not yet pin the
weakly determined constants to the training samples, and EM tightens the noise from above (a
continuation in the noise level, as in deterministic annealing); a Sobol point in many
dimensions is almost never near that corner. On the real hand recording from the original's
settings the given start and the Sobol ones ended 3 495 nats or more below the loose corner's
maximum; the given start's noise predicts withheld samples 1.5x worse (docs/noise.md, 'Hand
recording'). ``info["starts"]`` lists each start's maximum, iterations, whether EM stopped
because no step along its direction raised ``log p(Y)`` (``stalled``) and its estimate; a
warning says when only one start reached the highest of several maxima. Cost: ``starts`` times one EM
run (the later outlier rounds and the curvature only once).

Several trials (``Ys`` a list) share ``θ`` and the constants (:func:`~.graph.smoother.smooth_trials`).

**Cost.** Every E-step is O(T): a smoother solve warm-started from the previous E-step's
trajectory (Gauss-Newton iterations of O(T) each, without outlier rounds), one more
linearisation at its MAP, and the backward covariance recursion for ``Σ_k``, ``C_k``, ``L_k``
(all three enter the M-step). What varies is the number of Gauss-Newton iterations per E-step
(one near convergence, tens after a large M-step). The most expensive single step on a long
trial is usually the first solve at the starting noise, with the smoother's outlier rounds: a
caller who has it already passes it as ``initial``.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field, replace

import numpy as np

from ._threads import single_threaded_blas
from .errors import MocapGraphError, MocapGraphWarning, OptionError
from .graph.factors import GraphProblem
from .graph.marginals import chain_lag_covariances, upper_covariance
from .graph.smoother import CHUNK, SmootherConfig, SmootherResult, detect_outliers, solve_linear, solve_problem
from .kinematics import quat_multiply
from .manifold import rotation_triplets, state_retract
from .model import Category, JointType, KinematicModel, SensorType
from .priors import Priors, check_priors
from .residuals import evaluate_residuals
from .simulate import Simulation

__all__ = ["NoiseEstimate", "add_sensor_noise", "estimate_noise", "simulate_noise_model"]

#: Smallest variance the M-step returns, relative to the starting one (a sensor that fits
#: perfectly would otherwise drive its variance, and the likelihood, to infinity).
VARIANCE_FLOOR = 1e-8
#: Step in log-std of the finite-difference curvature.
CURVATURE_STEP = 0.05
#: EM runs from the given noise and from this many minus one others (module docstring,
#: 'Several maxima').
DEFAULT_STARTS = 4
#: Two starts whose final log p(Y) differ by less than this many nats reached the same maximum.
SAME_MAXIMUM_NATS = 1.0
#: A sensor is flagged when its estimated std exceeds this multiple of the median of its kind.
LOOSE_SENSOR_FACTOR = 5.0
#: A sensor whose estimated std is under 1/TIGHT_SENSOR_FACTOR of the median of its kind is
#: fitted almost exactly by the model (warning: its estimate is not a noise level).
TIGHT_SENSOR_FACTOR = 20.0


@dataclass(frozen=True, eq=False)
class NoiseEstimate:
    """What :func:`estimate_noise` found.

    ``sensor_std``: ``{sensor (or residual row with per="axis"): std}`` in the residual's units
    (length unit for markers; quaternion-vector and goniometer units, about rad/2 and rad);
    ``drift_std``: ``{entry (or "segment.translation" / "segment.rotation" with drift="joint"):
    std per frame}`` (entry units; per √s divide by √dt); ``sensor_std_se``, ``drift_std_se``:
    their standard errors (``uncertainty``: ``"curvature"`` of the marginal likelihood in
    log-std, module docstring; NaN with ``"none"``); ``priors``: the priors with the estimated
    ``V``, ``R`` (and with ``estimate_x0`` the first frame's ``x0``, ``S0``) to reuse;
    ``log_likelihood``: one value per E-step (first: at the starting noise), never decreasing
    within an outlier round; ``result``: the smoother at the estimated noise (with the user's
    outlier rejection on all the data; with ``uncertainty="curvature"`` its standard errors
    include the noise estimate's own uncertainty, :func:`with_noise_uncertainty`);
    ``standardized``: ``{sensor: (mean, std)}`` of its standardised residuals
    ``r̂ / sqrt(V - J Σ Jᵀ)`` (about (0, 1) when the noise model fits);
    ``warnings``: every doubt, also issued as :class:`~mocap_graph.errors.MocapGraphWarning`.
    """

    sensor_std: dict[str, float]
    drift_std: dict[str, float]
    sensor_std_se: dict[str, float]
    drift_std_se: dict[str, float]
    uncertainty: str
    priors: Priors
    log_likelihood: list[float]
    result: SmootherResult
    standardized: dict[str, tuple[float, float]]
    converged: bool
    warnings: list[str] = field(default_factory=list)
    info: dict = field(default_factory=dict)

    @property
    def iterations(self) -> int:
        """M-steps accepted."""
        return max(len(self.log_likelihood) - 1, 0)

    def summary(self) -> str:
        lines = [f"noise estimate: {self.iterations} EM iterations, "
                 f"{'converged' if self.converged else 'NOT converged'}, log p(Y) "
                 f"{self.log_likelihood[0]:.6g} -> {self.log_likelihood[-1]:.6g}"]
        starts = self.info.get("starts", [])
        if len(starts) > 1:
            ends = ", ".join("failed" if "failed" in r else
                             f"{r['log_likelihood']:.6g}" + (" (kept)" if r["kept"] else "") for r in starts)
            lines.append(f"  log p(Y) reached from {len(starts)} starts: {ends}")
        lines.append(f"  {'sensor':<28} {'std':>10} {'± se':>9} {'z mean':>7} {'z std':>6}")
        for n, v in self.sensor_std.items():
            zm, zs = self.standardized.get(n, (np.nan, np.nan))
            lines.append(f"  {n:<28} {v:>10.4g} {self.sensor_std_se[n]:>9.2g} {zm:>7.2f} {zs:>6.2f}")
        lines.append(f"  {'drift (per frame)':<28} {'std':>10} {'± se':>9}")
        for n, v in self.drift_std.items():
            lines.append(f"  {n:<28} {v:>10.4g} {self.drift_std_se[n]:>9.2g}")
        lines += [f"  warning: {w}" for w in self.warnings]
        return "\n".join(lines)


# ------------------------------------------------------------------ parameter groups
def _sensor_groups(model: KinematicModel, per: str) -> tuple[list[str], list[np.ndarray]]:
    """Names and residual rows of each V group."""
    names, rows = [], []
    snames = model.sensor_names()
    ends = np.append(model.r_start, model.nR)
    for s in range(model.n_sensors):
        r = np.arange(ends[s], ends[s + 1])
        if per == "sensor":
            names.append(snames[s])
            rows.append(r)
        else:
            names += [model.residual_names[i] for i in r]
            rows += [np.array([i]) for i in r]
    return names, rows


def _drift_groups(model: KinematicModel, p_idx: np.ndarray, drift: str) -> tuple[list[str], list[np.ndarray]]:
    """Names and positions within ``p_idx`` of each R group."""
    if drift == "entry":
        return [model.state_names[i] for i in p_idx], [np.array([k]) for k in range(p_idx.size)]
    seg_of = np.repeat(np.arange(model.n_segments), model.x_size)
    names, groups = [], []
    for s in dict.fromkeys(int(v) for v in seg_of[p_idx]):
        for sp, label in ((1, "translation"), (2, "rotation")):
            k = np.flatnonzero((seg_of[p_idx] == s) & (model.state_spatial[p_idx] == sp))
            if k.size:
                names.append(f"{model.names[s]}.{label}")
                groups.append(k)
    return names, groups


@dataclass
class _Stats:
    """Sufficient statistics of one E-step and its log-likelihood."""

    loglik: float
    Sr: np.ndarray  #: (nR,) Σ E[r²] over observed samples
    nr: np.ndarray  #: (nR,) observed samples
    Sd: np.ndarray  #: (nPa,) Σ E[d²] over Brownian links
    nd: int  #: Brownian links per entry (all trials)
    mu1: list[np.ndarray]  #: per trial X_1 ⊖ x0_p
    var1: list[np.ndarray]  #: per trial diag Σ_1
    z_sum: np.ndarray  #: (nS,) Σ standardised residual rows
    z_sq: np.ndarray  #: (nS,) Σ their squares
    z_n: np.ndarray  #: (nS,) rows counted


def _e_step(problem: GraphProblem, Xp: list[np.ndarray], w: np.ndarray, F: float) -> _Stats:
    """Moments of the residuals and Brownian increments under the Laplace posterior at (Xp, w),
    and ``log p(Y)`` (module docstring). ``problem`` must have a diagonal ``V`` and no robust
    loss; ``F`` is its objective at (Xp, w)."""
    m = problem.model
    npa = problem.nPa
    v = np.diag(problem.priors.V)
    with single_threaded_blas():
        _, _, chains, Rw = solve_linear(problem, Xp, w)
    Sig_W = upper_covariance(Rw)
    logdet_H = 2.0 * float(np.sum(np.log(np.abs(np.diag(Rw))))) if Rw.size else 0.0
    Sr, nr = np.zeros(m.nR), np.zeros(m.nR)
    Sd = np.zeros(npa)
    nd = 0
    mu1, var1 = [], []
    nS = m.n_sensors
    z_sum, z_sq, z_n = np.zeros(nS), np.zeros(nS), np.zeros(nS)
    for i, (ch, X) in enumerate(zip(chains, Xp)):
        T = X.shape[0]
        if ch is not None:
            logdet_H += 2.0 * float(np.sum(np.log(np.abs(np.einsum("tii->ti", ch.R)))))
            cov, cw, lag = chain_lag_covariances(ch, Sig_W)
        else:
            cov, cw, lag = np.zeros((T, 0, 0)), np.zeros((T, 0, problem.nWa)), np.zeros((max(T - 1, 0), 0, 0))
        Y = problem.Ys[i]
        for a in range(0, T, CHUNK):
            b = min(a + CHUNK, T)
            lin = problem.evaluate_block(Y[a:b], problem.whitening(Y[a:b]), X[a:b], w, jacobian=True)
            obs = ~np.isnan(lin.residual)
            A, B = lin.A_meas, lin.B_meas  # whitened: rows of L_V⁻¹ J
            q = np.einsum("tri,tij,trj->tr", A, cov[a:b], A)
            if problem.nWa:
                q += 2.0 * np.einsum("tri,tij,trj->tr", A, cw[a:b], B)
                q += np.einsum("tri,ij,trj->tr", B, Sig_W, B)
            e2 = lin.e_meas**2
            Sr += np.sum(np.where(obs, (e2 + q) * v, 0.0), axis=0)
            nr += obs.sum(axis=0)
            # standardised residual: r̂ has covariance V - J Σ Jᵀ (whitened: 1 - q)
            z = np.where(obs, lin.e_meas / np.sqrt(np.maximum(1.0 - q, 1e-12)), 0.0)
            z_sum += np.add.reduceat(z, m.r_start, axis=1).sum(axis=0) if nS else 0.0
            z_sq += np.add.reduceat(z**2, m.r_start, axis=1).sum(axis=0) if nS else 0.0
            z_n += np.add.reduceat(obs.astype(float), m.r_start, axis=1).sum(axis=0) if nS else 0.0
        if npa:
            mu1.append(problem.minus_p(X[0], problem.x0[problem.p_idx]))
            var1.append(np.diag(cov[0]).copy())
            if T > 1:
                d = problem.minus_p(X[1:], X[:-1])
                if problem.rot_p.size:
                    Dn, Dp = problem.minus_jacobians_p(d)
                    var = (np.einsum("tij,tjk,tik->ti", Dn, cov[1:], Dn) + np.einsum("tij,tjk,tik->ti", Dp, cov[:-1], Dp)
                           + 2.0 * np.einsum("tij,tjk,tik->ti", Dp, lag, Dn))
                else:
                    var = np.einsum("tii->ti", cov[1:]) + np.einsum("tii->ti", cov[:-1]) - 2.0 * np.einsum("tii->ti", lag)
                Sd += np.sum(d**2 + var, axis=0)
                nd += T - 1
    n_trials = problem.n_trials
    ll = -F - 0.5 * float(np.sum(nr * np.log(2.0 * np.pi * v))) - 0.5 * logdet_H
    if problem.nWa:
        ll += float(np.linalg.slogdet(problem.Lw_inv)[1])
    if npa:
        ll += n_trials * float(np.linalg.slogdet(problem.Lc_inv)[1]) + nd * float(np.linalg.slogdet(problem.LQ_inv)[1])
    return _Stats(ll, Sr, nr, Sd, nd, mu1, var1, z_sum, z_sq, z_n)


# ------------------------------------------------------------------ parameters <-> priors
@dataclass
class _Theta:
    """Log-variances of the groups, and the first frame's prior on the estimated entries."""

    uV: np.ndarray
    uR: np.ndarray
    x0p: np.ndarray
    s0p: np.ndarray


class _Layout:
    def __init__(self, model: KinematicModel, priors: Priors, p_idx: np.ndarray, per: str, drift: str):
        self.model, self.base, self.p_idx = model, priors, p_idx
        self.v_names, self.v_rows = _sensor_groups(model, per)
        self.r_names, self.r_groups = _drift_groups(model, p_idx, drift)

    def theta_of(self, priors: Priors) -> _Theta:
        v, r = np.diag(priors.V), np.diag(priors.R)[self.p_idx]
        return _Theta(np.log(np.array([v[g].mean() for g in self.v_rows])),
                      np.log(np.array([r[g].mean() for g in self.r_groups])),
                      priors.x0[self.p_idx].copy(), np.diag(priors.S0)[self.p_idx].copy())

    def priors_of(self, th: _Theta) -> Priors:
        b = self.base
        v = np.diag(b.V).copy()
        for g, u in zip(self.v_rows, th.uV):
            v[g] = np.exp(u)
        R = np.diag(np.diag(b.R)).copy()
        rp = np.diag(R)[self.p_idx].copy()
        for g, u in zip(self.r_groups, th.uR):
            rp[g] = np.exp(u)
        R[self.p_idx, self.p_idx] = rp
        x0 = b.x0.copy()
        x0[self.p_idx] = th.x0p
        S0 = b.S0.copy()
        S0[self.p_idx, self.p_idx] = th.s0p
        return Priors(x0, S0, R, np.diag(v))

    def m_step(self, st: _Stats, th: _Theta, floor: _Theta, estimate_x0: bool) -> _Theta:
        uV = np.array([np.log(max(st.Sr[g].sum() / st.nr[g].sum(), np.exp(f))) if st.nr[g].sum() else u
                       for g, u, f in zip(self.v_rows, th.uV, floor.uV)])
        uR = np.array([np.log(max(st.Sd[g].sum() / (st.nd * g.size), np.exp(f))) if st.nd else u
                       for g, u, f in zip(self.r_groups, th.uR, floor.uR)])
        x0p, s0p = th.x0p, th.s0p
        if estimate_x0 and st.mu1:
            mu = np.array(st.mu1)  # (n_trials, nPa): X_1 ⊖ x0_p
            shift = mu.mean(axis=0)
            x0p = th.x0p + shift  # additive update of the chart (exact without manifold rotations)
            rp = np.exp(uR)[self._entry_group()]
            s1 = np.mean(np.array(st.var1) + (mu - shift) ** 2, axis=0) - rp
            s0p = np.maximum(s1, np.exp(floor.uR)[self._entry_group()])
        return _Theta(uV, uR, x0p, s0p)

    def _entry_group(self) -> np.ndarray:
        out = np.zeros(self.p_idx.size, int)
        for j, g in enumerate(self.r_groups):
            out[g] = j
        return out

    def gradient(self, st: _Stats, th: _Theta) -> np.ndarray:
        """Fisher-identity gradient of log p(Y) in the log-std of every group (V then R)."""
        gv = [-st.nr[g].sum() + st.Sr[g].sum() / np.exp(u) for g, u in zip(self.v_rows, th.uV)]
        gr = [-st.nd * g.size + st.Sd[g].sum() / np.exp(u) for g, u in zip(self.r_groups, th.uR)]
        return np.array(gv + gr)


def _em_stop_test(gain: float, gain_before: float | None, eps: float) -> bool | None:
    """One test of EM's stopping rule: did this EM step gain at most ``eps`` nats, and so, by
    Aitken's projection, does the rest of the way? EM converges linearly, the gains of
    consecutive EM steps shrinking by a rate ``c = gain / gain_before``, so what is left is
    about ``gain · c / (1 - c)``; ``c`` is near 1 in weakly determined directions, where one
    small gain is no sign of being near the maximum. ``gain_before``: the EM step just before,
    None when there is none or an extrapolation came between: then None (no rate) unless the
    gain alone fails. EM stops after two passed tests with none failed between (a rate from one
    pair of gains may be that of the fast directions only)."""
    if gain > eps:
        return False
    if gain <= 0.0:
        return True  # no ascent at all: a stationary point
    if gain_before is None:
        return None
    if gain_before <= gain:
        return False  # the gains are not shrinking
    c = gain / gain_before
    return gain * c / (1.0 - c) <= eps


def _vec(th: _Theta) -> np.ndarray:
    return np.concatenate([th.uV, th.uR, th.x0p, np.log(th.s0p)])


def _unvec(u: np.ndarray, lay: _Layout) -> _Theta:
    a, b, n = len(lay.v_rows), len(lay.r_groups), lay.p_idx.size
    return _Theta(u[:a].copy(), u[a:a + b].copy(), u[a + b:a + b + n].copy(), np.exp(u[a + b + n:]))


def _mask_outliers(model: KinematicModel, Ys: list[np.ndarray], masks: list[np.ndarray]) -> list[np.ndarray]:
    out = []
    for Y, mk in zip(Ys, masks):
        Y = Y.copy()
        for s in np.flatnonzero(mk.any(axis=0)):
            Y[mk[:, s], model.sensor_y_rows(int(s))] = np.nan
        out.append(Y)
    return out


def _spread_starts(th: _Theta, n: int, decades: float) -> list[_Theta]:
    """``n`` further EM starts: ``n - 1`` with every noise std of ``th`` times
    ``10^(decades·u)``, ``u`` in [-1, 1] from a scrambled Sobol sequence (seed 0: the same starts
    every run), and last the loose corner, every std times ``10^decades`` (module docstring,
    'Several maxima'); the first frame's prior unchanged."""
    if n <= 0:
        return []
    from scipy.stats import qmc

    d = th.uV.size + th.uR.size
    k = n - 1
    U = (2.0 * qmc.Sobol(d, scramble=True, seed=0).random_base2(int(np.ceil(np.log2(k))))[:k] - 1.0 if k
         else np.zeros((0, d)))
    U = np.vstack([U, np.ones((1, d))])
    step = 2.0 * np.log(10.0) * decades * U  # in log-variance: twice the log-std
    return [_Theta(th.uV + u[:th.uV.size], th.uR + u[th.uV.size:], th.x0p.copy(), th.s0p.copy()) for u in step]


def _check_options(per: str, drift: str, max_iterations, tol, uncertainty: str, outlier_rounds,
                   starts=1, start_spread=1.0, max_halvings=6, accelerate=True) -> None:
    if per not in ("sensor", "axis"):
        raise OptionError(f"per must be 'sensor' or 'axis', got {per!r}")
    if drift not in ("entry", "joint"):
        raise OptionError(f"drift must be 'entry' or 'joint', got {drift!r}")
    if uncertainty not in ("curvature", "none"):
        raise OptionError(f"uncertainty must be 'curvature' or 'none', got {uncertainty!r}")
    for name, val in (("max_iterations", max_iterations), ("outlier_rounds", outlier_rounds), ("starts", starts)):
        if not isinstance(val, (int, np.integer)) or isinstance(val, bool) or val < 1:
            raise OptionError(f"{name} must be an integer >= 1, got {val!r}")
    if not isinstance(tol, (int, float)) or isinstance(tol, bool) or not np.isfinite(tol) or tol < 0:
        raise OptionError(f"tol must be a finite number >= 0, got {tol!r}")
    if (not isinstance(start_spread, (int, float)) or isinstance(start_spread, bool) or not np.isfinite(start_spread)
            or start_spread <= 0):
        raise OptionError(f"start_spread must be a finite number > 0 (decades), got {start_spread!r}")
    if not isinstance(max_halvings, (int, np.integer)) or isinstance(max_halvings, bool) or max_halvings < 0:
        raise OptionError(f"max_halvings must be an integer >= 0, got {max_halvings!r}")
    if not isinstance(accelerate, (bool, np.bool_)):
        raise OptionError(f"accelerate must be True or False, got {accelerate!r}")


def _check_initial(initial: SmootherResult, full: GraphProblem) -> None:
    """``initial`` must be the smoother's answer to ``full`` (same data, priors, mode, rotations)."""
    if not isinstance(initial, SmootherResult):
        raise OptionError(f"initial must be a SmootherResult (smooth(...)), got {type(initial).__name__}")
    got = initial.problem
    if got.model.state_names != full.model.state_names or got.model.sensor_names() != full.model.sensor_names():
        raise OptionError("initial was solved with another model (its state or sensor names differ)")
    if got.n_trials != full.n_trials:
        raise OptionError(f"initial has {got.n_trials} trial(s), Ys has {full.n_trials}")
    for i, (a, b) in enumerate(zip(got.Ys, full.Ys)):
        # the result's problem has its outliers as missing samples: compare the rest
        if a.shape != b.shape or not np.array_equal(np.where(np.isnan(a), b, a), b, equal_nan=True):
            raise OptionError(f"initial was solved on other data: trial {i + 1} has shape {a.shape} there, "
                              f"{b.shape} here, or differing samples")
    for name in ("x0", "S0", "R", "V"):
        if not np.array_equal(getattr(got.priors, name), getattr(full.priors, name)):
            raise OptionError(f"initial was solved with other priors: its {name} differs from the (diagonal) "
                              f"starting priors given here")
    if (got.mode, got.rotations) != (full.mode, full.rotations):
        raise OptionError(f"initial was solved with mode {got.mode}, rotations {got.rotations!r}; "
                          f"expected mode {full.mode}, rotations {full.rotations!r}")


# ------------------------------------------------------------------ EM
def estimate_noise(model: KinematicModel, Ys, priors: Priors, *, per: str = "sensor", drift: str = "entry",
                   estimate_x0: bool = False, max_iterations: int = 100, tol: float = 1e-5,
                   mode: int = 3, config: SmootherConfig | None = None, uncertainty: str = "curvature",
                   max_halvings: int = 6, outlier_rounds: int = 1, accelerate: bool = True,
                   starts: int = DEFAULT_STARTS, start_spread: float = 1.0,
                   initial: SmootherResult | None = None) -> NoiseEstimate:
    """Estimate ``V`` (per sensor or per residual row) and ``R`` (per time-varying entry or per
    joint) by EM on the batch smoother (module docstring for the equations).

    ``Ys``: one (T, nY) trial or a list of trials sharing the noise and the constants;
    ``priors``: the starting noise (its ``V``, ``R`` are used through their diagonals) and the
    constants' prior, which is kept; ``estimate_x0``: also the first frame's prior on the
    time-varying entries; ``tol``: stop when an EM step gains at most ``tol`` nats of
    ``log p(Y)`` per observed residual row and so, by Aitken's projection from the last two
    EM steps' gains, does the rest of the way, twice in a row (:func:`_em_stop_test`);
    ``config``: the smoother's options (its
    ``outliers`` rule decides the samples left out of the V update; ``robust`` losses are not
    used during EM); ``uncertainty``: ``"curvature"`` (one extra E-step per parameter) or
    ``"none"``; ``max_halvings``: of the safeguarded M-step; ``outlier_rounds`` (1: EM runs once,
    without the samples flagged at the starting noise; the gate re-tested at the estimated noise
    decides only the final smoother's set): with more, EM runs again on a changed set, at most
    this many times; ``accelerate``: SQUAREM extrapolation
    (every accepted point still raises ``log p(Y)``; False is plain EM); ``initial``: the
    smoother's answer at the starting noise when the caller has it already (``smooth(model, Y,
    priors, config=config)``, or :func:`~.graph.smoother.smooth_trials` for several trials):
    its outliers and trajectory stand in for EM's own first solve, which is the same solve (with
    its outlier rounds, the most expensive step on a long trial) — its data, priors (diagonal),
    mode and rotations must be those given here. Returns a :class:`NoiseEstimate`.
    """
    _check_options(per, drift, max_iterations, tol, uncertainty, outlier_rounds, starts, start_spread, max_halvings,
                   accelerate)
    cfg = config or SmootherConfig()
    Ys = [Ys] if isinstance(Ys, np.ndarray) and np.ndim(Ys) == 2 else list(Ys)
    base = check_priors(model, priors)
    notes: list[str] = []
    if np.count_nonzero(base.V - np.diag(np.diag(base.V))) or np.count_nonzero(base.R - np.diag(np.diag(base.R))):
        notes.append("the starting V or R is not diagonal: EM estimates diagonal ones (the off-diagonal terms are dropped)")
    base = Priors(base.x0, base.S0, np.diag(np.diag(base.R)), np.diag(np.diag(base.V)))
    t_start = time.perf_counter()
    full = GraphProblem.create(model, Ys, base, mode=mode, rotations=cfg.rotations)
    lay = _Layout(model, base, full.p_idx, per, drift)
    th = lay.theta_of(base)
    floor = _Theta(th.uV + np.log(VARIANCE_FLOOR), th.uR + np.log(VARIANCE_FLOOR), th.x0p, th.s0p)
    em_cfg = replace(cfg, outliers=None, robust=None, warn=False, marginals=False, verbose=False, callback=None,
                     constants="map")
    n_obs = 1.0

    n_estep = [0]

    def solve(theta: _Theta, Y_use: list[np.ndarray], X_init) -> tuple[SmootherResult, _Stats]:
        n_estep[0] += 1
        prob = GraphProblem.create(model, Y_use, lay.priors_of(theta), mode=mode, rotations=cfg.rotations)
        res = solve_problem(prob, em_cfg, X_init)
        Xp = [e.X[:, prob.p_idx] for e in res.estimates]
        w = res.estimates[0].X[0, prob.w_idx]
        return res, _e_step(prob, Xp, w, res.objective)

    # the samples left out: the smoother's own rule at the starting noise
    if initial is None:
        first = solve_problem(full, replace(cfg, warn=False, marginals=False, constants="map"))
    else:
        _check_initial(initial, full)
        first = initial
    masks = first.outliers if cfg.outliers is not None else [np.zeros((Y.shape[0], model.n_sensors), bool) for Y in Ys]
    X_cur = [e.X for e in first.estimates]
    history: list[float] = []
    rounds: list[int] = []
    halvings: list[int] = []
    seconds: list[float] = []
    steps: list[str] = []
    converged = False
    stalled = False
    st: _Stats | None = None
    round_log: list[dict] = []
    em_masks = masks
    start_log: list[dict] = []

    def run_em(th_start: _Theta, Y_use: list[np.ndarray], X_start) -> dict:
        """EM (SQUAREM-accelerated) from ``th_start`` on ``Y_use`` to its stopping rule."""
        nonlocal n_obs
        run: dict = {"history": [], "halvings": [], "steps": [], "seconds": [], "converged": False,
                     "stalled": False}
        t0 = time.perf_counter()
        res, st = solve(th_start, Y_use, X_start)
        n_obs = max(float(st.nr.sum()), 1.0)  # the same rows for every start of a round
        run["seconds"].append(time.perf_counter() - t0)
        run["history"].append(st.loglik)
        run["halvings"].append(0)
        run["steps"].append("start")
        run.update(th=th_start, st=st, X=[e.X for e in res.estimates])

        def em_step(th0: _Theta, st0: _Stats, X0) -> tuple[_Theta, _Stats, SmootherResult, int] | None:
            """One safeguarded EM step from (th0, st0): (theta, stats, result, halvings) or None."""
            target = lay.m_step(st0, th0, floor, estimate_x0)
            u0, ut = _vec(th0), _vec(target)
            alpha = 1.0
            for h in range(max_halvings + 1):
                cand = _unvec(u0 + alpha * (ut - u0), lay)
                res_c, st_c = solve(cand, Y_use, X0)
                if st_c.loglik >= st0.loglik:
                    return cand, st_c, res_c, h
                alpha *= 0.5
            return None

        def accept(th1: _Theta, st1: _Stats, res1: SmootherResult, h: int, kind: str, t0: float) -> float:
            gain = st1.loglik - run["st"].loglik
            run.update(th=th1, st=st1, X=[e.X for e in res1.estimates])
            run["history"].append(st1.loglik)
            run["halvings"].append(h)
            run["steps"].append(kind)
            run["seconds"].append(time.perf_counter() - t0)
            if cfg.verbose:
                print(f"  EM iteration {len(run['history']) - 1:3d} ({kind}): log p(Y) {st1.loglik:.10g} "
                      f"(+{gain:.3g}), {h} halvings, {run['seconds'][-1]:.2f} s")
            return gain

        n_steps = 0
        g_last: float | None = None  # gain of the last EM step, when the next one follows it directly
        passes = 0  # stopping tests passed in a row (_em_stop_test)

        def stop(gain: float, gain_before: float | None) -> bool:
            nonlocal passes
            test = _em_stop_test(gain, gain_before, tol * n_obs)
            if test is not None:
                passes = passes + 1 if test else 0
            return passes >= 2

        def finish(converged: bool, stalled: bool = False) -> dict:
            run["converged"], run["stalled"] = converged, stalled
            return run

        while n_steps < max_iterations:
            # SQUAREM (Varadhan & Roland 2008, scheme S3) in the log-parameters: two EM steps
            # θ1 = M(θ), θ2 = M(θ1), then the extrapolation θ - 2a r + a² v (r = θ1 - θ,
            # v = θ2 - 2θ1 + θ, a = -|r|/|v| <= -1) stabilised by one more EM step; kept only if
            # log p(Y) does not fall below that of θ2, else θ2 stands (plain EM).
            t0 = time.perf_counter()
            u_prev = _vec(run["th"])
            step = em_step(run["th"], run["st"], run["X"])
            if step is None:
                return finish(True, True)  # no ascent along the EM direction: a stationary point
            g1 = accept(*step, "em", t0)
            n_steps += 1
            if stop(g1, g_last):
                return finish(True)
            g_last = g1
            if not accelerate or n_steps >= max_iterations:
                continue
            t0 = time.perf_counter()
            u1 = _vec(run["th"])
            step = em_step(run["th"], run["st"], run["X"])
            if step is None:
                return finish(True, True)
            g2 = accept(*step, "em", t0)
            n_steps += 1
            if stop(g2, g1):
                return finish(True)
            g_last = g2
            u2 = _vec(run["th"])
            r, v = u1 - u_prev, u2 - 2 * u1 + u_prev
            nv_ = float(np.linalg.norm(v))
            if nv_ == 0.0 or n_steps >= max_iterations:
                continue
            a = min(-1.0, -float(np.linalg.norm(r)) / nv_)
            t0 = time.perf_counter()
            try:
                cand = _unvec(u_prev - 2 * a * r + a * a * v, lay)
                res_x, st_x = solve(cand, Y_use, run["X"])
                step = em_step(cand, st_x, [e.X for e in res_x.estimates])
            except (MocapGraphError, np.linalg.LinAlgError, FloatingPointError, ValueError):
                step = None  # an extrapolation too far for the smoother: plain EM continues
            if step is not None and step[1].loglik >= run["st"].loglik:
                accept(*step, f"squarem a={a:.3g}", t0)
                n_steps += 1
                g_last = None  # the next EM step follows a jump: no rate from the pair
        return finish(False)

    for rnd in range(outlier_rounds):
        em_masks = masks  # the set this round of EM leaves out
        Y_use = _mask_outliers(model, Ys, masks)
        # the first round runs from the given noise and from starts-1 others spread about it
        # (module docstring, 'Several maxima'); later rounds continue from the best
        thetas = [th] + (_spread_starts(th, starts - 1, start_spread) if rnd == 0 else [])
        runs = []
        for k, th_k in enumerate(thetas):
            if cfg.verbose and len(thetas) > 1:
                print(f"  EM start {k + 1}/{len(thetas)}")
            # another start begins with its own smoother start (its constants and trajectory may
            # settle in another basin at another noise: module docstring, 'Several maxima')
            if k == 0:
                runs.append(run_em(th_k, Y_use, X_cur))
                continue
            try:
                runs.append(run_em(th_k, Y_use, None))
            except (MocapGraphError, np.linalg.LinAlgError, FloatingPointError) as exc:
                # a start too far for the smoother (e.g. scales double precision cannot hold)
                runs.append({"failed": f"{type(exc).__name__}: {str(exc).splitlines()[0][:200]}"})
        ok = [k for k, r in enumerate(runs) if "failed" not in r]
        best = max(ok, key=lambda k: runs[k]["st"].loglik)
        if rnd == 0:
            start_log = [{"start": k, "failed": r["failed"], "log_likelihood": float("nan"), "kept": False}
                         if "failed" in r else
                         {"start": k, "log_likelihood": float(r["st"].loglik), "iterations": len(r["history"]) - 1,
                          "converged": bool(r["converged"]), "stalled": bool(r["stalled"]), "kept": k == best,
                          "sensor_std": dict(zip(lay.v_names, map(float, np.exp(0.5 * r["th"].uV)))),
                          "drift_std": dict(zip(lay.r_names, map(float, np.exp(0.5 * r["th"].uR))))}
                         for k, r in enumerate(runs)]
        b = runs[best]
        th, st, X_cur = b["th"], b["st"], b["X"]
        converged, stalled = b["converged"], b["stalled"]
        history += b["history"]
        rounds += [rnd] * len(b["history"])
        halvings += b["halvings"]
        steps += b["steps"]
        seconds += b["seconds"]
        round_log.append({"round": rnd, "log_likelihood": st.loglik, "e_steps": n_estep[0],
                          "sensor_std": dict(zip(lay.v_names, map(float, np.exp(0.5 * th.uV)))),
                          "drift_std": dict(zip(lay.r_names, map(float, np.exp(0.5 * th.uR)))),
                          "outliers_per_sensor": np.sum([mk.sum(axis=0) for mk in masks], axis=0).tolist(),
                          "priors": lay.priors_of(th)})
        if cfg.outliers is None:
            break
        prob = GraphProblem.create(model, Ys, lay.priors_of(th), mode=mode, rotations=cfg.rotations)
        new = detect_outliers(prob, [X[:, prob.p_idx] for X in X_cur], X_cur[0][0, prob.w_idx], cfg.outliers)
        if all(np.array_equal(a, b) for a, b in zip(new, masks)):
            break
        masks = new
    else:
        if cfg.outliers is not None and outlier_rounds > 1:
            notes.append(f"the outlier set was still changing after {outlier_rounds} EM rounds")
    t_em = time.perf_counter() - t_start
    em_esteps = n_estep[0]
    assert st is not None
    est_priors = lay.priors_of(th)
    # the answer at the estimated noise, the user's options, the EM's outliers left out (the
    # gate is not re-tested at the estimated noise: module docstring, 'Outliers')
    final_cfg = replace(cfg, warn=False, outliers=None)
    final = solve_problem(GraphProblem.create(model, _mask_outliers(model, Ys, masks), est_priors, mode=mode,
                                              rotations=cfg.rotations), final_cfg, X_init=X_cur)
    final.info["outliers"] = [mk.copy() for mk in masks]
    final.info["n_outliers"] = int(sum(mk.sum() for mk in masks))
    # uncertainty: curvature of log p(Y) in log-std (Fisher-identity gradient, finite differences)
    P = len(lay.v_rows) + len(lay.r_groups)
    se_u = np.full(P, np.nan)
    noise_cov = None  # Cov(u), u the log-std of every group (sensors, then drift)
    if uncertainty == "curvature":
        Y_use = _mask_outliers(model, Ys, em_masks)
        g0 = lay.gradient(st, th)
        Hm = np.zeros((P, P))
        # the smoother's sensitivity to each parameter, G_j = (x̂(u + h e_j) ⊖ x̂(u)) / h, kept
        # as the estimated entries only (P x T x nPa numbers, not the full states)
        G_frames: list[list[np.ndarray]] = [[] for _ in X_cur]
        G_w = []
        fp = final.problem
        for j in range(P):
            d = np.zeros(P)
            d[j] = CURVATURE_STEP
            nv = len(lay.v_rows)
            # a step of h in log-std is 2h in log-variance
            cand = _Theta(th.uV + 2 * d[:nv], th.uR + 2 * d[nv:], th.x0p, th.s0p)
            res_j, st_j = solve(cand, Y_use, X_cur)
            for i, (e, X0) in enumerate(zip(res_j.estimates, X_cur)):
                G_frames[i].append(fp.minus_p(e.X[:, fp.p_idx], X0[:, fp.p_idx]) / CURVATURE_STEP)
            G_w.append(fp.minus_w(res_j.estimates[0].X[0, fp.w_idx], X_cur[0][0, fp.w_idx]) / CURVATURE_STEP)
            Hm[:, j] = (lay.gradient(st_j, cand) - g0) / CURVATURE_STEP
        Hm = 0.5 * (Hm + Hm.T)
        try:
            cov_u = np.linalg.inv(-Hm)
            se_u = np.sqrt(np.where(np.diag(cov_u) > 0, np.diag(cov_u), np.nan))
        except np.linalg.LinAlgError:
            cov_u = None
            notes.append("the curvature of the marginal likelihood is singular: no standard errors")
        if cov_u is not None:
            final = with_noise_uncertainty(final, [np.array(g) for g in G_frames], np.array(G_w), cov_u,
                                           CURVATURE_STEP, notes)
            noise_cov = cov_u
    std_v, std_r = np.exp(0.5 * th.uV), np.exp(0.5 * th.uR)
    nv = len(lay.v_rows)
    sensor_std = dict(zip(lay.v_names, map(float, std_v)))
    drift_std = dict(zip(lay.r_names, map(float, std_r)))
    sensor_se = dict(zip(lay.v_names, map(float, std_v * se_u[:nv])))
    drift_se = dict(zip(lay.r_names, map(float, std_r * se_u[nv:])))
    snames = model.sensor_names()
    standardized = {}
    for s in range(model.n_sensors):
        n = st.z_n[s]
        if n:
            mu = st.z_sum[s] / n
            standardized[snames[s]] = (float(mu), float(np.sqrt(max(st.z_sq[s] / n - mu**2, 0.0))))
    notes += _odd_sensors(model, lay, std_v)
    notes += _maxima_notes(start_log)
    if not converged:
        notes.append(f"EM did not converge in {max_iterations} iterations (the last EM step, or the rest of "
                     f"the way projected from it, gained more than tol={tol:g} nats per observed row); "
                     "raise max_iterations")
    if np.any(np.array(halvings) > 0):
        notes.append(f"{int(np.count_nonzero(np.array(halvings)))} M-step(s) had to be shortened to keep "
                     "log p(Y) from falling (the model is linearised at a moving MAP)")
    n_out = final.info["n_outliers"]
    if n_out:
        per_sensor = np.sum([mk.sum(axis=0) for mk in masks], axis=0)
        snames_ = model.sensor_names()
        worst = ", ".join(f"{snames_[s]} ({int(per_sensor[s])})" for s in np.argsort(-per_sensor)[:3] if per_sensor[s])
        n_em = int(sum(mk.sum() for mk in em_masks))
        notes.append(f"{n_out} sensor samples failed the outlier gate at the estimated noise and were left out "
                     f"of the result (most: {worst}; NoiseEstimate.result.outliers); {n_em} flagged before "
                     "were left out of the noise estimate")
    notes += final.warnings
    if cfg.warn:
        for msg in notes:
            warnings.warn(msg, MocapGraphWarning, stacklevel=2)
    info = {"round": rounds, "halvings": halvings, "steps": steps, "seconds": seconds, "em_seconds": t_em,
            "e_steps": em_esteps,
            "stalled": stalled, "outliers": masks, "em_outliers": em_masks, "n_observed_rows": n_obs,
            "rounds": round_log, "starts": start_log,
            "log_std_covariance": noise_cov, "log_std_names": list(lay.v_names) + list(lay.r_names)}
    return NoiseEstimate(sensor_std, drift_std, sensor_se, drift_se, uncertainty, est_priors, history,
                         final, standardized, converged, notes, info)


def with_noise_uncertainty(result: SmootherResult, G_frames: list[np.ndarray], G_w: np.ndarray,
                           cov_u: np.ndarray, h: float, notes: list[str] | None = None) -> SmootherResult:
    """``result`` with standard errors that include the noise estimate's own uncertainty.

    The smoother's intervals at the estimated noise ``θ̂`` treat it as known. To first order in
    the error of ``u = log σ`` (Kass and Steffey 1989, for empirical Bayes):

        Cov(x | Y) ≈ Cov(x | Y, θ̂) + G Cov(u) Gᵀ,        G_j = (x̂(u + h e_j) ⊖ x̂(u)) / h

    with ``x̂(u)`` the smoother's MAP; ``G_frames[i]`` (P, T_i, nPa): trial i's estimated
    time-varying entries, ``G_w`` (P, nWa): the estimated constants (from the solves of the
    curvature, step ``h``); ``Cov(u) = cov_u`` the inverse observed information. Added to every
    frame's and the constants' variances, to the last frame's covariance ``S_last`` and to
    ``W_covariance``; the plug-in standard errors stay in ``result.info["plugin_stderr"]``.
    Negative eigenvalues of ``cov_u`` (a likelihood not concave there) are dropped, with a note."""
    prob = result.problem
    p, c = prob.p_idx, prob.w_idx
    lam, Q = np.linalg.eigh(0.5 * (cov_u + cov_u.T))
    if np.any(lam < 0) and notes is not None:
        notes.append(f"the marginal likelihood is not concave in {int(np.sum(lam < 0))} direction(s) of the "
                     "noise parameters: those were left out of the standard errors' noise term")
    L = Q * np.sqrt(np.maximum(lam, 0.0))  # cov_u ≈ L Lᵀ
    Bw = L.T @ G_w.reshape(cov_u.shape[0], c.size)  # (P, nWa): G Cov(u) Gᵀ = Bᵀ B
    extra_W = Bw.T @ Bw
    idx = np.concatenate([p, c])
    estimates, plugin = [], []
    for i, est in enumerate(result.estimates):
        Err = est.Err.copy()
        plugin.append(est.Err)
        S_last = est.S_last.copy()
        if p.size:
            B = np.einsum("jm,jti->mti", L, G_frames[i])
            Err[:, p] = np.sqrt(Err[:, p] ** 2 + np.sum(B**2, axis=0))
            b_last = np.concatenate([B[:, -1, :], Bw], axis=1)
        else:
            b_last = Bw
        if c.size:
            Err[:, c] = np.sqrt(Err[:, c] ** 2 + np.diag(extra_W)[None, :])
        S_last[np.ix_(idx, idx)] += b_last.T @ b_last
        estimates.append(replace(est, Err=Err, S_last=S_last))
    Wcov = result.W_covariance.copy()
    if c.size:
        pos = {int(j): n for n, j in enumerate(result.model.constant_indices)}
        sel = np.array([pos[int(j)] for j in c], dtype=int)
        Wcov[np.ix_(sel, sel)] += extra_W
    out = replace(result, estimates=estimates, W_covariance=Wcov, info=dict(result.info))
    out.info["plugin_stderr"] = plugin
    out.info["noise_uncertainty"] = {"method": "first-order (Kass-Steffey) term G Cov(u) Gᵀ", "step": h,
                                     "parameters": int(cov_u.shape[0])}
    return out


def _maxima_notes(start_log: list[dict]) -> list[str]:
    """What the several EM starts say about the maxima of ``log p(Y)``."""
    if len(start_log) < 2:
        return []
    L = np.array([r["log_likelihood"] for r in start_log])
    best = int(np.nanargmax(L))
    reached = int(np.sum(L >= L[best] - SAME_MAXIMUM_NATS))
    out = []
    if reached == 1 and np.any(L < L[best] - SAME_MAXIMUM_NATS):
        out.append(f"log p(Y) has several maxima in the noise levels and only 1 of {len(L)} EM starts reached the "
                   "highest: a higher one may exist (raise starts: estimate_noise(starts=N), "
                   "fit(noise_options={'starts': N}) or mocap-graph fit --noise-starts N)")
    return out


def _odd_sensors(model: KinematicModel, lay: _Layout, std_v: np.ndarray) -> list[str]:
    """A warning per sensor (group) whose std is over LOOSE_SENSOR_FACTOR x the median of its
    kind, and one naming those under 1/TIGHT_SENSOR_FACTOR of it."""
    kind = np.array([model.sensor[model.sensor_segments[model.residual_sensor[g[0]]]] for g in lay.v_rows])
    out = []
    for k in np.unique(kind):
        sel = np.flatnonzero(kind == k)
        if sel.size < 3:
            continue
        med = float(np.median(std_v[sel]))
        for j in sel:
            if std_v[j] > LOOSE_SENSOR_FACTOR * med:
                out.append(f"sensor {lay.v_names[j]!r}: estimated noise std {std_v[j]:.3g} is "
                           f"{std_v[j] / med:.1f}x the median of the {SensorType(k).name.lower()} sensors "
                           f"({med:.3g}): a loose marker or a bad camera?")
        tight = [j for j in sel if std_v[j] < med / TIGHT_SENSOR_FACTOR]
        if tight:
            names = ", ".join(f"{lay.v_names[j]} ({std_v[j]:.2g})" for j in tight)
            out.append(f"{len(tight)} {SensorType(k).name.lower()} sensor(s) with an estimated noise std under "
                       f"1/{TIGHT_SENSOR_FACTOR:g} of the median of their kind ({med:.3g}): {names}. The model "
                       "fits them almost exactly (a marker seen only in a static trial, or one whose offset or "
                       "a joint of its own absorbs its samples), so these are not noise levels of the sensor; "
                       "the smoother trusts them almost absolutely")
    return out



# ------------------------------------------------------------------ the model EM assumes
def add_sensor_noise(model: KinematicModel, Y_clean, sensor_std, seed=None) -> np.ndarray:
    """``Y_clean`` (T, nY) with each sensor's noise added, std ``sensor_std`` (n_sensors,) in its
    residual's units (as :func:`simulate_noise_model`): ``y = p + σ n`` for markers and
    goniometers, ``y = q ⊗ [√(1 - |σ n|²), σ n]`` for quaternion sensors. New noise on the same
    motion: ``add_sensor_noise(model, sim.Y_clean, std, rng)``."""
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    Y0 = np.asarray(Y_clean, float)
    ss = np.asarray(sensor_std, float).ravel()
    if ss.size != model.n_sensors:
        raise OptionError(f"sensor_std has {ss.size} entries, expected {model.n_sensors}")
    Y = Y0.copy()
    for i, s in enumerate(model.sensor_segments):
        rows = model.sensor_y_rows(i)
        if SensorType(model.sensor[s]) == SensorType.QUATERNION:
            n = ss[i] * rng.standard_normal((Y0.shape[0], 3))
            w = np.sqrt(np.maximum(1.0 - np.sum(n**2, axis=1), 0.0))
            Y[:, rows] = quat_multiply(Y0[:, rows], np.column_stack([w, n]))
        else:
            Y[:, rows] += ss[i] * rng.standard_normal(Y0[:, rows].shape)
    return Y


def simulate_noise_model(model: KinematicModel, n_frames: int, *, x_first, drift_std, sensor_std,
                         dt: float = 1.0, missing_fraction: float = 0.0,
                         seed: int | np.random.Generator | None = None) -> Simulation:
    """A trial drawn from exactly the model :func:`estimate_noise` fits, with known noise.

    ``x_first`` (nX,): the first frame (constants stay there); ``drift_std`` (nX,): per-frame
    Brownian std of each entry (ignored on constants): ``X_{k+1} = X_k ⊕ σ_d ∘ n_k`` (rotation
    joints on SO(3): ``Exp(v_{k+1}) = Exp(v_k) Exp(δ)``, docs/rotations.md); ``sensor_std``
    (n_sensors,): each sensor's noise std *in its residual's units*, so that the residual rows at
    the true state are ``N(0, σ_s²)``: a marker ``y = p + σ n``, a quaternion sensor
    ``y = q ⊗ [√(1 - |σ n|²), σ n]`` (its residual ``vec(conj(q) ⊗ y)`` is ``σ n``), a goniometer
    ``y = θ + σ n``. ``missing_fraction``: samples removed at random."""
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    if n_frames < 1:
        raise OptionError(f"n_frames must be >= 1, got {n_frames}")
    x = np.asarray(x_first, float).ravel()
    sd = np.asarray(drift_std, float).ravel()
    ss = np.asarray(sensor_std, float).ravel()
    for name, arr, n in (("x_first", x, model.nX), ("drift_std", sd, model.nX), ("sensor_std", ss, model.n_sensors)):
        if arr.size != n:
            raise OptionError(f"{name} has {arr.size} entries, expected {n}")
    sd = np.where(model.state_type == Category.TIME_VARYING, sd, 0.0)
    rot = rotation_triplets(np.arange(model.nX), model.x_start[model.joint == JointType.ROTATION])
    steps = sd * rng.standard_normal((n_frames, model.nX))
    X = np.empty((n_frames, model.nX))
    X[0] = x
    for k in range(1, n_frames):
        X[k] = state_retract(X[k - 1], steps[k], rot)
    dummy = np.zeros(model.nY)
    for i, s in enumerate(model.sensor_segments):
        if model.sensor[s] == SensorType.QUATERNION:
            dummy[model.sensor_y_rows(i).start] = 1.0
    Y0 = evaluate_residuals(model, np.broadcast_to(dummy, (n_frames, model.nY)), X, jacobian=False).prediction
    Y = add_sensor_noise(model, Y0, ss, rng)
    if missing_fraction > 0:
        if not (0 <= missing_fraction < 1):
            raise OptionError(f"missing_fraction must be in [0, 1), got {missing_fraction}")
        for i in range(model.n_sensors):
            Y[rng.random(n_frames) < missing_fraction, model.sensor_y_rows(i)] = np.nan
    return Simulation(model, X, Y, Y0, float(dt))
