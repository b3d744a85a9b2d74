"""Where the real recordings and reference outputs live, and how to load them.

The files are not part of the package (see ``../shared/data/README.md``). They are looked up in
``$MOCAP_GRAPH_DATA`` if set (and only there), else in ``../shared/data`` relative to the current
directory and to the source checkout. Nothing is downloaded.
"""

from __future__ import annotations

import os
from pathlib import Path

from .errors import DataNotFoundError

__all__ = ["data_path", "data_root", "load_mat"]

_ENV = "MOCAP_GRAPH_DATA"


def _candidates() -> list[Path]:
    env = os.environ.get(_ENV)
    if env:  # an explicit folder is the only place looked in
        return [Path(env)]
    out: list[Path] = []
    out.append(Path.cwd() / ".." / "shared" / "data")
    here = Path(__file__).resolve().parent  # .../mocap_graph
    out.append(here.parent.parent / "shared" / "data")
    return out


def data_root() -> Path:
    """The data folder, or :class:`DataNotFoundError` listing the places looked in."""
    tried = _candidates()
    for c in tried:
        if c.is_dir():
            return c.resolve()
    raise DataNotFoundError(
        "mocap_graph's data folder was not found; looked in: "
        + ", ".join(str(c) for c in tried)
        + f". Set {_ENV} to the folder that holds seed/, reference/, opensim_gait2354/ ...")


def data_path(relative: str) -> Path:
    """Path of a data file, e.g. ``data_path('seed/hand_data.mat')``; clear error if absent."""
    root = data_root()
    p = root / relative
    if not p.exists():
        raise DataNotFoundError(f"data file {relative!r} is not in {root}")
    return p


def load_mat(relative: str) -> dict:
    """Variables of a MAT file from the data folder (``scipy.io.loadmat``, metadata removed)."""
    import scipy.io

    d = scipy.io.loadmat(str(data_path(relative)))
    return {k: v for k, v in d.items() if not k.startswith("__")}
