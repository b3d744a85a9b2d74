"""Synthetic motion and measurements, seeded with ``numpy.random.Generator``.

Motion, as in the original's examples: white Gaussian noise through a zero-phase 4th-order
Butterworth low-pass (``scipy.signal.butter`` + ``filtfilt``), rescaled to the requested standard
deviation, added to a base state. Constants stay at their base value.

Measurements (layout: docs/method.md, 'Layouts'), from the noise-free predictions ``y0 = h(x)``:

- position:   ``y = y0 + N(0, σ_p²)`` per component,
- quaternion: ``y = normalise(y0 + N(0, σ_q²))`` per component,
- goniometer: ``y = y0 + N(0, σ_q²)``,
- optional missing data: whole sensors removed (NaN) in a random fraction of sensor-frames.

:func:`three_link_arm` is the paper's 3-link arm (the toolbox's example 2, Fig. 5 setup).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import butter, filtfilt

from .errors import DataShapeError, OptionError
from .model import Category, KinematicModel, Segment, SensorType
from .priors import Priors, compressed_priors
from .residuals import evaluate_residuals

__all__ = [
    "ArmSetup",
    "Simulation",
    "simulate",
    "simulate_three_link",
    "smooth_random_motion",
    "three_link_arm",
]


@dataclass(frozen=True)
class Simulation:
    """A simulated trial: true states ``X_true`` (T, nX), noisy measurements ``Y`` (T, nY) with
    NaN where missing, noise-free ``Y_clean`` (T, nY), sample interval ``dt``."""

    model: KinematicModel
    X_true: np.ndarray
    Y: np.ndarray
    Y_clean: np.ndarray
    dt: float

    @property
    def n_frames(self) -> int:
        return int(self.Y.shape[0])


def smooth_random_motion(rng: np.random.Generator, n_frames: int, std, *, dt: float,
                         cutoff_hz: float = 1.0, order: int = 4) -> np.ndarray:
    """(T, n) low-pass Gaussian sequences with per-column standard deviation ``std`` (n,).

    A 4th-order Butterworth filter with cutoff ``cutoff_hz`` applied forwards and backwards to
    white noise (padded by a second either side, so the ends are as smooth as the middle),
    then each column rescaled to exactly ``std``. Columns with std 0 are zero.
    """
    std = np.atleast_1d(np.asarray(std, float))
    nyq = 0.5 / dt
    if not (0 < cutoff_hz < nyq):
        raise OptionError(f"cutoff_hz must be in (0, {nyq:g}) (the Nyquist frequency for dt={dt:g}), got {cutoff_hz}")
    pad = int(np.ceil(1.0 / (cutoff_hz * dt)))
    b, a = butter(order, cutoff_hz / nyq)
    w = rng.standard_normal((n_frames + 2 * pad, std.size))
    s = filtfilt(b, a, w, axis=0)[pad:pad + n_frames]
    s = s - s.mean(axis=0)
    sd = s.std(axis=0)
    sd[sd == 0] = 1.0
    return s / sd * std


def simulate(model: KinematicModel, n_frames: int, *, x_base, motion_std, dt: float,
             position_noise: float, angle_noise: float, cutoff_hz: float = 1.0,
             missing_fraction: float = 0.0, seed: int | np.random.Generator | None = None) -> Simulation:
    """Simulate a trial of ``model``.

    ``x_base`` (nX,): the constants' true values and the mean of the time-varying entries.
    ``motion_std`` (nX,) or scalar: standard deviation of each time-varying entry's motion
    (constants are never moved). ``position_noise``, ``angle_noise``: measurement noise std of
    position rows and of quaternion/goniometer components. ``missing_fraction``: fraction of
    sensor-frames removed at random.
    """
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    if n_frames < 1:
        raise OptionError(f"n_frames must be >= 1, got {n_frames}")
    x_base = np.asarray(x_base, float).ravel()
    if x_base.size != model.nX:
        raise DataShapeError(f"x_base has {x_base.size} entries, the model has nX = {model.nX}")
    std = np.broadcast_to(np.asarray(motion_std, float), (model.nX,)).copy()
    std[model.state_type == Category.CONSTANT] = 0.0
    X = x_base + smooth_random_motion(rng, n_frames, std, dt=dt, cutoff_hz=cutoff_hz)
    dummy = _dummy_measurement(model)
    Y0 = evaluate_residuals(model, np.broadcast_to(dummy, (n_frames, model.nY)), X,
                            jacobian=False).prediction
    Y = Y0.copy()
    for i, s in enumerate(model.sensor_segments):
        rows = model.sensor_y_rows(i)
        st = SensorType(model.sensor[s])
        block = Y[:, rows]
        if st == SensorType.POSITION:
            block += position_noise * rng.standard_normal(block.shape)
        elif st == SensorType.QUATERNION:
            block += angle_noise * rng.standard_normal(block.shape)
            block /= np.linalg.norm(block, axis=1, keepdims=True)
        else:
            block += angle_noise * rng.standard_normal(block.shape)
        Y[:, rows] = block
    if missing_fraction > 0:
        if not (0 <= missing_fraction < 1):
            raise OptionError(f"missing_fraction must be in [0, 1), got {missing_fraction}")
        for i in range(model.n_sensors):
            gone = rng.random(n_frames) < missing_fraction
            Y[gone, model.sensor_y_rows(i)] = np.nan
    return Simulation(model, X, Y, Y0, float(dt))


def _dummy_measurement(model: KinematicModel) -> np.ndarray:
    """A finite measurement vector (identity quaternions), for evaluating predictions only."""
    y = np.zeros(model.nY)
    for i, s in enumerate(model.sensor_segments):
        if model.sensor[s] == SensorType.QUATERNION:
            y[model.sensor_y_rows(i).start] = 1.0
    return y


@dataclass(frozen=True)
class ArmSetup:
    """The paper's 3-link arm (toolbox example 2): model, true constants, noise settings."""

    model: KinematicModel
    x_true_base: np.ndarray  #: (nX,) true constants; zero mean for the time-varying entries
    dt: float = 0.05
    datS: tuple[float, float] = (3.0, 20.0)
    datR: tuple[float, float] = (0.0, 20.0)
    datV: float = 0.2
    ratio: float = 10.0

    def priors(self, x0=None) -> Priors:
        return compressed_priors(self.model, self.dt, self.datS, self.datR, self.datV, self.ratio, x0=x0)


def three_link_arm() -> ArmSetup:
    """The 3-link arm of the paper's Fig. 5 (toolbox example 2), with named segments::

        world ─T─ shoulder_pos ─R─ shoulder ─H(z)─ upper_arm ─S(x)=20─ elbow ─H(y)─ forearm ─S(x)=30─ hand_pos [position]
                                                      └─S(x)=10─ upper_marker [position] ─R─ upper_imu [quaternion]
                                                                             hand_pos ─R─ hand_imu [quaternion]

    Time-varying: base translation (3), shoulder rotation (3), hinge about z, elbow hinge about
    y; constants: the two slides (20 and 30), the upper-arm marker slide (10) and the two sensor
    orientations. This is the seed's segment matrix of example 2 row for row.
    """
    segs = [
        Segment("world", None),
        Segment("base", "world", "translation", category="time-varying"),
        Segment("shoulder", "base", "rotation", category="time-varying"),
        Segment("upper_arm", "shoulder", "hinge", "z", "time-varying"),
        Segment("elbow", "upper_arm", "slide", "x", "constant"),
        Segment("forearm", "elbow", "hinge", "y", "time-varying"),
        Segment("upper_marker", "shoulder", "slide", "x", "constant", "position"),
        Segment("upper_imu", "upper_marker", "rotation", category="constant", sensor="quaternion"),
        Segment("hand_marker", "forearm", "slide", "x", "constant", "position"),
        Segment("hand_imu", "hand_marker", "rotation", category="constant", sensor="quaternion"),
    ]
    model = KinematicModel.from_segments(segs)
    x = np.zeros(model.nX)
    x[model.constant_indices] = [20.0, 10.0, 0.1, 0.2, 0.3, 30.0, 0.0, 0.5, 1.0]
    return ArmSetup(model, x)


def simulate_three_link(n_frames: int = 400, seed: int | None = 0, *, missing_fraction: float = 0.0,
                        constant_error: bool = True) -> tuple[ArmSetup, Simulation, Priors]:
    """A trial of the 3-link arm as in the paper's Fig. 5 and the toolbox's example 2.

    Motion std 0.3 of the time-varying prior std (6 units, 0.6 rad), cutoff 1 Hz at 20 Hz;
    noise 0.2 (positions) and 0.02 (quaternion components). With ``constant_error`` the prior
    mean of the constants is the truth plus a draw from their prior (std 3 and 0.3 rad), the
    time-varying prior mean is zero, as in the reference files.
    Returns (setup, simulation, priors).
    """
    rng = np.random.default_rng(seed)
    arm = three_link_arm()
    m = arm.model
    pr = arm.priors()
    tv_std = np.sqrt(np.diag(pr.S0)) * 0.3
    sim = simulate(m, n_frames, x_base=arm.x_true_base, motion_std=tv_std, dt=arm.dt,
                   position_noise=arm.datV, angle_noise=arm.datV / arm.ratio, cutoff_hz=1.0,
                   missing_fraction=missing_fraction, seed=rng)
    x0 = np.zeros(m.nX)
    c = m.constant_indices
    x0[c] = arm.x_true_base[c]
    if constant_error:
        x0[c] += np.sqrt(np.diag(pr.S0))[c] * rng.standard_normal(c.size)
    return arm, sim, arm.priors(x0=x0)
