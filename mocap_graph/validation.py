"""Validate estimator settings on your own data: withhold marker samples and score the
predictions, corrupt data on purpose, compare joint angles against a known truth.

Cross-validation of settings (priors, ``ratio``, robust loss) on a recording::

    Y_train, mask = withhold(model, Y, 0.1, seed=0)          # 10% of the marker samples out
    est = mocap_graph.smooth(model, Y_train, priors).estimate
    err = prediction_errors(est, Y, mask)                     # distances at the withheld samples
    err.rms, err.median, err.p99

A *sample* is one sensor in one frame (a marker's 3 coordinates together); ``mask`` arrays are
(T, n_sensors) bool, True where a sample was withheld or corrupted. Estimators fill
``Estimate.prediction`` (T, nY) for every frame, gaps included, so withheld samples are
predicted from the rest of the data.

Robustness studies: :func:`corrupt` replaces a fraction of the marker samples by gross errors
and swaps the labels of neighbouring markers over stretches of time, :func:`glitch` puts one
huge value into one sample, :func:`joint_angle_rmse` scores an estimate against the truth of a
simulation (:func:`state_errors`: errors of every entry, rotations on SO(3)).
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .errors import DataShapeError, OptionError
from .model import Category, KinematicModel, SensorType
from .results import Estimate

__all__ = [
    "PredictionErrors",
    "corrupt",
    "glitch",
    "joint_angle_rmse",
    "neighbour_pairs",
    "prediction_errors",
    "state_errors",
    "withhold",
]


def _rng(seed: int | np.random.Generator | None) -> np.random.Generator:
    return seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)


def _check_Y(model: KinematicModel, Y) -> np.ndarray:
    Y = np.asarray(Y, float)
    if Y.ndim != 2 or Y.shape[1] != model.nY:
        raise DataShapeError(f"Y must be (T, nY) = (T, {model.nY}) for this model "
                             f"({model.n_sensors} sensors), got shape {Y.shape}")
    return Y


def _observed(model: KinematicModel, Y: np.ndarray) -> np.ndarray:
    """(T, n_sensors) bool: the sensor's rows are all finite in that frame."""
    out = np.zeros((Y.shape[0], model.n_sensors), dtype=bool)
    for i in range(model.n_sensors):
        out[:, i] = np.all(np.isfinite(Y[:, model.sensor_y_rows(i)]), axis=1)
    return out


def _position_sensors(model: KinematicModel) -> np.ndarray:
    return np.array([i for i, s in enumerate(model.sensor_segments)
                     if model.sensor[s] == SensorType.POSITION], dtype=int)


def withhold(model: KinematicModel, Y, fraction: float,
             seed: int | np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Withhold whole samples (one sensor in one frame) at random.

    ``Y`` (T, nY) with NaN where missing. Of the ``n`` observed samples, ``round(fraction · n)``
    are drawn without replacement and set to NaN in the copy ``Y_train`` (T, nY); ``mask``
    (T, n_sensors) bool is True exactly there (missing samples are never chosen).
    """
    Y = _check_Y(model, Y)
    if not (0.0 <= fraction < 1.0):
        raise OptionError(f"fraction must be in [0, 1), got {fraction}")
    obs = np.flatnonzero(_observed(model, Y).ravel())
    k = int(round(fraction * obs.size))
    chosen = _rng(seed).choice(obs, size=k, replace=False)
    mask = np.zeros(Y.shape[0] * model.n_sensors, dtype=bool)
    mask[chosen] = True
    mask = mask.reshape(Y.shape[0], model.n_sensors)
    Y_train = Y.copy()
    for i in range(model.n_sensors):
        Y_train[mask[:, i], model.sensor_y_rows(i)] = np.nan
    return Y_train, mask


@dataclass(frozen=True)
class PredictionErrors:
    """Prediction errors at the masked samples, one per sample in (frame, sensor) order.

    ``errors`` (n,): Euclidean distance between predicted and measured position (units of
    ``Y``, e.g. mm); for a quaternion sensor the rotation angle between the two orientations
    (rad), for a goniometer the absolute angle difference (rad). ``frame``, ``sensor`` (n,): where
    each sample is. ``rms``, ``median``, ``p99`` summarise them (NaN when there are none).
    """

    errors: np.ndarray
    frame: np.ndarray
    sensor: np.ndarray

    @property
    def n(self) -> int:
        return int(self.errors.size)

    @property
    def rms(self) -> float:
        return float(np.sqrt(np.mean(self.errors**2))) if self.n else float("nan")

    @property
    def median(self) -> float:
        return float(np.median(self.errors)) if self.n else float("nan")

    @property
    def p99(self) -> float:
        """99th percentile (linear interpolation between order statistics)."""
        return float(np.percentile(self.errors, 99.0)) if self.n else float("nan")

    def summary(self) -> dict[str, float]:
        """``{"n", "rms", "median", "p99", "max"}``."""
        return {"n": float(self.n), "rms": self.rms, "median": self.median, "p99": self.p99,
                "max": float(self.errors.max()) if self.n else float("nan")}


def prediction_errors(estimate: Estimate | np.ndarray, Y_full, mask,
                      model: KinematicModel | None = None) -> PredictionErrors:
    """Errors of an estimate's predictions at the masked samples.

    ``estimate``: an :class:`~mocap_graph.results.Estimate` (its ``prediction`` (T, nY), filled
    for every frame) or a (T, nY) prediction array (then ``model`` is required). ``Y_full``
    (T, nY): the measurements before withholding. ``mask`` (T, n_sensors) bool (from
    :func:`withhold`); masked samples missing in ``Y_full`` are left out.

    Per sample ``e = ‖ŷ - y‖`` (position, goniometer) or ``e = 2·acos|⟨q̂, q⟩|`` (quaternion).
    """
    if isinstance(estimate, Estimate):
        model = estimate.model if model is None else model
        pred = np.asarray(estimate.prediction, float)
    else:
        if model is None:
            raise OptionError("prediction_errors: pass model=... with a prediction array "
                              "(an Estimate carries its model)")
        pred = np.asarray(estimate, float)
    Y = _check_Y(model, Y_full)
    if pred.shape != Y.shape:
        raise DataShapeError(f"predictions have shape {pred.shape}, Y_full {Y.shape}")
    mask = np.asarray(mask, bool)
    if mask.shape != (Y.shape[0], model.n_sensors):
        raise DataShapeError(f"mask must be (T, n_sensors) = ({Y.shape[0]}, {model.n_sensors}), "
                             f"got {mask.shape}")
    keep = mask & _observed(model, Y)
    frames, sensors = np.nonzero(keep)
    err = np.empty(frames.size)
    for i in range(model.n_sensors):
        sel = sensors == i
        if not sel.any():
            continue
        rows = model.sensor_y_rows(i)
        d_pred, d_meas = pred[frames[sel], rows], Y[frames[sel], rows]
        if model.sensor[model.sensor_segments[i]] == SensorType.QUATERNION:
            dot = np.abs(np.sum(d_pred * d_meas, axis=1))
            dot /= np.linalg.norm(d_pred, axis=1) * np.linalg.norm(d_meas, axis=1)
            err[sel] = 2.0 * np.arccos(np.clip(dot, 0.0, 1.0))
        else:
            err[sel] = np.linalg.norm(d_pred - d_meas, axis=1)
    return PredictionErrors(err, frames, sensors)


def neighbour_pairs(model: KinematicModel, Y) -> list[tuple[int, int]]:
    """Each position sensor with its nearest other position sensor, by the distance between
    their mean measured positions (NaN-aware mean over frames of ``Y`` (T, nY)): a list of
    (sensor, neighbour) index pairs, sensors in model order."""
    Y = _check_Y(model, Y)
    pos = _position_sensors(model)
    if pos.size < 2:
        raise OptionError(f"label swaps need at least 2 position sensors, the model has {pos.size}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a sensor never observed: NaN mean
        mean = np.array([np.nanmean(Y[:, model.sensor_y_rows(int(i))], axis=0) for i in pos])
    d = np.linalg.norm(mean[:, None, :] - mean[None, :, :], axis=2)
    d[np.arange(pos.size), np.arange(pos.size)] = np.inf
    d[np.isnan(d)] = np.inf
    return [(int(pos[a]), int(pos[int(np.argmin(d[a]))])) for a in range(pos.size)]


def corrupt(model: KinematicModel, Y, *, dt: float, fraction: float = 0.05, noise: float = 1.0,
            magnitude: tuple[float, float] | None = None, swaps: int = 2,
            swap_duration: float = 1.0,
            seed: int | np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Gross errors and label swaps in marker data, as a real recording has them.

    ``Y`` (T, nY), ``dt`` its sample interval (s). Two kinds of damage, position sensors only:

    - **label swaps**: ``swaps`` times, a random marker and its nearest neighbour
      (:func:`neighbour_pairs`) exchange their rows over a stretch of ``swap_duration`` seconds
      (``round(swap_duration / dt)`` frames) starting at a random frame;
    - **gross errors**: ``round(fraction · n)`` of the ``n`` observed marker samples, drawn
      without replacement, jump by ``a · u``: ``u`` a uniformly random direction, ``a`` uniform
      in ``magnitude`` = (low, high) (default ``(10 · noise, 50)``, units of ``Y``).

    Returns ``(Y_bad, outlier_mask)``: the corrupted copy (T, nY) and (T, n_sensors) bool, True
    at every sample that was swapped or jumped.
    """
    Y = _check_Y(model, Y)
    rng = _rng(seed)
    if dt <= 0:
        raise OptionError(f"dt must be positive, got {dt}")
    if not (0.0 <= fraction < 1.0):
        raise OptionError(f"fraction must be in [0, 1), got {fraction}")
    lo, hi = (10.0 * noise, 50.0) if magnitude is None else (float(magnitude[0]), float(magnitude[1]))
    if not (0 <= lo <= hi):
        raise OptionError(f"magnitude must be (low, high) with 0 <= low <= high, got ({lo}, {hi})")
    if swaps < 0:
        raise OptionError(f"swaps must be >= 0, got {swaps}")
    T = Y.shape[0]
    Y_bad = Y.copy()
    mask = np.zeros((T, model.n_sensors), dtype=bool)
    if swaps:
        pairs = neighbour_pairs(model, Y)
        n_swap = max(1, int(round(swap_duration / dt)))
        if n_swap > T:
            raise OptionError(f"swap_duration {swap_duration} s is {n_swap} frames, the data has {T}")
        for _ in range(swaps):
            a, b = pairs[int(rng.integers(len(pairs)))]
            t0 = int(rng.integers(0, T - n_swap + 1))
            sl = slice(t0, t0 + n_swap)
            ra, rb = model.sensor_y_rows(a), model.sensor_y_rows(b)
            block_a = Y_bad[sl, ra].copy()
            Y_bad[sl, ra] = Y_bad[sl, rb]
            Y_bad[sl, rb] = block_a
            mask[sl, a] = True
            mask[sl, b] = True
    pos = _position_sensors(model)
    if fraction > 0 and pos.size:
        obs = _observed(model, Y_bad)[:, pos]
        flat = np.flatnonzero(obs.ravel())
        k = int(round(fraction * flat.size))
        chosen = rng.choice(flat, size=k, replace=False)
        frames, which = np.divmod(chosen, pos.size)
        u = rng.standard_normal((k, 3))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        jump = u * rng.uniform(lo, hi, size=(k, 1))
        for j, s in enumerate(pos):
            sel = which == j
            if sel.any():
                rows = model.sensor_y_rows(int(s))
                Y_bad[frames[sel], rows] += jump[sel]
                mask[frames[sel], s] = True
    return Y_bad, mask


def glitch(Y, frame: int, marker: int | str, size: float, *,
           model: KinematicModel | None = None) -> np.ndarray:
    """A copy of ``Y`` (T, nY) with one glitched sample: ``size`` added to every coordinate of
    sensor ``marker`` in ``frame`` (e.g. 1e3, 1e6, 1e12: a dropped decimal point, an
    uninitialised value).

    With ``model``, ``marker`` is a sensor index or the sensor's segment name and its rows come
    from the model; without, ``marker`` indexes consecutive triplets of columns (all sensors
    markers).
    """
    Y_bad = np.array(Y, dtype=float, copy=True)
    if Y_bad.ndim != 2:
        raise DataShapeError(f"Y must be (T, nY), got shape {Y_bad.shape}")
    if not (-Y_bad.shape[0] <= frame < Y_bad.shape[0]):
        raise OptionError(f"frame {frame} is outside the data's {Y_bad.shape[0]} frames")
    if model is not None:
        _check_Y(model, Y_bad)
        if isinstance(marker, str):
            names = model.sensor_names()
            if marker not in names:
                raise OptionError(f"no sensor named {marker!r}; sensors are e.g. {names[:4]}")
            marker = names.index(marker)
        if not (0 <= marker < model.n_sensors):
            raise OptionError(f"marker {marker} must be a sensor index in 0..{model.n_sensors - 1}")
        rows = model.sensor_y_rows(int(marker))
    else:
        if isinstance(marker, str):
            raise OptionError("glitch: a marker name needs model=...")
        if Y_bad.shape[1] % 3 or not (0 <= marker < Y_bad.shape[1] // 3):
            raise OptionError(f"marker {marker}: Y has {Y_bad.shape[1]} columns "
                              f"({Y_bad.shape[1] / 3:g} markers); pass model=... for other sensors")
        rows = slice(3 * int(marker), 3 * int(marker) + 3)
    Y_bad[frame, rows] += size
    return Y_bad


def _states(estimate: Estimate | np.ndarray, X_true, model: KinematicModel | None,
            who: str) -> tuple[np.ndarray, np.ndarray, KinematicModel | None]:
    if isinstance(estimate, Estimate):
        model = estimate.model if model is None else model
        X = np.asarray(estimate.X, float)
    else:
        X = np.asarray(estimate, float)
    Xt = np.asarray(X_true, float)
    if X.shape != Xt.shape:
        raise DataShapeError(f"{who}: estimate has shape {X.shape}, X_true {Xt.shape}")
    return X, Xt, model


def state_errors(estimate: Estimate | np.ndarray, X_true, *, model: KinematicModel | None = None,
                 wrap_hinges: bool = True) -> np.ndarray:
    """(T, nX) errors of an estimate against true states, in the units of its standard errors.

    ``e = x̂ - x`` for every entry but two kinds of angle:

    - a rotation joint's three entries (rotation vectors ``v``): ``e = Log(Exp(v)ᵀ Exp(v̂))``,
      the small rotation that takes the truth to the estimate (``R̂ = R Exp(e)``; the same
      vector in the estimate's axes, where ``Estimate.Err`` and ``orientation_stderr`` are
      expressed: docs/rotations.md). The difference of two rotation vectors is not an error:
      near ``|v| = π`` the chart flips and two nearly equal rotations differ by about 2π in
      ``v``, and for ``|v|`` well below π the difference mixes the axes.
    - a hinge angle whose segment carries no goniometer, wrapped to (-π, π] (``wrap_hinges``):
      markers and orientation sensors see a hinge only through rotations, which repeat every
      2π, so a whole turn more or less is the same pose.

    ``estimate``: an :class:`~mocap_graph.results.Estimate` or (T, nX) states (then ``model``
    is needed); works for additive (``compat``) rotation vectors of any size too.
    """
    from .graph.smoother import periodic_hinges
    from .manifold import rotation_triplets, state_minus
    from .model import JointType

    X, Xt, model = _states(estimate, X_true, model, "state_errors")
    if model is None:
        raise OptionError("state_errors: pass model=... with a state array")
    if X.shape[-1] != model.nX:
        raise DataShapeError(f"state_errors: states have {X.shape[-1]} entries, the model has {model.nX}")
    rot = rotation_triplets(np.arange(model.nX), model.x_start[model.joint == JointType.ROTATION])
    e = state_minus(X, Xt, rot)
    if wrap_hinges:
        h = np.flatnonzero(periodic_hinges(model))
        e[..., h] = (e[..., h] + np.pi) % (2 * np.pi) - np.pi
    return e


def joint_angle_rmse(estimate: Estimate | np.ndarray, X_true,
                     entries: Sequence[str | int] | None = None,
                     model: KinematicModel | None = None, *, wrap_hinges: bool = True) -> float:
    """RMS error (pooled over frames and entries) of an estimate against true states.

    ``estimate``: an :class:`~mocap_graph.results.Estimate` or (T, nX) states (then ``model``
    is needed); ``X_true`` (T, nX). ``entries``: names or state indices; default every
    time-varying angular entry (hinge angles, rotation vectors), so the result is in radians.
    Errors as :func:`state_errors`: a rotation joint's by the rotation between estimate and
    truth (per axis), hinges modulo 2π unless ``wrap_hinges=False``.
    """
    X, Xt, model = _states(estimate, X_true, model, "joint_angle_rmse")
    if model is None:
        raise OptionError("joint_angle_rmse: pass model=... with a state array")
    if entries is None:
        idx = np.flatnonzero((model.state_type == Category.TIME_VARYING) & (model.state_spatial == 2))
    else:
        idx = np.asarray([model.state_index(e) if isinstance(e, str) else int(e) for e in entries],
                         dtype=np.int64)
    if idx.size == 0:
        raise OptionError("joint_angle_rmse: no entries to score")
    e = state_errors(X, Xt, model=model, wrap_hinges=wrap_hinges)
    return float(np.sqrt(np.mean(e[:, idx] ** 2)))
