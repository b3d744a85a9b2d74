"""OpenSim ``.sto`` quaternion tables (OpenSense orientations) -> :class:`OrientationData`.

Layout, as OpenSim's ``STOFileAdapterQuaternion`` writes it::

    DataRate=100.000000          (key=value lines; DataRate and DataType are read)
    DataType=Quaternion
    version=3
    OpenSimVersion=4.1
    endheader
    time<TAB>pelvis_imu<TAB>femur_r_imu ...
    0<TAB>0.998,0.01,0.05,-0.02<TAB>1,0,0,0 ...

Each column is one sensor; each cell is ``w,x,y,z`` (scalar first, OpenSim's
``SimTK::Quaternion`` order, the library's convention too). A blank cell, ``NaN`` components or
the all-zero quaternion (what some exporters write for "no sample") are missing: NaN in all four
components. A quaternion whose norm differs from 1 by more than 1e-3 is kept as read, with a
:class:`~mocap_graph.errors.MocapGraphWarning` naming the first one.

The rate is ``DataRate`` when the header has it, else ``(T - 1) / (t[-1] - t[0])`` (NaN for a
single row).

Errors (:class:`~mocap_graph.errors.FileFormatError` naming the file and line): no
``endheader``, a ``DataType`` other than ``Quaternion``, a first label other than ``time``, a
label given twice, a row with the wrong number of cells, a cell without exactly 4 numbers, a
non-finite number, a time missing or not increasing, a bad ``DataRate``, a last row cut off.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import DataShapeError, FileFormatError, MocapGraphWarning
from ._text import check_last_row, number, opensim_header, read_lines, split_fields

__all__ = ["OrientationData", "read_sto_quaternions"]


@dataclass(frozen=True)
class OrientationData:
    """Sensor orientations: ``labels`` (S,), ``Q`` (T, 4S) with ``[w x y z]`` per sensor
    (sensor-major, NaN for a missing sample), ``time`` (T,) in seconds, ``rate`` (Hz)."""

    labels: tuple[str, ...]
    Q: np.ndarray
    time: np.ndarray
    rate: float

    @property
    def n_frames(self) -> int:
        return int(self.Q.shape[0])

    @property
    def n_sensors(self) -> int:
        return len(self.labels)

    def quaternions(self) -> np.ndarray:
        """``(T, S, 4)`` view of ``Q``."""
        return self.Q.reshape(self.n_frames, self.n_sensors, 4)

    def select(self, labels: list[str] | tuple[str, ...]) -> OrientationData:
        """The sensors ``labels`` in that order; :class:`DataShapeError` names those not in the file."""
        labels = list(labels)
        missing = [lab for lab in labels if lab not in self.labels]
        if missing:
            raise DataShapeError(f"sensors {missing} are not in the recording; it has {list(self.labels)}")
        idx = [self.labels.index(lab) for lab in labels]
        cols = np.array([[4 * i + k for k in range(4)] for i in idx], dtype=int).ravel()
        return OrientationData(tuple(labels), self.Q[:, cols].copy(), self.time, self.rate)


_split = split_fields


def read_sto_quaternions(path: str | Path) -> OrientationData:
    """Read an OpenSim quaternion ``.sto`` table (see the module docstring).

    Returns :class:`OrientationData` (``Q`` (T, 4S), ``[w x y z]`` per sensor, NaN for gaps).
    """
    path = Path(path)
    lines, ends_nl = read_lines(path, "OpenSim quaternion .sto file")
    end, header, hline = opensim_header(path, lines, "OpenSim .sto file")
    if "DataType" in header and header["DataType"].lower() != "quaternion":
        raise FileFormatError(path, hline["DataType"], f"DataType is {header['DataType']!r}, expected Quaternion "
                              f"(an orientation table); coordinates are read by read_mot")
    rate_hdr: float | None = None
    if "DataRate" in header:
        rate_hdr = number(header["DataRate"], path, hline["DataRate"], "DataRate")
        if not rate_hdr > 0:
            raise FileFormatError(path, hline["DataRate"], f"DataRate must be a positive number, got "
                                  f"{header['DataRate']!r}")
    li = end + 1
    while li < len(lines) and not lines[li].strip():
        li += 1
    if li >= len(lines):
        raise FileFormatError(path, end + 1, "no column labels after 'endheader'")
    names = [n for n in _split(lines[li].strip()) if n]
    if not names or names[0].lower() != "time":
        raise FileFormatError(path, li + 1, f"the first column label must be 'time', got {names[:1]}")
    if len(names) < 2:
        raise FileFormatError(path, li + 1, "no sensor columns after 'time'")
    seen: dict[str, int] = {}
    for j, n in enumerate(names):
        if n in seen:
            raise FileFormatError(path, li + 1, f"column label {n!r} is given twice (columns {seen[n] + 1} and {j + 1})")
        seen[n] = j
    S = len(names) - 1
    times: list[float] = []
    rows: list[np.ndarray] = []
    data_lines: list[int] = []
    for ln in range(li + 1, len(lines)):
        t = lines[ln].strip()
        if not t:
            continue
        cells = [c.strip() for c in lines[ln].split("\t")]
        while len(cells) > len(names) and cells[-1] == "":
            cells.pop()
        if len(cells) != len(names):
            raise FileFormatError(path, ln + 1, f"{len(cells)} tab-separated cells, expected {len(names)} "
                                  f"(time and one w,x,y,z cell per sensor on line {li + 1})")
        times.append(number(cells[0], path, ln + 1, "column 1 (time)"))
        row = np.full(4 * S, np.nan)
        for s, cell in enumerate(cells[1:]):
            if cell == "" or cell.lower() == "nan":
                continue
            parts = cell.split(",")
            if len(parts) != 4:
                raise FileFormatError(path, ln + 1, f"column {s + 2} ({names[s + 1]}) must be 'w,x,y,z' (4 numbers), "
                                      f"got {len(parts)} in {cell[:60]!r}")
            for k, p in enumerate(parts):
                row[4 * s + k] = number(p, path, ln + 1, f"column {s + 2} ({names[s + 1]}) component {'wxyz'[k]}")
        rows.append(row)
        data_lines.append(ln)
    if not rows:
        raise FileFormatError(path, li + 1, "no data rows after the labels")
    check_last_row(path, lines, ends_nl, data_lines, _split)
    time = np.asarray(times)
    if np.any(np.isnan(time)):
        k = int(np.flatnonzero(np.isnan(time))[0])
        raise FileFormatError(path, data_lines[k] + 1, "the time (column 1) is missing")
    bad = np.flatnonzero(np.diff(time) <= 0)
    if bad.size:
        i = int(bad[0])
        raise FileFormatError(path, data_lines[i + 1] + 1, f"time {time[i + 1]:g} does not increase (line "
                              f"{data_lines[i] + 1} has {time[i]:g}); a duplicated or misplaced row?")
    Q = np.vstack(rows)
    T = Q.shape[0]
    Qs = Q.reshape(T, S, 4)
    Qs[np.any(np.isnan(Qs), axis=2) | np.all(Qs == 0.0, axis=2)] = np.nan
    norm = np.linalg.norm(Qs, axis=2)
    off = np.argwhere(np.isfinite(norm) & (np.abs(norm - 1.0) > 1e-3))
    if off.size:
        f, s = (int(x) for x in off[0])
        warnings.warn(f"{path}, line {data_lines[f] + 1}: sensor {names[s + 1]!r} has a quaternion of norm "
                      f"{norm[f, s]:.6g} ({len(off)} samples off unit norm by more than 1e-3); kept as read",
                      MocapGraphWarning, stacklevel=2)
    if rate_hdr is not None:
        rate = float(rate_hdr)
    elif T > 1:
        rate = (T - 1) / float(time[-1] - time[0])
    else:
        rate = math.nan
    return OrientationData(tuple(names[1:]), Q, time, rate)
