"""An initial state from the markers, so nobody sets ``x0`` by hand.

1. **Root body** (:func:`root_body`): from the tree's root, follow the chain of single children
   until a segment carries markers or branches (OpenSim's pelvis or thorax: the translation and
   the three hinges of the free joint, then the body). Its *root entries* are the time-varying
   entries of that chain; its *root markers* are the markers attached to it (and, if fewer
   than 3 are seen, those of its first descendants that carry markers).
2. **Rigid fit** (:func:`fit_root`): in the first frame where at least 3 root markers are seen,
   the least-squares rigid transform (Kabsch, :func:`mocap_graph.mapping.kabsch`) of their
   model positions at ``x0`` onto the data gives the body's pose; the root entries are then
   solved for by least squares on those markers (``scipy.optimize.least_squares``), started from
   every combination of the root hinges at 0, ±90° and 180° whose orientation is nearest the
   rigid fit's (so a subject facing any way, in any up axis, is found).
3. **Joint angles** (:func:`initial_state`): the Gauss-Newton filter (time-varying entries only,
   constants at ``x0``) is run on that frame repeated ``repeats`` times, started at the fitted
   root pose; its last estimate is the initial state.
"""

from __future__ import annotations

import itertools

import numpy as np

from .errors import DataShapeError, OptionError
from .kinematics import forward_kinematics, quat_to_rotmat
from .model import JointType, KinematicModel, SensorType
from .priors import Priors

__all__ = ["RootFit", "fit_root", "initial_state", "marker_columns", "marker_segments", "root_body"]


def marker_segments(model: KinematicModel) -> np.ndarray:
    """Segment index of each position sensor, in measurement order."""
    segs = np.asarray(model.sensor_segments, int)
    return segs[np.asarray(model.sensor, int)[segs] == SensorType.POSITION]


def _position_sensors(model: KinematicModel) -> np.ndarray:
    """Sensor indices (measurement order) of the position sensors."""
    segs = np.asarray(model.sensor_segments, int)
    return np.flatnonzero(np.asarray(model.sensor, int)[segs] == SensorType.POSITION)


def marker_columns(model: KinematicModel, *, residual: bool = False) -> np.ndarray:
    """(M, 3) the columns of ``Y`` (or, ``residual=True``, of the residual) holding each
    position sensor's x, y, z, in measurement order (other sensors may sit in between)."""
    start = model.r_start if residual else model.y_start
    sens = _position_sensors(model)
    return (np.asarray(start, int)[sens][:, None] + np.arange(3)[None, :]).astype(int)


def _children(model: KinematicModel) -> list[list[int]]:
    kids: list[list[int]] = [[] for _ in range(model.n_segments)]
    for k in range(model.n_segments):
        p = int(model.parent[k])
        if p >= 0:
            kids[p].append(k)
    return kids


def root_body(model: KinematicModel) -> tuple[int, np.ndarray, np.ndarray]:
    """``(segment, root_entries, root_markers)``: the root body's segment index, the
    time-varying state indices of the chain from the root to it, and the indices (in
    measurement order) of the position sensors attached to it (module docstring, step 1)."""
    kids = _children(model)
    msegs = marker_segments(model)
    is_marker = np.zeros(model.n_segments, bool)
    is_marker[msegs] = True
    is_leaf_marker = is_marker & np.array([not kids[k] for k in range(model.n_segments)])
    roots = [k for k in range(model.n_segments) if model.parent[k] < 0]
    cur = roots[0]
    chain = [cur]
    while True:
        body_kids = [c for c in kids[cur] if not is_leaf_marker[c]]
        has_markers = any(is_leaf_marker[c] for c in kids[cur]) or is_marker[cur]
        if has_markers or len(body_kids) != 1:
            break
        cur = body_kids[0]
        chain.append(cur)
    entries = [i for k in chain for i in range(int(model.x_start[k]), int(model.x_start[k] + model.x_size[k]))
               if model.state_type[i] == 1]
    markers = [j for j, s in enumerate(msegs) if int(model.parent[s]) == cur or s == cur]
    return cur, np.array(entries, int), np.array(markers, int)


def _descendant_markers(model: KinematicModel, body: int) -> list[int]:
    """Position sensors (measurement order) in the subtree of ``body``, nearest first."""
    kids = _children(model)
    depth = {body: 0}
    order = [body]
    for k in order:
        for c in kids[k]:
            depth[c] = depth[k] + 1
            order.append(c)
    msegs = marker_segments(model)
    found = [(depth[int(s)], j) for j, s in enumerate(msegs) if int(s) in depth]
    return [j for _, j in sorted(found)]


class RootFit:
    """Result of :func:`fit_root`: ``x`` (nX,) the state with the root entries fitted,
    ``frame`` the frame used, ``markers`` the sensors used, ``rms`` their RMS residual (model
    units), ``R``/``t`` the rigid fit (model points at ``x0`` -> data)."""

    def __init__(self, x: np.ndarray, frame: int, markers: np.ndarray, rms: float, R: np.ndarray,
                 t: np.ndarray) -> None:
        self.x, self.frame, self.markers, self.rms, self.R, self.t = x, frame, markers, rms, R, t


def _marker_points(model: KinematicModel, x: np.ndarray, msegs: np.ndarray) -> np.ndarray:
    return forward_kinematics(model, x).p_world_segment[0][msegs]


def fit_root(model: KinematicModel, x0, Y) -> RootFit:
    """Fit the root entries of ``x0`` (nX,) to the markers of ``Y`` (T, nY) (module docstring,
    step 2). Raises :class:`~mocap_graph.errors.DataShapeError` when no frame shows 3 markers of
    the root body and its descendants."""
    from scipy.optimize import least_squares

    from .mapping import kabsch

    x0 = np.asarray(x0, float).ravel().copy()
    Y = np.asarray(Y, float)
    msegs = marker_segments(model)
    body, entries, own = root_body(model)
    P = Y[:, marker_columns(model)]
    seen = np.all(np.isfinite(P), axis=2)
    # root markers; if fewer than 3 are ever seen together, add the nearest descendants' markers
    use = list(own)
    for j in _descendant_markers(model, body):
        if seen[:, use].sum(axis=1).max(initial=0) >= 3:
            break
        if j not in use:
            use.append(j)
    use_a = np.array(use, int)
    n_seen = seen[:, use_a].sum(axis=1) if use_a.size else np.zeros(Y.shape[0], int)
    ok = np.flatnonzero(n_seen >= 3)
    if ok.size == 0:
        names = model.sensor_names()
        raise DataShapeError(f"no frame shows 3 markers of the root body {model.names[body]!r} "
                             f"(markers tried: {[names[j] for j in use]}); the root cannot be located")
    frame = int(ok[np.argmax(n_seen[ok] >= n_seen[ok].max())])  # first frame with the most seen
    obs = use_a[seen[frame, use_a]]
    B = P[frame, obs]
    A = _marker_points(model, x0, msegs[obs])
    R, t = kabsch(A, B)
    if entries.size == 0:
        return RootFit(x0, frame, obs, float(np.sqrt(np.mean((A - B) ** 2))), R, t)
    q_body0 = forward_kinematics(model, x0).q_world_segment[0, body]
    R_target = R @ quat_to_rotmat(q_body0)
    hinges = [i for i in entries if model.joint[_segment_of(model, i)] == JointType.HINGE]
    trans = [i for i in entries if model.state_spatial[i] == 1]
    starts = []
    for combo in itertools.product((0.0, np.pi / 2, np.pi, -np.pi / 2), repeat=min(len(hinges), 3)):
        xs = x0.copy()
        for i, a in zip(hinges[:3], combo):
            xs[i] = x0[i] + a
        q = forward_kinematics(model, xs).q_world_segment[0, body]
        Rb = quat_to_rotmat(q)
        err = np.arccos(np.clip((np.trace(R_target.T @ Rb) - 1) / 2, -1, 1))
        starts.append((err, xs))
    starts.sort(key=lambda s: s[0])

    def resid(v: np.ndarray) -> np.ndarray:
        x = x0.copy()
        x[entries] = v
        return (_marker_points(model, x, msegs[obs]) - B).ravel()

    best = None
    for _, xs in starts[:3]:
        # put the centroid in place through the translation entries before descending
        xs = xs.copy()
        if trans:
            c_model = _marker_points(model, xs, msegs[obs]).mean(axis=0)
            shift = B.mean(axis=0) - c_model
            base = resid(xs[entries])
            for i in trans:  # a translation entry moves the markers along its world axis
                xt = xs.copy()
                xt[i] += 1.0
                xe = x0.copy()
                xe[entries] = xt[entries]
                d = (_marker_points(model, xe, msegs[obs]) - B).ravel() - base
                axis_w = d.reshape(-1, 3).mean(axis=0)
                n2 = float(axis_w @ axis_w)
                if n2 > 1e-12:
                    xs[i] += float(axis_w @ shift) / n2
        sol = least_squares(resid, xs[entries], method="lm", max_nfev=200 * (entries.size + 1))
        if best is None or sol.cost < best.cost:
            best = sol
    assert best is not None
    x = x0.copy()
    x[entries] = best.x
    x = _canonical_hinges(model, x, hinges, msegs[obs])
    rms = float(np.sqrt(2 * best.cost / max(best.fun.size, 1)))
    return RootFit(x, frame, obs, rms, R, t)


def _canonical_hinges(model: KinematicModel, x: np.ndarray, hinges: list, segs: np.ndarray) -> np.ndarray:
    """The same root pose with its hinge angles in (-180°, 180°] and, for three hinges, the
    middle one in [-90°, 90°]: ``(a, b, c)`` and ``(a + π, π - b, c + π)`` give the same
    orientation for three consecutive distinct axes; the alternative is taken only if the
    markers ``segs`` do not move (checked with the forward kinematics)."""
    def wrap(v: float) -> float:
        return float((v + np.pi) % (2 * np.pi) - np.pi)

    p0 = _marker_points(model, x, segs)
    y = x.copy()
    for i in hinges:
        y[i] = wrap(y[i])
    if np.max(np.abs(_marker_points(model, y, segs) - p0)) > 1e-9 * max(1.0, float(np.abs(p0).max())):
        return x
    if len(hinges) == 3 and abs(y[hinges[1]]) > np.pi / 2:
        z = y.copy()
        z[hinges[0]] = wrap(z[hinges[0]] + np.pi)
        z[hinges[1]] = wrap(np.pi - z[hinges[1]])
        z[hinges[2]] = wrap(z[hinges[2]] + np.pi)
        if np.max(np.abs(_marker_points(model, z, segs) - p0)) <= 1e-9 * max(1.0, float(np.abs(p0).max())):
            return z
    return y


def _segment_of(model: KinematicModel, i: int) -> int:
    """The segment whose joint holds state entry ``i``."""
    return int(np.repeat(np.arange(model.n_segments), model.x_size)[i])


def initial_state(model: KinematicModel, priors: Priors, Y, *, repeats: int = 5) -> tuple[np.ndarray, RootFit]:
    """Initial state (nX,) for trial ``Y`` (T, nY): the root fitted to the markers, then the
    Gauss-Newton filter on the root fit's frame repeated ``repeats`` times (module docstring).
    ``priors`` supplies the constants (``x0``) and the spreads; returns ``(x, root_fit)``."""
    import warnings

    from .errors import MocapGraphWarning
    from .filters import FilterConfig, run_filter

    if repeats < 1:
        raise OptionError(f"repeats must be >= 1, got {repeats}")
    rf = fit_root(model, priors.x0, Y)
    Y1 = np.repeat(np.asarray(Y, float)[rf.frame:rf.frame + 1], repeats, axis=0)
    pr = Priors(rf.x, priors.S0, priors.R, priors.V)
    with warnings.catch_warnings():  # a repeated frame is not a recording: doubts are expected
        warnings.simplefilter("ignore", MocapGraphWarning)
        out = run_filter(model, Y1, pr, mode=1, config=FilterConfig(gate=None, warn=False))
    x = out.X[-1].copy()
    if not np.all(np.isfinite(x)):
        x = rf.x
    return x, rf
