"""Where the real recordings and reference outputs live, and how to load them.

The files (the toolbox's hand recording ``seed/``, the original's outputs ``reference/``, the
OpenSim, upper-limb and BROAD trials) are not part of the package and are never downloaded.
They live in a folder called ``shared/data`` beside the repository: a checkout at
``<parent>/mocap_graph`` expects them in ``<parent>/shared/data``.

Lookup rule (the first place that qualifies wins):

1. ``$MOCAP_GRAPH_DATA``, if set and non-empty, is the **only** place looked in.
2. Otherwise ``A/shared/data`` for ``A`` = the current directory, then each of its ancestors up
   to the file-system root. Checking ``A/shared/data`` on every ancestor also checks
   ``A/../shared/data`` for each of them, so the repository root, any folder inside it
   (``notebooks/``, ``tests/``, ``examples/``) and a folder that *contains* ``shared/`` all find
   ``<parent>/shared/data``.
3. Then the same walk from the folder holding the installed package (``.../mocap_graph/..``
   and its ancestors): for an editable install, or a virtual environment inside the checkout,
   this finds the data whatever the current directory is.

A folder qualifies if it is a directory holding ``README.md`` or one of the known subfolders
(``seed/``, ``reference/``, ``opensim_gait2354/``, ``upper_limb/``, ``broad/``): a ``shared/data``
that is something else is passed over. When nothing qualifies, :class:`DataNotFoundError` lists
every place looked in and why each was rejected.
"""

from __future__ import annotations

import os
from pathlib import Path

from .errors import DataNotFoundError

__all__ = ["data_path", "data_root", "load_mat"]

_ENV = "MOCAP_GRAPH_DATA"

#: What a data folder holds; one of them is enough (a user may keep only the part they need).
_MARKERS = ("README.md", "seed", "reference", "opensim_gait2354", "upper_limb", "broad")


def _walk(start: Path) -> list[Path]:
    """``A/shared/data`` for ``A`` = ``start`` and each of its ancestors, nearest first."""
    start = Path(os.path.abspath(start))
    return [a / "shared" / "data" for a in (start, *start.parents)]


def _candidates() -> list[Path]:
    """Every place looked in, in order (see the module docstring); no duplicates."""
    env = os.environ.get(_ENV)
    if env:  # an explicit folder is the only place looked in
        return [Path(os.path.abspath(os.path.expanduser(env)))]
    package_parent = Path(__file__).resolve().parent.parent  # the folder holding mocap_graph/
    out: list[Path] = []
    for c in _walk(Path.cwd()) + _walk(package_parent):
        if c not in out:
            out.append(c)
    return out


def _rejection(folder: Path) -> str | None:
    """Why ``folder`` is not a data folder, or None if it is one."""
    if not folder.exists():
        return "missing"
    if not folder.is_dir():
        return "not a folder"
    if not any((folder / m).exists() for m in _MARKERS):
        return "holds none of " + ", ".join(_MARKERS)
    return None


def data_root() -> Path:
    """The data folder (absolute; symbolic links kept), found by the rule of the module docstring.

    Raises :class:`DataNotFoundError` listing every place looked in, with the reason each was
    rejected, and how to name the folder explicitly.
    """
    tried = _candidates()
    reasons: list[str] = []
    for c in tried:
        why = _rejection(c)
        if why is None:
            return Path(os.path.abspath(c))
        reasons.append(f"{c} ({why})")
    if os.environ.get(_ENV):
        how = f"{_ENV} is set, so only that folder was looked in; point it at the folder that holds "
    else:
        how = (f"Put shared/data beside the repository (<parent>/shared/data) or set {_ENV} to "
               "the folder that holds ")
    raise DataNotFoundError(
        "mocap_graph's data folder was not found; looked in: " + "; ".join(reasons)
        + ". " + how + "seed/, reference/, opensim_gait2354/ ...")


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
