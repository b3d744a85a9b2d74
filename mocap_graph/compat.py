"""The original toolbox's functions, names and argument order, on top of the Pythonic API.

A Matlab script ports line by line::

    [map, info, S, R, V] = prepare(segment, mode, dt, datS, datR, datV, ratio);
    [X, Err, S, Res, Pred, Cost] = estimate(Y, x0, S, segment, map, info, R, V);

becomes ::

    map, info, S, R, V = prepare(segment, mode, dt, datS, datR, datV, ratio)
    X, Err, S, Res, Pred, Cost = estimate(Y, x0, S, segment, map, info, R, V)

Arrays are shaped as in the toolbox: ``Y`` (nY, T), ``X`` and ``Err`` (nX, T), ``Res`` (nR, T),
``Pred`` (nY, T), ``Cost`` (1, T), ``S`` (nX, nX) the last frame's covariance. Segment matrices
and index arrays in ``map`` are 1-based. This layer only translates: every algorithm lives in
the modules it calls.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import DataShapeError
from .filters import extended_kalman_filter, gauss_newton_filter
from .model import KinematicModel
from .priors import Priors, compressed_priors
from .residuals import evaluate_residuals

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
    """The toolbox's ``map`` struct: sizes, the estimated ``mode`` and 1-based address arrays.

    ``iX[k]``, ``iY[k]``, ``iR[k]``: 1-based state / measurement / residual rows of segment k
    (empty arrays where none); ``iP``, ``iW``: 1-based indices of the time-varying and constant
    entries; ``iA``: of the active (estimated) entries under ``mode``.
    """

    model: KinematicModel
    mode: int
    nX: int
    nP: int
    nW: int
    nY: int
    nR: int
    iX: tuple[np.ndarray, ...]
    iY: tuple[np.ndarray, ...]
    iR: tuple[np.ndarray, ...]
    iP: np.ndarray
    iW: np.ndarray
    iA: np.ndarray


@dataclass(frozen=True, eq=False)
class ToolboxInfo:
    """The toolbox's ``info`` struct: per state entry ``type`` (1 time-varying, 2 constant) and
    ``spatial`` (1 translational, 2 rotational), plus the entry ``names``."""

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


def make_map(model: KinematicModel, mode: int) -> ToolboxMap:
    """The ``map`` of ``model`` under ``mode``."""
    active = model.active_mask(mode)
    iX, iY, iR = [], [], []
    sens_of = {int(s): i for i, s in enumerate(model.sensor_segments)}
    for k in range(model.n_segments):
        iX.append(np.arange(model.x_start[k], model.x_start[k] + model.x_size[k]) + 1)
        if k in sens_of:
            i = sens_of[k]
            ys, rs = model.sensor_y_rows(i), model.sensor_r_rows(i)
            iY.append(np.arange(ys.start, ys.stop) + 1)
            iR.append(np.arange(rs.start, rs.stop) + 1)
        else:
            iY.append(np.zeros(0, int))
            iR.append(np.zeros(0, int))
    return ToolboxMap(model, int(mode), model.nX, model.nP, model.nW, model.nY, model.nR,
                      tuple(iX), tuple(iY), tuple(iR), model.time_varying_indices + 1,
                      model.constant_indices + 1, np.flatnonzero(active) + 1)


def prepare(segment, mode, dt, datS, datR, datV, ratio):
    """``(map, info, S, R, V)`` from the seed's compressed description (DESIGN §4).

    ``datS``, ``datR``: [constant, time-varying] standard deviations; angular entries divided
    by ``ratio``; ``S = diag(std_S²)``, ``R = diag(dt · std_R²)``, ``V`` diagonal with ``datV²``
    on position rows and ``(datV/ratio)²`` on angular rows.
    """
    model = _model_for(segment)
    mode = int(np.asarray(mode).ravel()[0])
    pr = compressed_priors(model, dt, datS, datR, datV, ratio)
    info = ToolboxInfo(model.state_type.copy(), model.state_spatial.copy(), model.state_names)
    return make_map(model, mode), info, pr.S0, pr.R, pr.V


def residual(y, x, segment, map):
    """``(r, predict, J)`` for one frame: ``r`` (nR,) with NaN on unobserved rows, ``predict``
    (nY,), ``J = ∂r/∂x`` (nR, number of active entries) over the active entries of ``map``."""
    model = _model_for(segment, map)
    y = np.asarray(y, float).ravel()
    x = np.asarray(x, float).ravel()
    ev = evaluate_residuals(model, y[None, :], x[None, :])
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
    """The Gauss-Newton filter (DESIGN §5) -> ``(X, Err, S, Res, Pred, Cost)``, toolbox-shaped."""
    model, Yt, pr = _filter_args(Y, x0, S0, segment, map, R, V)
    return gauss_newton_filter(model, Yt, pr, mode=map.mode).to_toolbox()


def estimate_ekf(Y, x0, S0, segment, map, info, R, V):
    """The EKF (DESIGN §5) -> ``(X, Err, S, Res, Pred, Cost)``, toolbox-shaped."""
    model, Yt, pr = _filter_args(Y, x0, S0, segment, map, R, V)
    return extended_kalman_filter(model, Yt, pr, mode=map.mode).to_toolbox()


def _split_options(options: dict, config_type):
    """Keyword options -> a config dataclass; unknown names raise with the valid ones listed."""
    import dataclasses

    from .errors import OptionError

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
    res = _inc(model, Yt, pr, mode=map.mode, config=_split_options(options, IncrementalConfig))
    return res.filtered.to_toolbox()


from .observability import check as check
