"""Import an OpenSim model (``.osim``, 4.x XML format) as a :class:`~mocap_graph.model.KinematicModel`.

No OpenSim installation is needed: the XML is read with :mod:`xml.etree`.

How an OpenSim joint becomes a chain of our segments
----------------------------------------------------
An OpenSim joint connects a frame ``P`` fixed on the parent body to a frame ``C`` fixed on the
child body (``PhysicalOffsetFrame``: ``translation`` and body-fixed x-y-z ``orientation`` in
the body). The joint's spatial transform gives the pose of ``C`` in ``P``: a translation
``Σ f_i(q) a_i`` along the three translation axes (expressed in ``P``), then the three
rotations ``R(f_1(q), a_1) R(f_2(q), a_2) R(f_3(q), a_3)``, each axis in the frame left by the
previous rotation (body-fixed sequence; checked against OpenSim itself in the tests). The child
body's frame is then ``C`` composed with the inverse of its offset. In our segment types::

    parent body ──T(location of P)──R(orientation of P)──[slides / translation]──
        [hinges, with a constant "align" rotation around each axis that is not ±x, ±y, ±z]──
        R(orientation of C)ᵀ──T(-location of C)── child body

- A rotation axis ``a`` that is not a coordinate axis is handled with a constant rotation ``Q``
  taking the nearest coordinate axis ``s e_k`` onto ``a``: ``R(θ, a) = Q R(sθ, e_k) Qᵀ``.
  Consecutive constants are merged, so ``Qᵀ`` usually folds into the next constant.
- A transform axis linear in one coordinate, ``f(q) = k q + b``, becomes a hinge (rotation axes)
  or a slide (translation axes) whose state entry is ``k q + b`` (times ``s`` and the length
  unit): the per-coordinate :class:`CoordinateMapping` records this ``scale`` and ``offset``.
  Three translation axes along x, y, z driven by three coordinates become one translation joint.
- **Coupled entries** (``docs/model-format.md``, 'Coupled entries'): an axis that is any other
  function of a coordinate — a non-linear one (the knee's translation splines in gait2354) or
  a second linear use of a coordinate already mapped — becomes a slide or hinge whose entry is
  a :class:`~mocap_graph.model.Coupling` of the coordinate's entry (``out f(q)``, ``q`` from the
  entry by its mapping, ``f`` the axis function as an exact piecewise polynomial: Constant,
  LinearFunction, PolynomialFunction, SimmSpline, NaturalCubicSpline (which OpenSim 4 reads as a
  SimmSpline), PiecewiseLinearFunction, MultiplierFunction). A ``CoordinateCouplerConstraint``
  with one independent coordinate makes the dependent coordinate's entry a coupling of the
  independent's (``scale_factor f(q_i)``); axes of the dependent coordinate chain on it. The
  coupled entries are known (not estimated); every kernel computes them and adds their chain
  rule into the independent entry's Jacobian column, so the import is exact (1e-14 m against
  OpenSim at random poses, knee included; ``tests/test_osim_vs_opensim.py``).
- **What is not exact**: a non-linear axis of a coordinate without an entry of its own (a
  composition of two functions, e.g. a spline of a coupler's dependent coordinate that drives
  no linear axis) or a GCVSpline (a smoothing spline, approximated by interpolation) is frozen
  at the coordinate's value in ``fix_at`` (default: the coordinate's ``default_value``); a
  coupler with several independent coordinates, or any other constraint, is ignored (its
  dependent coordinate stays free). All of these are in ``notes`` and in one
  :class:`~mocap_graph.errors.MocapGraphWarning` naming the joints, axes, constraints and
  coordinates. ``couplings=False`` freezes every non-linear axis and second use and ignores the
  constraints (the importer before coupled entries).
- A ``locked`` coordinate becomes a constant entry (category ``constant``) at its default.
- Markers are constant translations from their body's segment, carrying a position sensor,
  in the measurement order chosen by ``markers``.

Joints handled: CustomJoint, PinJoint (rotation about z of the joint frames), SliderJoint
(translation along x), WeldJoint, UniversalJoint (x then y), GimbalJoint (x, y, z).
"""

from __future__ import annotations

import math
import re
import warnings
import xml.etree.ElementTree as ET
from xml.parsers import expat
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation

from ..errors import (DataNotFoundError, DataShapeError, FileFormatError, MocapGraphWarning, ModelError,
                      OsimFormatError)
from ..model import Coupling, KinematicModel, PiecewisePolynomial, Segment

__all__ = ["CoordinateMapping", "OsimFormatError", "OsimImport", "import_osim"]

_LENGTH = {"m": 1.0, "cm": 100.0, "mm": 1000.0}
_EPS = 1e-12


class _Src:
    """The file being imported and the line of each parsed element, so errors can name both
    (``str(src)`` is the path)."""

    def __init__(self, path: Path, lines: dict) -> None:
        self.path, self.lines = path, lines

    def __str__(self) -> str:
        return str(self.path)

    @property
    def name(self) -> str:
        return self.path.name

    def line(self, el: ET.Element | None) -> int | None:
        return None if el is None else self.lines.get(el)

    def error(self, el: ET.Element | None, message: str) -> OsimFormatError:
        return OsimFormatError(self.path, self.line(el), message)


def _parse_xml(path: Path, what: str) -> tuple[ET.Element, dict]:
    """Parse ``path`` with expat, recording each element's line; errors name file and line."""
    if not path.exists():
        raise DataNotFoundError(f"{what} {path} does not exist")
    if not path.is_file():
        raise FileFormatError(path, None, f"is {'a directory' if path.is_dir() else 'not a regular file'}, "
                              f"not an {what}")
    tb = ET.TreeBuilder()
    lines: dict = {}
    parser = expat.ParserCreate()

    def start(tag: str, attrs: dict) -> None:
        lines[tb.start(tag, attrs)] = parser.CurrentLineNumber

    parser.StartElementHandler = start
    parser.EndElementHandler = tb.end
    parser.CharacterDataHandler = tb.data
    parser.buffer_text = True
    try:
        with open(path, "rb") as fh:
            parser.ParseFile(fh)
        root = tb.close()
    except expat.ExpatError as exc:
        raise OsimFormatError(path, exc.lineno, f"not valid XML ({expat.ErrorString(exc.code)}, "
                              f"column {exc.offset + 1})") from None
    except AssertionError:  # TreeBuilder: no root element
        raise OsimFormatError(path, None, "not valid XML (no element)") from None
    return root, lines


def _version(text: str | None, src: _Src, el: ET.Element) -> int:
    """The document ``Version`` as OpenSim's integer (``"40000"``, ``"30000"``; ``"4.0"`` ->
    40000, ``"4.0.1"`` -> 40001, ``"3.3"`` -> 30300). Absent: 40000."""
    if text is None:
        return 40000
    t = text.strip()
    if re.fullmatch(r"\d{1,6}", t):
        return int(t)
    m = re.fullmatch(r"(\d{1,2})\.(\d{1,2})(?:\.(\d{1,2}))?", t)
    if m:
        return 10000 * int(m[1]) + 100 * int(m[2]) + int(m[3] or 0)
    raise src.error(el, f"<{el.tag} Version={text!r}>: the Version attribute must be an integer like "
                        f"40000 or a release like 4.0")


def _floats(s: str | None, where: str, src: _Src, el: ET.Element | None) -> np.ndarray:
    """The blank-separated finite numbers of ``s``; errors name the element and its line."""
    toks = (s or "").split()
    out = np.empty(len(toks))
    for i, t in enumerate(toks):
        try:
            v = float(t)
        except ValueError:
            raise src.error(el, f"{where}: {t[:40]!r} is not a number (in {s!r})"[:300]) from None
        if not math.isfinite(v):
            raise src.error(el, f"{where}: {t[:40]!r} is not a finite number (in {s!r})"[:300])
        out[i] = v
    return out


def _number(el: ET.Element | None, tag: str, default: float, where: str, src: _Src) -> float:
    """The single finite number in ``<tag>`` under ``el`` (``default`` if absent or empty)."""
    c = None if el is None else el.find(tag)
    if c is None or c.text is None or not c.text.strip():
        return default
    v = _floats(c.text, f"{where} <{tag}>", src, c)
    if v.size != 1:
        raise src.error(c, f"{where} <{tag}>: expected one number, got {c.text.strip()[:60]!r}")
    return float(v[0])


@dataclass(frozen=True)
class CoordinateMapping:
    """How an OpenSim coordinate ``q`` (radians or metres) maps to our state.

    ``state = scale * q + offset`` at ``state_index`` (``None`` when the coordinate has no state
    entry: it drives no linear axis, only coupled or frozen ones). ``scale`` includes the sign of the axis
    alignment and, for translations, the length unit. ``rotational`` tells whether ``q`` is an
    angle (so a .mot in degrees must be converted for it).
    """

    name: str
    joint: str
    state_index: int | None
    state_name: str | None
    scale: float
    offset: float
    rotational: bool
    locked: bool
    default: float
    #: the coordinate is the dependent of a CoordinateCouplerConstraint: its entry is computed
    #: from the independent coordinate's (not estimated; writing it has no effect)
    coupled: bool = False

    def to_state(self, q: np.ndarray, in_degrees: bool = False) -> np.ndarray:
        q = np.asarray(q, float)
        if in_degrees and self.rotational:
            q = np.deg2rad(q)
        return self.scale * q + self.offset

    def from_state(self, x: np.ndarray, in_degrees: bool = False) -> np.ndarray:
        q = (np.asarray(x, float) - self.offset) / self.scale
        return np.rad2deg(q) if (in_degrees and self.rotational) else q


@dataclass(frozen=True)
class OsimImport:
    """The result of :func:`import_osim`.

    ``model``: the kinematic tree; ``x0`` (nX,): the default pose (coordinate defaults) and the
    model's constants (joint locations, marker offsets) in ``length_unit``; ``coordinates``: one
    :class:`CoordinateMapping` per OpenSim coordinate, in file order; ``marker_names``: the
    position sensors in measurement order; ``body_segments``: OpenSim body -> segment whose frame
    is the body's frame; ``notes``: every approximation made.
    """

    model: KinematicModel
    x0: np.ndarray
    coordinates: tuple[CoordinateMapping, ...]
    marker_names: tuple[str, ...]
    body_segments: dict = field(repr=False)
    length_unit: str = "m"
    notes: tuple[str, ...] = ()
    source: str = ""

    def coordinate(self, name: str) -> CoordinateMapping:
        for c in self.coordinates:
            if c.name == name:
                return c
        raise KeyError(f"no coordinate {name!r} in {self.source}; coordinates: {[c.name for c in self.coordinates]}")

    @property
    def mapped_coordinates(self) -> tuple[CoordinateMapping, ...]:
        """Coordinates that have a time-varying state entry (free: not locked, not coupled)."""
        return tuple(c for c in self.coordinates if c.state_index is not None and not c.locked
                     and not c.coupled)

    def coordinates_to_state(self, names: Sequence[str], values, *, in_degrees: bool = False,
                             base=None) -> np.ndarray:
        """States (T, nX) from coordinate values (T, n) named ``names`` (e.g. a .mot file).

        Entries without a coordinate (constants, unnamed coordinates) come from ``base``
        (default ``x0``). Unknown names raise ``KeyError``.
        """
        values = np.atleast_2d(np.asarray(values, float))
        if values.shape[1] != len(names):
            raise DataShapeError(f"values have {values.shape[1]} columns but {len(names)} names are given")
        base = self.x0 if base is None else np.asarray(base, float)
        X = np.tile(base, (values.shape[0], 1))
        for j, n in enumerate(names):
            c = self.coordinate(n)
            if c.state_index is not None:
                X[:, c.state_index] = c.to_state(values[:, j], in_degrees)
        # coupled entries (knee translations, coupled coordinates) follow their independents
        return self.model.apply_couplings(X) if self.model.couplings else X

    def state_to_coordinates(self, X, *, in_degrees: bool = False) -> tuple[tuple[str, ...], np.ndarray]:
        """(names, values (T, n)) of the coordinates that have a state entry, from states X
        (coupled coordinates from their independents, whatever ``X`` holds in their entries:
        estimators leave those at ``x0``)."""
        X = np.atleast_2d(np.asarray(X, float))
        if self.model.couplings:
            X = self.model.apply_couplings(X)
        cs = [c for c in self.coordinates if c.state_index is not None]
        vals = np.column_stack([c.from_state(X[:, c.state_index], in_degrees) for c in cs]) if cs \
            else np.zeros((X.shape[0], 0))
        return tuple(c.name for c in cs), vals


# ------------------------------------------------------------------------------------ XML helpers
def _text(el: ET.Element | None, tag: str, default: str | None = None) -> str | None:
    if el is None:
        return default
    c = el.find(tag)
    return default if c is None or c.text is None else c.text.strip()


def _socket(el: ET.Element, name: str) -> str | None:
    """A socket's connectee: ``<socket_NAME>`` (OpenSim 4.0) or ``<socket_NAME_connectee_name>``
    (the 4.0 pre-release format, document Version 305xx)."""
    v = _text(el, f"socket_{name}")
    return v if v is not None else _text(el, f"socket_{name}_connectee_name")


def _vec(s: str | None, n: int, where: str, path: _Src, el: ET.Element | None = None) -> np.ndarray:
    """``n`` finite numbers from ``s`` (the text of ``el``, whose line the errors name)."""
    v = _floats(s, where, path, el)
    if v.size != n:
        raise path.error(el, f"{where}: expected {n} numbers, got {v.size} ({s!r})"[:300])
    return v


def _vec_of(el: ET.Element, tag: str, n: int, where: str, path: _Src, default: str | None = None) -> np.ndarray:
    """``n`` numbers from the text of ``<tag>`` under ``el``."""
    c = el.find(tag)
    return _vec(_text(el, tag, default), n, where, path, c if c is not None else el)


def _rot_xyz(o: np.ndarray) -> np.ndarray:
    """OpenSim ``orientation``: body-fixed x-y-z rotation sequence -> matrix Rx Ry Rz."""
    return Rotation.from_euler("XYZ", o).as_matrix()


def _axis_rot(theta: float, a: np.ndarray) -> np.ndarray:
    return Rotation.from_rotvec(theta * a).as_matrix()


# ------------------------------------------------------------------------------------ functions
@dataclass(frozen=True)
class _Func:
    """A transform-axis or coupler function of one coordinate: ``kind`` 'constant' (value
    ``b``), 'linear' (``k q + b``), 'table' (exactly the piecewise polynomial ``pp``: splines,
    polynomials, piecewise-linear functions) or 'approx' (``f``, not exactly OpenSim's: a
    GCVSpline interpolated; ``what`` says which)."""

    kind: str
    k: float = 0.0
    b: float = 0.0
    pp: PiecewisePolynomial | None = None
    f: Callable[[float], float] | None = None
    what: str = ""

    def __call__(self, q: float) -> float:
        if self.kind == "table":
            assert self.pp is not None
            return float(self.pp(q))
        if self.kind == "approx":
            assert self.f is not None
            return float(self.f(q))
        return self.k * q + self.b

    @property
    def exact(self) -> bool:
        return self.kind != "approx"

    def table(self) -> PiecewisePolynomial:
        """The function as a :class:`PiecewisePolynomial` (not for 'approx')."""
        if self.kind == "table":
            assert self.pp is not None
            return self.pp
        assert self.kind != "approx"
        return PiecewisePolynomial.polynomial([self.k, self.b])

    def scaled(self, s: float) -> _Func:
        if self.kind == "table":
            assert self.pp is not None
            return _Func("table", pp=PiecewisePolynomial(self.pp.lo, self.pp.ref, s * self.pp.coef), what=self.what)
        if self.kind == "approx":
            f = self.f
            assert f is not None
            return _Func("approx", f=lambda q: s * f(q), what=self.what)
        return _Func(self.kind, s * self.k, s * self.b, what=self.what)


def _with_tangent_ends(x: np.ndarray, y: np.ndarray, coef: np.ndarray, slope_end: float) -> PiecewisePolynomial:
    """The cubic pieces ``coef`` (n-1, 4) on the knots ``x`` (ascending powers of ``u - x_i``)
    with OpenSim's extrapolation: the tangent line at each end (``y_0 + b_0 (u - x_0)`` below
    the table, ``y_{n-1} + b_{n-1} (u - x_{n-1})`` above it)."""
    n = x.size
    lo = np.concatenate([[-np.inf], x[:-1], [x[-1]]])
    ref = np.concatenate([[x[0]], x[:-1], [x[-1]]])
    c = np.zeros((n + 1, 4))
    c[0, :2] = y[0], coef[0, 1]
    c[1:n] = coef
    c[n, :2] = y[-1], slope_end
    return PiecewisePolynomial(lo, ref, c)


def _simm_spline(x: np.ndarray, y: np.ndarray) -> PiecewisePolynomial:
    """OpenSim's ``SimmSpline``: the cubic spline of Forsythe, Malcolm & Moler (1977).

    End conditions: with four or more points the third derivative at each end equals that of
    the cubic through the four nearest points (third divided differences); with three, the
    third derivative is zero at both ends (the parabola through them); with two, the line.
    Beyond the table: the tangent line at the end (checked against OpenSim's ``calcValue`` and
    ``calcDerivative`` in ``tests/test_coupled.py``).
    """
    n = x.size
    if n == 1:
        return PiecewisePolynomial.polynomial([y[0]])
    b = np.zeros(n)
    c = np.zeros(n)
    d = np.zeros(n)
    if n == 2:
        b[:] = (y[1] - y[0]) / (x[1] - x[0])
    else:
        d[0] = x[1] - x[0]
        c[1] = (y[1] - y[0]) / d[0]
        for i in range(1, n - 1):
            d[i] = x[i + 1] - x[i]
            b[i] = 2.0 * (d[i - 1] + d[i])
            c[i + 1] = (y[i + 1] - y[i]) / d[i]
            c[i] = c[i + 1] - c[i]
        b[0] = -d[0]
        b[n - 1] = -d[n - 2]
        c[0] = c[n - 1] = 0.0
        if n > 3:
            c[0] = c[2] / (x[3] - x[1]) - c[1] / (x[2] - x[0])
            c[n - 1] = c[n - 2] / (x[n - 1] - x[n - 3]) - c[n - 3] / (x[n - 2] - x[n - 4])
            c[0] = c[0] * d[0] ** 2 / (x[3] - x[0])
            c[n - 1] = -c[n - 1] * d[n - 2] ** 2 / (x[n - 1] - x[n - 4])
        for i in range(1, n):
            t = d[i - 1] / b[i - 1]
            b[i] -= t * d[i - 1]
            c[i] -= t * c[i - 1]
        c[n - 1] /= b[n - 1]
        for i in range(n - 2, -1, -1):
            c[i] = (c[i] - d[i] * c[i + 1]) / b[i]
        b[n - 1] = (y[n - 1] - y[n - 2]) / d[n - 2] + d[n - 2] * (c[n - 2] + 2.0 * c[n - 1])
        for i in range(n - 1):
            b[i] = (y[i + 1] - y[i]) / d[i] - d[i] * (c[i + 1] + 2.0 * c[i])
            d[i] = (c[i + 1] - c[i]) / d[i]
            c[i] *= 3.0
        c[n - 1] *= 3.0
    coef = np.column_stack([y[:-1], b[:-1], c[:-1], d[:-1]])
    return _with_tangent_ends(x, y, coef, b[n - 1])


def _natural_spline(x: np.ndarray, y: np.ndarray) -> PiecewisePolynomial:
    """The natural cubic spline (zero second derivative at both ends; the line through two
    points; the end tangents beyond the table). Not OpenSim's ``NaturalCubicSpline``, which
    OpenSim 4 reads as a ``SimmSpline``; used only to approximate a ``GCVSpline``."""
    n = x.size
    if n == 1:
        return PiecewisePolynomial.polynomial([y[0]])
    if n == 2:
        s = (y[1] - y[0]) / (x[1] - x[0])
        return _with_tangent_ends(x, y, np.array([[y[0], s, 0.0, 0.0]]), s)
    cs = CubicSpline(x, y, bc_type="natural")
    coef = cs.c[::-1].T.copy()  # (n-1, 4) ascending powers
    return _with_tangent_ends(x, y, coef, float(cs(x[-1], 1)))


def _piecewise_linear(x: np.ndarray, y: np.ndarray) -> PiecewisePolynomial:
    """OpenSim's ``PiecewiseLinearFunction``: the polyline, its end segments extended."""
    if x.size == 1:
        return PiecewisePolynomial.polynomial([y[0]])
    s = np.diff(y) / np.diff(x)
    lo = np.concatenate([[-np.inf], x[1:-1]])
    return PiecewisePolynomial(lo, x[:-1], np.column_stack([y[:-1], s]))


def _parse_function(el: ET.Element, where: str, path: _Src) -> _Func:
    tag = el.tag
    if tag == "Constant":
        return _Func("constant", b=_number(el, "value", 0.0, f"{where} Constant", path), what=tag)
    if tag == "LinearFunction":
        c = _vec_of(el, "coefficients", 2, f"{where} LinearFunction coefficients", path)
        return _Func("linear", c[0], c[1], what=tag)
    if tag == "PolynomialFunction":
        c = _floats(_text(el, "coefficients") or "0", f"{where} PolynomialFunction coefficients", path, el)
        c = np.trim_zeros(c, "f") if np.any(c) else np.zeros(1)
        if c.size <= 1:
            return _Func("constant", b=float(c[-1]) if c.size else 0.0, what=tag)
        if c.size == 2:
            return _Func("linear", c[0], c[1], what=tag)
        return _Func("table", pp=PiecewisePolynomial.polynomial(c), what=tag)
    if tag in ("SimmSpline", "NaturalCubicSpline", "GCVSpline", "PiecewiseLinearFunction"):
        x = _floats(_text(el, "x") or "", f"{where} {tag} x", path, el)
        y = _floats(_text(el, "y") or "", f"{where} {tag} y", path, el)
        if x.size == 0 or x.size != y.size:
            raise path.error(el, f"{where} {tag}: x and y must be non-empty and of equal length "
                                 f"(got {x.size} and {y.size})")
        if x.size > 1 and np.any(np.diff(x) <= 0):
            raise path.error(el, f"{where} {tag}: x must increase, got {x.tolist()}"[:300])
        if tag == "PiecewiseLinearFunction":
            return _Func("table", pp=_piecewise_linear(x, y), what=tag)
        if tag in ("SimmSpline", "NaturalCubicSpline"):
            # OpenSim 4 reads a NaturalCubicSpline as a SimmSpline (its type registry renames
            # the old type: the loaded function's class is SimmSpline; tests/test_coupled.py)
            return _Func("table", pp=_simm_spline(x, y), what=tag)
        # GCVSpline is a smoothing spline (Woltring's GCVSPL): approximated by the natural
        # interpolating spline through its points, and reported as such.
        pp = _natural_spline(x, y)
        return _Func("approx", f=lambda q: float(pp(q)), what="GCVSpline (approximated by interpolation)")
    if tag == "MultiplierFunction":
        inner = el.find("function")
        inner_el = list(inner)[0] if inner is not None and len(inner) else None
        if inner_el is None:
            raise OsimFormatError(f"{path}: {where} MultiplierFunction has no inner <function>")
        return _parse_function(inner_el, where, path).scaled(_number(el, "scale", 1.0, f"{where} MultiplierFunction", path))
    raise OsimFormatError(f"{path}: {where}: transform function {tag!r} is not supported "
                          f"(supported: Constant, LinearFunction, PolynomialFunction, SimmSpline, "
                          f"NaturalCubicSpline, GCVSpline, PiecewiseLinearFunction, MultiplierFunction)")


def _axis_function(ta: ET.Element, where: str, path: _Src) -> _Func:
    children = [c for c in ta if c.tag not in ("coordinates", "axis") and isinstance(c.tag, str)]
    if not children:
        return _Func("constant", b=0.0)
    return _parse_function(children[0], where, path)


# ------------------------------------------------------------------------------------ chain ops
@dataclass
class _Op:
    """One step of a joint chain: 'const' (R, t), 'hinge'/'slide' (axis k, coordinate),
    or 'trans3' (three coordinates along x, y, z)."""

    kind: str
    R: np.ndarray | None = None
    t: np.ndarray | None = None
    axis: int = -1
    coords: tuple = ()  # per entry: (coordinate name, scale k, offset b) in OpenSim units
    locked: bool = False
    label: str = ""
    #: a coupled entry: (source coordinate, PiecewisePolynomial in its value, out_scale,
    #: out_offset, label): entry = out_scale f(q_source) + out_offset
    coupled: tuple | None = None


def _const(R=None, t=None, label="") -> _Op:
    return _Op("const", R=np.eye(3) if R is None else R, t=np.zeros(3) if t is None else t, label=label)


def _nearest_axis(a: np.ndarray) -> tuple[int, float, np.ndarray]:
    """(k, s, Q): coordinate axis k and sign s nearest to unit ``a``, and Q with Q (s e_k) = a."""
    k = int(np.argmax(np.abs(a)))
    s = 1.0 if a[k] >= 0 else -1.0
    e = np.zeros(3)
    e[k] = s
    c = np.cross(e, a)
    sn, cs = np.linalg.norm(c), float(np.dot(e, a))
    Q = np.eye(3) if sn < 1e-14 else _axis_rot(np.arctan2(sn, cs), c / sn)
    return k, s, Q


# ------------------------------------------------------------------------------------ importer
def import_osim(path: str | Path, *, length_unit: str = "m", markers: Sequence[str] | None = None,
                marker_set: str | Path | None = None, fix_at: dict | None = None,
                keep_identity_constants: bool = False, couplings: bool = True) -> OsimImport:
    """Import an OpenSim 4.x ``.osim`` model (see the module docstring for the mapping).

    ``length_unit``: unit of our positions (``'m'``, ``'cm'`` or ``'mm'``; OpenSim uses metres).
    ``markers``: the markers to include, in measurement order (default: all, in file order).
    ``marker_set``: a separate MarkerSet XML file (e.g. ``gait2354_Scale_MarkerSet.xml``); its
    markers replace the model's. ``fix_at``: coordinate -> value (rad or m) at which the axes
    that cannot be coupled are frozen (default: the coordinate's default value).
    ``keep_identity_constants``: keep zero translations and identity rotations as constant
    segments (so they can be calibrated); by default they are dropped.
    ``couplings`` (True): transform axes that are functions of a coordinate (splines,
    polynomials, second uses) and CoordinateCouplerConstraints become coupled entries
    (:meth:`~mocap_graph.model.KinematicModel.with_couplings`), exactly OpenSim's; False freezes
    them as before (for a writer that cannot represent couplings, e.g. bioMod).

    What is not represented exactly (frozen axes, ignored constraints, approximated
    functions) is in ``notes`` and in one :class:`~mocap_graph.errors.MocapGraphWarning`
    naming the joints, axes, constraints and coordinates.
    """
    path = Path(path)
    if length_unit not in _LENGTH:
        raise ModelError(f"length_unit must be one of {sorted(_LENGTH)}, got {length_unit!r}")
    L = _LENGTH[length_unit]
    fix_at = dict(fix_at or {})
    root, line_of = _parse_xml(path, "OpenSim model")
    src = _Src(path, line_of)
    model_el = root.find("Model")
    if model_el is None:
        raise OsimFormatError(path, None, f"no <Model> element under <{root.tag}>")
    version = _version(root.get("Version"), src, root)
    if model_el.find("JointSet") is None:
        raise OsimFormatError(f"{path}: no <JointSet> (document Version {version}); only the OpenSim 4.x "
                              f"format is supported: open and re-save the model with OpenSim 4 to convert it")
    notes: list[str] = []
    bodies = [str(b.get("name")) for b in model_el.iterfind("./BodySet/objects/Body")]
    ground = model_el.find("Ground")
    ground_name = ground.get("name", "ground") if ground is not None else "ground"
    joints = [j for j in (model_el.find("./JointSet/objects") or []) if isinstance(j.tag, str)]

    # -- frames: name -> (body, R_body_frame, t_body_frame)
    def resolve(ref: str, jframes: dict, where: str) -> tuple[str, np.ndarray, np.ndarray]:
        # Paths are absolute ("/bodyset/femur_r", "/ground") in 4.0 files, relative ("../thorax",
        # "../../ground") in the 4.0 pre-release format (Version 305xx); the last component names
        # the frame either way.
        ref = ref.strip()
        name = ref.rstrip("/").split("/")[-1]
        is_body_path = "/bodyset/" in ref
        if name == ground_name and not is_body_path and name not in jframes:
            return ground_name, np.eye(3), np.zeros(3)
        if is_body_path or (name in bodies and name not in jframes):
            if name not in bodies:
                raise OsimFormatError(f"{path}: {where}: frame {ref!r} names no body (bodies: {bodies})")
            return name, np.eye(3), np.zeros(3)
        if name in jframes:
            fr = jframes[name]
            par = _socket(fr, "parent")
            if par is None:
                raise OsimFormatError(f"{path}: {where}: offset frame {name!r} has no <socket_parent>")
            b, R0, t0 = resolve(par, {k: v for k, v in jframes.items() if k != name}, where)
            t = _vec_of(fr, "translation", 3, f"{where} frame {name} translation", src, "0 0 0")
            o = _vec_of(fr, "orientation", 3, f"{where} frame {name} orientation", src, "0 0 0")
            return b, R0 @ _rot_xyz(o), t0 + R0 @ t
        raise OsimFormatError(f"{path}: {where}: cannot resolve frame {ref!r} (not /ground, /bodyset/<body> "
                              f"or one of the joint's frames {sorted(jframes)})")

    # -- coordinates
    coord_info: dict[str, dict] = {}
    coord_order: list[str] = []
    for j in joints:
        for c in j.iterfind("./coordinates/Coordinate"):
            n = str(c.get("name"))
            if n in coord_info:
                raise src.error(c, f"coordinate {n!r} is defined twice (joints {coord_info[n]['joint']!r} "
                                   f"and {j.get('name')!r})")
            coord_info[n] = dict(joint=j.get("name"),
                                 default=_number(c, "default_value", 0.0, f"coordinate {n!r}", src),
                                 locked=((_text(c, "locked", "false") or "").lower() == "true"), rotational=None)
            coord_order.append(n)
    for n in fix_at:
        if n not in coord_info:
            raise KeyError(f"fix_at names coordinate {n!r}, which is not in {path.name}")

    # -- joint chains, built from the root down (an OpenSim JointSet may list joints in any order)
    child_of: dict[str, tuple] = {}
    for j in joints:
        jname = j.get("name")
        where = f"joint {jname!r} ({j.tag})"
        jframes = {f.get("name"): f for f in j.iterfind("./frames/PhysicalOffsetFrame")}
        pref = _socket(j, "parent_frame")
        cref = _socket(j, "child_frame")
        if pref is None or cref is None:
            raise OsimFormatError(f"{path}: {where}: needs <socket_parent_frame> and <socket_child_frame>")
        pb, Rp, tp = resolve(pref, jframes, where)
        cb, Rc, tc = resolve(cref, jframes, where)
        if cb in child_of:
            raise OsimFormatError(f"{path}: {where}: body {cb!r} is already the child of joint {child_of[cb][0]!r} "
                                  f"(closed loops are not supported)")
        child_of[cb] = (jname, j, where, pb, Rp, tp, Rc, tc)

    used_linear: set[str] = set()
    unrepresented: list[str] = []  # what is not exactly OpenSim's: one warning at the end

    def axes_of(j: ET.Element, jname: str, where: str) -> tuple[list, list]:
        """([(axis, func, coord, axis name)] rotations, same for translations) in the joint frame P."""
        coords = [c.get("name") for c in j.iterfind("./coordinates/Coordinate")]
        tag = j.tag
        lin = _Func("linear", 1.0, 0.0, what="LinearFunction")
        ex, ey, ez = np.eye(3)
        if tag == "CustomJoint":
            st = j.find("SpatialTransform")
            if st is None:
                raise OsimFormatError(f"{path}: {where}: CustomJoint without <SpatialTransform>")
            rots: list = []
            trans: list = []
            for ta in st.iterfind("TransformAxis"):
                nm = ta.get("name", "")
                a = _vec_of(ta, "axis", 3, f"{where} {nm} axis", src)
                na = np.linalg.norm(a)
                cnames = (_text(ta, "coordinates") or "").split()
                if len(cnames) > 1:
                    raise OsimFormatError(f"{path}: {where} {nm}: functions of {len(cnames)} coordinates "
                                          f"({cnames}) are not supported")
                f = _axis_function(ta, f"{where} {nm}", src)
                cn = cnames[0] if cnames else None
                if cn is not None and cn not in coord_info:
                    raise OsimFormatError(f"{path}: {where} {nm}: coordinate {cn!r} is not defined")
                if cn is None and f.kind != "constant":
                    f = _Func("constant", b=f(0.0), what=f.what)
                if na < _EPS:
                    if cn is not None or abs(f(0.0)) > _EPS:
                        raise OsimFormatError(f"{path}: {where} {nm}: zero axis with a non-zero function")
                    continue
                item = (a / na, f, cn, nm)
                (rots if nm.startswith("rotation") else trans).append(item)
            return rots, trans
        need = {"PinJoint": 1, "SliderJoint": 1, "UniversalJoint": 2, "GimbalJoint": 3}.get(str(tag), 0)
        if len(coords) < need:
            raise src.error(j, f"{where}: a {tag} needs {need} coordinate(s), it has {len(coords)}")
        if tag == "PinJoint":
            return [(ez, lin, coords[0], "rotation1")], []
        if tag == "SliderJoint":
            return [], [(ex, lin, coords[0], "translation1")]
        if tag == "WeldJoint":
            return [], []
        if tag == "UniversalJoint":
            return [(ex, lin, coords[0], "rotation1"), (ey, lin, coords[1], "rotation2")], []
        if tag == "GimbalJoint":
            return ([(ex, lin, coords[0], "rotation1"), (ey, lin, coords[1], "rotation2"),
                     (ez, lin, coords[2], "rotation3")], [])
        raise OsimFormatError(f"{path}: {where}: joint type {tag!r} is not supported (CustomJoint, PinJoint, "
                              f"SliderJoint, WeldJoint, UniversalJoint, GimbalJoint)")

    def first_linear(f: _Func, cn: str | None) -> bool:
        return cn is not None and f.kind == "linear" and f.k != 0

    # coordinates with a linear use get a state entry of their own (the first such use)
    has_entry: set[str] = set()
    for j in joints:
        for a, f, cn, nm in sum(axes_of(j, str(j.get("name")), f"joint {j.get('name')!r} ({j.tag})"), []):
            if first_linear(f, cn):
                has_entry.add(cn)

    # -- CoordinateCouplerConstraints: dependent coordinate -> (independent coordinate, function)
    couplers: dict[str, tuple[str, _Func, str]] = {}
    cons = model_el.find("./ConstraintSet/objects")
    for c in (cons if cons is not None else []):
        if not isinstance(c.tag, str):
            continue
        cname = f"{c.tag} {c.get('name')!r}"
        enforced = (_text(c, "isEnforced", "true") or "").lower() == "true" and \
            (_text(c, "isDisabled", "false") or "").lower() != "true"
        if not enforced:
            notes.append(f"{cname} is not enforced: ignored")
            continue
        if c.tag != "CoordinateCouplerConstraint" or not couplings:
            unrepresented.append(f"{cname} is ignored ({'couplings=False' if c.tag == 'CoordinateCouplerConstraint' else 'only CoordinateCouplerConstraint is represented'})")
            continue
        dep = _text(c, "dependent_coordinate_name") or ""
        ind = (_text(c, "independent_coordinate_names") or "").split()
        fel = c.find("coupled_coordinates_function")
        fel = list(fel)[0] if fel is not None and len(fel) else None
        why = None
        if dep not in coord_info or any(i not in coord_info for i in ind):
            raise src.error(c, f"{cname}: coordinates {[dep] + ind} must all be defined in the model")
        if len(ind) != 1:
            why = f"it has {len(ind)} independent coordinates {ind}"
        elif fel is None:
            raise src.error(c, f"{cname}: no <coupled_coordinates_function>")
        if why is None:
            assert fel is not None
            func = _parse_function(fel, cname, src).scaled(_number(c, "scale_factor", 1.0, cname, src))
            if not func.exact:
                why = f"its function is a {func.what}"
            elif ind[0] not in has_entry:
                why = f"its independent coordinate {ind[0]!r} drives no linear transform axis"
            elif dep in couplers:
                why = f"{dep!r} is already coupled by {couplers[dep][2]}"
            elif ind[0] == dep:
                why = f"{dep!r} is coupled to itself"
        if why is not None:
            unrepresented.append(f"{cname} ({dep} = f({', '.join(ind)})) is ignored: {why}; "
                                 f"{dep!r} is imported as a free coordinate")
            continue
        couplers[dep] = (ind[0], func, cname)
        notes.append(f"{cname}: {dep} = f({ind[0]}) ({func.what}), exact")

    def root_coordinate(cn: str) -> str:
        seen = {cn}
        while cn in couplers:
            cn = couplers[cn][0]
            if cn in seen:
                break
            seen.add(cn)
        return cn

    def couple(f: _Func, cn: str, out: float, jname: str, nm: str) -> tuple | None:
        """How an axis ``out * f(q_cn)`` that is not ``cn``'s own entry becomes a coupled entry:
        (source coordinate, function, out_scale, out_offset, label), or None (then frozen)."""
        label = f"{jname} {nm}"
        if not couplings or not f.exact:
            return None
        if cn in has_entry:  # a function of cn's own entry (itself coupled: a chain)
            return (cn, f.table(), out, 0.0, label)
        if cn in couplers and f.kind == "linear":  # out (k h(q_i) + b)
            return own_coupling(f, cn, out, jname, nm)
        return None

    def own_coupling(f: _Func, cn: str, out: float, jname: str, nm: str) -> tuple | None:
        """The coupling of ``out (k q_cn + b)`` when ``cn`` is the dependent coordinate of a
        CoordinateCouplerConstraint (``q_cn = h(q_i)``), else None."""
        if not couplings or cn not in couplers:
            return None
        ind, h, cname = couplers[cn]
        return (ind, h.table(), out * f.k, out * f.b, f"{jname} {nm} via {cname}")

    def freeze(f: _Func, cn: str | None, jname: str, nm: str) -> float:
        q = fix_at.get(cn, coord_info[cn]["default"]) if cn else 0.0
        v = f(q)
        if cn is not None:
            why = ("a non-linear function of a coordinate without a state entry" if f.exact
                   else f"a {f.what}") if couplings else "a non-linear function or a second use (couplings=False)"
            unrepresented.append(f"joint {jname!r} {nm} of coordinate {cn!r} ({why}): frozen at "
                                 f"{cn}={q:g} -> {v:g}")
            notes.append(f"{jname}: {nm} is {why} of {cn!r}; frozen at {cn}={q:g} -> {v:g}")
        return v

    def chain(jname: str, j: ET.Element, where: str, Rp, tp, Rc, tc) -> list[_Op]:
        rots, trans = axes_of(j, jname, where)
        ops: list[_Op] = [_const(t=tp * L, label="location"), _const(R=Rp, label="orientation")]
        # translations, all along axes of P
        lin_t = []  # first linear uses: the coordinates' own entries
        coupled_t = []  # functions of a coordinate that has an entry: coupled entries
        for i, (a, f, cn, nm) in enumerate(trans):
            if first_linear(f, cn) and cn not in used_linear:
                used_linear.add(cn)
                coord_info[cn]["rotational"] = False
                lin_t.append((a, f, cn, nm))
            elif cn is not None and f.kind != "constant" and couple(f, cn, 1.0, jname, nm) is not None:
                coupled_t.append((a, f, cn, nm))
            else:
                v = f(0.0) if cn is None else (f.b if f.kind == "constant" else freeze(f, cn, jname, nm))
                ops.append(_const(t=v * a * L, label=f"fixed_{cn or 'offset'}"))
        exact = [(int(np.argmax(np.abs(a))), a) for a, _, _, _ in lin_t]
        slides = [(a, f, cn, nm, False) for a, f, cn, nm in coupled_t]
        if (len(lin_t) == 3 and sorted(k for k, _ in exact) == [0, 1, 2]
                and all(abs(a[k]) == 1.0 for k, a in exact)
                and not any(own_coupling(f, cn, 1.0, jname, nm) for _, f, cn, nm in lin_t)):
            entries: list = [None, None, None]
            locked = all(coord_info[cn]["locked"] for _, _, cn, _ in lin_t)
            for (a, f, cn, _), (k, _) in zip(lin_t, exact):
                s = float(np.sign(a[k]))
                entries[k] = (cn, s * f.k * L, s * f.b * L)
            ops.append(_Op("trans3", coords=tuple(entries), locked=locked, label="translation"))
        else:
            slides = [(a, f, cn, nm, True) for a, f, cn, nm in lin_t] + slides
        for a, f, cn, nm, own in slides:
            k, s, Q = _nearest_axis(a)
            if own:
                coords: tuple = ((cn, s * f.k * L, s * f.b * L),)
                spec = own_coupling(f, cn, s * L, jname, nm)
            else:
                coords, spec = (), couple(f, cn, s * L, jname, nm)
            ops += [_const(R=Q, label="align"),
                    _Op("slide", axis=k, coords=coords, coupled=spec, label=cn if own else f"{jname}.{nm}",
                        locked=coord_info[root_coordinate(cn)]["locked"]),
                    _const(R=Q.T, label="align")]
        # rotations, body-fixed sequence
        for i, (a, f, cn, nm) in enumerate(rots):
            own = first_linear(f, cn) and cn not in used_linear
            k, s, Q = _nearest_axis(a)
            spec = None
            if own:
                used_linear.add(cn)
                coord_info[cn]["rotational"] = True
                spec = own_coupling(f, cn, s, jname, nm)
            elif cn is not None and f.kind != "constant":
                spec = couple(f, cn, s, jname, nm)
            if own or spec is not None:
                assert cn is not None
                ops += [_const(R=Q, label="align"),
                        _Op("hinge", axis=k, coords=((cn, s * f.k, s * f.b),) if own else (), coupled=spec,
                            locked=coord_info[root_coordinate(cn)]["locked"],
                            label=cn if own else f"{jname}.{nm}"),
                        _const(R=Q.T, label="align")]
            else:
                v = f(0.0) if cn is None else (f.b if f.kind == "constant" else freeze(f, cn, jname, nm))
                ops.append(_const(R=_axis_rot(v, a), label=f"fixed_{cn or 'rotation'}"))
        # child body frame = C ∘ (offset of C in the child body)⁻¹
        ops += [_const(R=Rc.T, label="child_orientation"), _const(t=-tc * L, label="child_location")]
        return ops

    # -- lower the ops to segments, merging runs of constants
    segments: list[Segment] = [Segment(ground_name, None)]
    seg_names: set[str] = {ground_name}
    x0_parts: list[float] = []
    coord_state: dict[str, tuple[int, str, float, float]] = {}
    body_seg: dict[str, str] = {ground_name: ground_name}
    pending_couplings: list[tuple[int, tuple]] = []  # (state index, spec of couple())

    def add(seg: Segment, values: Sequence[float]) -> str:
        if seg.name in seg_names:
            raise ModelError(f"{path}: duplicate segment name {seg.name!r} while importing")
        segments.append(seg)
        seg_names.add(seg.name)
        x0_parts.extend(values)
        return seg.name

    def lower(body: str, jname: str, parent_seg: str, ops: list[_Op]) -> str:
        cur = parent_seg
        R_acc, t_acc = np.eye(3), np.zeros(3)
        labels: list[str] = []
        n_dof_seen = 0
        n_fixed = 0

        def flush(final: bool) -> None:
            nonlocal cur, R_acc, t_acc, labels, n_fixed
            has_t = np.linalg.norm(t_acc) > _EPS or keep_identity_constants
            has_r = np.linalg.norm(R_acc - np.eye(3)) > 1e-12 or keep_identity_constants
            if n_dof_seen == 0:
                tname, rname = "location", "orientation"
            elif final:
                tname, rname = "child_location", "child_orientation"
            else:
                n_fixed += 1
                tag = "fixed" if any(lb.startswith("fixed") for lb in labels) else "align"
                tname, rname = f"{tag}{n_fixed}.translation", f"{tag}{n_fixed}.rotation"
            if has_t:
                cur = add(Segment(f"{body}.{jname}.{tname}", cur, "translation", category="constant"),
                          list(t_acc))
            if has_r:
                cur = add(Segment(f"{body}.{jname}.{rname}", cur, "rotation", category="constant"),
                          list(Rotation.from_matrix(R_acc).as_rotvec()))
            R_acc, t_acc, labels = np.eye(3), np.zeros(3), []

        for op in ops:
            if op.kind == "const":
                # (R_acc, t_acc) ∘ (op.R, op.t): translation in the current frame, then rotation
                assert op.t is not None and op.R is not None
                t_acc = t_acc + R_acc @ op.t
                R_acc = R_acc @ op.R
                labels.append(op.label)
                continue
            flush(final=False)
            cat = "constant" if op.locked else "time-varying"
            if op.kind == "trans3":
                name = f"{body}.{jname}.translation"
                vals = []
                for k, (cn, sk, sb) in enumerate(op.coords):
                    coord_state[cn] = (len(x0_parts) + k, f"{name}.offset.{'xyz'[k]}", sk, sb)
                    vals.append(sk * coord_info[cn]["default"] + sb)
                cur = add(Segment(name, cur, "translation", category=cat), vals)
            else:
                name = f"{body}.{op.label}"
                pname = "angle" if op.kind == "hinge" else f"length.{'xyz'[op.axis]}"
                value = 0.0  # coupled entries: set from their functions below
                if op.coords:
                    (cn, sk, sb), = op.coords
                    coord_state[cn] = (len(x0_parts), f"{name}.{pname}", sk, sb)
                    value = sk * coord_info[cn]["default"] + sb
                if op.coupled is not None:
                    pending_couplings.append((len(x0_parts), op.coupled))
                cur = add(Segment(name, cur, op.kind, axis="xyz"[op.axis], category=cat), [value])
            n_dof_seen += 1
        flush(final=True)
        return cur

    pending = dict(child_of)
    order: list[str] = []
    while pending:
        ready = [b for b, v in pending.items() if v[3] in body_seg]
        if not ready:
            raise OsimFormatError(f"{path}: bodies {sorted(pending)} are not connected to {ground_name!r} "
                                  f"through the JointSet")
        for b in ready:
            jname, j, where, pb, Rp, tp, Rc, tc = pending.pop(b)
            body_seg[b] = lower(b, jname, body_seg[pb], chain(jname, j, where, Rp, tp, Rc, tc))
            order.append(b)
    for b in bodies:
        if b not in body_seg:
            notes.append(f"body {b!r} has no joint and is left out")

    # -- markers
    mk_el = model_el.find("./MarkerSet/objects")
    msrc = src
    if marker_set is not None:
        ms_path = Path(marker_set)
        ms_root, ms_lines = _parse_xml(ms_path, "OpenSim marker set")
        msrc = _Src(ms_path, ms_lines)
        mk_el = ms_root.find(".//MarkerSet/objects")
        if mk_el is None and ms_root.tag == "MarkerSet":
            mk_el = ms_root.find("objects")
        if mk_el is None:
            raise OsimFormatError(ms_path, None, "no <MarkerSet><objects> element")
    all_markers: dict[str, tuple[str, np.ndarray, np.ndarray]] = {}
    marker_el: dict[str, ET.Element] = {}
    for m in (mk_el if mk_el is not None else []):
        if m.tag != "Marker":
            continue
        mname = str(m.get("name"))
        where = f"marker {mname!r}"
        if mname in marker_el:
            raise msrc.error(m, f"marker {mname!r} is defined twice (lines {msrc.line(marker_el[mname])} and "
                                f"{msrc.line(m)}); marker names must be unique")
        marker_el[mname] = m
        pref = _socket(m, "parent_frame") or _text(m, "body")
        if pref is None:
            raise msrc.error(m, f"{where}: no <socket_parent_frame>")
        try:
            b, R0, t0 = resolve(pref, {}, where)
        except OsimFormatError as exc:
            raise msrc.error(m, exc.detail if exc.path is not None else str(exc)) from None
        loc = _vec_of(m, "location", 3, f"{where} location", msrc)
        all_markers[mname] = (b, R0, t0 + R0 @ loc)
    if markers is None:
        markers = list(all_markers)
    missing = [m for m in markers if m not in all_markers]
    if missing:
        raise ModelError(f"{path}: markers {missing} are not in the model's marker set "
                         f"(it has {list(all_markers)})")
    for mname in markers:
        b, _, loc = all_markers[mname]
        if b not in body_seg:
            raise ModelError(f"{path}: marker {mname!r} is on body {b!r}, which is not in the tree")
        sname = mname if mname not in seg_names else f"marker.{mname}"
        add(Segment(sname, body_seg[b], "translation", category="constant", sensor="position"), list(loc * L))

    kin = KinematicModel.from_segments(segments)
    x0 = np.asarray(x0_parts, float)
    assert x0.size == kin.nX
    cps = []
    for idx, (src_cn, pp, out_scale, out_offset, label) in pending_couplings:
        j_idx, _, sk, sb = coord_state[src_cn]  # q = (x_j - sb) / sk
        cps.append(Coupling(idx, j_idx, pp, 1.0 / sk, -sb / sk, float(out_scale), float(out_offset),
                            label=f"{label}: {kin.state_names[idx]} = f({src_cn})"))
    if cps:
        kin = kin.with_couplings(cps)
        x0 = kin.apply_couplings(x0)
    if unrepresented:
        warnings.warn(f"{path.name}: not represented exactly ({len(unrepresented)}): "
                      + "; ".join(unrepresented), MocapGraphWarning, stacklevel=2)
    maps = []
    for cn in coord_order:
        info = coord_info[cn]
        if cn in coord_state:
            idx, sname, sk, sb = coord_state[cn]
            assert kin.state_names[idx] == sname, (kin.state_names[idx], sname)
            maps.append(CoordinateMapping(cn, info["joint"], idx, sname, float(sk), float(sb), bool(info["rotational"]),
                                          info["locked"], info["default"], coupled=bool(kin.coupled[idx])))
        else:
            notes.append(f"coordinate {cn!r} has no state entry (it drives only frozen axes)")
            maps.append(CoordinateMapping(cn, info["joint"], None, None, 1.0, 0.0,
                                          bool(info["rotational"]), info["locked"], info["default"]))
    return OsimImport(kin, x0, tuple(maps), tuple(markers), body_seg, length_unit, tuple(notes), str(path))
