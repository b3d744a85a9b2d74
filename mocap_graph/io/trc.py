"""OpenSim TRC marker files (tab-separated text) -> :class:`MarkerData`.

Layout of a TRC file (OpenSim's "PathFileType 4")::

    line 1   PathFileType  4  (X/Y/Z)  <file name>
    line 2   DataRate  CameraRate  NumFrames  NumMarkers  Units  OrigDataRate ...
    line 3   the values of line 2
    line 4   Frame#  Time  <label 1>  <tab>  <tab>  <label 2> ...
    line 5   (empty) (empty) X1 Y1 Z1 X2 Y2 Z2 ...
    line 6+  frame number, time, x y z per marker (an empty field is a gap -> NaN)

Rows may stop early (trailing markers missing): the missing values are NaN as well.
``Y`` is ``(T, 3 * n_markers)``, marker-major ``[x1 y1 z1 x2 y2 z2 ...]``: the measurement
layout of a model whose position sensors are these markers in this order.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import DataShapeError, MocapGraphError

__all__ = ["FileFormatError", "MarkerData", "read_trc"]


class FileFormatError(MocapGraphError, ValueError):
    """A data file does not follow its format; the message names the file, line and field."""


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


def _float(field: str, path: Path, line: int, what: str) -> float:
    field = field.strip()
    if field == "" or field.lower() == "nan":
        return np.nan
    try:
        return float(field)
    except ValueError:
        raise FileFormatError(f"{path}, line {line}: {what} must be a number, got {field!r}") from None


def read_trc(path: str | Path) -> MarkerData:
    """Read a TRC file. Gaps (empty fields, or rows that end early) become NaN.

    Errors name the file and line: a header without ``DataRate``/``NumMarkers``/``Units``,
    fewer labels than ``NumMarkers``, a non-numeric field, a row with too many fields.
    """
    path = Path(path)
    with open(path, "r", encoding="utf-8", errors="replace") as fh:
        lines = fh.read().splitlines()
    if len(lines) < 5 or not lines[0].startswith("PathFileType"):
        first = lines[0][:40] if lines else "(empty file)"
        raise FileFormatError(f"{path}, line 1: a TRC file starts with 'PathFileType', got {first!r}")
    keys = lines[1].split("\t")
    vals = lines[2].split("\t")
    header = {k.strip(): v.strip() for k, v in zip(keys, vals)}
    for need in ("DataRate", "NumMarkers", "Units"):
        if need not in header:
            raise FileFormatError(f"{path}, line 2: header key {need!r} is missing (keys: {[k.strip() for k in keys]})")
    rate = _float(header["DataRate"], path, 3, "DataRate")
    if not np.isfinite(rate) or rate <= 0:
        raise FileFormatError(f"{path}, line 3: DataRate must be a positive number, got {header['DataRate']!r}")
    try:
        n_markers = int(header["NumMarkers"])
    except ValueError:
        raise FileFormatError(f"{path}, line 3: NumMarkers must be an integer, got {header['NumMarkers']!r}") from None
    units = header["Units"]
    label_fields = lines[3].split("\t")
    if len(label_fields) < 2 or label_fields[0].strip() != "Frame#":
        raise FileFormatError(f"{path}, line 4: expected 'Frame#<tab>Time<tab>labels...', got {lines[3][:40]!r}")
    labels = tuple(f.strip() for f in label_fields[2:] if f.strip())
    if len(labels) != n_markers:
        raise FileFormatError(f"{path}, line 4: NumMarkers is {n_markers} (line 3) but {len(labels)} labels are given")
    ncol = 3 * n_markers
    rows: list[np.ndarray] = []
    times: list[float] = []
    for ln in range(5, len(lines)):  # 0-based index 5 = line 6
        text = lines[ln]
        if not text.strip():
            continue
        fields = text.split("\t")
        data = fields[2:]
        # Trailing empty fields (a tab at the end of the line) are not values.
        while len(data) > ncol and data[-1].strip() == "":
            data.pop()
        if len(data) > ncol:
            raise FileFormatError(f"{path}, line {ln + 1}: {len(data)} coordinate fields, expected at most "
                                  f"{ncol} ({n_markers} markers x 3)")
        row = np.full(ncol, np.nan)
        for j, f in enumerate(data):
            row[j] = _float(f, path, ln + 1, f"field {j + 3} ({labels[j // 3]} {'XYZ'[j % 3]})")
        times.append(_float(fields[1], path, ln + 1, "Time") if len(fields) > 1 else np.nan)
        rows.append(row)
    if not rows:
        raise FileFormatError(f"{path}: no data rows after the header (line 6 onwards)")
    Y = np.vstack(rows)
    # A marker with a missing component is missing as a whole (DESIGN §3: first value NaN).
    P = Y.reshape(len(rows), n_markers, 3)
    P[np.any(np.isnan(P), axis=2)] = np.nan
    time = np.asarray(times)
    if np.any(np.isnan(time)):
        time = np.arange(len(rows)) / rate
    return MarkerData(labels, P.reshape(len(rows), ncol), float(rate), units, time)
