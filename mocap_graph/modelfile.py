"""Model files: a kinematic model, its initial values, priors and known parameters in TOML.

A model file (format in docs/model-format.md, 'Model files') lists bodies, each attached to
its parent by a joint of a named kind, and the sensors attached to the bodies by name::

    units = "m"                       # lengths of the file: "m" or "mm"; angles are in rad
    root = "ground"

    [[body]]
    name = "upper_arm"
    joint = "ball"                    # 3 rotation parameters, time-varying by default
    [[body]]
    name = "forearm"
    parent = "upper_arm"
    joint = "hinge"
    axis = [0.0, 0.6, 0.8]            # an arbitrary axis (or "x", "y", "z")
    [[body]]
    name = "elbow_to_wrist"
    parent = "forearm"
    joint = "slide"
    axis = "x"
    category = "constant"
    initial = 0.27                    # per-parameter initial value, prior std, known
    prior_std = 0.02

    [[marker]]
    name = "wrist"
    body = "elbow_to_wrist"
    initial = [0.0, 0.01, 0.0]        # the marker's offset in the body frame
    known = true

    [[coupling]]                      # a scalar entry as a function of another (state names)
    dependent = "elbow_to_wrist.length.x"
    independent = "forearm.hinge.angle"
    linear = [0.01, 0.27]             # or polynomial, piecewise_linear, spline, pieces

:func:`load_model_file` reads it into a :class:`ModelFile` (the :class:`KinematicModel` with
its known entries set, ``x0``, ``prior_std``, ``units``); :func:`write_model_file` writes any
model back (one ``[[body]]`` per segment, so model -> file -> model keeps the segment matrix and
the names); :class:`ModelBuilder` is the same description in Python, and the loader is built on
it (a file and the equivalent builder calls give the same model).

Joint kinds and the segments they become (``B`` is the body's name; the body's own frame is
always the segment called ``B``, which carries its attachments):

==============  ==================================================================  ==========
kind            segments                                                            parameters
==============  ==================================================================  ==========
``hinge``       ``B`` hinge about x, y or z; an arbitrary axis ``a``:                1
                ``B.align`` (constant rotation ``Q`` taking the nearest coordinate
                axis ``e_k`` onto ``a``, known), ``B.hinge`` (hinge about ``e_k``),
                ``B`` (constant rotation ``Qᵀ``, known): ``R(θ, a) = Q R(θ, e_k) Qᵀ``
``slide``       as ``hinge`` with a slide (``B.slide`` for an arbitrary axis)       1
``universal``   ``B.<axis1>`` hinge about ``axes[0]``, ``B`` hinge about ``axes[1]``  2
``ball``        ``B`` rotation (rotation vector; ``rotation`` is the same kind)      3
``translation`` ``B`` translation (3D offset in the parent frame)                    3
``free``        ``B.translation`` translation, ``B`` rotation                       6
``offset``      ``B`` constant translation                                           3
``weld``        ``B.offset`` constant translation, ``B`` constant rotation           6
==============  ==================================================================  ==========

Markers (``[[marker]]``) are constant translations from their body with a position sensor,
orientation sensors (``[[orientation_sensor]]``) constant rotations from their body with a
quaternion sensor, goniometers (``[[goniometer]]``) measure a hinge body's angle. Segments are
ordered: bodies (parents first, otherwise in file order), then markers, then orientation
sensors, in file order; the measurement layout follows (docs/method.md, 'Layouts').
"""

from __future__ import annotations

import difflib
import json
import math
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .errors import FileFormatError, ModelError
from .model import (JOINT_SIZE, Category, Coupling, JointType, KinematicModel, PiecewisePolynomial, Segment,
                    SensorType)
from .priors import Priors, physical_priors

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10 uses the backport (a dependency there)
    import tomli as tomllib

__all__ = ["COUPLING_FUNCTIONS", "FORMAT_VERSION", "JOINT_KINDS", "UNITS", "ModelBuilder", "ModelFile", "load_model_file",
           "write_model_file"]

#: The version a file may state with ``format_version`` (the loader rejects any other).
FORMAT_VERSION = 1
#: Length units a model file may state.
UNITS = ("m", "mm")
#: Joint kinds and their number of parameters (arbitrary-axis dummies not counted).
JOINT_KINDS = {"hinge": 1, "slide": 1, "universal": 2, "ball": 3, "rotation": 3, "translation": 3,
               "free": 6, "offset": 3, "weld": 6}
_CONSTANT_KINDS = ("offset", "weld")
_SENSORS = {"position": SensorType.POSITION, "quaternion": SensorType.QUATERNION,
            "goniometer": SensorType.GONIOMETER}
_CATEGORIES = {"time-varying": Category.TIME_VARYING, "constant": Category.CONSTANT}
_TOP_KEYS = ("format_version", "units", "root", "up_axis", "name", "description", "body", "marker",
             "orientation_sensor", "goniometer", "coupling")
_PARAM_KEYS = ("initial", "prior_std", "known")
_SECTION_KEYS = {
    "body": ("name", "parent", "joint", "axis", "axes", "category", "sensor") + _PARAM_KEYS,
    "marker": ("name", "body") + _PARAM_KEYS,
    "orientation_sensor": ("name", "body") + _PARAM_KEYS,
    "goniometer": ("body",),
    "coupling": ("dependent", "independent", "linear", "polynomial", "piecewise_linear", "spline",
                 "pieces", "in_scale", "in_offset", "out_scale", "out_offset", "label"),
}
#: The function keys of a ``[[coupling]]`` (exactly one per coupling).
COUPLING_FUNCTIONS = ("linear", "polynomial", "piecewise_linear", "spline", "pieces")


# --------------------------------------------------------------------------- the result
@dataclass(frozen=True, eq=False)
class ModelFile:
    """A model read from a file (or built with :class:`ModelBuilder`).

    ``model``: the :class:`KinematicModel`, known entries set; ``x0`` (nX,): initial values in
    the file's ``units`` and radians (0 where the file gives none; the known entries' values,
    including the arbitrary-axis rotations, are here); ``prior_std`` (nX,): prior standard
    deviations, NaN where unspecified; ``units``: ``"m"`` or ``"mm"``; ``source``: the file's
    path (``"<builder>"`` for a builder); ``up_axis``: the file's ``up_axis`` or None.
    """

    model: KinematicModel
    x0: np.ndarray
    prior_std: np.ndarray
    units: str
    source: str
    up_axis: str | None = None

    def priors(self, dt: float, **physical: float) -> Priors:
        """:func:`~mocap_graph.priors.physical_priors` at ``x0`` in the file's units, with the
        file's ``prior_std`` replacing the prior standard deviation of ``S0`` where given
        (``S0_ii = prior_std_i²``; the entry's correlations with others are zeroed). Known
        entries end up with zero variance in every estimator whatever ``S0`` says."""
        pr = physical_priors(self.model, dt, units=self.units, x0=self.x0, **physical)
        S0 = pr.S0.copy()
        given = np.flatnonzero(np.isfinite(self.prior_std))
        S0[given, :] = 0.0
        S0[:, given] = 0.0
        S0[given, given] = self.prior_std[given] ** 2
        return Priors(pr.x0, S0, pr.R, pr.V)


class _EntryError(Exception):
    """An error in one entry (``section``, 0-based ``index``) and optionally one of its keys;
    the loader turns it into a FileFormatError at the right line, the builder into a
    ModelError."""

    def __init__(self, section: str | None, index: int | None, key: str | None, message: str):
        super().__init__(message)
        self.section, self.index, self.key, self.message = section, index, key, message


def _entry_label(section: str | None, index: int | None, data: dict | None) -> str:
    if section is None:
        return "model"
    d = data or {}
    name = d.get("name", d.get("body", d.get("dependent")))
    label = f"[[{section}]] #{(index or 0) + 1}"
    return f"{label} {name!r}" if isinstance(name, str) else label


# --------------------------------------------------------------------------- the builder
@dataclass
class _Entry:
    section: str
    index: int
    data: dict[str, Any]


@dataclass
class _Piece:
    """One segment to create, with its parameters' values."""

    name: str
    parent: str
    joint: JointType
    axis: str | None
    category: Category
    sensor: SensorType
    entry: _Entry
    x0: list[float]
    std: list[float]
    known: list[bool]


class ModelBuilder:
    """The model-file description in Python; :meth:`build` gives the same :class:`ModelFile`
    as a file with the same entries (the loader uses this class).

    ::

        mf = (ModelBuilder(units="m")
              .body("pelvis", "free")
              .hinge("thigh", "pelvis", axis="z")
              .slide("knee", "thigh", axis="y", category="constant", initial=-0.4)
              .hinge("shank", "knee", axis=[0.0, 0.1, 1.0])
              .marker("knee_lat", "thigh", initial=[0.0, -0.4, 0.05], prior_std=0.01)
              .orientation_sensor("shank_imu", "shank")
              .goniometer("shank")
              .build())

    Every method takes the keys of the file's entries as keyword arguments (``initial``,
    ``prior_std``, ``known``: a number or bool for every parameter of the entry, or a list with
    one per parameter, in state order). Errors are raised by :meth:`build`
    (:class:`~mocap_graph.errors.ModelError`, naming the entry).
    """

    def __init__(self, *, units: str = "m", root: str = "ground", up_axis: str | None = None) -> None:
        self._top: dict[str, Any] = {"units": units, "root": root}
        if up_axis is not None:
            self._top["up_axis"] = up_axis
        self._entries: list[_Entry] = []
        self._counts: dict[str, int] = {}

    def _add(self, section: str, data: dict[str, Any]) -> ModelBuilder:
        i = self._counts.get(section, 0)
        self._counts[section] = i + 1
        self._entries.append(_Entry(section, i, {k: v for k, v in data.items() if v is not None}))
        return self

    # bodies
    def body(self, name: str, joint: str, parent: str | None = None, *, axis=None, axes=None,
             category: str | None = None, sensor: str | None = None, initial=None, prior_std=None,
             known=None) -> ModelBuilder:
        """A body attached to ``parent`` (default: the root) by a joint of kind ``joint``."""
        return self._add("body", dict(name=name, parent=parent, joint=joint, axis=axis, axes=axes,
                                      category=category, sensor=sensor, initial=initial,
                                      prior_std=prior_std, known=known))

    def hinge(self, name: str, parent: str | None = None, *, axis="z", **kw) -> ModelBuilder:
        return self.body(name, "hinge", parent, axis=axis, **kw)

    def slide(self, name: str, parent: str | None = None, *, axis="x", **kw) -> ModelBuilder:
        return self.body(name, "slide", parent, axis=axis, **kw)

    def universal(self, name: str, parent: str | None = None, *, axes=("z", "x"), **kw) -> ModelBuilder:
        return self.body(name, "universal", parent, axes=list(axes), **kw)

    def ball(self, name: str, parent: str | None = None, **kw) -> ModelBuilder:
        return self.body(name, "ball", parent, **kw)

    def free(self, name: str, parent: str | None = None, **kw) -> ModelBuilder:
        return self.body(name, "free", parent, **kw)

    def weld(self, name: str, parent: str | None = None, **kw) -> ModelBuilder:
        return self.body(name, "weld", parent, **kw)

    def offset(self, name: str, parent: str | None = None, **kw) -> ModelBuilder:
        return self.body(name, "offset", parent, **kw)

    # attachments
    def marker(self, name: str, body: str, *, initial=None, prior_std=None, known=None) -> ModelBuilder:
        """A marker on ``body``: a constant offset (``initial``, body frame) with a position sensor."""
        return self._add("marker", dict(name=name, body=body, initial=initial, prior_std=prior_std,
                                        known=known))

    def orientation_sensor(self, name: str, body: str, *, initial=None, prior_std=None,
                           known=None) -> ModelBuilder:
        """An orientation sensor on ``body``: a constant rotation (rotation vector ``initial``)
        with a quaternion sensor."""
        return self._add("orientation_sensor", dict(name=name, body=body, initial=initial,
                                                    prior_std=prior_std, known=known))

    def goniometer(self, body: str) -> ModelBuilder:
        """A goniometer measuring the angle of the hinge body ``body``."""
        return self._add("goniometer", dict(body=body))

    def couple(self, dependent: str, independent: str, *, linear=None, polynomial=None,
               piecewise_linear=None, spline=None, pieces=None, in_scale=None, in_offset=None,
               out_scale=None, out_offset=None, label=None) -> ModelBuilder:
        """State entry ``dependent`` (a state name, e.g. ``"knee.length.y"``) as a function of
        entry ``independent``: ``x_d = out_scale · f(in_scale · x_i + in_offset) + out_offset``
        with ``f`` given by exactly one of ``linear=[slope, intercept]``,
        ``polynomial=[c0, c1, ...]`` (ascending powers), ``piecewise_linear={"x": [...], "y": [...]}``,
        ``spline={"x": [...], "y": [...]}`` (OpenSim's SimmSpline) or ``pieces`` (a
        :class:`~mocap_graph.model.PiecewisePolynomial` or ``{"lo", "ref", "coef"}``);
        docs/model-format.md, 'Coupled entries in model files'."""
        if isinstance(pieces, PiecewisePolynomial):
            pieces = _pieces_dict(pieces)
        return self._add("coupling", dict(dependent=dependent, independent=independent, linear=linear,
                                          polynomial=polynomial, piecewise_linear=piecewise_linear,
                                          spline=spline, pieces=pieces, in_scale=in_scale,
                                          in_offset=in_offset, out_scale=out_scale,
                                          out_offset=out_offset, label=label))

    def build(self) -> ModelFile:
        try:
            return _compile(self._top, self._entries, "<builder>")
        except _EntryError as exc:
            data = next((e.data for e in self._entries if (e.section, e.index) == (exc.section, exc.index)), None)
            where = _entry_label(exc.section, exc.index, data)
            key = f", {exc.key!r}" if exc.key else ""
            raise ModelError(f"{where}{key}: {exc.message}") from None


# --------------------------------------------------------------------------- compilation
def _check_keys(e: _Entry) -> None:
    allowed = _SECTION_KEYS[e.section]
    for k in e.data:
        if k not in allowed:
            close = difflib.get_close_matches(k, allowed, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise _EntryError(e.section, e.index, k, f"unknown key {k!r}{hint}; allowed: {', '.join(allowed)}")


def _string(e: _Entry, key: str, required: bool = True) -> str | None:
    v = e.data.get(key)
    if v is None:
        if required:
            raise _EntryError(e.section, e.index, None, f"{key!r} is missing")
        return None
    if not isinstance(v, str) or not v.strip():
        raise _EntryError(e.section, e.index, key, f"{key!r} must be a non-empty string, got {v!r}")
    return v


def _param_list(e: _Entry, key: str, n: int, kind: str) -> list:
    """``initial`` / ``prior_std`` (numbers) or ``known`` (bools) of an entry with n parameters."""
    v = e.data.get(key)
    default: Any = {"initial": 0.0, "prior_std": math.nan, "known": False}[key]
    if v is None:
        return [default] * n
    want_bool = key == "known"

    def ok(x) -> bool:
        if want_bool:
            return isinstance(x, bool)
        return isinstance(x, (int, float)) and not isinstance(x, bool)

    what = "true/false" if want_bool else "a number"
    if isinstance(v, (list, tuple, np.ndarray)):
        vals = list(v.tolist() if isinstance(v, np.ndarray) else v)
        if len(vals) != n:
            raise _EntryError(e.section, e.index, key, f"{key!r} needs {n} value(s) for a {kind} "
                              f"(one per parameter, in state order), got {len(vals)}")
        for x in vals:
            if not ok(x):
                raise _EntryError(e.section, e.index, key, f"{key!r}: every value must be {what}, got {x!r}")
    elif ok(v) and (want_bool or key == "prior_std" or n == 1):
        vals = [v] * n
    else:
        need = (f"a list of {n} numbers" if n > 1 and not want_bool else what)
        raise _EntryError(e.section, e.index, key, f"{key!r} must be {need} for a {kind}, got {v!r}")
    if want_bool:
        return [bool(x) for x in vals]
    out = [float(x) for x in vals]
    if key == "initial" and not all(math.isfinite(x) for x in out):
        raise _EntryError(e.section, e.index, key, f"'initial' must be finite, got {v!r}")
    if key == "prior_std" and any(not (math.isnan(x) or (math.isfinite(x) and x >= 0)) for x in out):
        raise _EntryError(e.section, e.index, key, f"'prior_std' must be >= 0 (nan: unspecified), got {v!r}")
    return out


def _axis(e: _Entry, key: str, value) -> tuple[str | None, np.ndarray | None]:
    """A named axis ('x', 'y', 'z') or an arbitrary unit vector; a vector along a coordinate
    axis becomes that axis' name."""
    if isinstance(value, str):
        if value.lower() in ("x", "y", "z"):
            return value.lower(), None
        raise _EntryError(e.section, e.index, key, f"{key!r} must be 'x', 'y', 'z' or [ax, ay, az], got {value!r}")
    if (isinstance(value, (list, tuple, np.ndarray)) and len(value) == 3
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in list(value))):
        a = np.asarray(value, float)
        nrm = float(np.linalg.norm(a))
        if not (np.all(np.isfinite(a)) and nrm > 1e-12):
            raise _EntryError(e.section, e.index, key, f"{key!r}: the axis must be a finite nonzero vector, got {list(value)}")
        a = a / nrm
        k = int(np.argmax(np.abs(a)))
        if abs(a[k] - 1.0) < 1e-15 and np.all(np.delete(a, k) == 0.0):
            return "xyz"[k], None
        return None, a
    raise _EntryError(e.section, e.index, key, f"{key!r} must be 'x', 'y', 'z' or [ax, ay, az], got {value!r}")


def _align(a: np.ndarray) -> tuple[int, np.ndarray]:
    """(k, rotation vector of Q): ``Q`` is the smallest rotation taking ``e_k`` (the coordinate
    axis nearest to ``a``) onto the unit vector ``a``."""
    k = int(np.argmax(np.abs(a)))
    e = np.zeros(3)
    e[k] = 1.0
    c = float(np.clip(e @ a, -1.0, 1.0))
    w = np.cross(e, a)
    s = float(np.linalg.norm(w))
    if s < 1e-12:  # a = -e_k: half a turn about the next coordinate axis
        w = np.zeros(3)
        w[(k + 1) % 3] = 1.0
        return k, np.pi * w
    return k, w / s * math.atan2(s, c)


def _compile(top: dict[str, Any], entries: list[_Entry], source: str) -> ModelFile:
    units = top.get("units")
    if units is None:
        raise _EntryError(None, None, None, f"'units' is missing: state the file's length unit, one of {', '.join(map(repr, UNITS))}")
    if units not in UNITS:
        raise _EntryError(None, None, "units", f"units must be one of {', '.join(map(repr, UNITS))}, got {units!r}")
    root = top.get("root", "ground")
    if not isinstance(root, str) or not root.strip():
        raise _EntryError(None, None, "root", f"'root' must be a non-empty string, got {root!r}")
    up = top.get("up_axis")
    if up is not None and up not in ("x", "y", "z"):
        raise _EntryError(None, None, "up_axis", f"up_axis must be 'x', 'y' or 'z', got {up!r}")
    for e in entries:
        _check_keys(e)
    bodies = [e for e in entries if e.section == "body"]
    # names: unique among the root, bodies, markers and orientation sensors
    owner: dict[str, _Entry | None] = {root: None}
    for e in entries:
        if e.section in ("goniometer", "coupling"):
            continue
        nm = _string(e, "name")
        assert nm is not None
        if nm in owner:
            first = owner[nm]
            was = "the root" if first is None else _entry_label(first.section, first.index, first.data)
            raise _EntryError(e.section, e.index, "name", f"duplicate name {nm!r}: already used by {was}")
        owner[nm] = e
    by_name = {e.data["name"]: e for e in bodies}

    def parent_of(e: _Entry) -> str:
        p = _string(e, "parent", required=False)
        p = root if p is None else p
        if p not in by_name and p != root:
            if p in owner:
                raise _EntryError(e.section, e.index, "parent", f"parent {p!r} is a {owner[p].section.replace('_', ' ')}, "  # type: ignore[union-attr]
                                  "not a body")
            close = difflib.get_close_matches(p, list(by_name) + [root], n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise _EntryError(e.section, e.index, "parent", f"unknown body {p!r}{hint}; bodies are "
                              f"{', '.join(map(repr, [root] + list(by_name)))}")
        return p

    parents = {e.data["name"]: parent_of(e) for e in bodies}
    _check_cycles(bodies, parents, root, by_name)
    # bodies keep their file order where the tree allows (a child listed before its parent
    # follows the parent)
    order = _stable_topological(bodies, parents, root)

    pieces: list[_Piece] = []
    final_seg: dict[str, str] = {root: root}
    hinge_seg: dict[str, str] = {}
    kind_of: dict[str, str] = {}
    for e in order:
        pieces += _expand_body(e, parents[e.data["name"]], final_seg, hinge_seg, kind_of)
    for section, jt, what in (("marker", JointType.TRANSLATION, "marker"),
                              ("orientation_sensor", JointType.ROTATION, "orientation sensor")):
        for e in (x for x in entries if x.section == section):
            b = _string(e, "body")
            assert b is not None
            host = _attachment_host(e, b, root, by_name, owner)
            n = 3
            x0 = _param_list(e, "initial", n, what)
            std = _param_list(e, "prior_std", n, what)
            kn = _param_list(e, "known", n, what)
            sensor = SensorType.POSITION if section == "marker" else SensorType.QUATERNION
            pieces.append(_Piece(e.data["name"], final_seg[host], jt, None, Category.CONSTANT, sensor, e,
                                 x0, std, kn))
    by_piece = {p.name: p for p in pieces}
    for e in (x for x in entries if x.section == "goniometer"):
        b = _string(e, "body")
        assert b is not None
        host = _attachment_host(e, b, root, by_name, owner)
        if host not in hinge_seg:
            raise _EntryError(e.section, e.index, "body", f"a goniometer measures a hinge's angle; body {b!r} "
                              f"has a {kind_of[host]} joint")
        p = by_piece[hinge_seg[host]]
        if p.sensor != SensorType.NONE:
            raise _EntryError(e.section, e.index, "body", f"the hinge of body {b!r} already carries a "
                              f"{p.sensor.name.lower()} sensor (one sensor per segment)")
        p.sensor = SensorType.GONIOMETER
    # generated names must not collide with given ones
    seen: dict[str, _Piece] = {}
    for p in pieces:
        if p.name in seen or p.name == root:
            other = seen.get(p.name)
            by = "the root" if other is None else f"a segment of {_entry_label(other.entry.section, other.entry.index, other.entry.data)}"
            raise _EntryError(p.entry.section, p.entry.index, "name",
                              f"segment name {p.name!r} (generated for this entry) is already {by}; rename one")
        seen[p.name] = p
    segs = [Segment(root, None)] + [Segment(p.name, p.parent, p.joint, p.axis, p.category, p.sensor)
                                    for p in pieces]
    try:
        model = KinematicModel.from_segments(segs)
    except ModelError as exc:  # should not happen: every rule is checked above
        raise _EntryError(None, None, None, str(exc)) from None
    x_init = np.array([v for p in pieces for v in p.x0], float)
    x_std = np.array([v for p in pieces for v in p.std], float)
    known = np.array([v for p in pieces for v in p.known], bool)
    assert x_init.size == model.nX
    model = model.with_known(np.flatnonzero(known).tolist())
    model = _couple(model, [e for e in entries if e.section == "coupling"])
    for a in (x_init, x_std):
        a.setflags(write=False)
    return ModelFile(model, x_init, x_std, str(units), source, up)


def _numbers(e: _Entry, key: str, value, what: str, min_len: int = 1) -> np.ndarray:
    """A finite (n,) float array from a list of numbers (n >= min_len)."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if not (isinstance(value, (list, tuple)) and len(value) >= min_len
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
        raise _EntryError(e.section, e.index, key, f"{what} must be a list of at least {min_len} number(s), "
                          f"got {value!r}"[:300])
    a = np.array(value, float)
    if not np.all(np.isfinite(a)):
        raise _EntryError(e.section, e.index, key, f"{what} must be finite, got {list(value)}"[:300])
    return a


def _xy(e: _Entry, key: str) -> tuple[np.ndarray, np.ndarray]:
    v = e.data[key]
    if not (isinstance(v, dict) and set(v) == {"x", "y"}):
        raise _EntryError(e.section, e.index, key, f"{key!r} must be a table {{x = [...], y = [...]}}, got {v!r}"[:300])
    x = _numbers(e, key, v["x"], f"{key}.x")
    y = _numbers(e, key, v["y"], f"{key}.y")
    if x.size != y.size:
        raise _EntryError(e.section, e.index, key, f"{key}: x and y must have the same length, got "
                          f"{x.size} and {y.size}")
    if np.any(np.diff(x) <= 0):
        raise _EntryError(e.section, e.index, key, f"{key}: x must increase strictly, got {x.tolist()}"[:300])
    return x, y


def _pieces_dict(f: PiecewisePolynomial) -> dict[str, Any]:
    return {"lo": f.lo.tolist(), "ref": f.ref.tolist(), "coef": f.coef.tolist()}


def _coupling_function(e: _Entry) -> PiecewisePolynomial:
    """The :class:`PiecewisePolynomial` of a ``[[coupling]]`` (exactly one function key); the
    tables use the OpenSim importer's constructors (SimmSpline, PiecewiseLinearFunction)."""
    from .io.opensim import _piecewise_linear, _simm_spline

    given = [k for k in COUPLING_FUNCTIONS if k in e.data]
    if len(given) != 1:
        what = "none is given" if not given else f"got {len(given)}: {', '.join(given)}"
        raise _EntryError(e.section, e.index, given[1] if len(given) > 1 else None,
                          f"a coupling needs exactly one function ({', '.join(COUPLING_FUNCTIONS)}); {what}")
    key = given[0]
    v = e.data[key]
    try:
        if key == "linear":
            c = _numbers(e, key, v, "linear = [slope, intercept]", 2)
            if c.size != 2:
                raise _EntryError(e.section, e.index, key, f"linear = [slope, intercept] needs 2 numbers, got {c.size}")
            return PiecewisePolynomial(np.array([-np.inf]), np.zeros(1), c[::-1])
        if key == "polynomial":
            c = _numbers(e, key, v, "polynomial = [c0, c1, ...]")
            return PiecewisePolynomial(np.array([-np.inf]), np.zeros(1), c)
        if key in ("piecewise_linear", "spline"):
            x, y = _xy(e, key)
            return _piecewise_linear(x, y) if key == "piecewise_linear" else _simm_spline(x, y)
        if not (isinstance(v, dict) and set(v) == {"lo", "ref", "coef"}):
            raise _EntryError(e.section, e.index, key, f"'pieces' must be a table {{lo = [...], ref = [...], "
                              f"coef = [[...], ...]}}, got {v!r}"[:300])
        return PiecewisePolynomial(v["lo"], v["ref"], v["coef"])
    except (ModelError, ValueError, TypeError) as exc:
        raise _EntryError(e.section, e.index, key, f"{key}: {exc}") from None


def _couple(model: KinematicModel, entries: list[_Entry]) -> KinematicModel:
    """``model.with_couplings`` of the ``[[coupling]]`` entries; its errors are wrapped so they
    name the entry (and its line)."""
    if not entries:
        return model
    names = model.state_names
    seg_of = np.repeat(np.arange(model.n_segments), model.x_size)
    scalar = (JointType.SLIDE, JointType.HINGE, JointType.TRANSLATION)
    cs: list[Coupling] = []
    for e in entries:
        ends = []
        for key in ("dependent", "independent"):
            nm = _string(e, key)
            assert nm is not None
            if nm not in names:
                close = difflib.get_close_matches(nm, list(names), n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise _EntryError(e.section, e.index, key, f"{key} {nm!r} is not a state entry of the model{hint}; "
                                  f"entries are named like {', '.join(map(repr, names[:3]))}")
            s = int(seg_of[names.index(nm)])
            if model.joint[s] not in scalar:
                raise _EntryError(e.section, e.index, key, f"{key} {nm!r} is a parameter of a "
                                  f"{JointType(int(model.joint[s])).name.lower()} segment; only scalar joint "
                                  "parameters (slide, hinge, translation components) can be coupled")
            ends.append(nm)
        f = _coupling_function(e)
        affine = {}
        for key, default in (("in_scale", 1.0), ("in_offset", 0.0), ("out_scale", 1.0), ("out_offset", 0.0)):
            v = e.data.get(key, default)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise _EntryError(e.section, e.index, key, f"{key!r} must be a finite number, got {v!r}")
            affine[key] = float(v)
        label = e.data.get("label", "")
        if not isinstance(label, str):
            raise _EntryError(e.section, e.index, "label", f"'label' must be a string, got {label!r}")
        cs.append(Coupling(ends[0], ends[1], f, label=label, **affine))
    try:
        return model.with_couplings(cs)
    except ModelError as exc:
        msg = str(exc)
        m = re.match(r"coupling (\d+)", msg)
        if m:
            k = int(m.group(1))
        else:  # a cycle, named by one of its dependent entries
            m = re.search(r"cycle through '([^']*)'", msg)
            k = next((i for i, c in enumerate(cs) if m and c.dependent == m.group(1)), 0)
        # with_couplings counts from 0 in its own list (the file's order): name the file's entries
        msg = re.sub(r"^coupling \d+( \([^)]*\))?: ", "", msg)
        msg = re.sub(r"coupling (\d+)", lambda g: f"[[coupling]] #{int(g.group(1)) + 1}", msg)
        raise _EntryError(entries[k].section, entries[k].index, "dependent", msg) from None


def _check_cycles(bodies: list[_Entry], parents: dict[str, str], root: str, by_name: dict) -> None:
    """A :class:`_EntryError` naming the cycle when the bodies' parents do not form a tree."""
    placed = {root}
    pending = list(bodies)
    while pending:
        ready = [e for e in pending if parents[e.data["name"]] in placed]
        if not ready:  # every pending body's parent is pending: following parents must cycle
            chain = [pending[0].data["name"]]
            while parents[chain[-1]] not in chain:
                chain.append(parents[chain[-1]])
            start = chain.index(parents[chain[-1]])
            cyc = chain[start:] + [chain[start]]
            first = by_name[cyc[0]]
            raise _EntryError(first.section, first.index, "parent",
                              f"the bodies form a cycle: {' -> '.join(cyc)} (each body's parent follows "
                              f"it); one of them must hang from {root!r} or a body outside the cycle")
        placed.update(e.data["name"] for e in ready)
        pending = [e for e in pending if e.data["name"] not in placed]


def _stable_topological(bodies: list[_Entry], parents: dict[str, str], root: str) -> list[_Entry]:
    """Bodies in file order, except that a body listed before its parent is moved right after
    the parent's position (recursively): the order a reader of the file expects."""
    out: list[_Entry] = []
    placed = {root}
    waiting: dict[str, list[_Entry]] = {}

    def place(e: _Entry) -> None:
        out.append(e)
        placed.add(e.data["name"])
        for child in waiting.pop(e.data["name"], []):
            place(child)

    for e in bodies:
        p = parents[e.data["name"]]
        if p in placed:
            place(e)
        else:
            waiting.setdefault(p, []).append(e)
    assert not waiting, "cycles are reported before ordering"
    return out


def _attachment_host(e: _Entry, b: str, root: str, by_name: dict, owner: dict) -> str:
    what = e.section.replace("_", " ")
    if b == root:
        raise _EntryError(e.section, e.index, "body", f"a {what} cannot be on the ground ({root!r}): it "
                          "would measure nothing that moves; attach it to a body")
    if b not in by_name:
        if b in owner:
            raise _EntryError(e.section, e.index, "body", f"{b!r} is a {owner[b].section.replace('_', ' ')}, not a body")
        close = difflib.get_close_matches(b, list(by_name), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise _EntryError(e.section, e.index, "body", f"unknown body {b!r}{hint}")
    return b


def _expand_body(e: _Entry, parent: str, final_seg: dict[str, str], hinge_seg: dict[str, str],
                 kind_of: dict[str, str]) -> list[_Piece]:
    name = e.data["name"]
    kind = _string(e, "joint")
    assert kind is not None
    if kind not in JOINT_KINDS:
        close = difflib.get_close_matches(kind, list(JOINT_KINDS), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise _EntryError(e.section, e.index, "joint", f"unknown joint kind {kind!r}{hint}; kinds: {', '.join(JOINT_KINDS)}")
    kind_of[name] = kind
    cat_s = e.data.get("category")
    if cat_s is None:
        cat = Category.CONSTANT if kind in _CONSTANT_KINDS else Category.TIME_VARYING
    else:
        if cat_s not in _CATEGORIES:
            raise _EntryError(e.section, e.index, "category", f"category must be 'time-varying' or 'constant', got {cat_s!r}")
        cat = _CATEGORIES[cat_s]
        if kind in _CONSTANT_KINDS and cat != Category.CONSTANT:
            raise _EntryError(e.section, e.index, "category", f"a {kind} joint is constant; use 'translation' "
                              "or 'free' for a time-varying one")
    sensor_s = e.data.get("sensor")
    sensor = SensorType.NONE
    if sensor_s is not None:
        if sensor_s not in _SENSORS:
            raise _EntryError(e.section, e.index, "sensor", f"sensor must be one of {', '.join(map(repr, _SENSORS))}, got {sensor_s!r}")
        sensor = _SENSORS[sensor_s]
    if "axis" in e.data and kind not in ("hinge", "slide"):
        raise _EntryError(e.section, e.index, "axis", f"'axis' applies to hinge and slide joints, not {kind}")
    if "axes" in e.data and kind != "universal":
        raise _EntryError(e.section, e.index, "axes", f"'axes' applies to universal joints, not {kind}")
    n = JOINT_KINDS[kind]
    x0 = _param_list(e, "initial", n, f"{kind} joint")
    std = _param_list(e, "prior_std", n, f"{kind} joint")
    kn = _param_list(e, "known", n, f"{kind} joint")
    nan = math.nan

    def piece(nm, par, jt, ax, c, sen, sl) -> _Piece:
        return _Piece(nm, par, jt, ax, c, sen, e, x0[sl], std[sl], kn[sl])

    def fixed_rotation(nm, par, rv) -> _Piece:
        return _Piece(nm, par, JointType.ROTATION, None, Category.CONSTANT, SensorType.NONE, e,
                      [float(v) for v in rv], [nan] * 3, [True] * 3)

    out: list[_Piece] = []
    if kind in ("hinge", "slide"):
        if "axis" not in e.data:
            raise _EntryError(e.section, e.index, None, f"a {kind} joint needs 'axis' ('x', 'y', 'z' or [ax, ay, az])")
        named, vec = _axis(e, "axis", e.data["axis"])
        jt = JointType.HINGE if kind == "hinge" else JointType.SLIDE
        if sensor == SensorType.GONIOMETER and kind != "hinge":
            raise _EntryError(e.section, e.index, "sensor", f"a goniometer measures a hinge's angle, not a {kind}")
        if vec is None:
            out.append(piece(name, parent, jt, named, cat, sensor, slice(0, 1)))
            if kind == "hinge":
                hinge_seg[name] = name
        else:
            k, rv = _align(vec)
            gonio = sensor == SensorType.GONIOMETER
            out.append(fixed_rotation(f"{name}.align", parent, rv))
            out.append(piece(f"{name}.{kind}", f"{name}.align", jt, "xyz"[k], cat,
                             SensorType.GONIOMETER if gonio else SensorType.NONE, slice(0, 1)))
            out.append(fixed_rotation(name, f"{name}.{kind}", -rv))
            out[-1].sensor = SensorType.NONE if gonio else sensor
            if kind == "hinge":
                hinge_seg[name] = f"{name}.hinge"
    else:
        if sensor == SensorType.GONIOMETER:
            raise _EntryError(e.section, e.index, "sensor", f"a goniometer measures a hinge's angle; a {kind} "
                              "joint is not a hinge")
        if kind == "universal":
            axes = e.data.get("axes")
            if not (isinstance(axes, (list, tuple)) and len(axes) == 2
                    and all(isinstance(a, str) and a.lower() in ("x", "y", "z") for a in axes)):
                raise _EntryError(e.section, e.index, "axes" if "axes" in e.data else None,
                                  f"a universal joint needs axes = [a1, a2], each 'x', 'y' or 'z'; got {axes!r}")
            a1, a2 = (a.lower() for a in axes)
            out.append(piece(f"{name}.{a1}", parent, JointType.HINGE, a1, cat, SensorType.NONE, slice(0, 1)))
            out.append(piece(name, f"{name}.{a1}", JointType.HINGE, a2, cat, sensor, slice(1, 2)))
        elif kind in ("ball", "rotation"):
            out.append(piece(name, parent, JointType.ROTATION, None, cat, sensor, slice(0, 3)))
        elif kind in ("translation", "offset"):
            out.append(piece(name, parent, JointType.TRANSLATION, None, cat, sensor, slice(0, 3)))
        elif kind in ("free", "weld"):
            t = f"{name}.translation" if kind == "free" else f"{name}.offset"
            out.append(piece(t, parent, JointType.TRANSLATION, None, cat, SensorType.NONE, slice(0, 3)))
            out.append(piece(name, t, JointType.ROTATION, None, cat, sensor, slice(3, 6)))
        else:  # pragma: no cover - JOINT_KINDS is exhaustive
            raise AssertionError(kind)
    final_seg[name] = name
    return out


# --------------------------------------------------------------------------- reading
_HEADER_AOT = re.compile(r'^\[\[\s*("?)([^\]"]+)\1\s*\]\]')
_HEADER = re.compile(r'^\[\s*("?)([^\]"]+)\1\s*\]')
_KEY = re.compile(r'^("([^"\\]|\\.)*"|\'[^\']*\'|[A-Za-z0-9_\-]+)\s*=')


def _locate(text: str) -> dict[tuple, int]:
    """Line numbers (1-based) of the tables and keys of a TOML text: ``(section, index)`` of the
    ``index``-th ``[[section]]`` header, ``(section, index, key)`` of a key in it,
    ``(None, None, key)`` of a top-level key. tomllib reports no positions, so this scans the
    text (a key's line is where ``key =`` starts; multi-line values count from there)."""
    loc: dict[tuple, int] = {}
    counts: dict[str, int] = {}
    cur: tuple = (None, None)
    in_multiline = None
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if in_multiline:
            if raw.count(in_multiline) % 2 == 1:
                in_multiline = None
            continue
        if not line or line.startswith("#"):
            continue
        m = _HEADER_AOT.match(line)
        if m:
            sec = m.group(2).strip()
            i = counts.get(sec, 0)
            counts[sec] = i + 1
            cur = (sec, i)
            loc.setdefault(cur, lineno)
            continue
        m = _HEADER.match(line)
        if m:
            cur = (m.group(2).strip(), None)
            loc.setdefault(cur, lineno)
            continue
        m = _KEY.match(line)
        if m:
            key = m.group(1).strip("\"'")
            loc.setdefault((cur[0], cur[1], key), lineno)
            if cur == (None, None) and key in _SECTION_KEYS:  # inline array of tables
                loc.setdefault((key, 0), lineno)
            for q in ('"""', "'''"):
                if line.count(q) == 1:
                    in_multiline = q
    return loc


def _line_of(loc: dict[tuple, int], section, index, key) -> int | None:
    if key is not None and (section, index, key) in loc:
        return loc[(section, index, key)]
    if section is not None and (section, index) in loc:
        return loc[(section, index)]
    if section is not None and (None, None, section) in loc:
        return loc[(None, None, section)]
    return None


def load_model_file(path: str | Path) -> ModelFile:
    """Read a model file (TOML, docs/model-format.md 'Model files') -> :class:`ModelFile`.

    Every error is a :class:`~mocap_graph.errors.FileFormatError` naming the file, the line and
    the entry (``[[body]] #3 'forearm'``): TOML syntax, unknown keys, unknown bodies, cycles,
    duplicate names, sensors on the ground, goniometers on non-hinges, bad units.
    """
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise FileFormatError(p, None, f"cannot read the model file: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw[:exc.start].count(b"\n") + 1
        raise FileFormatError(p, line, "a model file is UTF-8 text; this byte is not UTF-8") from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        msg = str(exc)
        m = re.search(r"at line (\d+)", msg)
        raise FileFormatError(p, int(m.group(1)) if m else None, f"not valid TOML: {msg}") from None
    loc = _locate(text)
    top: dict[str, Any] = {}
    entries: list[_Entry] = []
    for key, value in doc.items():
        if key not in _TOP_KEYS:
            close = difflib.get_close_matches(key, _TOP_KEYS, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            at = loc.get((None, None, key), loc.get((key, None), loc.get((key, 0))))
            raise FileFormatError(p, at, f"unknown key {key!r}{hint}; allowed at the top: {', '.join(_TOP_KEYS)}")
        if key in _SECTION_KEYS:
            if not (isinstance(value, list) and all(isinstance(v, dict) for v in value)):
                at = loc.get((key, None), loc.get((None, None, key)))
                raise FileFormatError(p, at, f"{key!r} must be an array of tables: write each one under "
                                      f"its own [[{key}]] header")
            for i, v in enumerate(value):
                entries.append(_Entry(key, i, dict(v)))
        else:
            top[key] = value
    fv = top.pop("format_version", FORMAT_VERSION)
    if fv != FORMAT_VERSION:
        raise FileFormatError(p, loc.get((None, None, "format_version")),
                              f"format_version {fv!r} is not supported (this version reads {FORMAT_VERSION})")
    for key in ("name", "description"):
        if key in top and not isinstance(top[key], str):
            raise FileFormatError(p, loc.get((None, None, key)), f"{key!r} must be a string, got {top[key]!r}")
    try:
        return _compile(top, entries, str(p))
    except _EntryError as exc:
        data = next((e.data for e in entries if (e.section, e.index) == (exc.section, exc.index)), None)
        at = _line_of(loc, exc.section, exc.index, exc.key)
        where = _entry_label(exc.section, exc.index, data) + ": " if exc.section is not None else ""
        raise FileFormatError(p, at, f"{where}{exc.message}") from None


# --------------------------------------------------------------------------- writing
def _fmt_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_fmt_value(x) for x in v) + "]"
    f = float(v)
    if math.isnan(f):
        return "nan"
    if math.isinf(f):
        return "inf" if f > 0 else "-inf"
    return repr(f)


def _as_array(a, n: int, name: str, fill: float) -> np.ndarray:
    if a is None:
        return np.full(n, fill)
    out = np.asarray(a, float).ravel()
    if out.size != n:
        raise ModelError(f"write_model_file: {name} has {out.size} entries, the model has nX = {n}")
    return out


def model_file_text(model: KinematicModel, *, x0=None, prior_std=None, units: str = "m",
                    description: str | None = None) -> str:
    """The text :func:`write_model_file` writes."""
    if not isinstance(model, KinematicModel):
        raise ModelError(f"write_model_file: model must be a KinematicModel, got {type(model).__name__}")
    if units not in UNITS:
        raise ModelError(f"write_model_file: units must be one of {', '.join(map(repr, UNITS))}, got {units!r}")
    x = _as_array(x0, model.nX, "x0", 0.0)
    if not np.all(np.isfinite(x)):
        raise ModelError("write_model_file: x0 must be finite")
    std = _as_array(prior_std, model.nX, "prior_std", math.nan)
    lines = ["# mocap_graph model file (docs/model-format.md, 'Model files')"]
    if description:
        lines += [f"description = {_fmt_value(description)}"]
    lines += [f"format_version = {FORMAT_VERSION}", f"units = {_fmt_value(units)}",
              f"root = {_fmt_value(model.names[0])}", ""]
    kinds = {JointType.SLIDE: "slide", JointType.TRANSLATION: "translation", JointType.HINGE: "hinge",
             JointType.ROTATION: "rotation"}
    sensors = {v: k for k, v in _SENSORS.items()}
    for k in range(1, model.n_segments):
        jt = JointType(int(model.joint[k]))
        lo, n = int(model.x_start[k]), int(model.x_size[k])
        lines += ["[[body]]", f"name = {_fmt_value(model.names[k])}"]
        if model.parent[k] != 0:
            lines.append(f"parent = {_fmt_value(model.names[int(model.parent[k])])}")
        lines.append(f"joint = {_fmt_value(kinds[jt])}")
        if jt in (JointType.SLIDE, JointType.HINGE):
            lines.append(f"axis = {_fmt_value('xyz'[int(model.axis[k])])}")
        cat = "time-varying" if model.category[k] == Category.TIME_VARYING else "constant"
        lines.append(f"category = {_fmt_value(cat)}")
        if model.sensor[k]:
            lines.append(f"sensor = {_fmt_value(sensors[SensorType(int(model.sensor[k]))])}")
        xs, ss, ks = x[lo:lo + n], std[lo:lo + n], model.known[lo:lo + n]
        if x0 is not None:
            lines.append(f"initial = {_fmt_value(float(xs[0]) if n == 1 else xs.tolist())}")
        if np.any(np.isfinite(ss)):
            lines.append(f"prior_std = {_fmt_value(float(ss[0]) if n == 1 else ss.tolist())}")
        if ks.any():
            lines.append(f"known = {_fmt_value(True if ks.all() else [bool(v) for v in ks])}")
        lines.append("")
    names = model.state_names
    for c in model.couplings:
        f = c.function
        lines += ["[[coupling]]", f"dependent = {_fmt_value(names[int(c.dependent)])}",
                  f"independent = {_fmt_value(names[int(c.independent)])}"]
        if f.lo.size == 1 and f.lo[0] == -np.inf and f.ref[0] == 0.0:
            lines.append(f"polynomial = {_fmt_value(f.coef[0].tolist())}")
        else:
            lines.append(f"pieces = {{ lo = {_fmt_value(f.lo.tolist())}, ref = {_fmt_value(f.ref.tolist())}, "
                         f"coef = {_fmt_value(f.coef.tolist())} }}")
        for key, default in (("in_scale", 1.0), ("in_offset", 0.0), ("out_scale", 1.0), ("out_offset", 0.0)):
            v = float(getattr(c, key))
            if v != default:
                lines.append(f"{key} = {_fmt_value(v)}")
        if c.label:
            lines.append(f"label = {_fmt_value(c.label)}")
        lines.append("")
    assert all(JOINT_SIZE[JointType(int(model.joint[k]))] == model.x_size[k] for k in range(1, model.n_segments))
    return "\n".join(lines)


def write_model_file(model: KinematicModel, path: str | Path, *, x0=None, prior_std=None,
                     units: str = "m", description: str | None = None) -> Path:
    """Write ``model`` as a model file (atomically: a reader sees the old or the whole new file).

    One ``[[body]]`` per segment in segment order, with the segment's joint (``slide``,
    ``translation``, ``hinge``, ``rotation``), axis, category and sensor, so reading it back
    gives the same segment matrix, names and known entries. ``x0`` (nX,) is written as each
    body's ``initial`` (omitted when None); ``prior_std`` (nX,), NaN where unspecified, as
    ``prior_std``; ``units`` (``"m"`` or ``"mm"``) is stated, not converted. Returns the path.
    """
    from .io._atomic import atomic_write

    return atomic_write(path, model_file_text(model, x0=x0, prior_std=prior_std, units=units,
                                              description=description) + "\n")

