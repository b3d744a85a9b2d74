"""Structural observability of a kinematic model: the original toolbox's three tests, made exact,
with every null-space direction named (docs/observability.md).

The tests are noise-free and local: they sample random configurations (positions std 20,
rotations std 1 rad), evaluate the residual Jacobian ``J = ∂r/∂x`` (nR, nX) at noise-free
measurements, split it into the time-varying columns ``J_p`` (nR, nP) and the constant columns
``J_w`` (nR, nW), and ask which parameter changes leave every prediction unchanged.

1. **Estimation**: ``J_p`` has full column rank at every sample. Otherwise some time-varying
   entries cannot be told apart even with the constants known; the reported null space is
   ``null(J_p)`` (nP, k) at the first failing sample.
2. **One-sample system identification**: likewise ``J_w``: can a single frame determine the
   constants (with the time-varying entries known)? Null space ``null(J_w)`` (nW, k).
3. **Full system identification**: all ``n`` samples share the constants ``w``; sample ``i`` has
   its own ``p_i``. The stacked information matrix is the block arrow

   ::

       M = [ J_p1ᵀJ_p1                      J_p1ᵀJ_w1 ]
           [            ⋱                   ⋮         ]
           [                  J_pnᵀJ_pn     J_pnᵀJ_wn ]
           [ J_w1ᵀJ_p1   …    J_wnᵀJ_pn     Σ J_wiᵀJ_wi ]

   and ``w`` is identifiable iff the Schur complement of the diagonal blocks,

   ::

       C = Σ_i J̃_wiᵀ J̃_wi,     J̃_wi = (I - Q_i Q_iᵀ) J_wi,     Q_i = orth(range J_pi),

   is non-singular: ``J̃_wi`` is what the constants do to sample ``i`` that its time-varying
   entries cannot compensate. The reported null space is ``null(C)`` (nW, k), computed as the
   null space of the stacked ``[J̃_w1; …; J̃_wn]`` (n·nR, nW) by SVD. Directions of ``null(M)``
   without a constant part are estimation failures (test 1) and are not counted here, as in the
   original.

Rank decisions (see :mod:`._linalg`): columns are scaled by the norms of the *unprojected*
Jacobian they come from (``J_p`` per sample for test 1, ``J_w`` per sample for test 2, the
stacked unprojected ``[J_w1; …; J_wn]`` for test 3), and a singular value is zero when it is at
most ``rank_tol`` (1e-10) times the largest singular value of the scaled unprojected matrix. Test
3 never rescales the projected residue ``J̃_w`` itself: where the time-varying entries absorb a
constant completely, ``J̃_w`` is rounding noise, and equilibrating it would turn noise into
information (a free body with a constant slide would pass).

Degenerate models: a model without constants passes tests 2 and 3 trivially (reported "OK
(trivially: ...)" with ``applicable=False``), a model without time-varying entries passes test 1
trivially; a model without sensors raises :class:`~mocap_graph.errors.ModelError` (there is
nothing to observe).

Differences from the original. The original finds test 3's null space with an iterative
eigensolver (the 10 largest eigenvalues of ``I - M``), which does not converge on these
matrices: it reports "Full SysID OK" for the hand model, whose constants have a 2-dimensional
null space (each distal phalanx carries a single marker, whose angular position about the
distal hinge axis trades off exactly against the zero of that hinge angle). The SVD above is
exact up to rounding, with the original's relative tolerance 1e-10 applied by the rule above.
Null directions that are a choice of reference frame or zero (a free translation absorbing a
slide, a hinge's zero absorbing its marker's angle) are explained as gauge freedoms.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import DataShapeError, ModelError, OptionError
from ..model import Category, JointType, KinematicModel, SensorType
from ..residuals import evaluate_residuals
from ._linalg import (
    batched_rank,
    canonical_basis,
    column_scale,
    null_space,
    orthonormalize,
    reference_singular_value,
    uncompensable_part,
)

__all__ = [
    "NullDirection",
    "ObservabilityConfig",
    "ObservabilityReport",
    "TestResult",
    "check",
    "noise_free_jacobians",
    "observability",
    "sample_configurations",
]

TEST_ESTIMATION = "estimation"
TEST_ONE_SAMPLE = "one-sample system identification"
TEST_FULL = "full system identification"
_AXES = "xyz"


@dataclass(frozen=True)
class ObservabilityConfig:
    """Settings of the observability tests; defaults are the original's.

    ``n_samples``: random configurations per parameter set (None: ``max(10, 2 nW)``).
    ``n_parameter_sets``: independent draws of the constants (2).
    ``position_std``, ``rotation_std``: spread of the random configurations (20, 1 rad), used for
    translational (slide, translation) and rotational (hinge, rotation) entries respectively.
    ``rank_tol``: relative singular-value tolerance of every rank decision (1e-10).
    ``loading_tol``: loadings below this (the directions are unit vectors) are not named (1e-6).
    """

    n_samples: int | None = None
    n_parameter_sets: int = 2
    position_std: float = 20.0
    rotation_std: float = 1.0
    rank_tol: float = 1e-10
    loading_tol: float = 1e-6

    def __post_init__(self) -> None:
        if self.n_samples is not None and self.n_samples < 1:
            raise OptionError(f"n_samples must be >= 1 (or None), got {self.n_samples}")
        if self.n_parameter_sets < 1:
            raise OptionError(f"n_parameter_sets must be >= 1, got {self.n_parameter_sets}")
        if not (self.position_std > 0 and self.rotation_std > 0):
            raise OptionError("position_std and rotation_std must be positive")
        if not (0 < self.rank_tol < 1):
            raise OptionError(f"rank_tol must be in (0, 1), got {self.rank_tol}")

    def samples_for(self, model: KinematicModel) -> int:
        return self.n_samples if self.n_samples is not None else max(10, 2 * model.nW)


# --------------------------------------------------------------------------- sampling, Jacobians
def sample_configurations(model: KinematicModel, n: int, rng: np.random.Generator,
                          constants: np.ndarray | None = None,
                          config: ObservabilityConfig | None = None) -> np.ndarray:
    """``n`` random states (n, nX): translational entries ``N(0, position_std²)``, rotational
    ``N(0, rotation_std²)``; the constant entries are ``constants`` (nW,) in every sample, or one
    random draw shared by all samples when None."""
    cfg = config or ObservabilityConfig()
    std = np.where(model.state_spatial == 1, cfg.position_std, cfg.rotation_std)
    if constants is None:
        constants = rng.standard_normal(model.nW) * std[model.constant_indices]
    X = rng.standard_normal((n, model.nX)) * std
    X[:, model.constant_indices] = constants
    return X


def noise_free_jacobians(model: KinematicModel, X) -> np.ndarray:
    """Residual Jacobians ``∂r/∂x`` (T, nR, nX) at states ``X`` (T, nX) and the noise-free
    measurements they predict (so a quaternion residual is linearised at ``e = [1, 0, 0, 0]``)."""
    X = np.atleast_2d(np.asarray(X, float))
    Y0 = np.zeros((X.shape[0], model.nY))
    for i in range(model.n_sensors):
        if model.sensor[model.sensor_segments[i]] == SensorType.QUATERNION:
            Y0[:, model.y_start[i]] = 1.0
    pred = evaluate_residuals(model, Y0, X, jacobian=False).prediction
    J = evaluate_residuals(model, pred, X, jacobian=True).jacobian
    assert J is not None
    return J


# --------------------------------------------------------------------------- results
def _combo(names, loadings, digits: int = 3) -> str:
    parts = []
    for k, (n, v) in enumerate(zip(names, loadings)):
        sign = "-" if v < 0 else ("+" if k else "")
        parts.append(f"{sign}{abs(v):.{digits}g}·{n}" if k == 0 else f"{sign} {abs(v):.{digits}g}·{n}")
    return " ".join(parts)


@dataclass(frozen=True)
class NullDirection:
    """One canonical null-space direction of a test, named.

    ``vector`` (n,) is a unit vector over the test's parameters (the time-varying entries for
    estimation, the constants otherwise). ``names``/``loadings`` list the parameters it involves,
    by decreasing magnitude. For full system identification, ``compensation_names``/
    ``compensation_loadings`` are the time-varying entries that absorb a unit step along the
    direction (root mean square over the samples, with the sign of the mean), and
    ``compensation_constant`` says whether that compensation is the same at every sample (a
    shift of the entry's zero). ``explanation`` says in words what cannot be estimated and why.
    """

    test: str
    vector: np.ndarray
    names: tuple[str, ...]
    loadings: tuple[float, ...]
    compensation_names: tuple[str, ...] = ()
    compensation_loadings: tuple[float, ...] = ()
    compensation_constant: bool = False
    explanation: str = ""

    def loading(self, name: str) -> float:
        """Loading of the named parameter (0 when the direction does not involve it)."""
        return dict(zip(self.names, self.loadings)).get(name, 0.0)

    def __str__(self) -> str:
        lines = [f"  direction: {_combo(self.names, self.loadings)}"]
        if self.compensation_names:
            kind = "constant shift" if self.compensation_constant else "posture-dependent change"
            lines.append(f"  absorbed by a {kind} of: {_combo(self.compensation_names, self.compensation_loadings)}")
        if self.explanation:
            lines.append(f"  {self.explanation}")
        return "\n".join(lines)


@dataclass(frozen=True)
class TestResult:
    """Outcome of one test.

    ``null_space`` (n, k) is an orthonormal basis, canonical (see :func:`canonical_basis`: the
    subspace's projections of the parameters' unit vectors, in state order, deflated); ``k = 0``
    when the test passes. ``parameter_names`` (n,) name its rows. ``directions`` are the same
    canonical directions, named. ``sample`` is the failing sample for tests 1 and 2 (None otherwise); ``parameter_set``
    the parameter set the null space was taken from. ``singular_values`` are the scaled singular
    values of the matrix whose null space was taken (largest first; see the rank decision rule in
    the module docstring). ``applicable`` is False when the model has nothing for the test to
    examine (no constants for tests 2 and 3, no time-varying entries for test 1): it then passes
    trivially and ``note`` says why.
    """

    name: str
    passed: bool
    null_space: np.ndarray
    parameter_names: tuple[str, ...]
    directions: tuple[NullDirection, ...]
    singular_values: np.ndarray
    sample: int | None = None
    parameter_set: int = 0
    applicable: bool = True
    note: str = ""

    @property
    def dimension(self) -> int:
        return int(self.null_space.shape[1])

    @property
    def verdict(self) -> str:
        """The original's one-line verdict."""
        label = {TEST_ESTIMATION: "Estimation", TEST_ONE_SAMPLE: "1-sample SysID",
                 TEST_FULL: "Full SysID"}[self.name]
        if not self.applicable:
            return f"{label} OK (trivially: {self.note})"
        return f"{label} OK" if self.passed else f"{label} FAILED (null space dim {self.dimension})"

    def __str__(self) -> str:
        lines = [self.verdict]
        for k, d in enumerate(self.directions):
            lines.append(f" [{k + 1}]" + str(d)[1:])
        return "\n".join(lines)


@dataclass(frozen=True)
class ObservabilityReport:
    """The three tests of a model, with named null spaces; ``str()`` prints a readable report.

    ``samples`` (n_parameter_sets, n, nX) are the states the Jacobians were taken at.
    """

    model: KinematicModel = field(repr=False)
    estimation: TestResult
    one_sample: TestResult
    full: TestResult
    samples: np.ndarray = field(repr=False)
    config: ObservabilityConfig = field(default_factory=ObservabilityConfig)

    @property
    def tests(self) -> tuple[TestResult, TestResult, TestResult]:
        return (self.estimation, self.one_sample, self.full)

    @property
    def verdicts(self) -> tuple[str, str, str]:
        """The original's three one-line verdicts."""
        return tuple(t.verdict for t in self.tests)  # type: ignore[return-value]

    @property
    def null_spaces(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The three null-space bases (nP, k1), (nW, k2), (nW, k3), as ``check`` returns them."""
        return tuple(t.null_space for t in self.tests)  # type: ignore[return-value]

    def report(self) -> str:
        m = self.model
        head = (f"Observability of {m!r}: {self.samples.shape[1]} random configurations x "
                f"{self.samples.shape[0]} parameter set(s), rank tolerance {self.config.rank_tol:g}")
        return "\n".join([head] + [str(t) for t in self.tests])

    __str__ = report


# --------------------------------------------------------------------------- explanations
def _identifiable_pair(names, loadings) -> str:
    """For a 2-parameter null direction (a, b): the only identifiable combination b·A - a·B."""
    a, b = loadings
    c = np.array([b, -a])
    c = c / c[np.argmax(np.abs(c))]
    if abs(abs(c[0]) - abs(c[1])) < 1e-6:
        op = "+" if c[0] * c[1] > 0 else "-"
        other = "difference" if op == "+" else "sum"
        return f"only `{names[0]} {op} {names[1]}` is identifiable; their {other} is not"
    return f"only `{_combo(names, c)}` is identifiable, not {names[0]} and {names[1]} separately"


def _segment_of(model: KinematicModel, state_index: int) -> int:
    """The segment whose joint entries include state entry ``state_index``."""
    lo = model.x_start
    hit = np.flatnonzero((model.x_size > 0) & (lo <= state_index) & (state_index < lo + model.x_size))
    assert hit.size == 1, f"state entry {state_index} belongs to {hit.size} segments"
    return int(hit[0])


def _hinge_marker_sentence(model: KinematicModel, d: NullDirection) -> str | None:
    """Recognise 'a marker's angular position about a hinge axis trades off against the hinge's
    zero' and say it in words; None when the direction is not of that kind."""
    if not (d.compensation_constant and len(d.compensation_names) == 1):
        return None
    seg_h = _segment_of(model, model.state_index(d.compensation_names[0]))
    if model.joint[seg_h] != JointType.HINGE:
        return None
    ax = int(model.axis[seg_h])
    markers: dict[str, list[str]] = {}
    for name in d.names:
        i = model.state_index(name)
        s = _segment_of(model, i)
        if (model.joint[s] != JointType.TRANSLATION or model.parent[s] != seg_h
                or model.category[s] != Category.CONSTANT):
            return None
        comp = i - int(model.x_start[s])
        if comp == ax:  # a loading along the hinge axis: not this pattern
            return None
        markers.setdefault(model.names[s], []).append(_AXES[comp])
    for comps in markers.values():
        comps.sort()
    perp = "".join(c for c in _AXES if c != _AXES[ax])
    who = ", ".join(f"{s} (offset {'/'.join(c)})" for s, c in markers.items())
    return (f"A gauge freedom (the zero of a hinge angle): moving the offset of {who} on segment "
            f"{model.names[seg_h]} about the {_AXES[ax]} axis of the hinge {d.compensation_names[0]} "
            "and compensating with the opposite shift of the hinge angle's zero leaves every "
            "prediction unchanged: a single marker beyond a hinge fixes its distance from the axis "
            "and its position along it, but not where around the axis it sits (its "
            f"{perp[0]}/{perp[1]} components, perpendicular to the axis). More markers on the segment "
            "do not remove it (they all turn together); fix one of them (a known offset, or a "
            "calibration posture with a known angle) or add a sensor that sees the hinge angle: a "
            "goniometer on that hinge, or a marker at a known place on the segment.")


def _direct_sensor(model: KinematicModel, state_name: str) -> str:
    """A sensor that measures the time-varying entry ``state_name`` without going through
    constants."""
    seg = _segment_of(model, model.state_index(state_name))
    jt, nm = JointType(int(model.joint[seg])), model.names[seg]
    if jt == JointType.HINGE:
        return f"a goniometer on {nm}"
    if jt == JointType.ROTATION:
        return f"an orientation sensor on {nm} with a known mounting"
    return f"a marker at the origin of {nm}, with no offset to estimate"


def _gauge_sentence(model: KinematicModel, d: NullDirection, combo: str) -> str:
    comp = _combo(d.compensation_names, d.compensation_loadings)
    how = ("a constant shift (a new zero)" if d.compensation_constant
           else "a posture-dependent change")
    return (f"A gauge freedom (a choice of reference frame or zero): moving the constants along "
            f"{combo} and compensating with {how} of the time-varying entries `{comp}` (per unit "
            "step) leaves every prediction unchanged in every posture, so no movement tells them "
            f"apart. Fix one of them (e.g. treat `{d.names[0]}` as known, or record a calibration "
            f"posture with known values of `{d.compensation_names[0]}`) or add a sensor that sees "
            f"`{d.compensation_names[0]}` directly, e.g. {_direct_sensor(model, d.compensation_names[0])}.")


def _explain(model: KinematicModel, d: NullDirection, test: str, sample: int | None) -> str:
    combo = f"`{_combo(d.names, d.loadings)}`"
    if test == TEST_ESTIMATION:
        return (f"Estimation fails: at sample {sample} changing the time-varying entries along {combo} "
                "leaves every sensor reading unchanged, so no frame determines them, even with the "
                "constants known. Add a sensor that sees them or make one of them constant.")
    if test == TEST_ONE_SAMPLE:
        extra = (f" (one frame gives {model.nR} residual rows for {model.nW} constants)"
                 if model.nR < model.nW else "")
        return (f"One frame cannot determine the constants{extra}: changing them along {combo} "
                "leaves that frame's predictions unchanged. Frames in several postures may still "
                "determine them (see full system identification).")
    # full system identification
    special = _hinge_marker_sentence(model, d)
    if special is not None:
        return special
    if not d.compensation_names:
        if len(d.names) == 1:
            return (f"{d.names[0]} has no effect on any sensor: no recording can estimate it.")
        if len(d.names) == 2:
            pair = _identifiable_pair(d.names, d.loadings)
            return (f"These constants enter every prediction only through a combination: {pair}. "
                    "No movement can separate them; fix one of them or add a sensor between them.")
        return (f"Changing the constants along {combo} leaves every prediction unchanged in every "
                "posture; only combinations orthogonal to it are identifiable.")
    return _gauge_sentence(model, d, combo)


# --------------------------------------------------------------------------- the tests
def _named(model, vec, names, tol):
    # sort by magnitude, rounded so that ties (±1/√2) keep parameter order whatever the rounding
    order = np.argsort(-np.round(np.abs(vec), 9), kind="stable")
    keep = [i for i in order if abs(vec[i]) > tol]
    return tuple(names[i] for i in keep), tuple(float(vec[i]) for i in keep)


def _per_sample_test(model, J, names, test, cfg, set_index_of, sample_of):
    """Tests 1 and 2: the first sample (over all sets) whose J (S, nR, n) is rank deficient."""
    n = J.shape[2]
    rank, sv = batched_rank(J, cfg.rank_tol)
    bad = np.flatnonzero(rank < n)
    if bad.size == 0:
        return TestResult(test, True, np.zeros((n, 0)), names, (), sv[0], None, 0)
    i = int(bad[0])
    N, s = null_space(J[i], cfg.rank_tol)
    C = canonical_basis(N)
    dirs = []
    for k in range(C.shape[1]):
        nm, ld = _named(model, C[:, k], names, cfg.loading_tol)
        d = NullDirection(test, C[:, k], nm, ld)
        dirs.append(_with_explanation(model, d, test, sample_of(i)))
    return TestResult(test, False, orthonormalize(C), names, tuple(dirs), s, sample_of(i),
                      set_index_of(i))


def _with_explanation(model, d, test, sample):
    return NullDirection(d.test, d.vector, d.names, d.loadings, d.compensation_names,
                         d.compensation_loadings, d.compensation_constant,
                         _explain(model, d, test, sample))


def _full_test(model, Jp, Jw, cfg):
    """Test 3 for one parameter set: null space of the stacked uncompensable parts J̃_w
    (S·nR, nW), its columns scaled by the norms of the stacked *unprojected* J_w and its singular
    values compared with ``rank_tol`` times the largest singular value of the scaled unprojected
    J_w (never with the residue's own scale: a residue that is rounding noise stays noise)."""
    S, nR, _ = Jp.shape
    nW = Jw.shape[2]
    Jw_stacked = Jw.reshape(S * nR, nW)
    d = column_scale(Jw_stacked)
    ref = reference_singular_value(Jw_stacked, d)
    Jt = uncompensable_part(Jp, Jw, cfg.rank_tol)
    N, sv = null_space(Jt.reshape(S * nR, nW), cfg.rank_tol, scale=d, reference=ref)
    return N, sv


def _not_applicable(test: str, n: int, names, note: str) -> TestResult:
    return TestResult(test, True, np.zeros((n, 0)), names, (), np.zeros(0), None, 0,
                      applicable=False, note=note)


def _compensation(model, Jp, Jw, v, tol):
    """Time-varying change that absorbs a unit step v of the constants at each sample:
    ``δp_i = -J_pi⁺ J_wi v`` (S, nP); returns names, loadings (rms with the sign of the mean),
    and whether it is the same at every sample."""
    if Jp.shape[2] == 0:
        return (), (), False
    b = -(Jw @ v)  # (S, nR)
    dp = np.stack([np.linalg.lstsq(Jp[i], b[i], rcond=None)[0] for i in range(Jp.shape[0])])
    rms = np.sqrt(np.mean(dp**2, axis=0))
    scale = max(1.0, float(np.abs(v).max()))
    if rms.max() <= tol * scale:
        return (), (), False
    sgn = np.where(np.mean(dp, axis=0) < 0, -1.0, 1.0)
    names = tuple(model.state_names[i] for i in model.free_time_varying_indices)
    nm, ld = _named(model, sgn * rms, names, tol * max(1.0, rms.max()))
    const = bool(np.all(np.abs(dp - dp.mean(axis=0)) <= 1e-6 * max(1.0, rms.max())))
    return nm, ld, const


def _constants_from_parms(model: KinematicModel, parms) -> np.ndarray | None:
    if parms is None:
        return None
    p = np.asarray(parms, float).ravel()
    if p.size == model.nX:
        p = p[model.constant_indices]
    elif p.size != model.nW:
        raise DataShapeError(f"parms must hold the {model.nW} constants (nW) or a full state of "
                             f"{model.nX} entries (nX), got {p.size} values")
    if not np.all(np.isfinite(p)):
        raise DataShapeError("parms must be finite")
    return p


def observability(model: KinematicModel, *, parms=None, seed: int | None = None,
                  config: ObservabilityConfig | None = None) -> ObservabilityReport:
    """Run the three observability tests on ``model`` and name every null-space direction.

    ``parms``: the constants' values (nW,) (or a full state (nX,) whose constant entries are
    used), shared by every parameter set; None draws each set at random. ``seed`` seeds
    ``numpy.random.default_rng``; the same seed gives the same report. The bases are canonical
    (see :class:`TestResult`), so two seeds give the same null space whenever the null space does
    not depend on the sampled values (it may depend on ``parms``: a marker's angular position
    about a hinge axis is a direction that depends on the marker's offset).
    """
    cfg = config or ObservabilityConfig()
    if not isinstance(model, KinematicModel):
        raise OptionError(f"model must be a KinematicModel, got {type(model).__name__}; "
                          "use KinematicModel.from_segment_matrix(segment)")
    if model.n_sensors == 0:
        raise ModelError(f"{model!r} has no sensors: nothing can be observed (every one of its "
                         f"{model.nX} state entries is unobservable); add a position, quaternion or "
                         "goniometer sensor (segment matrix column 3)")
    rng = np.random.default_rng(seed)
    w = _constants_from_parms(model, parms)
    n = cfg.samples_for(model)
    sets = np.stack([sample_configurations(model, n, rng, w, cfg) for _ in range(cfg.n_parameter_sets)])
    J = noise_free_jacobians(model, sets.reshape(-1, model.nX)).reshape(
        cfg.n_parameter_sets, n, model.nR, model.nX)
    # known entries are not estimated: their columns are left out (never a null direction)
    tv, cs = model.free_time_varying_indices, model.free_constant_indices
    Jp, Jw = J[..., tv], J[..., cs]
    names_p = tuple(model.state_names[i] for i in tv)
    names_w = tuple(model.state_names[i] for i in cs)
    set_of = lambda i: int(i // n)
    sample_of = lambda i: int(i % n)
    if tv.size:
        est = _per_sample_test(model, Jp.reshape(-1, model.nR, len(tv)), names_p, TEST_ESTIMATION,
                               cfg, set_of, sample_of)
    else:
        est = _not_applicable(TEST_ESTIMATION, 0, names_p, "the model has no time-varying entries")
    if cs.size == 0:
        note = "the model has no constants to identify"
        one = _not_applicable(TEST_ONE_SAMPLE, 0, names_w, note)
        full = _not_applicable(TEST_FULL, 0, names_w, note)
        return ObservabilityReport(model, est, one, full, sets, cfg)
    one = _per_sample_test(model, Jw.reshape(-1, model.nR, len(cs)), names_w, TEST_ONE_SAMPLE, cfg,
                           set_of, sample_of)
    # test 3: the parameter set with the largest null space (generic draws agree)
    best = None
    for k in range(cfg.n_parameter_sets):
        N, sv = _full_test(model, Jp[k], Jw[k], cfg)
        if best is None or N.shape[1] > best[0].shape[1]:
            best = (N, sv, k)
    assert best is not None
    N, sv, kset = best
    C = canonical_basis(N)
    dirs = []
    for j in range(C.shape[1]):
        nm, ld = _named(model, C[:, j], names_w, cfg.loading_tol)
        cn, cl, cc = _compensation(model, Jp[kset], Jw[kset], C[:, j], cfg.loading_tol)
        d = NullDirection(TEST_FULL, C[:, j], nm, ld, cn, cl, cc)
        dirs.append(_with_explanation(model, d, TEST_FULL, None))
    full = TestResult(TEST_FULL, C.shape[1] == 0, orthonormalize(C), names_w, tuple(dirs), sv,
                      None, kset)
    return ObservabilityReport(model, est, one, full, sets, cfg)


def check(segment, parms=None, *, seed: int | None = None, verbose: bool = True):
    """The original toolbox's ``check``: three observability tests, exact (docs/observability.md).

    ``segment``: the N x 5 segment matrix (or a :class:`KinematicModel`); ``parms``: the
    constants' values (nW,) (None: random). Prints the original's one-line verdicts
    ("Estimation OK" / "Estimation FAILED (null space dim k)", "1-sample SysID ...",
    "Full SysID ...") and returns the three null-space bases ``(N_est (nP, k1), N_sysid1 (nW, k2),
    N_sysid (nW, k3))``, orthonormal columns, empty (k = 0) when the test passes.

    Unlike the original, test 3 is exact: the original's eigensolver reports "Full SysID OK" for
    the hand model, whose constants have a 2-dimensional null space. A model without constants
    prints "... OK (trivially: the model has no constants to identify)" for tests 2 and 3; one
    without sensors raises :class:`~mocap_graph.errors.ModelError`. For names and explanations,
    use :func:`observability`.
    """
    model = segment if isinstance(segment, KinematicModel) else KinematicModel.from_segment_matrix(segment)
    rep = observability(model, parms=parms, seed=seed)
    if verbose:
        for line in rep.verdicts:
            print(line)
    return rep.null_spaces
