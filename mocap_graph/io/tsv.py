"""Qualisys Track Manager (QTM) 3D TSV exports -> :class:`~mocap_graph.io.MarkerData`.

Layout (tab separated; QTM writes one ``KEY<TAB>value`` line per header variable)::

    FILE_VERSION       2.0.0                       (optional; QTM 2.0 format and later)
    NO_OF_FRAMES       1200
    NO_OF_CAMERAS      8
    NO_OF_MARKERS      3
    FREQUENCY          100                         (Hz; ``EXT`` with an external timebase)
    NO_OF_ANALOG       0
    ANALOG_FREQUENCY   0
    DESCRIPTION        --
    TIME_STAMP         2024-05-06, 12:34:56.789   1234.567
    DATA_INCLUDED      3D
    EVENT              <name>  <frame>  <time>     (zero or more)
    MARKER_NAMES       LASI  RASI  LPSI
    TRAJECTORY_TYPES   Measured  Mixed  Gap-filled (optional)
    Frame  Time  LASI X  LASI Y  LASI Z  RASI X ...  (optional column header line)
    1      0.000 612.3   1022.8  170.4   ...

What the reader accepts: the header keys in any order, other upper-case keys (ignored); the
column header line or data straight after the header; without a column header a row holds
either ``3 * NO_OF_MARKERS`` coordinates or ``Frame``, ``Time`` and the coordinates; with one,
the ``<marker> X/Y/Z`` columns are found by name and ``Frame``, ``Time``, ``SMPTE`` and
``<marker> Type`` columns are recognised (the last two ignored); a closing tab on a row; CRLF
line ends; UTF-8 or latin-1 text (with a warning). Units: QTM exports 3D positions in
millimetres and does not state it in the file; ``units=`` says otherwise (``'m'``, ``'cm'``).
The rate is ``FREQUENCY``; with ``FREQUENCY EXT`` it comes from the Time column.

Gaps: QTM writes a marker it did not see as ``0.000 0.000 0.000``; all three exactly 0, an
empty field or ``NaN`` makes the marker NaN in that frame (a partly missing marker is missing
as a whole), as in the TRC reader.

What it rejects, with a :class:`~mocap_graph.errors.FileFormatError` naming the file and line:
a missing ``NO_OF_MARKERS``/``FREQUENCY``/``MARKER_NAMES``, ``DATA_INCLUDED`` other than 3D, a
count that is not an integer, ``MARKER_NAMES`` whose count differs from ``NO_OF_MARKERS``, a
name given twice, a column header without a marker's X/Y/Z, a row with the wrong number of
fields, a field that is not a finite number, a time that does not increase, a last row cut
off. ``NO_OF_FRAMES`` differing from the rows read is a
:class:`~mocap_graph.errors.MocapGraphWarning` (the rows are usable).
"""

from __future__ import annotations

import math
import re
import warnings
from pathlib import Path

import numpy as np

from ..errors import FileFormatError, MocapGraphWarning, OptionError
from ._text import check_increasing, check_last_row, number, read_lines
from .trc import MarkerData

__all__ = ["read_tsv"]

_KEY = re.compile(r"^[A-Z][A-Z0-9_]*$")
_LENGTH_UNITS = ("m", "cm", "mm")


def _fields(text: str) -> list[str]:
    return [f.strip() for f in text.split("\t")]


def _trim(fields: list[str]) -> list[str]:
    out = list(fields)
    while out and out[-1] == "":
        out.pop()
    return out


def read_tsv(path: str | Path, *, units: str | None = None) -> MarkerData:
    """Read a QTM 3D TSV export (see the module docstring for what is accepted and rejected).

    ``units``: the length unit of the coordinates (default ``'mm'``, QTM's). Returns
    :class:`MarkerData` (labels from ``MARKER_NAMES``, ``Y`` (T, 3M) with NaN for gaps,
    rate from ``FREQUENCY``, time from the Time column or ``arange(T) / rate``).
    """
    path = Path(path)
    if units is not None and units not in _LENGTH_UNITS:
        raise OptionError(f"units must be one of {_LENGTH_UNITS}, got {units!r}")
    lines, ends_nl = read_lines(path, "Qualisys TSV file")
    header: dict[str, list[str]] = {}
    key_line: dict[str, int] = {}
    li = 0
    while li < len(lines):
        text = lines[li]
        if not text.strip():
            li += 1
            continue
        f = _trim(_fields(text))
        if not _KEY.match(f[0]):
            break
        if f[0] != "EVENT":
            if f[0] in header:
                raise FileFormatError(path, li + 1, f"header key {f[0]} is given twice (line {key_line[f[0]]} "
                                      f"and line {li + 1})")
            header[f[0]], key_line[f[0]] = f[1:], li + 1
        li += 1
    if not header:
        head0 = lines[0][:40] if lines else "(empty file)"
        raise FileFormatError(path, 1, f"a Qualisys TSV file starts with header lines like 'NO_OF_FRAMES<TAB>100', "
                              f"got {head0!r}")
    last_hdr = max(key_line.values())
    for need in ("NO_OF_MARKERS", "FREQUENCY", "MARKER_NAMES"):
        if need not in header:
            raise FileFormatError(path, last_hdr, f"header key {need} is missing (keys: {sorted(header)}); is "
                                  f"this a 3D TSV export with the TSV header included?")

    def integer(key: str) -> int:
        vals = header[key]
        try:
            v = int(vals[0]) if len(vals) == 1 else int("x")
        except ValueError:
            raise FileFormatError(path, key_line[key], f"{key} must be one integer, got {vals[:3]}") from None
        if v < 0:
            raise FileFormatError(path, key_line[key], f"{key} must not be negative, got {v}")
        return v

    included = header.get("DATA_INCLUDED", ["3D"])
    if included[:1] != ["3D"]:
        raise FileFormatError(path, key_line.get("DATA_INCLUDED"), f"DATA_INCLUDED is {included[:2]}; only 3D "
                              f"exports hold marker positions")
    n_markers = integer("NO_OF_MARKERS")
    if n_markers < 1:
        raise FileFormatError(path, key_line["NO_OF_MARKERS"], "NO_OF_MARKERS is 0: no markers to read")
    n_frames_hdr = integer("NO_OF_FRAMES") if "NO_OF_FRAMES" in header else None
    freq = header["FREQUENCY"]
    if len(freq) != 1:
        raise FileFormatError(path, key_line["FREQUENCY"], f"FREQUENCY must be one value, got {freq[:3]}")
    rate: float | None
    if freq[0].upper() == "EXT":
        rate = None
    else:
        rate = number(freq[0], path, key_line["FREQUENCY"], "FREQUENCY")
        if not rate > 0:
            raise FileFormatError(path, key_line["FREQUENCY"], f"FREQUENCY must be a positive number or EXT, "
                                  f"got {freq[0]!r}")
    labels = tuple(header["MARKER_NAMES"])
    if len(labels) != n_markers or any(not lab for lab in labels):
        raise FileFormatError(path, key_line["MARKER_NAMES"], f"NO_OF_MARKERS is {n_markers} (line "
                              f"{key_line['NO_OF_MARKERS']}) but MARKER_NAMES has {len(labels)} names"
                              + (" (one empty)" if any(not lab for lab in labels) else ""))
    seen: dict[str, int] = {}
    for i, lab in enumerate(labels):
        if lab in seen:
            raise FileFormatError(path, key_line["MARKER_NAMES"], f"marker name {lab!r} is given twice "
                                  f"(markers {seen[lab] + 1} and {i + 1})")
        seen[lab] = i
    if "TRAJECTORY_TYPES" in header and len(header["TRAJECTORY_TYPES"]) != n_markers:
        raise FileFormatError(path, key_line["TRAJECTORY_TYPES"], f"TRAJECTORY_TYPES has "
                              f"{len(header['TRAJECTORY_TYPES'])} entries, NO_OF_MARKERS is {n_markers}")

    ncoord = 3 * n_markers
    # the columns: from the column header line, or by count
    n_fields: int
    col_frame: int | None = None
    col_time: int | None = None
    cols: np.ndarray
    while li < len(lines) and not lines[li].strip():
        li += 1
    if li >= len(lines):
        raise FileFormatError(path, last_hdr, "no data rows after the header")
    first = _trim(_fields(lines[li]))
    if first and first[0] == "Frame":
        names = first
        where: dict[str, int] = {}
        for j, n in enumerate(names):
            if n in where:
                raise FileFormatError(path, li + 1, f"column {n!r} is given twice (columns {where[n] + 1} and {j + 1})")
            where[n] = j
        col_frame = 0
        col_time = where.get("Time")
        want = [f"{lab} {ax}" for lab in labels for ax in "XYZ"]
        lacking = [w for w in want if w not in where]
        if lacking:
            raise FileFormatError(path, li + 1, f"the column header has no {lacking[:3]} column"
                                  f"{'s' if len(lacking) > 1 else ''} (MARKER_NAMES on line "
                                  f"{key_line['MARKER_NAMES']} names {list(labels[:4])}...)")
        known = set(want) | {"Frame", "Time", "SMPTE"} | {f"{lab} Type" for lab in labels}
        other = [n for n in names if n not in known]
        if other:
            raise FileFormatError(path, li + 1, f"unexpected column {other[0]!r} (expected Frame, Time, SMPTE and "
                                  f"'<marker> X/Y/Z/Type' for the MARKER_NAMES)")
        cols = np.array([where[w] for w in want], dtype=int)
        n_fields = len(names)
        li += 1
    else:
        # 3M fields (coordinates only) or 2 + 3M (frame, time, coordinates): from the first row
        if len(first) == ncoord + 2:
            col_frame, col_time = 0, 1
            cols = np.arange(2, 2 + ncoord)
        elif len(first) == ncoord:
            cols = np.arange(ncoord)
        else:
            raise FileFormatError(path, li + 1, f"{len(first)} fields in the first data row; expected {ncoord} "
                                  f"({n_markers} markers x 3) or {ncoord + 2} (Frame, Time and the coordinates)")
        n_fields = len(first)
    data_lines: list[int] = []
    rows: list[list[float]] = []
    colname = {int(c): f"{labels[k // 3]} {'XYZ'[k % 3]}" for k, c in enumerate(cols)}
    if col_frame is not None:
        colname[col_frame] = "Frame"
    if col_time is not None:
        colname[col_time] = "Time"
    for ln in range(li, len(lines)):
        text = lines[ln]
        if not text.strip():
            continue
        f = _fields(text)
        while len(f) > n_fields and f[-1] == "":
            f.pop()
        if len(f) != n_fields:
            raise FileFormatError(path, ln + 1, f"{len(f)} fields, expected {n_fields}")
        row = []
        for j, x in enumerate(f):
            if j in colname:
                row.append(number(x, path, ln + 1, f"field {j + 1} ({colname[j]})"))
            else:
                row.append(math.nan)  # SMPTE / Type columns: not numbers
        rows.append(row)
        data_lines.append(ln)
    if not rows:
        raise FileFormatError(path, li, "no data rows after the header")
    check_last_row(path, lines, ends_nl, data_lines, _fields)
    D = np.asarray(rows, dtype=float)
    T = D.shape[0]
    P = D[:, cols].reshape(T, n_markers, 3)
    P[np.any(np.isnan(P), axis=2) | np.all(P == 0.0, axis=2)] = np.nan

    def increasing(v: np.ndarray, what: str) -> None:
        check_increasing(path, data_lines, v, what)

    if col_frame is not None:
        increasing(D[:, col_frame], "frame number")
    if col_time is not None:
        time = D[:, col_time]
        increasing(time, "time")
        if rate is None:
            if T < 2:
                raise FileFormatError(path, key_line["FREQUENCY"], "FREQUENCY is EXT and a single row gives no rate")
            rate = (T - 1) / float(time[-1] - time[0])
    else:
        if rate is None:
            raise FileFormatError(path, key_line["FREQUENCY"], "FREQUENCY is EXT and there is no Time column: "
                                  "the rate is unknown")
        time = (D[:, col_frame] - D[0, col_frame]) / rate if col_frame is not None else np.arange(T) / rate
    if n_frames_hdr is not None and n_frames_hdr != T:
        warnings.warn(f"{path}, line {key_line['NO_OF_FRAMES']}: NO_OF_FRAMES is {n_frames_hdr} but {T} data "
                      f"rows were read; using the {T} rows", MocapGraphWarning, stacklevel=2)
    return MarkerData(labels, P.reshape(T, ncoord), float(rate), units or "mm", time)
