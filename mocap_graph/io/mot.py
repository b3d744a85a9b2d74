"""OpenSim motion / storage files (``.mot``, ``.sto``): coordinates over time.

Layout::

    <name>                       (optional title line)
    key=value                    (version, nRows, nColumns, inDegrees=yes|no, ...)
    free text
    endheader
    time  <name 1>  <name 2> ... (tab- or space-separated labels)
    t     v1        v2      ...

The header keys ``nRows`` and ``nColumns`` (when present) are checked against what follows:
a mismatch is a :class:`~mocap_graph.errors.MocapGraphWarning` (the rows are usable; as for a
TRC's ``NumFrames``); a non-integer value, an ``inDegrees`` other than yes/no/true/false, a
label given twice, a row with the wrong number of fields, a cell that is not a finite number
(``inf``, ``1e400``; a blank or ``NaN`` cell is missing: NaN), a time that does not increase
and a last row cut off without a line end are :class:`~mocap_graph.errors.FileFormatError`
naming the file and line. Labels and cells are tab-separated (empty fields are missing) or,
without tabs, blank-separated. The text is UTF-8, or latin-1 with a warning.

``inDegrees=yes`` means the *rotational* coordinates are in degrees; translations are always in
metres. The reader does not convert anything: :class:`Coordinates` keeps the flag, and the
OpenSim importer's mapping converts with it (it knows which coordinates are rotational).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

import warnings

from ..errors import FileFormatError, MocapGraphWarning
from ._text import check_last_row, number, opensim_header, read_lines, split_fields

__all__ = ["Coordinates", "read_mot"]


@dataclass(frozen=True)
class Coordinates:
    """Coordinate trajectories: ``names`` (n,), ``time`` (T,), ``values`` (T, n),
    ``in_degrees`` (rotational columns in degrees), ``header`` (the key=value pairs)."""

    names: tuple[str, ...]
    time: np.ndarray
    values: np.ndarray
    in_degrees: bool
    header: dict

    @property
    def rate(self) -> float:
        """Sampling rate (Hz) from the median time step (NaN for a single row)."""
        return float(1.0 / np.median(np.diff(self.time))) if self.time.size > 1 else float("nan")

    @property
    def units(self) -> str:
        """Unit of the rotational columns: ``'deg'`` or ``'rad'`` (translations are metres)."""
        return "deg" if self.in_degrees else "rad"

    def column(self, name: str) -> np.ndarray:
        try:
            return self.values[:, self.names.index(name)]
        except ValueError:
            raise KeyError(f"no column {name!r}; columns are {list(self.names)}") from None


_YES, _NO = ("yes", "true", "1"), ("no", "false", "0")


_split = split_fields


def read_mot(path: str | Path) -> Coordinates:
    """Read a ``.mot`` / ``.sto`` file (see the module docstring); errors name the file, line,
    expected and actual value."""
    path = Path(path)
    lines, ends_nl = read_lines(path, "OpenSim .mot/.sto file")
    end, header, header_line = opensim_header(path, lines, "OpenSim .mot/.sto file")
    flag = header.get("inDegrees", "no").lower()
    if flag not in _YES + _NO:
        raise FileFormatError(path, header_line["inDegrees"], f"inDegrees must be yes or no, got {flag!r}")
    in_degrees = flag in _YES
    counts: dict[str, int] = {}
    for key in ("nRows", "nColumns"):
        if key in header:
            try:
                counts[key] = int(header[key])
            except ValueError:
                raise FileFormatError(path, header_line[key], f"{key} must be an integer, got {header[key]!r}") from None
    li = end + 1
    while li < len(lines) and not lines[li].strip():
        li += 1
    if li >= len(lines):
        raise FileFormatError(path, end + 1, "no column labels after 'endheader'")
    names = [n for n in _split(lines[li].strip()) if n]
    if not names or names[0].lower() != "time":
        raise FileFormatError(path, li + 1, f"the first column label must be 'time', got {names[:1]}")
    seen: dict[str, int] = {}
    for j, n in enumerate(names):
        if n in seen:
            raise FileFormatError(path, li + 1, f"column label {n!r} is given twice (columns {seen[n] + 1} and {j + 1})")
        seen[n] = j
    rows = []
    data_lines: list[int] = []
    for ln in range(li + 1, len(lines)):
        t = lines[ln].strip()
        if not t:
            continue
        fields = _split(t)
        if len(fields) != len(names):
            raise FileFormatError(path, ln + 1, f"{len(fields)} fields, expected {len(names)} "
                                  f"(one per label on line {li + 1})")
        rows.append([number(f, path, ln + 1, f"column {j + 1} ({names[j]})") for j, f in enumerate(fields)])
        data_lines.append(ln)
    if not rows:
        raise FileFormatError(path, li + 1, "no data rows after the labels")
    check_last_row(path, lines, ends_nl, data_lines, _split)
    data = np.asarray(rows, float)
    time = data[:, 0]
    if np.any(np.isnan(time)):
        k_nan = int(np.flatnonzero(np.isnan(time))[0])
        raise FileFormatError(path, data_lines[k_nan] + 1, "the time (column 1) is missing")
    bad = np.flatnonzero(np.diff(time) <= 0)
    if bad.size:
        i = int(bad[0])
        raise FileFormatError(path, data_lines[i + 1] + 1, f"time {time[i + 1]:g} does not increase (line "
                              f"{data_lines[i] + 1} has {time[i]:g}); a duplicated or misplaced row?")
    if "nRows" in counts and counts["nRows"] != len(rows):
        warnings.warn(f"{path}, line {header_line['nRows']}: nRows is {counts['nRows']} but {len(rows)} data "
                      f"rows were read; using the {len(rows)} rows", MocapGraphWarning, stacklevel=2)
    if "nColumns" in counts and counts["nColumns"] != len(names):
        warnings.warn(f"{path}, line {header_line['nColumns']}: nColumns is {counts['nColumns']} but "
                      f"{len(names)} columns are labelled", MocapGraphWarning, stacklevel=2)
    return Coordinates(tuple(names[1:]), time, data[:, 1:], in_degrees, header)
