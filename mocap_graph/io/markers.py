"""One entry point for marker files: :func:`read_markers` picks the reader by extension.

============  ==============================================  =====================
extension     reader                                          units from
============  ==============================================  =====================
``.trc``      :func:`~mocap_graph.io.read_trc` (OpenSim)       the ``Units`` field
``.c3d``      :func:`~mocap_graph.io.read_c3d` (``ezc3d``)     ``POINT:UNITS``
``.tsv``      :func:`~mocap_graph.io.read_tsv` (Qualisys)      mm unless stated
``.csv``      :func:`~mocap_graph.io.read_csv_markers`         column names or ``units=``
============  ==============================================  =====================

The extension is matched case-insensitively; any other is a
:class:`~mocap_graph.errors.FileFormatError` listing the known ones.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from ..errors import FileFormatError, OptionError
from .trc import MarkerData

__all__ = ["read_markers", "MARKER_EXTENSIONS"]

MARKER_EXTENSIONS = (".c3d", ".csv", ".trc", ".tsv")


def read_markers(path: str | Path, *, markers: Sequence[str] | None = None, units: str | None = None,
                 rate: float | None = None) -> MarkerData:
    """Read a marker file (``.trc``, ``.c3d``, ``.tsv``, ``.csv``) as :class:`MarkerData`.

    ``markers``: keep these labels in this order (:meth:`MarkerData.select`; a
    :class:`~mocap_graph.errors.DataShapeError` lists the labels the file lacks).
    ``units`` / ``rate``: for a CSV whose names do not state the unit or that has no time
    column (see :func:`~mocap_graph.io.read_csv_markers`); for a TSV, ``units`` replaces QTM's
    mm (the file does not state it) and ``rate`` is refused. TRC and C3D state both, so
    giving either for them is an :class:`~mocap_graph.errors.OptionError`.
    """
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in MARKER_EXTENSIONS:
        raise FileFormatError(path, None, f"unknown marker file extension {path.suffix or '(none)'!r}; "
                              f"known: {', '.join(MARKER_EXTENSIONS)}")
    data: MarkerData
    if ext in (".trc", ".c3d"):
        given = [k for k, v in (("units", units), ("rate", rate)) if v is not None]
        if given:
            raise OptionError(f"{' and '.join(given)} cannot be given for a {ext} file (it states its own "
                              f"units and rate): {path}")
        if ext == ".trc":
            from .trc import read_trc

            data = read_trc(path)
        else:
            from .c3d import read_c3d

            data = read_c3d(path)
    elif ext == ".tsv":
        if rate is not None:
            raise OptionError(f"rate cannot be given for a .tsv file (its FREQUENCY states it): {path}")
        from .tsv import read_tsv

        data = read_tsv(path, units=units)
    else:
        from .csv_markers import read_csv_markers

        data = read_csv_markers(path, units=units, rate=rate)
    if markers is not None:
        data = data.select(markers)
    return data
