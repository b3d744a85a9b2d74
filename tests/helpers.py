"""Test helpers shared by the test modules."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np


def numerical_jacobian(f: Callable[[np.ndarray], np.ndarray], x: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """Central differences ∂f/∂x (m, n) at x (n,)."""
    x = np.asarray(x, float)
    f0 = np.asarray(f(x), float)
    J = np.zeros((f0.size, x.size))
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = h
        J[:, i] = (np.asarray(f(x + e), float).ravel() - np.asarray(f(x - e), float).ravel()) / (2 * h)
    return J


def assert_jacobian_matches_fd(f: Callable[[np.ndarray], np.ndarray], J: np.ndarray, x: np.ndarray,
                               rtol: float = 1e-6, h: float = 1e-6) -> None:
    """Assert the analytic Jacobian J equals central differences of f at x.

    The error is relative to the largest Jacobian entry (and at least 1), so zero columns and
    large lever arms are both handled: max|J - J_fd| <= rtol * max(1, max|J|).
    """
    Jn = numerical_jacobian(f, x, h)
    J = np.asarray(J, float)
    assert J.shape == Jn.shape, f"Jacobian shape {J.shape}, finite differences {Jn.shape}"
    scale = max(1.0, float(np.abs(Jn).max()))
    err = float(np.abs(J - Jn).max()) / scale
    i, j = np.unravel_index(np.argmax(np.abs(J - Jn)), J.shape)
    assert err <= rtol, f"Jacobian mismatch {err:.3e} > {rtol:.1e} at ({i}, {j}): {J[i, j]} vs fd {Jn[i, j]}"


def random_segment_matrix(rng: np.random.Generator, n_segments: int) -> np.ndarray:
    """A random valid seed segment matrix with every joint type, sensor type, axis and category.

    The first rows cycle deterministically through all (joint, axis) pairs and all sensor types
    so that every case appears in every draw; the rest are random.
    """
    rows = [[0, 0, 0, 0, 0]]
    cases = [(1, 1), (1, 2), (1, 3), (2, 0), (3, 1), (3, 2), (3, 3), (4, 0)]
    for k in range(1, n_segments):
        if k - 1 < len(cases):
            jt, ax = cases[k - 1]
        else:
            jt = int(rng.integers(1, 5))
            ax = int(rng.integers(1, 4)) if jt in (1, 3) else 0
        parent = int(rng.integers(max(1, k - 3), k + 1))
        cat = 1 + (k % 2) if k <= 8 else int(rng.integers(1, 3))
        sensor = [2, 4, 3, 0][k % 4]
        if sensor == 3 and jt != 3:
            sensor = 2
        rows.append([parent, jt, sensor, ax, cat])
    return np.array(rows)


def write_c3d(path, points, rate: float, labels, units: str | None = None) -> None:
    """Write a C3D fixture with ezc3d in a fresh child process: points (4, M, T) (row 4 the
    residual), rate in Hz, M labels. (ezc3d's writer fails inside a long pytest process once some
    earlier test has run — "Wrong number or type of arguments for overloaded function
    'Parameter_set'" on POINT:UNITS — which reproduces neither alone nor in a plain script; the
    reader under test is unaffected, so the fixture is written where no such state exists.)"""
    import pickle
    import subprocess
    import sys
    import tempfile

    import numpy as np

    with tempfile.NamedTemporaryFile(suffix=".pkl", delete=False) as f:
        pickle.dump((np.asarray(points, float), float(rate), list(labels), str(path), units), f)
    code = ("import pickle, sys, ezc3d\n"
            "pts, rate, labels, path, units = pickle.load(open(sys.argv[1], 'rb'))\n"
            "c = ezc3d.c3d()\n"
            "c['parameters']['POINT']['RATE']['value'] = [rate]\n"
            "c['parameters']['POINT']['LABELS']['value'] = tuple(labels)\n"
            "if units is not None:\n"
            "    c.add_parameter('POINT', 'UNITS', [units])\n"
            "c['data']['points'] = pts\n"
            "c.write(path)\n")
    subprocess.run([sys.executable, "-c", code, f.name], check=True, timeout=120, capture_output=True)


def opensim_ik(path, data, names, q0, weights=None, coordinate_tasks=None):
    """OpenSim's InverseKinematicsSolver on model ``path``: marker weights ``weights`` (marker ->
    weight; None: every marker weight 1), coordinate tasks ``coordinate_tasks`` (coordinate ->
    (target value, weight); None: none), accuracy 1e-8, assembled at frame 1 from ``q0``, then
    tracked; returns (T, n) coordinates ``names``. ``data``: MarkerData; a NaN sample is missing
    (OpenSim leaves that marker out of that frame)."""
    import opensim as osim

    m = osim.Model(str(path))
    s = m.initSystem()
    cs = m.getCoordinateSet()
    P = data.positions()
    seen = [i for i in range(data.n_markers) if np.isfinite(P[:, i]).any()]
    table = osim.TimeSeriesTableVec3()
    table.setColumnLabels([data.labels[i] for i in seen])
    for t in range(data.n_frames):
        row = osim.RowVectorVec3(len(seen))
        for j, i in enumerate(seen):
            row[j] = osim.Vec3(*(P[t, i] if np.isfinite(P[t, i]).all() else [np.nan] * 3))
        table.appendRow(float(data.time[t]), row)
    table.addTableMetaDataString("Units", data.units)
    mw = osim.SetMarkerWeights()
    for n, w in (weights or {}).items():
        mw.cloneAndAppend(osim.MarkerWeight(n, float(w)))
    cref = osim.SimTKArrayCoordinateReference()
    for n, (v, w) in (coordinate_tasks or {}).items():
        cref.push_back(osim.CoordinateReference(n, osim.Constant(float(v))))
        cref.back().setWeight(float(w))
    ik = osim.InverseKinematicsSolver(m, osim.MarkersReference(table, mw), cref, float("inf"))
    ik.setAccuracy(1e-8)
    s.setTime(float(data.time[0]))
    for n, v in zip(names, q0):
        cs.get(n).setValue(s, float(v), False)
    ik.assemble(s)
    out = np.empty((data.n_frames, len(names)))
    for t in range(data.n_frames):
        s.setTime(float(data.time[t]))
        ik.track(s)
        out[t] = [cs.get(n).getValue(s) for n in names]
    return out
