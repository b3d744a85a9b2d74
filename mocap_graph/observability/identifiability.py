"""What a recording actually determines: prior against posterior uncertainty of the constants.

Structural observability (:mod:`.check`) says whether *some* movement could identify the
constants. A real recording covers a limited range of postures, so the question here is
quantitative. Given the constants' prior covariance ``Σ₀`` (nW, nW) and their posterior
covariance ``Σ`` (or posterior information ``Λ = Σ⁻¹``), report per constant

    prior std ``σ₀ᵢ = √Σ₀ᵢᵢ``, posterior std ``σᵢ = √Σᵢᵢ``, ratio ``σᵢ / σ₀ᵢ``

(a ratio near 1: the data leave that constant where the prior put it), and the spectrum of the
information the data add, in prior-whitened coordinates:

    Λ_data = Λ - Σ₀⁻¹,     Λ̄ = Lᵀ Λ_data L   (Σ₀ = L Lᵀ),     Λ̄ = U diag(λ) Uᵀ.

Along the whitened direction ``uⱼ`` the posterior variance is ``1 / (1 + λⱼ)`` times the prior's:
``λⱼ ≈ 0`` means the data say nothing about the parameter combination ``L uⱼ``. The spectrum is
unit-free (millimetres and radians are put on the prior's scale), and its weakest directions are
named like null-space directions. The directions are orthonormal in the prior metric: the
whitened ``uⱼ`` are orthonormal, so the parameter-space directions ``vⱼ = L uⱼ`` satisfy
``vᵢᵀ Σ₀⁻¹ vⱼ = δᵢⱼ`` (with equal prior stds they are orthogonal in parameter units too). Inside
the data's null space (``λ ≈ 0``, a degenerate eigenspace) the basis is made canonical and then
re-orthonormalised in the whitened coordinates, so it is both stable run to run and orthonormal.

Where the posterior comes from:

- the batch smoother (:func:`recording_identifiability` with ``method="smoother"``) gives the
  constants' exact marginal covariance under the linearisation at the MAP: all frames, the
  Brownian prior between them;
- ``method="independent-frames"`` is an **approximation** that needs no smoother and is fast
  enough for design studies: linearise at the Gauss-Newton filter's estimate (each frame's
  time-varying entries, the last frame's constants) and treat the frames as independent apart
  from the shared constants. Each frame's time-varying entries are eliminated on their own
  (Schur complement, no prior on them), so the information is

      Λ ≈ Σ₀⁻¹ + Σ_k J̃_wkᵀ J̃_wk,     J̃_wk = (I - Q_k Q_kᵀ) V_k^{-½} J_wk,   Q_k = orth(V_k^{-½} J_pk)

  over each frame's observed rows. Ignoring the Brownian coupling of successive frames
  discards information, but the linearisation point (the filter's, not the smoother's MAP) also
  differs, so it is not a bound: on the hand recording its posterior stds are within ±20% of the
  smoother's for most constants, up to ~15x larger for a few (the index-finger middle-phalanx
  markers), and it flags the same two constants as unidentified. Use it for design studies and
  quick looks; use the smoother for reported numbers.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field

import numpy as np

from ..errors import DataShapeError, OptionError
from ..model import KinematicModel
from ..priors import Priors, as_covariance, check_priors
from ..residuals import check_measurements
from ._linalg import canonical_basis, largest_loading_sign, orthonormalize, uncompensable_part
from .check import _combo, noise_free_jacobians

__all__ = [
    "METHOD_INDEPENDENT_FRAMES",
    "METHOD_SMOOTHER",
    "IdentifiabilityReport",
    "WeakDirection",
    "constants_prior_covariance",
    "filter_linearisation",
    "frames_information",
    "identifiability",
    "recording_identifiability",
]

METHOD_SMOOTHER = "smoother"
METHOD_INDEPENDENT_FRAMES = "independent-frames"
_RANK_TOL = 1e-10


@dataclass(frozen=True)
class WeakDirection:
    """A direction of the constants' space the data inform little about.

    ``eigenvalue`` λ of the prior-whitened data information; ``variance_ratio = 1 / (1 + λ)``
    (posterior over prior variance along it); ``vector`` (nW,) unit vector in parameter units,
    signed so its largest loading is positive; ``names``/``loadings`` its main parameters;
    ``whitened`` (nW,) the same direction in prior-whitened coordinates (unit length; the
    whitened directions of a report are orthonormal, see the module docstring).
    """

    eigenvalue: float
    variance_ratio: float
    vector: np.ndarray = field(repr=False)
    names: tuple[str, ...]
    loadings: tuple[float, ...]
    whitened: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)

    def __str__(self) -> str:
        return (f"λ = {self.eigenvalue:.3g} (posterior/prior std {np.sqrt(self.variance_ratio):.3f}): "
                f"{_combo(self.names, self.loadings)}")


@dataclass(frozen=True)
class IdentifiabilityReport:
    """Per-constant prior and posterior uncertainty and the spectrum of the data's information.

    Arrays over the constants, in state order: ``prior_std``, ``posterior_std``, ``ratio``
    (posterior / prior), ``unidentified`` (bool: ratio above ``unidentified_ratio``).
    ``prior_covariance``, ``posterior_covariance``, ``data_information`` (nW, nW).
    ``spectrum`` (nW,) the whitened data-information eigenvalues, ascending, with
    ``spectrum_directions`` (nW, nW) their unit parameter-space directions (columns);
    ``weakest`` the first ``n_weakest`` of them, named. ``method`` says where the posterior came
    from ("smoother", "independent-frames" (approximation), or "given").
    """

    names: tuple[str, ...]
    prior_std: np.ndarray
    posterior_std: np.ndarray
    ratio: np.ndarray
    unidentified: np.ndarray
    prior_covariance: np.ndarray = field(repr=False)
    posterior_covariance: np.ndarray = field(repr=False)
    data_information: np.ndarray = field(repr=False)
    spectrum: np.ndarray = field(repr=False)
    spectrum_directions: np.ndarray = field(repr=False)
    weakest: tuple[WeakDirection, ...] = ()
    method: str = "given"
    unidentified_ratio: float = 0.9

    @property
    def unidentified_names(self) -> tuple[str, ...]:
        return tuple(n for n, u in zip(self.names, self.unidentified) if u)

    def row(self, name: str) -> dict:
        """Prior std, posterior std, ratio and flag of the named constant."""
        i = self.names.index(name)
        return {"name": name, "prior_std": float(self.prior_std[i]),
                "posterior_std": float(self.posterior_std[i]), "ratio": float(self.ratio[i]),
                "unidentified": bool(self.unidentified[i])}

    def table(self) -> str:
        w = max(12, max(len(n) for n in self.names)) if self.names else 12
        lines = [f"{'constant':<{w}} {'prior std':>10} {'post. std':>10} {'ratio':>7}  status"]
        for n, a, b, r, u in zip(self.names, self.prior_std, self.posterior_std, self.ratio,
                                 self.unidentified):
            status = "UNIDENTIFIED" if u else ("weak" if r > 0.5 else "")
            lines.append(f"{n:<{w}} {a:>10.4g} {b:>10.4g} {r:>7.3f}  {status}")
        return "\n".join(lines)

    def report(self) -> str:
        note = (" (approximation: frames treated as independent apart from the shared constants)"
                if self.method == METHOD_INDEPENDENT_FRAMES else "")
        n_u = int(np.count_nonzero(self.unidentified))
        lines = [f"Identifiability of {len(self.names)} constants, posterior from: {self.method}{note}",
                 f"{len(self.names) - n_u} determined by the data, {n_u} essentially unidentified "
                 f"(posterior std > {self.unidentified_ratio:g} x prior std)", self.table(),
                 "Weakest directions of the data's information (prior-whitened eigenvalues λ; "
                 "posterior/prior variance along each is 1/(1+λ)):"]
        lines += [f"  {k + 1}. {d}" for k, d in enumerate(self.weakest)]
        return "\n".join(lines)

    __str__ = report


def _as_spd(name: str, A, n: int) -> np.ndarray:
    A = as_covariance(name, A, n, "nW constants")
    return 0.5 * (A + A.T)


def _condition_keep(C: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """``C_kk - C_kd C_dd⁺ C_dk`` (kept ``k``, dropped ``d``): the covariance of the kept entries
    given the dropped ones at their mean (the sub-block when they are uncorrelated)."""
    k, d = np.flatnonzero(keep), np.flatnonzero(~keep)
    if d.size == 0:
        return C[np.ix_(k, k)]
    C_kd = C[np.ix_(k, d)]
    out = C[np.ix_(k, k)] - C_kd @ np.linalg.pinv(C[np.ix_(d, d)], hermitian=True) @ C_kd.T
    return 0.5 * (out + out.T)


def constants_prior_covariance(model: KinematicModel, priors: Priors) -> np.ndarray:
    """The constants' prior covariance (nW, nW): ``(S0 + R)`` on the constant entries (as the
    factor graph's prior on ``W``)."""
    pr = check_priors(model, priors)
    c = model.constant_indices
    return (pr.S0 + pr.R)[np.ix_(c, c)]


def identifiability(model: KinematicModel, prior_covariance, *, posterior_covariance=None,
                    information=None, unidentified_ratio: float = 0.9, n_weakest: int = 5,
                    loading_tol: float = 0.05, null_tol: float = 1e-8,
                    method: str = "given") -> IdentifiabilityReport:
    """Identifiability of the constants from their prior and posterior.

    ``prior_covariance``: (nW, nW) (or (nX, nX), or :class:`Priors`, of which the constants'
    block of ``S0 + R`` is used). Give exactly one of ``posterior_covariance`` (nW, nW) (e.g. a
    smoother's ``W_covariance``) or ``information`` (nW, nW), the posterior information (prior
    included). ``unidentified_ratio``: flag constants whose posterior std exceeds this fraction
    of the prior std. ``loading_tol``: loadings below this are not named in the weakest
    directions. ``null_tol``: eigenvalues below this fraction of the largest are the data's null
    space, whose basis is canonicalised (see :func:`canonical_basis`).

    Known constants (:meth:`KinematicModel.with_known`) are left out of the report: the
    covariances are conditioned on them (``Σ_UU - Σ_UK Σ_KK⁺ Σ_KU``), the information is its
    sub-block, so every array of the report is over the other constants only.
    """
    nW = model.nW
    if isinstance(prior_covariance, Priors):
        S0 = constants_prior_covariance(model, prior_covariance)
    else:
        S0 = np.asarray(prior_covariance, float)
        if S0.shape == (model.nX, model.nX):
            S0 = S0[np.ix_(model.constant_indices, model.constant_indices)]
        S0 = _as_spd("prior_covariance", S0, nW)
    if (posterior_covariance is None) == (information is None):
        raise OptionError("give exactly one of posterior_covariance and information")
    if not (0 < unidentified_ratio <= 1):
        raise OptionError(f"unidentified_ratio must be in (0, 1], got {unidentified_ratio}")
    post = (_as_spd("information", information, nW) if information is not None
            else _as_spd("posterior_covariance", posterior_covariance, nW))
    if model.n_known:  # known constants are not estimated: condition on them, drop them
        keep = ~model.known[model.constant_indices]
        S0 = _condition_keep(S0, keep)
        # information form: conditioning is the sub-block
        post = post[np.ix_(keep, keep)] if information is not None else _condition_keep(post, keep)
        nW = int(keep.sum())
    try:
        L = np.linalg.cholesky(S0)
    except np.linalg.LinAlgError:
        raise DataShapeError("the constants' prior covariance must be positive definite "
                             "(a constant with zero prior std is not estimated; drop it)") from None
    prior_info = np.linalg.inv(S0)
    if information is not None:
        Lam = post
        Sig = np.linalg.inv(Lam)
    else:
        Sig = post
        Lam = np.linalg.inv(Sig)
    Sig = 0.5 * (Sig + Sig.T)
    data_info = 0.5 * ((Lam - prior_info) + (Lam - prior_info).T)
    Wd = L.T @ data_info @ L
    lam, U = np.linalg.eigh(0.5 * (Wd + Wd.T))
    # The data-null directions (λ ≈ 0) form a degenerate eigenspace in which eigh returns an
    # arbitrary basis: replace it by the canonical one (of the parameter-space subspace L·span),
    # mapped back to whitened coordinates and orthonormalised there in canonical order, so the
    # report is stable run to run and the whitened directions stay orthonormal.
    null = np.flatnonzero(lam <= null_tol * max(float(lam.max(initial=0.0)), 1e-300))
    if null.size > 1:
        U0 = U[:, null]
        C = canonical_basis(L @ U0)
        # back to whitened coordinates, projected on the eigenspace (the canonical basis zeroes
        # negligible loadings, which would tilt it off the eigenspace by ~1e-9) and orthonormalised
        Un = np.linalg.solve(L, C)
        Un = orthonormalize(U0 @ (U0.T @ Un))
        assert Un.shape[1] == null.size, "the canonical null basis lost a direction"
        U[:, null] = Un
    V = L @ U  # whitened direction u <-> parameter perturbation L u
    V /= np.linalg.norm(V, axis=0, keepdims=True)
    sign = largest_loading_sign(V)
    V *= sign[None, :]
    U *= sign[None, :]
    names = tuple(model.state_names[i] for i in model.free_constant_indices)
    weakest = []
    for j in range(min(n_weakest, nW)):
        v = V[:, j]
        order = np.argsort(-np.round(np.abs(v), 9), kind="stable")
        keep = [i for i in order if abs(v[i]) > loading_tol]
        weakest.append(WeakDirection(float(lam[j]), float(1.0 / (1.0 + max(lam[j], 0.0))), v,
                                     tuple(names[i] for i in keep), tuple(float(v[i]) for i in keep),
                                     U[:, j].copy()))
    prior_std = np.sqrt(np.diag(S0))
    post_std = np.sqrt(np.clip(np.diag(Sig), 0, None))
    ratio = post_std / prior_std
    return IdentifiabilityReport(names, prior_std, post_std, ratio, ratio > unidentified_ratio, S0,
                                 Sig, data_info, lam, V, tuple(weakest), method,
                                 float(unidentified_ratio))


# --------------------------------------------------------------------------- information
def frames_information(model: KinematicModel, X, V, *, observed=None,
                       rank_tol: float = _RANK_TOL) -> np.ndarray:
    """Data information (nW, nW) about the constants from frames at states ``X`` (T, nX), each
    frame's time-varying entries eliminated on their own (frames independent apart from the
    shared constants; see the module docstring):

        Σ_k J̃_wkᵀ J̃_wk,   J̃_wk = (I - Q_k Q_kᵀ) V_k^{-½} J_wk,   Q_k = orth(V_k^{-½} J_pk).

    ``V`` (nR, nR) measurement noise; ``observed`` (T, nR) bool rows used in each frame
    (default: all). Jacobians are taken at the noise-free measurements ``X`` predicts (the same
    as at real data for position and goniometer sensors; for quaternion sensors the difference
    is of the order of the residual).
    """
    X = np.atleast_2d(np.asarray(X, float))
    T = X.shape[0]
    V = np.asarray(V, float)
    if V.shape != (model.nR, model.nR):
        raise DataShapeError(f"V must be {model.nR} x {model.nR} (nR), got shape {V.shape}")
    obs = np.ones((T, model.nR), bool) if observed is None else np.asarray(observed, bool)
    if obs.shape != (T, model.nR):
        raise DataShapeError(f"observed must be ({T}, {model.nR}), got shape {obs.shape}")
    J = noise_free_jacobians(model, X)
    # a known (locked) time-varying entry absorbs nothing; known constants' rows are dropped by
    # identifiability()
    tv, cs = model.free_time_varying_indices, model.constant_indices
    info = np.zeros((model.nW, model.nW))
    # group frames by their set of observed rows: one whitening per pattern
    patterns, inverse = np.unique(obs, axis=0, return_inverse=True)
    for k, pat in enumerate(patterns):
        frames = np.flatnonzero(inverse.ravel() == k)
        rows = np.flatnonzero(pat)
        if rows.size == 0:
            continue
        Lv = np.linalg.cholesky(V[np.ix_(rows, rows)])
        Jk = np.linalg.solve(Lv[None], J[np.ix_(frames, rows, np.arange(model.nX))])
        Jt = uncompensable_part(Jk[..., tv], Jk[..., cs], rank_tol)
        info += np.einsum("tri,trj->ij", Jt, Jt)
    return 0.5 * (info + info.T)


def filter_linearisation(model: KinematicModel, Y, priors: Priors, *, mode: int = 3):
    """Linearisation point of the independent-frames approximation: run the Gauss-Newton
    filter on ``Y`` (T, nY); return ``(X (T, nX), observed (T, nR))``: each frame's time-varying
    estimate with the last frame's constants, and the rows fitted in each frame."""
    from ..filters import run_filter

    out = run_filter(model, Y, priors, mode=mode)
    X = out.X.copy()
    X[:, model.constant_indices] = out.X[-1, model.constant_indices]
    return X, out.observed


def recording_identifiability(model: KinematicModel, Y, priors: Priors, *,
                              method: str = METHOD_SMOOTHER, unidentified_ratio: float = 0.9,
                              n_weakest: int = 5, smoothed=None) -> IdentifiabilityReport:
    """Which constants a recording ``Y`` (T, nY) determines, with the seed's ``priors``.

    ``method="smoother"`` uses the batch factor-graph smoother's ``W_covariance``: that of
    ``smoothed`` (a :class:`~mocap_graph.graph.SmootherResult` of this recording you already
    have) or of a new ``mocap_graph.graph.smooth(model, Y, priors, mode=3)`` (imported lazily);
    ``method="independent-frames"`` uses the filter-linearised approximation of
    :func:`frames_information` (frames treated as independent; fast, approximate).
    """
    Y = check_measurements(model, Y)
    if method == METHOD_SMOOTHER and smoothed is not None:
        if smoothed.model is not model and smoothed.model.nX != model.nX:
            raise OptionError("smoothed was computed for another model")
        return identifiability(model, smoothed.priors, posterior_covariance=smoothed.W_covariance,
                               unidentified_ratio=unidentified_ratio, n_weakest=n_weakest,
                               method=METHOD_SMOOTHER)
    if method == METHOD_SMOOTHER:
        try:
            graph = importlib.import_module("mocap_graph.graph")
            smooth = graph.smooth
        except (ImportError, AttributeError) as exc:
            raise OptionError("the batch smoother mocap_graph.graph.smooth is not available here; "
                              f"use method={METHOD_INDEPENDENT_FRAMES!r} (an approximation) "
                              f"({exc})") from exc
        res = smooth(model, Y, priors, mode=3)
        used = getattr(res, "priors", None) or priors
        return identifiability(model, used, posterior_covariance=res.W_covariance,
                               unidentified_ratio=unidentified_ratio, n_weakest=n_weakest,
                               method=METHOD_SMOOTHER)
    if method == METHOD_INDEPENDENT_FRAMES:
        pr = check_priors(model, priors)
        X, obs = filter_linearisation(model, Y, pr)
        S0 = constants_prior_covariance(model, pr)
        info = np.linalg.inv(S0) + frames_information(model, X, pr.V, observed=obs)
        return identifiability(model, S0, information=info, unidentified_ratio=unidentified_ratio,
                               n_weakest=n_weakest, method=METHOD_INDEPENDENT_FRAMES)
    raise OptionError(f"method must be {METHOD_SMOOTHER!r} or {METHOD_INDEPENDENT_FRAMES!r}, got {method!r}")
