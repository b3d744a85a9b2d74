"""OpenSim TRC marker files (tab-separated text) -> :class:`MarkerData`.

Layout of a TRC file (OpenSim's "PathFileType 4")::

    line 1   PathFileType  4  (X/Y/Z)  <file name>
    line 2   DataRate  CameraRate  NumFrames  NumMarkers  Units  OrigDataRate ...
    line 3   the values of line 2
    line 4   Frame#  Time  <label 1>  <tab>  <tab>  <label 2> ...
    line 5   (empty) (empty) X1 Y1 Z1 X2 Y2 Z2 ...
    line 6+  frame number, time, x y z per marker (an empty field is a gap -> NaN)

What the reader accepts (what OpenSim's own TRC reader accepts, and a little more):

- fields separated by tabs, repeated tabs or spaces in the header lines (lines 2-4; a label
  line with tabs is split on tabs, so a label may contain a space; otherwise on blanks);
  blank trailing fields anywhere;
- data rows split on tabs (an empty field between two tabs is a gap) or, in a file without
  tabs, on blanks; a row may stop early (trailing markers missing): those values are NaN;
- gaps: an empty field, ``NaN``, or a marker whose three coordinates are all exactly 0 (the
  convention of Vicon/Motion Analysis exporters for "not seen"): the whole marker is NaN in
  that frame; a marker with some components missing is missing as a whole;
- UTF-8 text, or latin-1 (with a :class:`~mocap_graph.errors.MocapGraphWarning`).

What it rejects, with a :class:`~mocap_graph.errors.FileFormatError` naming the file and
line (and column): a header without ``DataRate``/``NumMarkers``/``Units``, fewer or more labels
than ``NumMarkers``, a label given twice, a field that is not a number (``inf`` and numbers
that overflow, ``1e400``, included), a row with too many fields, a time that does not
increase, a last row cut off without a line end. A ``NumFrames`` that differs from the rows
read is a :class:`~mocap_graph.errors.MocapGraphWarning` (the rows are usable; the header may
be stale or the file cut at a row boundary).

``Y`` is ``(T, 3 * n_markers)``, marker-major ``[x1 y1 z1 x2 y2 z2 ...]``: the measurement
layout of a model whose position sensors are these markers in this order.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import warnings

from ..errors import DataShapeError, FileFormatError, MocapGraphWarning
from ._text import check_last_row, number, read_lines

__all__ = ["FileFormatError", "MarkerData", "read_trc"]


_UNIT_TO_METRES = {"m": 1.0, "cm": 0.01, "mm": 0.001}


@dataclass(frozen=True)
class MarkerData:
    """Marker trajectories: ``labels`` (M,), ``Y`` (T, 3M) marker-major xyz with NaN for gaps,
    ``rate`` (Hz), ``units`` (``'mm'``, ``'m'``, ...), ``time`` (T,) in seconds."""

    labels: tuple[str, ...]
    Y: np.ndarray
    rate: float
    units: str
    time: np.ndarray

    @property
    def n_frames(self) -> int:
        return int(self.Y.shape[0])

    @property
    def n_markers(self) -> int:
        return len(self.labels)

    @property
    def dt(self) -> float:
        return 1.0 / self.rate

    def positions(self) -> np.ndarray:
        """``(T, M, 3)`` view of ``Y``."""
        return self.Y.reshape(self.n_frames, self.n_markers, 3)

    def select(self, labels: Sequence[str]) -> MarkerData:
        """The markers ``labels`` in that order (e.g. a model's measurement order).

        Raises :class:`DataShapeError` naming the labels that are not in the file.
        """
        labels = list(labels)
        missing = [lab for lab in labels if lab not in self.labels]
        if missing:
            raise DataShapeError(f"markers {missing} are not in the recording; it has {list(self.labels)}")
        idx = [self.labels.index(lab) for lab in labels]
        cols = np.array([[3 * i, 3 * i + 1, 3 * i + 2] for i in idx], dtype=int).ravel()
        return MarkerData(tuple(labels), self.Y[:, cols].copy(), self.rate, self.units, self.time)

    def to_units(self, units: str) -> MarkerData:
        """The same data in ``units`` (``'m'``, ``'cm'`` or ``'mm'``)."""
        if units == self.units:
            return self
        for u in (units, self.units):
            if u not in _UNIT_TO_METRES:
                raise DataShapeError(f"unknown length unit {u!r}; known: {sorted(_UNIT_TO_METRES)}")
        f = _UNIT_TO_METRES[self.units] / _UNIT_TO_METRES[units]
        return MarkerData(self.labels, self.Y * f, self.rate, units, self.time)


_BLANKS = re.compile(r"[ \t]+")


def _header_fields(text: str) -> list[str]:
    """Header keys or values: tabs, repeated tabs and spaces all separate; blanks dropped."""
    return [f for f in _BLANKS.split(text.strip()) if f]


def _row_fields(text: str) -> list[str]:
    """A data row: tab-separated (empty fields are gaps), or blank-separated without tabs."""
    return text.split("\t") if "\t" in text else text.split()


def read_trc(path: str | Path) -> MarkerData:
    """Read a TRC file (see the module docstring for what is accepted and rejected).

    Returns :class:`MarkerData`: labels, ``Y`` (T, 3M) with NaN for gaps, rate (Hz), units,
    time (T,) in seconds (from the Time column; from ``DataRate`` if that column is empty).
    """
    path = Path(path)
    lines, ends_nl = read_lines(path, "TRC file")
    if len(lines) < 5 or not lines[0].lstrip().startswith("PathFileType"):
        first = lines[0][:40] if lines else "(empty file)"
        raise FileFormatError(path, 1, f"a TRC file starts with 'PathFileType' and has 5 header lines, "
                              f"got {first!r} and {len(lines)} lines")
    keys, vals = _header_fields(lines[1]), _header_fields(lines[2])
    header = dict(zip(keys, vals))
    for need in ("DataRate", "NumMarkers", "Units"):
        if need not in header:
            why = "is missing" if need not in keys else "has no value on line 3"
            raise FileFormatError(path, 2, f"header key {need!r} {why} (keys: {keys}, values: {vals})")
    rate = number(header["DataRate"], path, 3, "DataRate")
    if not rate > 0:
        raise FileFormatError(path, 3, f"DataRate must be a positive number, got {header['DataRate']!r}")
    try:
        n_markers = int(header["NumMarkers"])
    except ValueError:
        raise FileFormatError(path, 3, f"NumMarkers must be an integer, got {header['NumMarkers']!r}") from None
    if n_markers < 1:
        raise FileFormatError(path, 3, f"NumMarkers must be at least 1, got {n_markers}")
    n_frames_hdr: int | None = None
    if "NumFrames" in header:
        try:
            n_frames_hdr = int(header["NumFrames"])
        except ValueError:
            raise FileFormatError(path, 3, f"NumFrames must be an integer, got {header['NumFrames']!r}") from None
    units = header["Units"]
    label_fields = ([f.strip() for f in lines[3].split("\t")] if "\t" in lines[3] else lines[3].split())
    if len(label_fields) < 2 or label_fields[0] != "Frame#":
        raise FileFormatError(path, 4, f"expected 'Frame#', 'Time', then the labels, got {lines[3][:40]!r}")
    labels = tuple(f for f in label_fields[2:] if f)
    if len(labels) != n_markers:
        raise FileFormatError(path, 4, f"NumMarkers is {n_markers} (line 3) but {len(labels)} labels are given")
    seen: dict[str, int] = {}
    for i, lab in enumerate(labels):
        if lab in seen:
            raise FileFormatError(path, 4, f"label {lab!r} is given twice (markers {seen[lab] + 1} and {i + 1})")
        seen[lab] = i
    ncol = 3 * n_markers
    rows: list[np.ndarray] = []
    times: list[float] = []
    data_lines: list[int] = []
    for ln in range(5, len(lines)):  # 0-based index 5 = line 6
        text = lines[ln]
        if not text.strip():
            continue
        fields = _row_fields(text)
        data = fields[2:]
        # Trailing empty fields (a tab at the end of the line) are not values.
        while len(data) > ncol and data[-1].strip() == "":
            data.pop()
        if len(data) > ncol:
            raise FileFormatError(path, ln + 1, f"{len(data)} coordinate fields, expected at most "
                                  f"{ncol} ({n_markers} markers x 3)")
        row = np.full(ncol, np.nan)
        for j, f in enumerate(data):
            row[j] = number(f, path, ln + 1, f"field {j + 3} ({labels[j // 3]} {'XYZ'[j % 3]})")
        times.append(number(fields[1], path, ln + 1, "field 2 (Time)") if len(fields) > 1 else np.nan)
        rows.append(row)
        data_lines.append(ln)
    if not rows:
        raise FileFormatError(path, None, "no data rows after the header (line 6 onwards)")
    check_last_row(path, lines, ends_nl, data_lines, _row_fields)
    Y = np.vstack(rows)
    # A marker with a missing component is missing as a whole; all three exactly 0 is "not seen".
    P = Y.reshape(len(rows), n_markers, 3)
    P[np.any(np.isnan(P), axis=2) | np.all(P == 0.0, axis=2)] = np.nan
    time = np.asarray(times)
    if np.all(np.isnan(time)):
        time = np.arange(len(rows)) / rate
    else:
        k = int(np.flatnonzero(np.isnan(time))[0]) if np.any(np.isnan(time)) else -1
        if k >= 0:
            raise FileFormatError(path, data_lines[k] + 1, "field 2 (Time) is empty; give every row a time "
                                  "or none (then time comes from DataRate)")
        bad = np.flatnonzero(np.diff(time) <= 0)
        if bad.size:
            i = int(bad[0])
            raise FileFormatError(path, data_lines[i + 1] + 1, f"time {time[i + 1]:g} does not increase "
                                  f"(line {data_lines[i] + 1} has {time[i]:g}); a duplicated or misplaced row?")
    if n_frames_hdr is not None and n_frames_hdr != len(rows):
        warnings.warn(f"{path}, line 3: NumFrames is {n_frames_hdr} but {len(rows)} data rows were read; "
                      f"using the {len(rows)} rows", MocapGraphWarning, stacklevel=2)
    return MarkerData(labels, P.reshape(len(rows), ncol), float(rate), units, time)
