"""Shared pieces of the text readers (TRC, MOT/STO): opening, decoding, numbers, cut-off rows.

Rules every text reader follows:

- a missing path is :class:`~mocap_graph.errors.DataNotFoundError`; a directory or another
  non-file is :class:`~mocap_graph.errors.FileFormatError`, at once;
- the text is decoded as UTF-8; if that fails it is decoded as latin-1 (every byte is a
  character, so names like ``"Épaule"`` written by a latin-1 exporter come out right) with a
  :class:`~mocap_graph.errors.MocapGraphWarning` naming the first undecodable byte;
- a number is ``[+-]digits[.digits][e[+-]digits]`` (or ``.digits``); a blank field or ``NaN``
  is missing (NaN); ``inf``, ``infinity`` and numbers that overflow a float (``1e400``) are
  errors naming the line and column, as is anything else (``1,5``, ``0x1F``, ``1_0``);
- a file whose last row has no line end and looks shorter than the row before it (fewer
  fields, or fewer digits after the decimal point in its last field) is taken as a copy that
  was cut off: an error naming that line, instead of reading ``12.3`` for ``12.345``.
"""

from __future__ import annotations

import math
import re
import warnings
from pathlib import Path

from ..errors import DataNotFoundError, FileFormatError, MocapGraphWarning

__all__ = ["check_increasing", "check_last_row", "number", "opensim_header", "read_lines", "split_fields"]

_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")


def read_lines(path: Path, what: str) -> tuple[list[str], bool]:
    """``(lines, ends_with_newline)`` of the text file ``path`` (``what``: "TRC file", ...)."""
    if not path.exists():
        raise DataNotFoundError(f"{what} {path} does not exist")
    if path.is_dir():
        raise FileFormatError(path, None, f"is a directory, not a {what}")
    if not path.is_file():
        raise FileFormatError(path, None, f"is not a regular file (a device, socket or pipe?), not a {what}")
    raw = path.read_bytes()
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        warnings.warn(f"{path}, line {line}: not UTF-8 (byte 0x{raw[exc.start]:02X} at offset {exc.start}); "
                      f"decoded as latin-1", MocapGraphWarning, stacklevel=3)
        text = raw.decode("latin-1")
    if text.startswith("\ufeff"):  # a UTF-8 byte-order mark is not part of the first field
        text = text[1:]
    return text.splitlines(), text.endswith(("\n", "\r"))


def number(field: str, path: Path, line: int, column: str) -> float:
    """A finite float, or NaN for a blank / ``NaN`` field; else FileFormatError naming the cell."""
    f = field.strip()
    if f == "" or f.lower() == "nan":
        return math.nan
    if not _NUMBER.fullmatch(f):
        raise FileFormatError(path, line, f"{column} must be a number, got {f[:40]!r}")
    v = float(f)
    if not math.isfinite(v):
        raise FileFormatError(path, line, f"{column} is {f[:40]!r}, which overflows a 64-bit float")
    return v


def check_last_row(path: Path, lines: list[str], ends_with_newline: bool, data_lines: list[int],
                   split) -> None:
    """Raise if the last data row (``data_lines``: 0-based indices of data rows) was cut off."""
    if ends_with_newline or len(data_lines) < 2:
        return
    last, prev = split(lines[data_lines[-1]]), split(lines[data_lines[-2]])
    while last and last[-1].strip() == "":
        last.pop()
    while prev and prev[-1].strip() == "":
        prev.pop()
    short = len(last) < len(prev)
    if not short and last and prev and len(last) == len(prev):
        a, b = last[-1].strip(), prev[-1].strip()
        da = len(a.split(".", 1)[1]) if "." in a else 0
        db = len(b.split(".", 1)[1]) if "." in b else 0
        short = da < db and "e" not in a.lower() and "e" not in b.lower()
    if short:
        raise FileFormatError(path, data_lines[-1] + 1, f"the file ends in this row without a line end and the row "
                              f"is shorter than the one before it ({len(last)} fields vs {len(prev)}, or fewer "
                              f"decimals): a cut-off copy? Complete the row or delete it")


def split_fields(text: str) -> list[str]:
    """Fields of a line of an OpenSim table: tab-separated when it holds a tab, else blanks."""
    return [f.strip() for f in text.split("\t")] if "\t" in text else text.split()


def opensim_header(path: Path, lines: list[str], what: str) -> tuple[int, dict[str, str], dict[str, int]]:
    """``(end, header, header_line)`` of an OpenSim ``.mot``/``.sto`` table: the 0-based index of
    its ``endheader`` line, the ``key=value`` pairs above it and the 1-based line of each key.
    No ``endheader`` is a :class:`FileFormatError` naming ``what`` the file should be."""
    try:
        end = next(i for i, t in enumerate(lines) if t.strip().lower() == "endheader")
    except StopIteration:
        raise FileFormatError(path, None, f"no 'endheader' line; is this an {what}?") from None
    header: dict[str, str] = {}
    header_line: dict[str, int] = {}
    for i, t in enumerate(lines[:end]):
        if "=" in t:
            k, v = t.split("=", 1)
            header[k.strip()] = v.strip()
            header_line[k.strip()] = i + 1
    return end, header, header_line


def check_increasing(path: Path, data_lines: list[int], v, what: str) -> None:
    """Raise a :class:`FileFormatError` naming the line where the column ``v`` (one value per data
    row; ``data_lines`` their 0-based line indices) is missing or does not increase."""
    import numpy as np

    v = np.asarray(v, float)
    miss = np.flatnonzero(np.isnan(v))
    if miss.size:
        raise FileFormatError(path, data_lines[int(miss[0])] + 1, f"the {what} is missing")
    bad = np.flatnonzero(np.diff(v) <= 0)
    if bad.size:
        i = int(bad[0])
        raise FileFormatError(path, data_lines[i + 1] + 1, f"{what} {v[i + 1]:g} does not increase (line "
                              f"{data_lines[i] + 1} has {v[i]:g}); a duplicated or misplaced row?")
