"""Writers: joint angles (``.mot``), standard errors (``.sto``), markers (``.trc``), tables (CSV),
JSON and NPZ. Every one validates its input first and writes through
:func:`~mocap_graph.io._atomic.atomic_write`, so a file appears complete or not at all.

Formats (``docs/file-formats.md`` describes each, with what the readers accept):

- :func:`write_mot` / :func:`write_sto`: OpenSim's storage format, as OpenSim writes it::

      <name>
      version=1
      nRows=<T>
      nColumns=<1 + C>
      inDegrees=yes|no
      endheader
      time<TAB><column 1><TAB>...
      <t><TAB><v1><TAB>...

  ``inDegrees`` concerns the rotational columns only (translations are metres either way); the
  writer does not convert: pass the values in the unit the flag states. Numbers are written
  with ``repr`` (the shortest text that reads back to the same float64); a NaN is ``NaN``.
- :func:`write_trc`: OpenSim's ``PathFileType 4`` marker file (header of 5 lines, then frame
  number, time and ``x y z`` per marker, tab separated, each row closed by a tab as OpenSim
  writes it); a gap (NaN) is an empty field.
- :func:`write_csv`: one header row of names (``time`` first when given; units inside the
  names, ``knee_angle_r [deg]``), then one row per sample; a NaN is an empty field.
- :func:`write_json`: numpy arrays and scalars become lists and numbers; NaN and +-inf become
  ``null`` (JSON has no non-finite numbers).
- :func:`write_npz`: ``numpy.savez_compressed`` of named arrays (no pickled objects).

Errors: :class:`~mocap_graph.errors.DataShapeError` for arrays of the wrong shape, a time that
is not finite and strictly increasing, non-finite values where a file cannot hold them;
:class:`~mocap_graph.errors.OptionError` for names (empty, repeated, holding a tab or a line
end, or the wrong count) and other options. Each message names the argument, the expected and
the actual value.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DataShapeError, OptionError
from ._atomic import atomic_write
from .trc import MarkerData

__all__ = ["write_mot", "write_sto", "write_trc", "write_csv", "write_json", "write_npz"]


# ----------------------------------------------------------------------------- validation
def _check_names(names: Sequence[str], what: str, *, forbid: str = "\t\r\n") -> tuple[str, ...]:
    if isinstance(names, str):
        raise OptionError(f"{what} must be a sequence of names, got the single string {names!r}")
    out = tuple(names)
    seen: dict[str, int] = {}
    for i, n in enumerate(out):
        if not isinstance(n, str) or not n.strip():
            raise OptionError(f"{what}[{i}] must be a non-empty string, got {n!r}")
        if n != n.strip():
            raise OptionError(f"{what}[{i}] {n!r} has leading or trailing blanks")
        # a tab separates fields; a line end (any that str.splitlines knows: \v, \f, \x1c..., \u2028)
        # would split the row when read back
        bad = [c for c in n if c in forbid or len(f"a{c}b".splitlines()) > 1]
        if bad:
            raise OptionError(f"{what}[{i}] {n!r} contains {bad[0]!r}, which would split a field or a line when read back")
        if n in seen:
            raise OptionError(f"{what}: {n!r} is given twice (positions {seen[n]} and {i})")
        seen[n] = i
    return out


def _check_time(time: Any, n_rows: int | None, what: str = "time") -> np.ndarray:
    t = np.asarray(time, dtype=float)
    if t.ndim != 1:
        raise DataShapeError(f"{what} must be 1-D (T,), got shape {t.shape}")
    if n_rows is not None and t.shape[0] != n_rows:
        raise DataShapeError(f"{what} has {t.shape[0]} samples but values have {n_rows} rows")
    if t.shape[0] == 0:
        raise DataShapeError(f"{what} is empty: nothing to write")
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        raise DataShapeError(f"{what}[{int(bad[0])}] is {t[bad[0]]}; every time must be finite")
    dec = np.flatnonzero(np.diff(t) <= 0)
    if dec.size:
        i = int(dec[0])
        raise DataShapeError(f"{what} must increase strictly: {what}[{i + 1}] = {t[i + 1]!r} follows "
                             f"{what}[{i}] = {t[i]!r}")
    return t


def _check_values(values: Any, n_columns: int, what: str = "values") -> np.ndarray:
    v = np.asarray(values, dtype=float)
    if v.ndim == 1 and n_columns == 1:
        v = v[:, None]
    if v.ndim != 2:
        raise DataShapeError(f"{what} must be 2-D (T, {n_columns}), got shape {v.shape}")
    if v.shape[1] != n_columns:
        raise DataShapeError(f"{what} has {v.shape[1]} columns but {n_columns} column names are given")
    bad = np.argwhere(np.isinf(v))
    if bad.size:
        r, c = (int(x) for x in bad[0])
        raise DataShapeError(f"{what}[{r}, {c}] is {v[r, c]}; a file holds finite numbers or NaN (missing)")
    return v


def _num(x: float) -> str:
    """Shortest text that reads back as the same float64; NaN as ``NaN``."""
    return "NaN" if math.isnan(x) else repr(float(x))


# ----------------------------------------------------------------------------- .mot / .sto
def _write_storage(path: str | Path, time: Any, columns: Sequence[str], values: Any, *, in_degrees: bool,
                   name: str, default_name: str) -> Path:
    if not isinstance(in_degrees, (bool, np.bool_)):
        raise OptionError(f"in_degrees must be True or False, got {in_degrees!r}")
    cols = _check_names(columns, "columns")
    if any(c.lower() == "time" for c in cols):
        raise OptionError(f"columns must not include 'time' (the time column is written from `time`); got {list(cols)}")
    if not cols:
        raise OptionError("columns is empty: give at least one column")
    v = _check_values(values, len(cols))
    t = _check_time(time, v.shape[0])
    title = name if name else default_name
    if len(f"{title}x".splitlines()) > 1 or "=" in title or title.strip().lower() == "endheader":
        raise OptionError(f"name must be one line without '=' and not 'endheader', got {title!r}")
    lines = [title, "version=1", f"nRows={t.shape[0]}", f"nColumns={len(cols) + 1}",
             f"inDegrees={'yes' if in_degrees else 'no'}", "endheader", "\t".join(("time",) + cols)]
    for i in range(t.shape[0]):
        lines.append("\t".join([_num(t[i])] + [_num(x) for x in v[i]]))
    return atomic_write(path, "\n".join(lines) + "\n")


def write_mot(path: str | Path, time: Any, columns: Sequence[str], values: Any, *, in_degrees: bool,
              name: str = "") -> Path:
    """Write an OpenSim motion file (coordinates over time); returns the path.

    ``time`` (T,) seconds, finite and strictly increasing; ``columns`` (C,) coordinate names
    (the model's, e.g. ``hip_flexion_r``; not ``time``); ``values`` (T, C), NaN allowed for
    missing; ``in_degrees``: whether the rotational columns are in degrees (OpenSim's
    ``inDegrees``; the values are written as given, not converted); ``name`` the title line
    (default ``Coordinates``). OpenSim's ``TimeSeriesTable`` / ``STOFileAdapter`` read it.
    """
    return _write_storage(path, time, columns, values, in_degrees=in_degrees, name=name,
                          default_name="Coordinates")


def write_sto(path: str | Path, time: Any, columns: Sequence[str], values: Any, *, name: str = "",
              in_degrees: bool = False) -> Path:
    """Write an OpenSim storage (``.sto``) table, e.g. standard errors over time; same layout
    and checks as :func:`write_mot` (default title ``Storage``)."""
    return _write_storage(path, time, columns, values, in_degrees=in_degrees, name=name,
                          default_name="Storage")


# ----------------------------------------------------------------------------- .trc
def write_trc(path: str | Path, data: MarkerData) -> Path:
    """Write ``data`` as an OpenSim TRC marker file (``PathFileType 4``); returns the path.

    Rate and units come from ``data`` (``DataRate = CameraRate = OrigDataRate = data.rate``),
    frame numbers are 1..T, times ``data.time``; a gap (NaN: the marker as a whole) is three
    empty fields. Read back by :func:`~mocap_graph.io.read_trc` and OpenSim's ``TRCFileAdapter``.
    A marker at exactly (0, 0, 0) would read back as a gap (the readers' "not seen" rule), so it
    is refused.
    """
    if not isinstance(data, MarkerData):
        raise OptionError(f"data must be a MarkerData, got {type(data).__name__}")
    labels = _check_names(data.labels, "data.labels")  # a blank inside a label is fine (tab separated)
    if not labels:
        raise OptionError("data.labels is empty: a TRC file needs at least one marker")
    Y = _check_values(data.Y, 3 * len(labels), "data.Y")
    t = _check_time(data.time, Y.shape[0], "data.time")
    if not (isinstance(data.rate, (int, float, np.floating, np.integer)) and math.isfinite(data.rate)
            and data.rate > 0):
        raise OptionError(f"data.rate must be a positive finite number (Hz), got {data.rate!r}")
    units = str(data.units)
    if not units.strip() or any(c in units for c in " \t\r\n"):
        raise OptionError(f"data.units must be one word ('mm', 'm', ...), got {data.units!r}")
    P = Y.reshape(Y.shape[0], len(labels), 3)
    zero = np.argwhere(np.all(P == 0.0, axis=2))
    if zero.size:
        f, m = (int(x) for x in zero[0])
        raise DataShapeError(f"data.Y: marker {labels[m]!r} is exactly (0, 0, 0) in frame {f}, which TRC "
                             f"readers take as 'not seen'; write NaN for a gap")
    T, M = P.shape[0], len(labels)
    rate = float(data.rate)
    out = [f"PathFileType\t4\t(X/Y/Z)\t{Path(path).name}",
           "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
           f"{rate!r}\t{rate!r}\t{T}\t{M}\t{units}\t{rate!r}\t1\t{T}",
           "Frame#\tTime\t" + "\t".join(f"{lab}\t\t" for lab in labels).rstrip("\t"),
           "\t\t" + "\t".join(f"X{k + 1}\tY{k + 1}\tZ{k + 1}" for k in range(M)),
           ""]
    for i in range(T):
        cells = [str(i + 1), repr(float(t[i]))]
        for m in range(M):
            p = P[i, m]
            if np.any(np.isnan(p)):
                cells += ["", "", ""]
            else:
                cells += [repr(float(x)) for x in p]
        # a closing tab, as OpenSim writes: its tokenizer drops the empty field after the last
        # tab, so without it a row ending in a gap would be a field short there
        out.append("\t".join(cells) + "\t")
    return atomic_write(path, "\n".join(out) + "\n")


# ----------------------------------------------------------------------------- CSV
def write_csv(path: str | Path, columns: Sequence[str], values: Any, *, time: Any = None,
              units: Mapping[str, str] | None = None) -> Path:
    """Write a table as CSV (comma separated, RFC 4180 quoting); returns the path.

    ``columns`` (C,) names, ``values`` (T, C) (NaN -> empty field); ``time`` (T,) seconds, when
    given, is the first column ``time``; ``units`` maps a column name to its unit, written into
    the name (``{"knee_angle_r": "deg"}`` -> header ``knee_angle_r [deg]``; there is no units
    row). The marker CSV reader reads such a file back (columns ``RASI_X [mm]`` ...).
    """
    cols = _check_names(columns, "columns")
    if not cols:
        raise OptionError("columns is empty: give at least one column")
    v = _check_values(values, len(cols))
    header = list(cols)
    if units is not None:
        unknown = [k for k in units if k not in cols]
        if unknown:
            raise OptionError(f"units names columns {unknown} that are not in columns {list(cols)}")
        for j, c in enumerate(cols):
            if c in units:
                u = units[c]
                if not isinstance(u, str) or not u.strip() or any(ch in u for ch in "[]\r\n"):
                    raise OptionError(f"units[{c!r}] must be a non-empty unit without brackets, got {u!r}")
                header[j] = f"{c} [{u.strip()}]"
    t = None
    if time is not None:
        if any(c.lower() in ("time", "frame") or c.lower().startswith(("time ", "frame ")) for c in cols):
            raise OptionError(f"time is given, so columns must not include a time/frame column; got {list(cols)}")
        t = _check_time(time, v.shape[0])
        header = ["time"] + header
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for i in range(v.shape[0]):
        row = ["" if math.isnan(x) else repr(float(x)) for x in v[i]]
        w.writerow(([repr(float(t[i]))] if t is not None else []) + row)
    return atomic_write(path, buf.getvalue())


# ----------------------------------------------------------------------------- JSON / NPZ
def _jsonable(obj: Any, where: str) -> Any:
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        x = float(obj)
        return x if math.isfinite(x) else None
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind in "biuf":
            return _jsonable(obj.tolist(), where)
        if obj.dtype.kind in "US":
            return obj.astype(str).tolist()
        return [_jsonable(x, f"{where}[{i}]") for i, x in enumerate(obj.tolist())]
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, Mapping):
        out = {}
        for k, x in obj.items():
            if not isinstance(k, str):
                if isinstance(k, (int, np.integer)) and not isinstance(k, bool):
                    k = str(int(k))
                else:
                    raise OptionError(f"{where}: dictionary key {k!r} must be a string")
            out[k] = _jsonable(x, f"{where}[{k!r}]")
        return out
    if isinstance(obj, (list, tuple)):
        return [_jsonable(x, f"{where}[{i}]") for i, x in enumerate(obj)]
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _jsonable(getattr(obj, f.name), f"{where}.{f.name}") for f in dataclasses.fields(obj)}
    raise OptionError(f"{where} is a {type(obj).__name__}, which JSON cannot hold (use numbers, strings, "
                      f"lists, dicts, numpy arrays or dataclasses of them)")


def write_json(path: str | Path, obj: Any) -> Path:
    """Write ``obj`` as JSON (UTF-8, indented); returns the path.

    numpy arrays -> nested lists, numpy scalars -> numbers, NaN and +-inf -> ``null``, tuples ->
    lists, :class:`~pathlib.Path` -> string, dataclasses -> objects of their fields. Anything
    else is an :class:`OptionError` naming where it sits (``obj['constants'][3]``).
    """
    doc = _jsonable(obj, "obj")
    return atomic_write(path, json.dumps(doc, indent=1, allow_nan=False, ensure_ascii=False) + "\n")


def write_npz(path: str | Path, **arrays: Any) -> Path:
    """Write named arrays as a compressed NPZ (``numpy.load(path)[name]`` reads them); returns the path.

    Every value must convert to a numeric, boolean or string array (object arrays, which need
    pickling, are refused). At least one array is needed.
    """
    if not arrays:
        raise OptionError("write_npz needs at least one named array (write_npz(path, x=..., y=...))")
    conv = {}
    for k, a in arrays.items():
        arr = np.asarray(a)
        if arr.dtype.kind not in "biufcUS":
            raise OptionError(f"array {k!r} has dtype {arr.dtype}, which NPZ can only hold pickled; give a "
                              f"numeric, boolean or string array")
        conv[k] = arr
    buf = io.BytesIO()
    np.savez_compressed(buf, **conv)  # type: ignore[arg-type]
    return atomic_write(path, buf.getvalue())
