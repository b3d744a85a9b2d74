"""Read a C3D file with ``ezc3d`` into plain Python/numpy values (labels, points, residuals,
rate, units, first frame).

Imported by :mod:`mocap_graph.io.c3d` for in-process reads, and run as a script (it imports
only numpy and ezc3d, so a child starts fast) when the file must be read where an ``ezc3d``
crash cannot take the caller down: ``python _c3d_child.py <c3d file> <output pickle>``.
"""

from __future__ import annotations

import pickle
import sys

import numpy as np


def raw_from_ezc3d(path: str) -> dict:
    """``{"labels", "points" (4, M, T), "residuals" (M, T) or None, "rate", "units", "first_frame"}``."""
    import ezc3d

    c = ezc3d.c3d(path)
    params = c["parameters"]["POINT"]
    labels = [str(v) for v in params["LABELS"]["value"]]
    k = 2
    while f"LABELS{k}" in params:
        labels += [str(v) for v in params[f"LABELS{k}"]["value"]]
        k += 1
    pts = np.asarray(c["data"]["points"], float)
    res = None
    if "meta_points" in c["data"]:
        r = c["data"]["meta_points"].get("residuals")
        if r is not None and np.size(r):
            res = np.asarray(r, float)[0]
    rate_v = np.ravel(params["RATE"]["value"]) if "RATE" in params else np.zeros(0)
    units_v = params["UNITS"]["value"] if "UNITS" in params else []
    return dict(labels=labels, points=pts, residuals=res,
                rate=float(rate_v[0]) if rate_v.size else float(c["header"]["points"]["frame_rate"]),
                units=str(units_v[0]).strip() if len(units_v) else "mm",
                first_frame=int(c["header"]["points"].get("first_frame", 0)))


def _main(argv: list[str]) -> int:
    src, out = argv[1], argv[2]
    try:
        result: dict = {"ok": raw_from_ezc3d(src)}
    except Exception as exc:  # ezc3d raises RuntimeError/OSError on files it rejects
        result = {"error": f"{type(exc).__name__}: {exc}"}
    with open(out, "wb") as fh:
        pickle.dump(result, fh, protocol=pickle.HIGHEST_PROTOCOL)
    return 0


if __name__ == "__main__":
    sys.exit(_main(sys.argv))
