"""OpenSim motion / storage files (``.mot``, ``.sto``): coordinates over time.

Layout::

    <name>                       (optional title line)
    key=value                    (version, nRows, nColumns, inDegrees=yes|no, ...)
    free text
    endheader
    time  <name 1>  <name 2> ... (tab- or space-separated labels)
    t     v1        v2      ...

``inDegrees=yes`` means the *rotational* coordinates are in degrees; translations are always in
metres. The reader does not convert anything: :class:`Coordinates` keeps the flag, and the
OpenSim importer's mapping converts with it (it knows which coordinates are rotational).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .trc import FileFormatError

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

    def column(self, name: str) -> np.ndarray:
        try:
            return self.values[:, self.names.index(name)]
        except ValueError:
            raise KeyError(f"no column {name!r}; columns are {list(self.names)}") from None


def read_mot(path: str | Path) -> Coordinates:
    """Read a ``.mot`` / ``.sto`` file; errors name the file, line, expected and actual."""
    path = Path(path)
    with open(path, "r", encoding="utf-8", errors="replace") as fh:
        lines = fh.read().splitlines()
    try:
        end = next(i for i, t in enumerate(lines) if t.strip().lower() == "endheader")
    except StopIteration:
        raise FileFormatError(f"{path}: no 'endheader' line; is this an OpenSim .mot/.sto file?") from None
    header: dict[str, str] = {}
    for t in lines[:end]:
        if "=" in t:
            k, v = t.split("=", 1)
            header[k.strip()] = v.strip()
    in_degrees = header.get("inDegrees", "no").lower() in ("yes", "true", "1")
    li = end + 1
    while li < len(lines) and not lines[li].strip():
        li += 1
    if li >= len(lines):
        raise FileFormatError(f"{path}: no column labels after 'endheader' (line {end + 1})")
    sep = "\t" if "\t" in lines[li] else None
    names = [n.strip() for n in lines[li].split(sep) if n.strip()]
    if not names or names[0].lower() != "time":
        raise FileFormatError(f"{path}, line {li + 1}: the first column label must be 'time', got {names[:1]}")
    rows = []
    for ln in range(li + 1, len(lines)):
        t = lines[ln].strip()
        if not t:
            continue
        fields = t.split(sep) if sep else t.split()
        fields = [f for f in fields if f.strip() != ""] if sep is None else [f.strip() for f in fields]
        if len(fields) != len(names):
            raise FileFormatError(f"{path}, line {ln + 1}: {len(fields)} fields, expected {len(names)} "
                                  f"(one per label on line {li + 1})")
        try:
            rows.append([float(f) if f else np.nan for f in fields])
        except ValueError:
            bad = next(f for f in fields if not _is_float(f))
            raise FileFormatError(f"{path}, line {ln + 1}: {bad!r} is not a number") from None
    if not rows:
        raise FileFormatError(f"{path}: no data rows after the labels (line {li + 1})")
    data = np.asarray(rows, float)
    if "nRows" in header and header["nRows"].isdigit() and int(header["nRows"]) != len(rows):
        raise FileFormatError(f"{path}: header says nRows={header['nRows']} but {len(rows)} data rows follow")
    return Coordinates(tuple(names[1:]), data[:, 0], data[:, 1:], in_degrees, header)


def _is_float(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return s == ""
