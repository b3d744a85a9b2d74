"""Plain CSV marker tables -> :class:`~mocap_graph.io.MarkerData`.

Layout: one header row of names, then one row per frame::

    time,RASI_X [mm],RASI_Y [mm],RASI_Z [mm],LASI_X [mm],...
    0.0,612.3,1022.8,170.4,640.1,...

- **Marker columns** are ``<label><sep><axis>`` with ``<sep>`` one of ``_ . : `` or a blank and
  ``<axis>`` ``X``, ``Y`` or ``Z`` (either case): ``RASI_X``, ``RASI.x``, ``RASI:X``, ``RASI x``.
  Each label needs its three axes (in any order); labels keep the order of their first column.
- **Units** sit in the names, ``RASI_X [mm]`` or ``RASI_X (mm)`` (``m``, ``cm`` or ``mm``); every
  marker column that states one must state the same. When no name states it, ``units=`` must
  be given (an :class:`~mocap_graph.errors.OptionError` asks for it); a ``units=`` that
  contradicts the names is an error too.
- **Time**: an optional ``time`` column (``time``, ``Time [s]``, ``time (sec)``, ``time (ms)``:
  seconds unless it says ``ms``/``msec``) and an optional ``frame`` column (``frame``,
  ``Frame#``). The rate is
  ``(T - 1) / (t[-1] - t[0])`` from the time column, or ``rate=``; with both, ``rate=`` wins and
  a disagreement over 1 % is a :class:`~mocap_graph.errors.MocapGraphWarning`. Without a time
  column the time is ``(frame - first frame) / rate`` or ``arange(T) / rate``.
- **Separator**: comma; a header with no comma but semicolons or tabs uses those. Fields may be
  quoted (RFC 4180), but a quoted field cannot span lines.
- **Gaps**: an empty field or ``NaN``; a marker with a component missing is missing as a whole;
  all three coordinates exactly 0 is "not seen" (the TRC reader's rule): NaN.

Everything else (a column that is neither time, frame nor a marker axis, an axis given twice,
a row with the wrong number of fields, a field that is not a number, a time that does not
increase, a last row cut off) is a :class:`~mocap_graph.errors.FileFormatError` naming the file
and line.
"""

from __future__ import annotations

import csv
import math
import re
import warnings
from pathlib import Path

import numpy as np

from ..errors import FileFormatError, MocapGraphWarning, OptionError
from ._text import check_increasing, check_last_row, number, read_lines
from .trc import MarkerData

__all__ = ["read_csv_markers", "LENGTH_UNITS"]

LENGTH_UNITS = ("m", "cm", "mm")
_UNIT = re.compile(r"^(?P<name>.*?)\s*[\[(]\s*(?P<unit>[^\[\]()]*?)\s*[\])]$")
_AXIS = re.compile(r"^(?P<label>.+?)(?:[_.:]|\s+)(?P<axis>[XYZxyz])$")
_TIME = ("time", "t")
_TIME_UNITS = {"s": 1.0, "sec": 1.0, "secs": 1.0, "seconds": 1.0, "ms": 0.001, "msec": 0.001}
_FRAME = ("frame", "frame#", "frames", "frame number", "frame_number")


def _split_unit(name: str) -> tuple[str, str | None]:
    m = _UNIT.match(name.strip())
    if m and m.group("name"):
        return m.group("name").strip(), m.group("unit").strip()
    return name.strip(), None


def read_csv_markers(path: str | Path, *, units: str | None = None, rate: float | None = None) -> MarkerData:
    """Read a plain CSV marker table (see the module docstring for the layout).

    ``units``: the length unit (``'m'``, ``'cm'``, ``'mm'``) when the column names do not state
    it; ``rate`` (Hz): when there is no time column, or to override the one computed from it.
    Returns :class:`MarkerData` (``Y`` (T, 3M) marker-major, NaN for gaps).
    """
    path = Path(path)
    if units is not None and units not in LENGTH_UNITS:
        raise OptionError(f"units must be one of {LENGTH_UNITS}, got {units!r}")
    if rate is not None and not (isinstance(rate, (int, float)) and math.isfinite(rate) and rate > 0):
        raise OptionError(f"rate must be a positive number (Hz), got {rate!r}")
    lines, ends_nl = read_lines(path, "CSV file")
    hl = next((i for i, t in enumerate(lines) if t.strip()), None)
    if hl is None:
        raise FileFormatError(path, None, "is empty: expected a header row of column names")
    head = lines[hl]
    delim = "," if "," in head else ";" if ";" in head else "\t" if "\t" in head else ","

    def split(text: str) -> list[str]:
        return next(csv.reader([text], delimiter=delim))

    try:
        names = [n.strip() for n in split(head)]
    except csv.Error as exc:
        raise FileFormatError(path, hl + 1, f"header row is not valid CSV: {exc}") from None
    time_col: int | None = None
    frame_col: int | None = None
    time_scale = 1.0
    axes: dict[str, dict[str, int]] = {}
    stated: dict[str, list[str]] = {}  # unit -> columns stating it
    for j, raw in enumerate(names):
        name, unit = _split_unit(raw)
        low = name.lower()
        where = f"column {j + 1} ({raw!r})"
        if low in _TIME:
            if time_col is not None:
                raise FileFormatError(path, hl + 1, f"{where}: a second time column (the first is column {time_col + 1})")
            scale = _TIME_UNITS.get((unit or "s").lower())
            if scale is None:
                raise FileFormatError(path, hl + 1, f"{where}: time unit must be one of {sorted(_TIME_UNITS)}, "
                                      f"got {unit!r}")
            time_col, time_scale = j, scale
            continue
        if low in _FRAME:
            if frame_col is not None:
                raise FileFormatError(path, hl + 1, f"{where}: a second frame column (the first is column {frame_col + 1})")
            frame_col = j
            continue
        m = _AXIS.match(name)
        if not m:
            raise FileFormatError(path, hl + 1, f"{where} is neither time, frame nor a marker axis like 'RASI_X', "
                                  f"'RASI.x', 'RASI:X' or 'RASI X'")
        label, axis = m.group("label").strip(), m.group("axis").upper()
        got = axes.setdefault(label, {})
        if axis in got:
            raise FileFormatError(path, hl + 1, f"{where}: marker {label!r} axis {axis} is given twice "
                                  f"(columns {got[axis] + 1} and {j + 1})")
        got[axis] = j
        if unit is not None:
            if unit not in LENGTH_UNITS:
                raise FileFormatError(path, hl + 1, f"{where}: unit must be one of {LENGTH_UNITS}, got {unit!r}")
            stated.setdefault(unit, []).append(raw)
    if not axes:
        raise FileFormatError(path, hl + 1, f"no marker columns (like 'RASI_X') in the header {names[:6]}")
    for label, got in axes.items():
        lacking = [a for a in "XYZ" if a not in got]
        if lacking:
            raise FileFormatError(path, hl + 1, f"marker {label!r} has no {'/'.join(lacking)} column "
                                  f"(it has {'/'.join(sorted(got))})")
    if len(stated) > 1:
        ex = {u: cols[0] for u, cols in stated.items()}
        raise FileFormatError(path, hl + 1, f"marker columns state different units: {ex}")
    file_units = next(iter(stated), None)
    if file_units is not None and units is not None and units != file_units:
        raise OptionError(f"{path}: units={units!r} was given but the column names state {file_units!r}")
    unit_out = file_units or units
    if unit_out is None:
        raise OptionError(f"{path}: the column names do not state a length unit (like 'RASI_X [mm]'); "
                          f"pass units='mm', 'cm' or 'm'")
    labels = tuple(axes)
    cols = np.array([axes[lab][a] for lab in labels for a in "XYZ"], dtype=int)
    n = len(names)
    rows: list[list[float]] = []
    data_lines: list[int] = []
    for ln in range(hl + 1, len(lines)):
        text = lines[ln]
        if not text.strip():
            continue
        try:
            fields = split(text)
        except csv.Error as exc:
            raise FileFormatError(path, ln + 1, f"not valid CSV: {exc}") from None
        if len(fields) != n:
            raise FileFormatError(path, ln + 1, f"{len(fields)} fields, expected {n} (one per column of the "
                                  f"header on line {hl + 1})")
        rows.append([number(f, path, ln + 1, f"column {j + 1} ({names[j]})") for j, f in enumerate(fields)])
        data_lines.append(ln)
    if not rows:
        raise FileFormatError(path, hl + 1, "no data rows after the header")
    check_last_row(path, lines, ends_nl, data_lines, split)
    D = np.asarray(rows, dtype=float)
    T = D.shape[0]
    P = D[:, cols].reshape(T, len(labels), 3)
    P[np.any(np.isnan(P), axis=2) | np.all(P == 0.0, axis=2)] = np.nan

    def increasing(v: np.ndarray, what: str) -> None:
        check_increasing(path, data_lines, v, what)

    if time_col is not None:
        time = D[:, time_col] * time_scale
        increasing(time, "time")
        if T > 1:
            rate_t = (T - 1) / (time[-1] - time[0])
            if rate is not None and abs(rate_t - rate) > 0.01 * rate:
                warnings.warn(f"{path}: rate={rate:g} Hz was given but the time column gives {rate_t:g} Hz; "
                              f"using {rate:g} Hz", MocapGraphWarning, stacklevel=2)
            rate_out = float(rate) if rate is not None else float(rate_t)
        elif rate is None:
            raise OptionError(f"{path}: a single row gives no rate; pass rate=")
        else:
            rate_out = float(rate)
    else:
        if rate is None:
            raise OptionError(f"{path}: no time column ('time' in the header), so the rate is unknown; pass rate=")
        rate_out = float(rate)
        if frame_col is not None:
            frame = D[:, frame_col]
            increasing(frame, "frame number")
            time = (frame - frame[0]) / rate_out
        else:
            time = np.arange(T) / rate_out
    return MarkerData(labels, P.reshape(T, 3 * len(labels)), rate_out, unit_out, time)
