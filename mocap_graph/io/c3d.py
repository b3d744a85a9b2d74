"""C3D marker data through ``ezc3d`` (optional extra ``io``), imported only when used.

``POINT:LABELS`` (and ``LABELS2``, ``LABELS3``... when there are more than 255 points) name the
markers; ``POINT:RATE`` and ``POINT:UNITS`` give the rate and the length unit. A point whose
residual is negative is invalid in the C3D convention: it becomes NaN like ezc3d's own gaps.
Analog channels are not read here.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import DataNotFoundError, require_extra
from .trc import FileFormatError, MarkerData

__all__ = ["read_c3d"]


def read_c3d(path: str | Path, *, strip_prefix: bool = False) -> MarkerData:
    """Read the 3D points of a C3D file as :class:`MarkerData` (``Y`` (T, 3M), NaN for gaps).

    ``strip_prefix``: drop a Vicon subject prefix (``"subject:RASI"`` -> ``"RASI"``) from labels.
    Needs ``ezc3d``: ``pip install 'mocap_graph[io]'``.
    """
    path = Path(path)
    if not path.exists():
        raise DataNotFoundError(f"C3D file {path} does not exist")
    ezc3d = require_extra("ezc3d", "io")
    try:
        c = ezc3d.c3d(str(path))
    except Exception as exc:  # ezc3d raises plain RuntimeError/IOError on corrupt files
        raise FileFormatError(f"{path}: ezc3d could not read it as C3D ({exc})") from exc
    params = c["parameters"]["POINT"]
    labels: list[str] = list(params["LABELS"]["value"])
    k = 2
    while f"LABELS{k}" in params:
        labels += list(params[f"LABELS{k}"]["value"])
        k += 1
    pts = np.asarray(c["data"]["points"], float)  # (4, M, T)
    n_pts = pts.shape[1]
    if len(labels) < n_pts:
        raise FileFormatError(f"{path}: POINT:LABELS has {len(labels)} labels for {n_pts} points")
    labels = [lab.strip() for lab in labels[:n_pts]]
    if strip_prefix:
        labels = [lab.split(":", 1)[1] if ":" in lab else lab for lab in labels]
    xyz = np.transpose(pts[:3], (2, 1, 0)).copy()  # (T, M, 3)
    res = c["data"]["meta_points"].get("residuals") if "meta_points" in c["data"] else None
    if res is not None and np.size(res):
        xyz[np.asarray(res)[0].T < 0] = np.nan
    xyz[np.any(np.isnan(xyz), axis=2)] = np.nan
    rate = float(np.ravel(params["RATE"]["value"])[0])
    units_v = params.get("UNITS", {}).get("value", ["mm"])
    units = str(units_v[0]).strip() if len(units_v) else "mm"
    T = xyz.shape[0]
    first = int(c["header"]["points"].get("first_frame", 0))
    time = (first + np.arange(T)) / rate
    return MarkerData(tuple(labels), xyz.reshape(T, 3 * n_pts), rate, units, time)
