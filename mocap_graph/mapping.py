"""From a lab's marker file to the model's measurement layout: names, units, up axis.

Three reconciliations, each returning what it did as a note (``Reconciled.notes``):

- **Names** (:func:`match_markers`). A model marker is matched to a data label by, in order:
  the mapping (``{model_name: data_label}``, from :func:`read_mapping`), the same name, the same
  name after a subject prefix (``"Daphnee:STER"`` -> ``"STER"``), the same name ignoring case.
  Data labels matched by no model marker are listed and ignored; model markers absent from the
  data become all-NaN columns (missing data) with a note. A mapping entry whose model name or
  data label does not exist is an :class:`~mocap_graph.errors.OptionError` listing the labels
  on both sides.
- **Units** (:func:`reconcile_units`). The data are converted to the model's length unit
  (``'m'``, ``'cm'``, ``'mm'``), e.g. a TRC in mm for an OpenSim model in m, with a note. An
  unknown unit, or markers whose spread is more than 10x away from the model's after conversion
  (a file whose header states the wrong unit), is an ``OptionError``.
- **Up axis** (:func:`up_rotation`). Given ``up_axis`` (the data's vertical: ``'x'``, ``'y'``,
  ``'z'``, optionally signed ``'-z'``) or, when it is None, detected: the rotation ``R`` of the
  least-squares rigid fit (Kabsch) of the model's markers at the default pose onto the data's
  first well-observed frame is computed, the data direction that ``R`` maps onto the model's up
  axis, ``Rᵀ e_up``, is rounded to the nearest signed coordinate axis, and if that is not the
  model's up axis the data are rotated by the signed axis permutation (a proper rotation) taking
  it there. Only the vertical is decided this way; the heading (where the subject faces) is
  left to the root joint. The rule needs the subject roughly upright in the first well-observed
  frame and the model upright at its default pose (true of OpenSim models).
"""

from __future__ import annotations

import csv
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import DataNotFoundError, FileFormatError, OptionError
from .io.trc import MarkerData

__all__ = ["Reconciled", "axis_vector", "kabsch", "match_markers", "read_mapping", "reconcile_units",
           "rotate_markers", "up_rotation"]

_UNIT_TO_METRES = {"m": 1.0, "cm": 0.01, "mm": 0.001}
_UNIT_ALIASES = {"meters": "m", "metres": "m", "meter": "m", "metre": "m", "millimeters": "mm",
                 "millimetres": "mm", "millimeter": "mm", "centimeters": "cm", "centimetres": "cm"}


@dataclass(frozen=True)
class Reconciled:
    """Marker data in a model's layout: ``data`` (labels = the model's marker names, in the
    model's order; NaN columns for markers the file lacks), ``ignored`` (data labels without a
    model marker), ``missing`` (model markers absent from the data), ``matched``
    (model name -> data label) and ``notes`` (what was converted or guessed, in words)."""

    data: MarkerData
    ignored: tuple[str, ...]
    missing: tuple[str, ...]
    matched: dict
    notes: tuple[str, ...]


# ------------------------------------------------------------------------------ mapping files
def read_mapping(path: str | Path) -> dict[str, str]:
    """``{model_name: data_label}`` from a mapping file.

    - ``.csv``: rows ``model_name,data_label`` (a first row ``model_name,data_label`` or
      ``model,data`` is a header; ``#`` starts a comment line);
    - ``.yaml`` / ``.yml``: a flat mapping, one ``model_name: data_label`` per line (quotes
      allowed, ``#`` comments). Nested YAML is not read (no YAML library is needed).

    Errors (:class:`~mocap_graph.errors.FileFormatError`) name the file and line: a row without
    two fields, a model name given twice.
    """
    p = Path(path)
    if not p.exists():
        raise DataNotFoundError(f"mapping file {p} does not exist")
    if not p.is_file():
        raise FileFormatError(p, None, "is a directory, not a mapping file")
    try:
        text = p.read_bytes().decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise FileFormatError(p, None, f"not UTF-8 text (byte {exc.start + 1})") from None
    out: dict[str, str] = {}
    line_of: dict[str, int] = {}

    def put(model_name: str, label: str, lineno: int) -> None:
        if not model_name or not label:
            raise FileFormatError(p, lineno, "expected 'model_name' and 'data_label', one of them is empty "
                                             "(a nested YAML mapping is not supported)")
        if model_name in out:
            raise FileFormatError(p, lineno, f"model marker {model_name!r} is mapped twice "
                                             f"(first on line {line_of[model_name]})")
        out[model_name] = label
        line_of[model_name] = lineno

    suffix = p.suffix.lower()
    if suffix == ".csv":
        for lineno, row in enumerate(csv.reader(text.splitlines()), start=1):
            if not row or not "".join(row).strip() or row[0].lstrip().startswith("#"):
                continue
            cells = [c.strip() for c in row]
            while cells and cells[-1] == "":
                cells.pop()
            if len(cells) != 2:
                raise FileFormatError(p, lineno, f"expected 2 fields 'model_name,data_label', got {len(cells)}: {row!r}"[:200])
            if lineno == 1 and cells[0].lower() in ("model_name", "model") and cells[1].lower() in ("data_label", "data", "label"):
                continue
            put(cells[0], cells[1], lineno)
    elif suffix in (".yaml", ".yml"):
        for lineno, line in enumerate(text.splitlines(), start=1):
            body = _strip_yaml_comment(line).rstrip()
            if not body.strip() or body.strip() in ("---", "..."):
                continue
            if body[:1] in (" ", "\t"):
                raise FileFormatError(p, lineno, "nested YAML is not supported: one 'model_name: data_label' per line")
            key, sep, value = _split_yaml(body)
            if not sep:
                raise FileFormatError(p, lineno, f"expected 'model_name: data_label', got {line.strip()!r}"[:200])
            put(_unquote(key), _unquote(value), lineno)
    else:
        raise FileFormatError(p, None, f"unknown mapping file type {p.suffix!r}: use .csv "
                                       "(model_name,data_label) or .yaml (model_name: data_label)")
    if not out:
        raise FileFormatError(p, None, "no mapping rows found")
    return out


def _strip_yaml_comment(line: str) -> str:
    quote = None
    for i, ch in enumerate(line):
        if quote:
            if ch == quote:
                quote = None
        elif ch in "'\"":
            quote = ch
        elif ch == "#" and (i == 0 or line[i - 1] in " \t"):
            return line[:i]
    return line


def _split_yaml(body: str) -> tuple[str, str, str]:
    """Split at the first ``': '`` (or a trailing ``':'``) outside quotes."""
    quote = None
    for i, ch in enumerate(body):
        if quote:
            if ch == quote:
                quote = None
        elif ch in "'\"":
            quote = ch
        elif ch == ":" and (i + 1 == len(body) or body[i + 1] in " \t"):
            return body[:i].strip(), ":", body[i + 1:].strip()
    return body, "", ""


def _unquote(s: str) -> str:
    s = s.strip()
    if len(s) >= 2 and s[0] == s[-1] and s[0] in "'\"":
        return s[1:-1]
    return s


# ------------------------------------------------------------------------------ names
def _strip_prefix(label: str) -> str:
    return label.rsplit(":", 1)[-1]


def match_markers(model_markers: Sequence[str], data: MarkerData, mapping: Mapping[str, str] | None = None,
                  *, source: str = "the data") -> Reconciled:
    """``data`` in the order of ``model_markers`` (rules in the module docstring).

    Returns a :class:`Reconciled` whose ``data.Y`` is (T, 3 * len(model_markers)).
    Raises :class:`~mocap_graph.errors.OptionError` when a mapping entry names a model marker or
    a data label that does not exist (listing both sides), or when no model marker is found in
    the data.
    """
    model_markers = list(model_markers)
    labels = list(data.labels)
    mapping = dict(mapping or {})
    bad_model = [m for m in mapping if m not in model_markers]
    bad_data = [lab for lab in mapping.values() if lab not in labels]
    if bad_model or bad_data:
        parts = []
        if bad_model:
            parts.append(f"model markers not in the model: {bad_model} (the model has {model_markers})")
        if bad_data:
            parts.append(f"data labels not in {source}: {bad_data} (it has {labels})")
        raise OptionError("marker mapping: " + "; ".join(parts))
    used: set[str] = set(mapping.values())
    matched: dict[str, str] = dict(mapping)
    free = [lab for lab in labels if lab not in used]
    rules = (lambda lab: lab, _strip_prefix, lambda lab: _strip_prefix(lab).lower())
    for m in model_markers:
        if m in matched:
            continue
        for k, rule in enumerate(rules):
            key = m.lower() if k == 2 else m
            hits = [lab for lab in free if rule(lab) == key]
            if len(hits) == 1:
                matched[m] = hits[0]
                free.remove(hits[0])
                break
            if len(hits) > 1:
                raise OptionError(f"model marker {m!r} matches several labels of {source}: {hits}; "
                                  "give a mapping file (--map) to choose")
    missing = tuple(m for m in model_markers if m not in matched)
    ignored = tuple(free)
    if len(missing) == len(model_markers):
        raise OptionError(f"no model marker is in {source}: the model has {model_markers}, the data "
                          f"have {labels}; give a mapping file (--map, CSV 'model_name,data_label')")
    T = data.n_frames
    Y = np.full((T, 3 * len(model_markers)), np.nan)
    for j, m in enumerate(model_markers):
        if m in matched:
            i = labels.index(matched[m])
            Y[:, 3 * j:3 * j + 3] = data.Y[:, 3 * i:3 * i + 3]
    notes = []
    renamed = {m: lab for m, lab in matched.items() if lab != m}
    if renamed:
        shown = ", ".join(f"{m}<-{lab}" for m, lab in list(renamed.items())[:6])
        more = f" and {len(renamed) - 6} more" if len(renamed) > 6 else ""
        notes.append(f"{source}: {len(renamed)} labels matched under another name ({shown}{more})")
    if ignored:
        notes.append(f"{source}: {len(ignored)} labels without a model marker, ignored: {', '.join(ignored)}")
    if missing:
        notes.append(f"{source}: {len(missing)} model markers not in the data (missing throughout): "
                     f"{', '.join(missing)}")
    out = MarkerData(tuple(model_markers), Y, data.rate, data.units, data.time)
    return Reconciled(out, ignored, missing, matched, tuple(notes))


# ------------------------------------------------------------------------------ units
def _norm_unit(u: str) -> str:
    u = (u or "").strip()
    return _UNIT_ALIASES.get(u.lower(), u.lower() if u.lower() in _UNIT_TO_METRES else u)


def _spread(P: np.ndarray) -> float:
    """Median distance of the points (n, 3) to their centroid (NaN rows ignored)."""
    P = P[np.all(np.isfinite(P), axis=1)]
    if P.shape[0] < 2:
        return float("nan")
    return float(np.median(np.linalg.norm(P - P.mean(axis=0), axis=1)))


def reconcile_units(data: MarkerData, model_units: str, *, model_points: np.ndarray | None = None,
                    source: str = "the data") -> tuple[MarkerData, list[str]]:
    """``data`` converted to ``model_units``, with the notes of what was done.

    ``model_points`` (n, 3): the model's markers at its default pose, in ``model_units``, used
    to check that the result is plausible (spread within 10x of the model's).
    """
    notes: list[str] = []
    mu = _norm_unit(model_units)
    du = _norm_unit(data.units)
    if mu not in _UNIT_TO_METRES:
        raise OptionError(f"the model's length unit {model_units!r} is not one of {sorted(_UNIT_TO_METRES)}")
    if du not in _UNIT_TO_METRES:
        raise OptionError(f"{source}: length unit {data.units!r} is not one of {sorted(_UNIT_TO_METRES)}; "
                          "cannot convert it to the model's unit")
    if du != data.units:
        data = MarkerData(data.labels, data.Y, data.rate, du, data.time)
    if du != mu:
        data = data.to_units(mu)
        notes.append(f"{source}: units converted from {du} to the model's {mu} "
                     f"(x {_UNIT_TO_METRES[du] / _UNIT_TO_METRES[mu]:g})")
    if model_points is not None and data.n_frames:
        P = data.positions()
        frame = _best_frame(P)
        s_data = _spread(P[frame])
        s_model = _spread(np.asarray(model_points, float))
        if np.isfinite(s_data) and np.isfinite(s_model) and s_model > 0 and s_data > 0:
            ratio = s_data / s_model
            if not (0.1 <= ratio <= 10.0):
                raise OptionError(f"{source}: after reading it as {du}, its markers spread {ratio:.3g}x "
                                  f"as far as the model's ({s_data:.3g} vs {s_model:.3g} {mu}); the "
                                  "file's unit (or the model's) looks wrong")
    return data, notes


def _best_frame(P: np.ndarray) -> int:
    """The first frame with the most markers observed (P (T, M, 3))."""
    n_obs = np.all(np.isfinite(P), axis=2).sum(axis=1)
    return int(np.argmax(n_obs))


# ------------------------------------------------------------------------------ up axis
def axis_vector(axis: str) -> np.ndarray:
    """``'x'``, ``'-y'``, ``'+z'`` ... as a unit vector; OptionError otherwise."""
    a = str(axis).strip().lower()
    sign = -1.0 if a.startswith("-") else 1.0
    a = a.lstrip("+-")
    if a not in ("x", "y", "z"):
        raise OptionError(f"up axis must be x, y or z (optionally signed, e.g. -z), got {axis!r}")
    v = np.zeros(3)
    v["xyz".index(a)] = sign
    return v


def _axis_name(v: np.ndarray) -> str:
    k = int(np.argmax(np.abs(v)))
    return ("-" if v[k] < 0 else "") + "xyz"[k]


def kabsch(A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rigid transform taking points ``A`` (n, 3) onto ``B`` (n, 3):
    ``(R, t)`` minimising ``Σ ‖R a_i + t - b_i‖²`` with ``R`` a proper rotation (Kabsch 1976;
    the SVD of the cross-covariance with the determinant's sign fixed). Rows with a NaN in
    either are left out; needs 3 non-collinear points (else :class:`OptionError`)."""
    A = np.asarray(A, float)
    B = np.asarray(B, float)
    ok = np.all(np.isfinite(A), axis=1) & np.all(np.isfinite(B), axis=1)
    A, B = A[ok], B[ok]
    if A.shape[0] < 3:
        raise OptionError(f"a rigid fit needs at least 3 observed points, got {A.shape[0]}")
    ca, cb = A.mean(axis=0), B.mean(axis=0)
    H = (A - ca).T @ (B - cb)
    U, s, Vt = np.linalg.svd(H)
    if s[1] <= 1e-9 * max(s[0], 1e-300):
        raise OptionError("a rigid fit needs 3 points that are not on one line")
    d = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    return R, cb - R @ ca


def _rotation_between_axes(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """A signed axis permutation (proper rotation) taking the coordinate axis ``u`` to ``v``."""
    if np.allclose(u, v):
        return np.eye(3)
    if np.allclose(u, -v):  # half turn about another coordinate axis
        k = (int(np.argmax(np.abs(u))) + 1) % 3
        w = np.zeros(3)
        w[k] = 1.0
        return 2.0 * np.outer(w, w) - np.eye(3)
    w = np.cross(u, v)  # quarter turn about u x v (a coordinate axis)
    K = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    return np.eye(3) + K + K @ K  # Rodrigues at 90 degrees: sin = 1, 1 - cos = 1


def up_rotation(data: MarkerData, model_points: np.ndarray, model_up: str, *, up_axis: str | None = None,
                source: str = "the data") -> tuple[np.ndarray, list[str]]:
    """The rotation ``R_model_data`` (3, 3) to apply to the data's points (``p_model = R p_data``)
    and notes (rule in the module docstring). ``model_points`` (M, 3): the model's markers at
    its default pose in the data's marker order (NaN rows allowed)."""
    e_up = axis_vector(model_up)
    if up_axis is not None:
        d_up = axis_vector(up_axis)
        how = "given"
    else:
        P = data.positions()
        if P.shape[0] == 0:
            return np.eye(3), []
        frame = _best_frame(P)
        try:
            R, _ = kabsch(np.asarray(model_points, float), P[frame])  # model -> data
        except OptionError:
            return np.eye(3), [f"{source}: up axis not checked (fewer than 3 markers seen in one frame)"]
        d = R @ e_up  # the model's up, seen in the data's axes
        d_up = axis_vector(_axis_name(d))
        how = f"detected from frame {frame + 1}"
    Rm = _rotation_between_axes(d_up, e_up)
    if np.allclose(Rm, np.eye(3)):
        return Rm, []
    return Rm, [f"{source}: up axis {_axis_name(d_up)} ({how}) rotated onto the model's {_axis_name(e_up)}"]


def rotate_markers(data: MarkerData, R: np.ndarray) -> MarkerData:
    """``data`` with every point rotated, ``p -> R p`` (NaN stays NaN)."""
    P = data.positions() @ np.asarray(R, float).T
    return MarkerData(data.labels, P.reshape(data.n_frames, -1), data.rate, data.units, data.time)
