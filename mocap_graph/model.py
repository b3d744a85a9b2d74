"""The kinematic model: a tree of segments, its joints and sensors, and the named layouts.

A :class:`KinematicModel` is immutable and validated once at construction. It holds

- the tree (0-based ``parent`` index per segment, ``-1`` for the root),
- per segment: joint type, axis (0, 1, 2 for x, y, z; ``-1`` where it does not apply),
  category (time-varying or constant) and sensor type,
- the state layout: entries in segment order, each joint's parameters in place
  (slide 1, translation 3, hinge 1, rotation 3), every entry named
  (``"elbow.angle"``, ``"marker_07.offset.y"``), typed (1 time-varying, 2 constant) and
  of a spatial kind (1 translational, 2 rotational),
- the measurement layout ``y`` (position 3 rows, quaternion 4, goniometer 1) and the residual
  layout ``r`` (position 3, quaternion 3, goniometer 1), sensors in segment order.

Two constructors: :meth:`KinematicModel.from_segment_matrix` takes the original toolbox's N x 5
matrix ``[parent, joint type, sensor type, axis, category]`` with 1-based parents, and
:meth:`KinematicModel.from_segments` takes a named description (:class:`Segment`).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
import sys
from enum import EnumMeta, IntEnum

import numpy as np

from .errors import ModelError

__all__ = [
    "MODE_BOTH",
    "MODE_CONSTANT",
    "MODE_TIME_VARYING",
    "Category",
    "Coupling",
    "JointType",
    "KinematicModel",
    "PiecewisePolynomial",
    "Segment",
    "SensorType",
]


class _CodeMeta(EnumMeta):
    """The metaclass of our code enums: on Python 3.10 and 3.11 a failed attribute lookup on
    the class goes through ``EnumMeta.__getattr__``, which is Python code. NumPy looks up
    ``__array_ufunc__`` (and other special names) on the class of every operand, so
    ``model.sensor[s] == SensorType.QUATERNION`` ran that Python frame, and a Ctrl-C handled
    inside it was swallowed by NumPy's lookup (measured: about one Ctrl-C in four lost during
    the incremental solver, which makes such comparisons per frame). Here the fallback is
    ``type.__getattribute__`` (C, no Python frame, the same ``AttributeError``); the members
    are class attributes, so nothing else changes. Python 3.12 dropped the fallback."""

    if sys.version_info < (3, 12):
        __getattr__ = type.__getattribute__


class JointType(IntEnum, metaclass=_CodeMeta):
    """Joint codes of the seed (docs/method.md, 'Joints'; docs/model-format.md)."""

    ROOT = 0
    SLIDE = 1  #: 1 parameter: distance along the parent's axis
    TRANSLATION = 2  #: 3 parameters: vector in the parent frame
    HINGE = 3  #: 1 parameter: angle (rad) about the parent's axis
    ROTATION = 4  #: 3 parameters: angle-axis (rad); updated on SO(3), additively in compat


class SensorType(IntEnum, metaclass=_CodeMeta):
    """Sensor codes of the seed; they reuse the joint codes."""

    NONE = 0
    POSITION = 2  #: 3D position of the segment's origin, world frame
    GONIOMETER = 3  #: the hinge angle of the segment's own joint
    QUATERNION = 4  #: the segment's orientation, unit quaternion [w, x, y, z]


class Category(IntEnum, metaclass=_CodeMeta):
    """Whether a joint's parameters change from frame to frame."""

    TIME_VARYING = 1
    CONSTANT = 2


#: ``mode`` bit masks: which categories are estimated (docs/method.md, 'Mode').
MODE_TIME_VARYING = 1
MODE_CONSTANT = 2
MODE_BOTH = 3

JOINT_SIZE = {JointType.ROOT: 0, JointType.SLIDE: 1, JointType.TRANSLATION: 3,
              JointType.HINGE: 1, JointType.ROTATION: 3}
SENSOR_Y_SIZE = {SensorType.NONE: 0, SensorType.POSITION: 3, SensorType.GONIOMETER: 1,
                 SensorType.QUATERNION: 4}
SENSOR_R_SIZE = {SensorType.NONE: 0, SensorType.POSITION: 3, SensorType.GONIOMETER: 1,
                 SensorType.QUATERNION: 3}
_AXIS_NAMES = "xyz"
_JOINT_PARAM_NAMES = {
    JointType.SLIDE: ("length",),
    JointType.TRANSLATION: ("offset.x", "offset.y", "offset.z"),
    JointType.HINGE: ("angle",),
    JointType.ROTATION: ("rotvec.x", "rotvec.y", "rotvec.z"),
}
_SENSOR_COMPONENTS = {
    SensorType.POSITION: ("x", "y", "z"),
    SensorType.QUATERNION: ("w", "x", "y", "z"),
    SensorType.GONIOMETER: ("angle",),
}
_RESIDUAL_COMPONENTS = {
    SensorType.POSITION: ("x", "y", "z"),
    SensorType.QUATERNION: ("x", "y", "z"),
    SensorType.GONIOMETER: ("angle",),
}


def _parse_axis(axis: int | str | None) -> int:
    """0-based axis from 'x'/'y'/'z', 1/2/3 (seed codes) is not accepted here; None -> -1."""
    if axis is None:
        return -1
    if isinstance(axis, str):
        if axis.lower() not in ("x", "y", "z"):
            raise ModelError(f"axis must be 'x', 'y' or 'z', got {axis!r}")
        return "xyz".index(axis.lower())
    raise ModelError(f"axis must be 'x', 'y', 'z' or None, got {axis!r}")


@dataclass(frozen=True)
class Segment:
    """A named segment of the tree: the joint that connects it to its parent, and its sensor.

    ``axis`` is ``'x'``, ``'y'`` or ``'z'`` of the parent frame (slide and hinge only).
    ``category`` is ``'time-varying'`` or ``'constant'`` (or the :class:`Category` value).
    """

    name: str
    parent: str | None
    joint: JointType | str | int = JointType.ROOT
    axis: str | None = None
    category: Category | str | int = Category.TIME_VARYING
    sensor: SensorType | str | int = SensorType.NONE


@dataclass(frozen=True, eq=False)
class PiecewisePolynomial:
    """A scalar function of one variable, polynomial on pieces (splines, polynomials, lines).

    ``f(u) = Σ_m coef[i, m] (u - ref[i])^m`` on piece ``i``, the last piece with ``lo[i] <= u``
    (piece 0 for ``u < lo[0]``; ``lo[0]`` may be ``-inf``). ``lo`` (n,) non-decreasing, ``ref``
    (n,), ``coef`` (n, d + 1) ascending powers; all finite except ``lo[0]``. Extrapolation
    beyond a table is whatever its end pieces say (OpenSim's splines: the end tangent lines).
    ``f`` is smooth inside each piece; at a break it is as smooth as the table (C² for cubic
    splines). The arrays are read-only copies.
    """

    lo: np.ndarray
    ref: np.ndarray
    coef: np.ndarray

    def __post_init__(self) -> None:
        lo = np.array(self.lo, dtype=float).ravel()
        ref = np.array(self.ref, dtype=float).ravel()
        coef = np.array(self.coef, dtype=float)
        if coef.ndim == 1:
            coef = coef[None, :]
        n = lo.size
        if n == 0 or ref.shape != (n,) or coef.ndim != 2 or coef.shape[0] != n or coef.shape[1] == 0:
            raise ModelError(f"piecewise polynomial: lo (n,), ref (n,) and coef (n, d+1) must agree with "
                             f"n >= 1; got shapes {lo.shape}, {ref.shape}, {coef.shape}")
        if not (np.all(np.isfinite(lo[1:])) and np.all(np.isfinite(ref)) and np.all(np.isfinite(coef))
                and not np.isnan(lo[0]) and lo[0] != np.inf):
            raise ModelError("piecewise polynomial: breaks, reference points and coefficients must be "
                             "finite (only the first break may be -inf)")
        if np.any(np.diff(lo) < 0):
            raise ModelError(f"piecewise polynomial: breaks must not decrease, got {lo.tolist()}"[:300])
        for name, a in (("lo", lo), ("ref", ref), ("coef", coef)):
            a.setflags(write=False)
            object.__setattr__(self, name, a)

    @classmethod
    def polynomial(cls, coefficients_highest_first) -> PiecewisePolynomial:
        """One piece ``Σ c_m u^m`` from coefficients in OpenSim's (and ``numpy.polyval``'s)
        order, highest power first; ``[k, b]`` is the line ``k u + b``."""
        c = np.array(coefficients_highest_first, dtype=float).ravel()[::-1]
        return cls(np.array([-np.inf]), np.zeros(1), c if c.size else np.zeros(1))

    @property
    def degree(self) -> int:
        return self.coef.shape[1] - 1

    def piece(self, u) -> np.ndarray:
        """Index of the piece holding each ``u``."""
        return np.clip(np.searchsorted(self.lo, np.asarray(u, float), side="right") - 1, 0, self.lo.size - 1)

    def __call__(self, u, derivative: int = 0) -> np.ndarray:
        """``f(u)`` (or its ``derivative``-th derivative, 0, 1 or 2), broadcasting over ``u``."""
        u = np.asarray(u, float)
        i = self.piece(u)
        du = u - self.ref[i]
        c = self.coef[i]  # (..., d+1)
        out = np.zeros(u.shape)
        for m in range(self.coef.shape[1] - 1, derivative - 1, -1):
            f = 1.0
            for j in range(derivative):
                f *= m - j
            out = out * du + f * c[..., m]
        return out


@dataclass(frozen=True, eq=False)
class Coupling:
    """State entry ``dependent`` is a function of entry ``independent`` (not estimated):

        x_d = out_scale · f(in_scale · x_i + in_offset) + out_offset

    (``f`` a :class:`PiecewisePolynomial`; the affine maps take a state entry to the function's
    own variable, e.g. OpenSim's coordinate in radians, and its value to the entry's units).
    ``dependent`` / ``independent``: state entry names or 0-based indices; the dependent entry
    is a slide, hinge or translation component, the independent a slide, hinge or translation
    component (a scalar coordinate), and may itself be dependent (a chain, no cycles).
    ``label`` says where the coupling comes from (e.g. the OpenSim joint and axis).
    """

    dependent: str | int
    independent: str | int
    function: PiecewisePolynomial
    in_scale: float = 1.0
    in_offset: float = 0.0
    out_scale: float = 1.0
    out_offset: float = 0.0
    label: str = ""

    def value(self, x_independent) -> np.ndarray:
        """``x_d`` for values of the independent entry."""
        u = self.in_scale * np.asarray(x_independent, float) + self.in_offset
        return self.out_scale * self.function(u) + self.out_offset

    def slope(self, x_independent) -> np.ndarray:
        """``∂x_d/∂x_i = out_scale · f'(u) · in_scale``."""
        u = self.in_scale * np.asarray(x_independent, float) + self.in_offset
        return self.out_scale * self.function(u, 1) * self.in_scale


def _coerce_enum(enum_type: type[IntEnum], value, what: str, name: str) -> IntEnum:
    if isinstance(value, enum_type):
        return value
    if isinstance(value, str):
        key = value.strip().upper().replace("-", "_").replace(" ", "_")
        try:
            return enum_type[key]
        except KeyError:
            choices = ", ".join(m.name.lower().replace("_", "-") for m in enum_type)
            raise ModelError(f"segment {name!r}: unknown {what} {value!r} (one of: {choices})")
    try:
        return enum_type(int(value))
    except (ValueError, TypeError):
        raise ModelError(f"segment {name!r}: unknown {what} code {value!r}")


@dataclass(frozen=True, eq=False)
class KinematicModel:
    """Immutable kinematic tree with its state, measurement and residual layouts.

    Build it with :meth:`from_segment_matrix` or :meth:`from_segments`; the fields below are
    computed there. Arrays are read-only; indices are 0-based.
    """

    names: tuple[str, ...]
    parent: np.ndarray  #: (N,) int, -1 for the root
    joint: np.ndarray  #: (N,) int, JointType codes
    sensor: np.ndarray  #: (N,) int, SensorType codes
    axis: np.ndarray  #: (N,) int, 0..2 or -1
    category: np.ndarray  #: (N,) int, Category codes (0 for the root)
    # state layout
    x_start: np.ndarray = field(repr=False)  #: (N,) first state index of each segment's joint
    x_size: np.ndarray = field(repr=False)  #: (N,) number of state entries of each joint
    state_names: tuple[str, ...] = field(repr=False)
    state_type: np.ndarray = field(repr=False)  #: (nX,) 1 time-varying, 2 constant
    state_spatial: np.ndarray = field(repr=False)  #: (nX,) 1 translational, 2 rotational
    # measurement / residual layouts
    sensor_segments: np.ndarray = field(repr=False)  #: (nS,) segment index of each sensor
    y_start: np.ndarray = field(repr=False)  #: (nS,) first row of each sensor in y
    r_start: np.ndarray = field(repr=False)  #: (nS,) first row of each sensor in r
    measurement_names: tuple[str, ...] = field(repr=False)
    residual_names: tuple[str, ...] = field(repr=False)
    residual_sensor: np.ndarray = field(repr=False)  #: (nR,) sensor index of each residual row
    residual_spatial: np.ndarray = field(repr=False)  #: (nR,) 1 position row, 2 angular row
    #: (nX,) bool: entries that are known (fixed at ``priors.x0``, never estimated); all False
    #: unless set with :meth:`with_known`
    known: np.ndarray = field(default=None, repr=False)  # type: ignore[arg-type]
    #: coupled entries (:class:`Coupling`, integer indices, in evaluation order): set with
    #: :meth:`with_couplings`; their dependent entries are always :attr:`known`
    couplings: tuple[Coupling, ...] = field(default=(), repr=False)

    def __post_init__(self) -> None:
        n = int(np.asarray(self.state_type).size)
        known = np.zeros(n, bool) if self.known is None else np.asarray(self.known, dtype=bool).ravel()
        if known.shape != (n,):
            raise ModelError(f"known must be an (nX,) = ({n},) bool mask, got shape {known.shape}")
        for c in self.couplings:  # a dependent entry is computed, never estimated
            known = known.copy()
            known[int(c.dependent)] = True
        known = np.ascontiguousarray(known.copy())
        known.setflags(write=False)
        object.__setattr__(self, "known", known)

    # ------------------------------------------------------------------ sizes
    @property
    def n_segments(self) -> int:
        return len(self.names)

    @property
    def nX(self) -> int:
        """Number of state entries."""
        return int(self.state_type.size)

    @property
    def nP(self) -> int:
        """Number of time-varying state entries."""
        return int(np.count_nonzero(self.state_type == Category.TIME_VARYING))

    @property
    def nW(self) -> int:
        """Number of constant state entries."""
        return int(np.count_nonzero(self.state_type == Category.CONSTANT))

    @property
    def nY(self) -> int:
        """Number of measurement rows."""
        return len(self.measurement_names)

    @property
    def nR(self) -> int:
        """Number of residual rows."""
        return len(self.residual_names)

    @property
    def n_sensors(self) -> int:
        return int(self.sensor_segments.size)

    @property
    def time_varying_indices(self) -> np.ndarray:
        """0-based state indices of the time-varying entries, in state order."""
        return np.flatnonzero(self.state_type == Category.TIME_VARYING)

    @property
    def constant_indices(self) -> np.ndarray:
        """0-based state indices of the constant entries, in state order."""
        return np.flatnonzero(self.state_type == Category.CONSTANT)

    def active_mask(self, mode: int) -> np.ndarray:
        """(nX,) bool: entries whose category bit is set in ``mode`` (1, 2 or 3) and that are not
        :attr:`known`. Every estimator fixes the inactive entries at ``priors.x0``."""
        mode = int(mode)
        if mode not in (1, 2, 3):
            raise ModelError(f"mode must be 1 (time-varying), 2 (constant) or 3 (both), got {mode}")
        return ((self.state_type & mode) != 0) & ~self.known

    # ---------------------------------------------------------------- known parameters
    @property
    def n_known(self) -> int:
        """Number of known state entries."""
        return int(np.count_nonzero(self.known))

    @property
    def known_names(self) -> tuple[str, ...]:
        """Names of the known state entries, in state order."""
        return tuple(self.state_names[i] for i in np.flatnonzero(self.known))

    @property
    def free_time_varying_indices(self) -> np.ndarray:
        """0-based indices of the time-varying entries that are not known, in state order."""
        return np.flatnonzero((self.state_type == Category.TIME_VARYING) & ~self.known)

    @property
    def free_constant_indices(self) -> np.ndarray:
        """0-based indices of the constant entries that are not known, in state order."""
        return np.flatnonzero((self.state_type == Category.CONSTANT) & ~self.known)

    def with_known(self, names_or_indices: Iterable[str | int] | str | int) -> KinematicModel:
        """The same model with exactly these state entries known (previous marks replaced).

        Each item is a state entry's name (``"elbow.length.x"``), a segment's name (all of its
        joint's entries, e.g. a marker's three offsets) or a 0-based state index. A known entry
        is fixed at ``priors.x0`` in every estimator (:meth:`active_mask` excludes it), its
        standard error is exactly 0, and the observability tests leave it out. A known
        time-varying entry is a locked joint. ``with_known([])`` (or :meth:`unknown`) clears.
        """
        import dataclasses

        if isinstance(names_or_indices, (str, int, np.integer)):
            items: list = [names_or_indices]
        else:
            items = list(names_or_indices)
        mask = np.zeros(self.nX, bool)
        for item in items:
            if isinstance(item, (bool, np.bool_)):
                raise ModelError(f"known: expected a state name, segment name or 0-based index, got {item!r}")
            if isinstance(item, (int, np.integer)):
                i = int(item)
                if not 0 <= i < self.nX:
                    raise ModelError(f"known: state index {i} is out of range 0..{self.nX - 1} (nX = {self.nX})")
                mask[i] = True
            elif isinstance(item, str):
                if item in self.state_names:
                    mask[self.state_names.index(item)] = True
                elif item in self.names:
                    k = self.names.index(item)
                    if self.x_size[k] == 0:
                        raise ModelError(f"known: segment {item!r} has no state entries (it is the root)")
                    mask[self.x_start[k]:self.x_start[k] + self.x_size[k]] = True
                else:
                    raise ModelError(f"known: no state entry or segment named {item!r}; state entries "
                                     f"are e.g. {', '.join(self.state_names[:4])}")
            else:
                raise ModelError(f"known: expected a state name, segment name or 0-based index, got {item!r}")
        return dataclasses.replace(self, known=mask)

    def unknown(self) -> KinematicModel:
        """The same model with no known entries (the dependent entries of couplings stay known)."""
        return self.with_known([])

    # ---------------------------------------------------------------- coupled entries
    @property
    def coupled(self) -> np.ndarray:
        """(nX,) bool: entries that are functions of another entry (:meth:`with_couplings`)."""
        m = np.zeros(self.nX, bool)
        for c in self.couplings:
            m[int(c.dependent)] = True
        return m

    def with_couplings(self, couplings: Iterable[Coupling]) -> KinematicModel:
        """The same model with these :class:`Coupling` s (previous couplings replaced).

        A dependent entry is computed by every kernel from its independent entry before the
        forward pass (``x_d = out_scale f(in_scale x_i + in_offset) + out_offset``), whatever the
        state holds there; it is :attr:`known` (never estimated, standard error 0) and its
        Jacobian column is zero: its effect ``∂x_d/∂x_i`` times the kinematic Jacobian of
        ``x_d`` is added into the column of the first free entry of its chain
        (``docs/model-format.md``, 'Coupled entries'). Dependent entries must be slide, hinge or
        translation entries without a goniometer; independent entries slide, hinge or
        translation entries; chains are allowed, cycles and a second coupling of the same
        entry are errors naming the entries.
        """
        import dataclasses

        cs = list(couplings)
        resolved: list[Coupling] = []
        dep_of: dict[int, int] = {}

        def index(v, what: str, k: int) -> int:
            if isinstance(v, (bool, np.bool_)):
                raise ModelError(f"coupling {k}: {what} must be a state name or 0-based index, got {v!r}")
            if isinstance(v, (int, np.integer)):
                if not 0 <= int(v) < self.nX:
                    raise ModelError(f"coupling {k}: {what} index {int(v)} is out of range 0..{self.nX - 1}")
                return int(v)
            if isinstance(v, str) and v in self.state_names:
                return self.state_names.index(v)
            raise ModelError(f"coupling {k}: {what} {v!r} is not a state entry of the model")

        seg_of = np.repeat(np.arange(self.n_segments), self.x_size)
        scalar = (JointType.SLIDE, JointType.HINGE, JointType.TRANSLATION)
        for k, c in enumerate(cs):
            if not isinstance(c, Coupling):
                raise ModelError(f"coupling {k}: expected a Coupling, got {type(c).__name__}")
            d = index(c.dependent, "dependent", k)
            i = index(c.independent, "independent", k)
            for what, e in (("dependent", d), ("independent", i)):
                s = int(seg_of[e])
                if self.joint[s] not in scalar:
                    raise ModelError(f"coupling {k} ({c.label or self.state_names[d]}): {what} entry "
                                     f"{self.state_names[e]!r} belongs to a {JointType(self.joint[s]).name.lower()} "
                                     f"joint; only slide, hinge and translation entries can be coupled")
            if self.sensor[seg_of[d]] == SensorType.GONIOMETER:
                raise ModelError(f"coupling {k}: dependent entry {self.state_names[d]!r} carries a goniometer")
            if d == i:
                raise ModelError(f"coupling {k}: entry {self.state_names[d]!r} cannot depend on itself")
            if d in dep_of:
                raise ModelError(f"coupling {k}: entry {self.state_names[d]!r} is already the dependent of "
                                 f"coupling {dep_of[d]}")
            for name, v in (("in_scale", c.in_scale), ("in_offset", c.in_offset),
                            ("out_scale", c.out_scale), ("out_offset", c.out_offset)):
                if not np.isfinite(v):
                    raise ModelError(f"coupling {k} ({self.state_names[d]!r}): {name} = {v} is not finite")
            dep_of[d] = k
            resolved.append(dataclasses.replace(c, dependent=d, independent=i,
                                                in_scale=float(c.in_scale), in_offset=float(c.in_offset),
                                                out_scale=float(c.out_scale), out_offset=float(c.out_offset)))
        # evaluation order: an entry's independent is evaluated before it
        order: list[int] = []
        state = [0] * len(resolved)  # 0 new, 1 visiting, 2 done

        def visit(k: int) -> None:
            if state[k] == 2:
                return
            if state[k] == 1:
                raise ModelError(f"couplings form a cycle through {self.state_names[int(resolved[k].dependent)]!r}")
            state[k] = 1
            up = dep_of.get(int(resolved[k].independent))
            if up is not None:
                visit(up)
            state[k] = 2
            order.append(k)

        for k in range(len(resolved)):
            visit(k)
        return dataclasses.replace(self, couplings=tuple(resolved[k] for k in order),
                                   known=self.known & ~self.coupled)

    def apply_couplings(self, X) -> np.ndarray:
        """A copy of states ``X`` (..., nX) with every dependent entry set to its function of its
        independent entry (what the kernels use; estimators leave these entries at ``priors.x0``)."""
        X = np.array(X, dtype=float)
        if X.shape[-1:] != (self.nX,):
            raise ModelError(f"states must have nX = {self.nX} entries in the last axis, got shape {X.shape}")
        for c in self.couplings:
            X[..., int(c.dependent)] = c.value(X[..., int(c.independent)])
        return X

    def condition_on_known(self, C) -> np.ndarray:
        """A covariance (nX, nX) given that the known entries sit exactly at their mean.

        With ``K`` the known and ``U`` the other entries: ``C_UU - C_UK C_KK⁺ C_KU`` on ``U``
        (the Gaussian conditional; the mean is unchanged since the known entries are at their
        mean), zero rows and columns on ``K``. The estimators apply it to ``S0`` and to ``R``
        (the first state and each Brownian increment are independent Gaussians, each conditioned
        on its known part being exact), so a known entry never moves and has zero variance.
        Returns a copy; with no known entries, ``C`` unchanged.
        """
        C = np.array(C, dtype=float)
        k = np.flatnonzero(self.known)
        if k.size == 0:
            return C
        u = np.flatnonzero(~self.known)
        C_uk = C[np.ix_(u, k)]
        if np.any(C_uk != 0):
            C_uu = C[np.ix_(u, u)] - C_uk @ np.linalg.pinv(C[np.ix_(k, k)], hermitian=True) @ C_uk.T
            C[np.ix_(u, u)] = 0.5 * (C_uu + C_uu.T)
        C[k, :] = 0.0
        C[:, k] = 0.0
        return C

    def state_index(self, name: str) -> int:
        """0-based index of the state entry called ``name``."""
        try:
            return self.state_names.index(name)
        except ValueError:
            raise KeyError(f"no state entry named {name!r}; entries are e.g. {self.state_names[:4]}")

    def sensor_names(self) -> tuple[str, ...]:
        return tuple(self.names[s] for s in self.sensor_segments)

    def sensor_y_rows(self, i: int) -> slice:
        s = int(self.sensor_segments[i])
        return slice(int(self.y_start[i]), int(self.y_start[i]) + SENSOR_Y_SIZE[SensorType(self.sensor[s])])

    def sensor_r_rows(self, i: int) -> slice:
        s = int(self.sensor_segments[i])
        return slice(int(self.r_start[i]), int(self.r_start[i]) + SENSOR_R_SIZE[SensorType(self.sensor[s])])

    def segment_index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"no segment named {name!r}")

    def to_segment_matrix(self) -> np.ndarray:
        """The seed's N x 5 matrix ``[parent (1-based), joint, sensor, axis (1-based), category]``."""
        m = np.zeros((self.n_segments, 5), dtype=int)
        m[:, 0] = self.parent + 1
        m[:, 1] = self.joint
        m[:, 2] = self.sensor
        m[:, 3] = np.where(self.axis >= 0, self.axis + 1, 0)
        m[:, 4] = self.category
        return m

    def __repr__(self) -> str:
        known = f", {self.n_known} known" if self.n_known else ""
        return (f"KinematicModel({self.n_segments} segments, nX={self.nX} "
                f"(nP={self.nP}, nW={self.nW}{known}), {self.n_sensors} sensors, nY={self.nY}, nR={self.nR})")

    def describe(self) -> str:
        """A table of segments: name, parent, joint, axis, category, sensor, state entries."""
        lines = [f"{'#':>3} {'segment':<18} {'parent':<18} {'joint':<11} {'axis':<4} "
                 f"{'category':<12} {'sensor':<10} state"]
        for k, name in enumerate(self.names):
            par = self.names[self.parent[k]] if self.parent[k] >= 0 else "-"
            j = JointType(self.joint[k]).name.lower()
            ax = _AXIS_NAMES[self.axis[k]] if self.axis[k] >= 0 else "-"
            cat = Category(self.category[k]).name.lower().replace("_", "-") if k else "-"
            sen = SensorType(self.sensor[k]).name.lower()
            st = (f"{self.x_start[k]}..{self.x_start[k] + self.x_size[k] - 1}"
                  if self.x_size[k] else "-")
            n_known = int(np.count_nonzero(self.known[self.x_start[k]:self.x_start[k] + self.x_size[k]]))
            if n_known:
                st += " known" if n_known == self.x_size[k] else f" ({n_known} known)"
            lines.append(f"{k:>3} {name:<18} {par:<18} {j:<11} {ax:<4} {cat:<12} {sen:<10} {st}")
        return "\n".join(lines)

    # ---------------------------------------------------------------- builders
    @classmethod
    def from_segment_matrix(cls, segment, names: Sequence[str] | None = None) -> KinematicModel:
        """Build from the seed's N x 5 matrix (1-based parents, axis codes 1..3).

        Row k is ``[parent, joint type, sensor type, axis, category]``; row 1 is the root
        ``0 0 0 0 0``; every other row's parent is an earlier row. Rows are reported 1-based in
        errors, as a Matlab user numbers them.
        """
        arr = np.asarray(segment)
        if arr.ndim != 2 or arr.shape[1] != 5:
            raise ModelError(f"segment matrix must be N x 5, got shape {arr.shape}")
        if arr.shape[0] < 1:
            raise ModelError("segment matrix has no rows; row 1 must be the root 0 0 0 0 0")
        if not np.all(np.isfinite(arr)) or not np.all(np.asarray(arr, float) == np.round(np.asarray(arr, float))):
            bad = np.argwhere(~np.isfinite(arr) | (np.asarray(arr, float) != np.round(np.nan_to_num(np.asarray(arr, float)))))
            r, c = bad[0]
            raise ModelError(f"segment row {r + 1}, column {c + 1}: entries must be integers, got {arr[r, c]!r}")
        m = np.asarray(np.round(arr), dtype=int)
        n = m.shape[0]
        if names is None:
            names = ["root"] + [f"seg{k + 1}" for k in range(1, n)]
        names = list(names)
        if len(names) != n:
            raise ModelError(f"names has {len(names)} entries, the segment matrix has {n} rows")
        if np.any(m[0] != 0):
            raise ModelError(f"segment row 1 must be the root 0 0 0 0 0, got {m[0].tolist()}")
        for k in range(1, n):
            p = m[k, 0]
            if not (1 <= p <= k):
                raise ModelError(f"segment row {k + 1}: parent {p} must be an earlier row (1..{k})")
        axis = np.where(m[:, 3] > 0, m[:, 3] - 1, -1)
        for k in range(1, n):
            if m[k, 3] not in (0, 1, 2, 3):
                raise ModelError(f"segment row {k + 1}: axis {m[k, 3]} must be 1, 2 or 3 (x, y, z) or 0")
        return cls._build(names, m[:, 0] - 1, m[:, 1], m[:, 2], axis, m[:, 4], row_offset=1)

    @classmethod
    def from_segments(cls, segments: Iterable[Segment]) -> KinematicModel:
        """Build from named segments; the first must be the root (``parent=None``)."""
        segs = list(segments)
        if not segs:
            raise ModelError("no segments given; the first must be the root")
        names = [s.name for s in segs]
        seen: dict[str, int] = {}
        parent, joint, sensor, axis, category = [], [], [], [], []
        for k, s in enumerate(segs):
            if not isinstance(s.name, str) or not s.name:
                raise ModelError(f"segment {k}: name must be a non-empty string, got {s.name!r}")
            if s.name in seen:
                raise ModelError(f"segment {k} ({s.name!r}): name already used by segment {seen[s.name]}")
            if k == 0:
                if s.parent is not None:
                    raise ModelError(f"segment 0 ({s.name!r}) is the root: its parent must be None, got {s.parent!r}")
                parent.append(-1)
                joint.append(0)
                sensor.append(int(_coerce_enum(SensorType, s.sensor, "sensor", s.name)))
                axis.append(-1)
                category.append(0)
            else:
                if s.parent is None:
                    raise ModelError(f"segment {k} ({s.name!r}): only the first segment may be the root (parent=None)")
                if s.parent not in seen:
                    where = "a later segment" if s.parent in names else "no segment"
                    raise ModelError(f"segment {k} ({s.name!r}): parent {s.parent!r} must be an earlier segment; it is {where}")
                parent.append(seen[s.parent])
                joint.append(int(_coerce_enum(JointType, s.joint, "joint", s.name)))
                sensor.append(int(_coerce_enum(SensorType, s.sensor, "sensor", s.name)))
                axis.append(_parse_axis(s.axis) if s.axis is not None else -1)
                category.append(int(_coerce_enum(Category, s.category, "category", s.name)))
            seen[s.name] = k
        return cls._build(names, np.array(parent), np.array(joint), np.array(sensor),
                          np.array(axis), np.array(category), row_offset=0)

    @classmethod
    def _build(cls, names, parent, joint, sensor, axis, category, row_offset: int) -> KinematicModel:
        """Validate the per-segment arrays and compute all layouts.

        ``row_offset`` is 1 when the rows are reported as matrix rows (1-based), 0 for named
        descriptions (the segment's name is reported as well).
        """
        n = len(names)

        def where(k: int) -> str:
            return f"segment row {k + 1}" if row_offset else f"segment {k} ({names[k]!r})"

        if sensor[0] != 0:
            raise ModelError(f"{where(0)}: the root cannot carry a sensor (sensor type {sensor[0]})")
        x_start = np.zeros(n, dtype=int)
        x_size = np.zeros(n, dtype=int)
        state_names: list[str] = []
        state_type: list[int] = []
        state_spatial: list[int] = []
        sensor_segments: list[int] = []
        y_start: list[int] = []
        r_start: list[int] = []
        meas_names: list[str] = []
        res_names: list[str] = []
        res_sensor: list[int] = []
        res_spatial: list[int] = []
        ny = nr = 0
        for k in range(1, n):
            jt, st, ax, cat = int(joint[k]), int(sensor[k]), int(axis[k]), int(category[k])
            if jt not in (1, 2, 3, 4):
                raise ModelError(f"{where(k)}: unknown joint type {jt} (1 slide, 2 translation, 3 hinge, 4 rotation)")
            if st not in (0, 2, 3, 4):
                raise ModelError(f"{where(k)}: unknown sensor type {st} (0 none, 2 position, 3 goniometer, 4 quaternion)")
            if cat not in (1, 2):
                raise ModelError(f"{where(k)}: unknown category {cat} (1 time-varying, 2 constant)")
            if jt in (JointType.SLIDE, JointType.HINGE) and ax not in (0, 1, 2):
                raise ModelError(f"{where(k)}: a {JointType(jt).name.lower()} joint needs an axis (1, 2 or 3 / 'x', 'y', 'z'), got none")
            if st == SensorType.GONIOMETER and jt != JointType.HINGE:
                raise ModelError(f"{where(k)}: a goniometer (sensor 3) needs a hinge joint, got joint type {jt} ({JointType(jt).name.lower()})")
            x_start[k] = len(state_names)
            x_size[k] = JOINT_SIZE[JointType(jt)]
            for pname in _JOINT_PARAM_NAMES[JointType(jt)]:
                if jt in (JointType.SLIDE, JointType.HINGE):
                    pname = f"{pname}.{_AXIS_NAMES[ax]}" if jt == JointType.SLIDE else pname
                state_names.append(f"{names[k]}.{pname}")
                state_type.append(cat)
                state_spatial.append(1 if jt in (JointType.SLIDE, JointType.TRANSLATION) else 2)
            if st:
                sensor_segments.append(k)
                y_start.append(ny)
                r_start.append(nr)
                for c in _SENSOR_COMPONENTS[SensorType(st)]:
                    meas_names.append(f"{names[k]}.{SensorType(st).name.lower()}.{c}")
                for c in _RESIDUAL_COMPONENTS[SensorType(st)]:
                    res_names.append(f"{names[k]}.{SensorType(st).name.lower()}.{c}")
                    res_sensor.append(len(sensor_segments) - 1)
                    res_spatial.append(1 if st == SensorType.POSITION else 2)
                ny += SENSOR_Y_SIZE[SensorType(st)]
                nr += SENSOR_R_SIZE[SensorType(st)]
        # Axis is meaningless for translation/rotation; keep what was given only for S/H.
        axis = np.where(np.isin(joint, (JointType.SLIDE, JointType.HINGE)), axis, -1)

        def ro(a, dtype=np.int64) -> np.ndarray:
            out = np.ascontiguousarray(np.asarray(a, dtype=dtype))
            out.setflags(write=False)
            return out

        return cls(
            names=tuple(names), parent=ro(parent), joint=ro(joint), sensor=ro(sensor), axis=ro(axis),
            category=ro(category), x_start=ro(x_start), x_size=ro(x_size),
            state_names=tuple(state_names), state_type=ro(state_type), state_spatial=ro(state_spatial),
            sensor_segments=ro(sensor_segments), y_start=ro(y_start), r_start=ro(r_start),
            measurement_names=tuple(meas_names), residual_names=tuple(res_names),
            residual_sensor=ro(res_sensor), residual_spatial=ro(res_spatial),
        )
