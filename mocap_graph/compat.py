"""The original toolbox's functions, names and argument order, on top of the Pythonic API.

A Matlab script ports line by line::

    [map, info] = prepare(segment, mode);
    ii = map.aY(n):map.aY(n)+2;
    [map, info, S, R, V] = prepare(segment, mode, dt, datS, datR, datV, ratio);
    [X, Err, S, Res, Pred, Cost] = estimate(Y, x0, S, segment, map, info, R, V);

becomes ::

    map, info = prepare(segment, mode)
    ii = slice(map.aY[n] - 1, map.aY[n] + 2)   # n 0-based; the address stays 1-based
    map, info, S, R, V = prepare(segment, mode, dt, datS, datR, datV, ratio)
    X, Err, S, Res, Pred, Cost = estimate(Y, x0, S, segment, map, info, R, V)

Arrays are shaped as in the toolbox: ``Y`` (nY, T), ``X`` and ``Err`` (nX, T), ``Res`` (nR, T),
``Pred`` (nY, T), ``Cost`` (1, T), ``S`` (nX, nX) the last frame's covariance. Segment matrices
and the addresses in ``map`` (``aY``, ``aR``, ``aJ``, ``aP``, ``aW``, 0 = none) are 1-based, as
a Matlab script uses them; Python's indices are 0-based, so a Matlab range ``a:b`` is the slice
``a-1:b``. ``examples/port_example1.py`` and ``port_example2.py`` are the toolbox's two examples
ported this way. This layer only translates: every algorithm lives in the modules it calls.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import overload

import numpy as np

from .errors import DataShapeError, OptionError
from .filters import FilterConfig, extended_kalman_filter, gauss_newton_filter
from .model import Category, KinematicModel
from .priors import Priors, compressed_priors
from .residuals import evaluate_residuals

#: The original's filters: no outlier gating, the seed's additive rotation vector.
_ORIGINAL = FilterConfig(gate=None, rotations="additive")

__all__ = [
    "ToolboxInfo",
    "ToolboxMap",
    "check",
    "estimate",
    "estimate_ekf",
    "estimate_incremental",
    "prepare",
    "residual",
    "smooth",
]


@dataclass(frozen=True, eq=False)
class ToolboxMap:
    """The toolbox's ``map`` struct: where each segment's numbers sit in x, y, r and J.

    Per segment k (arrays of length ``n_segments``, the rows of the segment matrix; 1-based
    addresses, 0 where the segment has none, so a Matlab line ``ii = map.aY(n):map.aY(n)+2``
    becomes ``ii = slice(map.aY[n] - 1, map.aY[n] + 2)`` with ``n`` 0-based):

    - ``active[k]``: 1 when the segment's joint parameters are estimated under ``mode`` (its
      category bit is set in ``mode``: 1 time-varying, 2 constant, 3 both), else 0 (the root, and
      joints whose category is not estimated);
    - ``aY[k]``, ``aR[k]``: first row of the segment's sensor in the measurement vector y and in
      the residual vector r (position 3 / 3 rows, quaternion 4 / 3, goniometer 1 / 1);
    - ``aJ[k]``: first column of the segment's parameters in the Jacobian ``J`` that
      :func:`residual` returns. ``J`` has one column per *active* entry, in state order, so
      under ``mode`` 3 ``aJ[k]`` is the segment's start in x; under ``mode`` 1 (2) it equals
      ``aP[k]`` (``aW[k]``) on the active segments; 0 on inactive segments and the root;
    - ``aP[k]``: first index of the segment's parameters within the time-varying part of x
      (``x[info.type == 1]``, state order), 0 for a constant joint or the root; ``aW[k]``
      likewise within the constant part ``x[info.type == 2]``.

    Sizes: ``nX`` state entries (``nP`` time-varying + ``nW`` constant), ``nY`` measurement rows,
    ``nR`` residual rows, ``nJ`` Jacobian columns (the number of active entries: ``nX`` under
    ``mode`` 3, ``nP`` under 1, ``nW`` under 2). A segment's parameter count is
    ``model.x_size[k]`` (slide, hinge 1; translation, rotation 3).

    Extras of this port (not in the toolbox): ``iX[k]``, ``iY[k]``, ``iR[k]``: all 1-based
    state / measurement / residual rows of segment k (empty where none); ``iP``, ``iW``: 1-based
    state indices of the time-varying and constant entries; ``iA``: of the active entries (the
    columns of ``J``); ``model``: the :class:`~mocap_graph.model.KinematicModel`.
    """

    model: KinematicModel
    mode: int
    active: np.ndarray  #: (N,) 1 estimated under mode, 0 not
    aR: np.ndarray  #: (N,) 1-based first residual row of the segment's sensor, 0 none
    aY: np.ndarray  #: (N,) 1-based first measurement row of the segment's sensor, 0 none
    aJ: np.ndarray  #: (N,) 1-based first Jacobian column of the segment's parameters, 0 inactive
    aP: np.ndarray  #: (N,) 1-based start within the time-varying entries, 0 none
    aW: np.ndarray  #: (N,) 1-based start within the constant entries, 0 none
    nR: int
    nY: int
    nJ: int
    nP: int
    nW: int
    nX: int
    iX: tuple[np.ndarray, ...]
    iY: tuple[np.ndarray, ...]
    iR: tuple[np.ndarray, ...]
    iP: np.ndarray
    iW: np.ndarray
    iA: np.ndarray


@dataclass(frozen=True, eq=False)
class ToolboxInfo:
    """The toolbox's ``info`` struct: per state entry ``type`` (nX,) (1 time-varying, 2 constant)
    and ``spatial`` (nX,) (1 translational: slide, translation; 2 rotational: hinge, rotation),
    plus the entry ``names`` (this port's extra, e.g. ``"seg3.length.x"``)."""

    type: np.ndarray
    spatial: np.ndarray
    names: tuple[str, ...]


def _model_for(segment, map_: ToolboxMap | None = None) -> KinematicModel:
    m = KinematicModel.from_segment_matrix(segment)
    if map_ is not None:
        if not np.array_equal(map_.model.to_segment_matrix(), m.to_segment_matrix()):
            raise DataShapeError("segment does not match the one map was prepared for")
        return map_.model
    return m


def _ro(a) -> np.ndarray:
    out = np.asarray(a, dtype=np.int64)
    out.setflags(write=False)
    return out


def _start_within(subset: np.ndarray, first: int, present: bool) -> int:
    """1-based position of state index ``first`` within the sorted 0-based ``subset``, or 0."""
    if not present:
        return 0
    pos = int(np.searchsorted(subset, first))
    assert pos < subset.size and subset[pos] == first
    return pos + 1


def make_map(model: KinematicModel, mode: int) -> ToolboxMap:
    """The ``map`` of ``model`` under ``mode`` (1, 2 or 3); see :class:`ToolboxMap`."""
    mode = _check_mode(mode)
    active_entry = model.active_mask(mode)
    iA = np.flatnonzero(active_entry)
    tv, const = model.time_varying_indices, model.constant_indices
    n = model.n_segments
    active, aR, aY, aJ, aP, aW = (np.zeros(n, dtype=np.int64) for _ in range(6))
    iX, iY, iR = [], [], []
    sens_of = {int(s): i for i, s in enumerate(model.sensor_segments)}
    for k in range(n):
        x0, size = int(model.x_start[k]), int(model.x_size[k])
        iX.append(_ro(np.arange(x0, x0 + size) + 1))
        if size:
            is_tv = model.category[k] == Category.TIME_VARYING
            active[k] = int(bool(active_entry[x0]))
            aJ[k] = _start_within(iA, x0, bool(active[k]))
            aP[k] = _start_within(tv, x0, bool(is_tv))
            aW[k] = _start_within(const, x0, not is_tv)
        if k in sens_of:
            i = sens_of[k]
            ys, rs = model.sensor_y_rows(i), model.sensor_r_rows(i)
            aY[k], aR[k] = ys.start + 1, rs.start + 1
            iY.append(_ro(np.arange(ys.start, ys.stop) + 1))
            iR.append(_ro(np.arange(rs.start, rs.stop) + 1))
        else:
            iY.append(_ro(np.zeros(0)))
            iR.append(_ro(np.zeros(0)))
    return ToolboxMap(model=model, mode=mode, active=_ro(active), aR=_ro(aR), aY=_ro(aY),
                      aJ=_ro(aJ), aP=_ro(aP), aW=_ro(aW), nR=model.nR, nY=model.nY, nJ=int(iA.size),
                      nP=model.nP, nW=model.nW, nX=model.nX, iX=tuple(iX), iY=tuple(iY),
                      iR=tuple(iR), iP=_ro(tv + 1), iW=_ro(const + 1), iA=_ro(iA + 1))


def _check_mode(mode) -> int:
    """``mode`` as 1, 2 or 3 (a Matlab scalar, 1 x 1 array or float such as 3.0 is accepted)."""
    m = np.asarray(mode)
    ok = m.size == 1 and np.issubdtype(m.dtype, np.number)
    if not ok or float(m.ravel()[0]) not in (1.0, 2.0, 3.0):
        shown = repr(m.ravel()[0].item()) if m.size == 1 else f"an array of shape {m.shape}"
        raise OptionError(
            f"mode must be 1 (time-varying), 2 (constant) or 3 (both), got {shown}; the order is "
            "prepare(segment, mode, dt, datS, datR, datV, ratio)")
    return int(float(m.ravel()[0]))


_NOISE_ARGS = ("dt", "datS", "datR", "datV", "ratio")


@overload
def prepare(segment, mode=3, dt: None = None, datS: None = None, datR: None = None,
            datV: None = None, ratio: None = None) -> tuple[ToolboxMap, ToolboxInfo]: ...


@overload
def prepare(segment, mode, dt, datS, datR, datV, ratio
            ) -> tuple[ToolboxMap, ToolboxInfo, np.ndarray, np.ndarray, np.ndarray]: ...


def prepare(segment, mode=3, dt=None, datS=None, datR=None, datV=None, ratio=None):
    """``[map, info] = prepare(segment, mode)`` or
    ``[map, info, S, R, V] = prepare(segment, mode, dt, datS, datR, datV, ratio)``.

    ``segment``: the N x 5 segment matrix; ``mode``: 1 estimate the time-varying entries, 2 the
    constants, 3 both (default 3: everything is estimated unless the script says otherwise).
    Returns the :class:`ToolboxMap` and :class:`ToolboxInfo` and, when the five noise settings
    are given (all or none; some without the others raises :class:`OptionError` naming the
    missing ones), the priors of the compressed description:

    - ``datS``, ``datR``: [constant, time-varying] standard deviations (the first element is for
      the constants), divided by ``ratio`` on rotational entries (``info.spatial == 2``);
    - ``S = diag(std_S²)`` (nX, nX), ``R = diag(dt · std_R²)`` (nX, nX) (Brownian motion
      ``x_{k+1} = x_k + w_k``);
    - ``V`` (nR, nR) diagonal, ``datV²`` on position rows and ``(datV/ratio)²`` on quaternion and
      goniometer rows.
    """
    model = _model_for(segment)
    mode = _check_mode(mode)
    values = dict(zip(_NOISE_ARGS, (dt, datS, datR, datV, ratio)))
    missing = [k for k, v in values.items() if v is None]
    if 0 < len(missing) < len(_NOISE_ARGS):
        given = [k for k in _NOISE_ARGS if k not in missing]
        raise OptionError(
            f"prepare: the noise settings go together, give all of dt, datS, datR, datV, ratio or "
            f"none; got {', '.join(given)}, missing {', '.join(missing)}")
    info = ToolboxInfo(model.state_type.copy(), model.state_spatial.copy(), model.state_names)
    map_ = make_map(model, mode)
    if missing:
        return map_, info
    pr = compressed_priors(model, dt, datS, datR, datV, ratio)
    return map_, info, pr.S0, pr.R, pr.V


def residual(y, x, segment, map):
    """``(r, predict, J)`` for one frame: ``r`` (nR,) with NaN on unobserved rows, ``predict``
    (nY,), ``J = ∂r/∂x`` (nR, map.nJ) over the active entries of ``map`` in state order (the
    parameters of segment k are columns ``map.aJ[k]-1 : map.aJ[k]-1+model.x_size[k]``)."""
    model = _model_for(segment, map)
    y = np.asarray(y, float).ravel()
    x = np.asarray(x, float).ravel()
    ev = evaluate_residuals(model, y[None, :], x[None, :], rotations="additive")
    J = ev.jacobian[0][:, map.iA - 1]
    return ev.residual[0], ev.prediction[0], J


def _filter_args(Y, x0, S0, segment, map_, R, V):
    model = _model_for(segment, map_)
    Y = np.asarray(Y, float)
    if Y.ndim == 1:
        Y = Y[:, None]
    if Y.ndim != 2 or Y.shape[0] != model.nY:
        raise DataShapeError(
            f"Y has {Y.shape[0] if Y.ndim == 2 else Y.shape} rows, the model expects {model.nY} "
            "(the toolbox layout is nY x T: one column per frame)")
    return model, Y.T, Priors(np.asarray(x0, float).ravel(), S0, R, V)


def estimate(Y, x0, S0, segment, map, info, R, V):
    """The Gauss-Newton filter (the original's ``estimate``) -> ``(X, Err, S, Res, Pred, Cost)``, toolbox-shaped."""
    model, Yt, pr = _filter_args(Y, x0, S0, segment, map, R, V)
    return gauss_newton_filter(model, Yt, pr, mode=map.mode, config=_ORIGINAL).to_toolbox()


def estimate_ekf(Y, x0, S0, segment, map, info, R, V):
    """The EKF (the original's ``estimate_ekf``) -> ``(X, Err, S, Res, Pred, Cost)``, toolbox-shaped."""
    model, Yt, pr = _filter_args(Y, x0, S0, segment, map, R, V)
    return extended_kalman_filter(model, Yt, pr, mode=map.mode, config=_ORIGINAL).to_toolbox()


def _split_options(options: dict, config_type):
    """Keyword options -> a config dataclass; unknown names raise with the valid ones listed."""
    import dataclasses

    names = {f.name for f in dataclasses.fields(config_type)}
    bad = sorted(set(options) - names)
    if bad:
        raise OptionError(f"unknown option(s) {bad}; valid: {sorted(names)}")
    return config_type(**options)


def smooth(Y, x0, S0, segment, map, info, R, V, **options):
    """Batch factor-graph smoother (all frames given all data) -> ``(X, Err, S, Res, Pred, Cost)``
    like :func:`estimate`; ``S`` is the last frame's full-state covariance, ``Cost`` each frame's
    share of the whole-trial objective. ``options`` are :class:`~mocap_graph.graph.SmootherConfig`
    fields (``max_iter``, ``rel_tol``, ``init``, ``robust``, ``verbose`` ...)."""
    from .graph import SmootherConfig
    from .graph import smooth as _smooth

    model, Yt, pr = _filter_args(Y, x0, S0, segment, map, R, V)
    options.setdefault("rotations", "additive")  # the seed's rotation vector, as every compat function
    res = _smooth(model, Yt, pr, mode=map.mode, config=_split_options(options, SmootherConfig))
    return res.estimate.to_toolbox()


def estimate_incremental(Y, x0, S0, segment, map, info, R, V, **options):
    """Incremental factor-graph solver -> the *filtered* ``(X, Err, S, Res, Pred, Cost)`` (each
    frame given the data up to it), like :func:`estimate`. ``options`` are
    :class:`~mocap_graph.graph.IncrementalConfig` fields (``lag``, ``max_iter`` ...). The Pythonic
    :func:`mocap_graph.graph.estimate_incremental` also returns the final smoothed result."""
    from .graph import IncrementalConfig
    from .graph import estimate_incremental as _inc

    model, Yt, pr = _filter_args(Y, x0, S0, segment, map, R, V)
    options.setdefault("rotations", "additive")  # the seed's rotation vector, as every compat function
    res = _inc(model, Yt, pr, mode=map.mode, config=_split_options(options, IncrementalConfig))
    return res.filtered.to_toolbox()


from .observability import check as check
