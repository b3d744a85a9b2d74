"""Synthetic motion and measurements, seeded with ``numpy.random.Generator``.

Motion, as in the original's examples: white Gaussian noise through a zero-phase 4th-order
Butterworth low-pass (``scipy.signal.butter`` + ``filtfilt``), rescaled to the requested standard
deviation, added to a base state. Constants stay at their base value.

Measurements (layout: docs/method.md, 'Layouts'), from the noise-free predictions ``y0 = h(x)``:

- position:   ``y = y0 + N(0, σ_p²)`` per component,
- quaternion: ``y = normalise(y0 + N(0, σ_q²))`` per component,
- goniometer: ``y = y0 + N(0, σ_q²)``,
- optional missing data: whole sensors removed (NaN) in a random fraction of sensor-frames.

:func:`three_link_arm` is the paper's 3-link arm (the toolbox's example 2, Fig. 5 setup);
:func:`five_finger_hand` a five-finger hand with one marker per phalanx (21 markers, 100 Hz),
moving as in a grasping task (:func:`hand_motion`, :func:`simulate_five_finger_hand`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import DataShapeError, OptionError
from .model import Category, KinematicModel, Segment, SensorType
from .priors import Priors, compressed_priors
from .residuals import evaluate_residuals

__all__ = [
    "HAND_FINGERS",
    "ArmSetup",
    "HandSetup",
    "Simulation",
    "five_finger_hand",
    "hand_motion",
    "simulate",
    "simulate_five_finger_hand",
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
    from scipy.signal import butter, filtfilt  # lazy: scipy.signal costs ~1 s of import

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
    return _measure(model, X, dt=dt, position_noise=position_noise, angle_noise=angle_noise,
                    missing_fraction=missing_fraction, rng=rng)


def _measure(model: KinematicModel, X: np.ndarray, *, dt: float, position_noise: float,
             angle_noise: float, missing_fraction: float, rng: np.random.Generator) -> Simulation:
    """Noisy measurements of the state trajectory ``X`` (T, nX) (see the module docstring)."""
    n_frames = X.shape[0]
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


# ============================================================================ five-finger hand
#: The fingers, thumb first, and the names of their three flexion joints (proximal to distal):
#: the thumb's two-hinge base is its carpometacarpal joint, the fingers' their knuckle (MCP).
HAND_FINGERS: tuple[str, ...] = ("thumb", "index", "middle", "ring", "little")
_HAND_JOINTS = {"thumb": ("cmc", "mcp", "ip")}
_FINGER_JOINTS = ("mcp", "pip", "dip")
#: The bones carrying each finger's three markers (the thumb's first one is its metacarpal).
_HAND_BONES = {"thumb": ("metacarpal", "proximal", "distal")}
_FINGER_BONES = ("proximal", "middle", "distal")

# Adult hand, millimetres, in the hand frame: origin at the wrist (middle of the radio-carpal
# joint), x distal along the third metacarpal, y radial (towards the thumb), z dorsal. A hinge
# about y flexes (positive: the distal bone turns towards the palm, -z), about z abducts
# (positive: radially).
_KNUCKLE_IN_HAND = {"thumb": (22.0, 24.0, -12.0), "index": (84.0, 22.0, 0.0),
                    "middle": (88.0, 2.0, 0.0), "ring": (82.0, -17.0, -2.0),
                    "little": (74.0, -34.0, -5.0)}
#: (first, second) bone lengths (mm): knuckle to the next joint, next joint to the last joint.
_BONE_LENGTHS = {"thumb": (46.0, 32.0), "index": (44.0, 26.0), "middle": (48.0, 30.0),
                 "ring": (45.0, 28.0), "little": (36.0, 21.0)}
#: the last bone's length (mm): the distal marker sits at 60% of it.
_DISTAL_LENGTHS = {"thumb": 25.0, "index": 21.0, "middle": 23.0, "ring": 22.0, "little": 20.0}
#: marker height above the bone's axis (mm), per bone: 5-10 mm dorsal, thinner distally.
_MARKER_HEIGHT = (9.0, 7.0, 5.5)
#: the thumb's base orientation in the hand frame (constant hinges, rad): turned radially about
#: z, then pronated about its own x, so that its flexion carries the tip across the palm.
_THUMB_DIRECTION = np.deg2rad(50.0)
_THUMB_PRONATION = np.deg2rad(-60.0)
#: markers on the dorsum and at the wrist (mm, hand frame).
_DORSUM_MARKERS = {"wrist_radial": (2.0, 28.0, 10.0), "wrist_ulnar": (2.0, -28.0, 10.0),
                   "dorsum_proximal_radial": (38.0, 20.0, 15.0),
                   "dorsum_proximal_ulnar": (38.0, -18.0, 14.0),
                   "dorsum_distal_radial": (66.0, 16.0, 13.0),
                   "dorsum_distal_ulnar": (64.0, -22.0, 11.0)}
#: physiological flexion ranges (degrees) of the three flexion joints; abduction ±15°.
_FLEXION_RANGE_DEG = {"thumb": ((0.0, 50.0), (0.0, 60.0), (0.0, 80.0))}
_FINGER_FLEXION_RANGE_DEG = ((0.0, 90.0), (0.0, 100.0), (0.0, 70.0))
_ABDUCTION_RANGE_DEG = (-15.0, 15.0)


def _hand_joints(finger: str) -> tuple[str, str, str]:
    return _HAND_JOINTS.get(finger, _FINGER_JOINTS)


def _hand_bones(finger: str) -> tuple[str, str, str]:
    return _HAND_BONES.get(finger, _FINGER_BONES)


@dataclass(frozen=True, eq=False)
class HandSetup:
    """A synthetic five-finger hand (:func:`five_finger_hand`): model, true state, motion and
    noise settings, and the compressed priors.

    ``x_base`` (nX,): the true constants (mm, rad) and the pose the motion is centred on (hand at
    the origin, unrotated; every joint angle at the middle of its range). ``motion_std`` (nX,):
    standard deviation of the hand base's motion (translation mm, rotation rad), zero elsewhere.
    ``angle_range`` (nX, 2): [low, high] of every joint angle (rad), NaN for the other entries.
    ``position_noise``: marker noise std (mm). ``dt``, ``datS``, ``datR``, ``datV``, ``ratio``:
    the priors' compressed description (:func:`~mocap_graph.priors.compressed_priors`); the
    defaults are the original's hand settings at 100 Hz except ``ratio`` (50: a time-varying
    angle may move ~0.1 rad per frame, not 5 rad as with ratio 1).
    """

    model: KinematicModel
    x_base: np.ndarray
    motion_std: np.ndarray
    angle_range: np.ndarray
    dt: float = 0.01
    position_noise: float = 1.0
    datS: tuple[float, float] = (10.0, 50.0)
    datR: tuple[float, float] = (0.0, 50.0)
    datV: float = 1.0
    ratio: float = 50.0

    def priors(self, ratio: float | None = None, x0=None) -> Priors:
        """:func:`~mocap_graph.priors.compressed_priors` with this setup's settings; ``ratio``
        overrides :attr:`ratio` (1 for the original's settings); ``x0`` (nX,) defaults to zeros
        (hand at the origin, every angle 0 and every constant 0: pass a calibration)."""
        return compressed_priors(self.model, self.dt, self.datS, self.datR, self.datV,
                                 self.ratio if ratio is None else ratio, x0=x0)

    def marker_names(self) -> tuple[str, ...]:
        """The 21 markers (sensor order): 6 on the dorsum and wrist, then 3 per finger."""
        return self.model.sensor_names()


def five_finger_hand() -> HandSetup:
    """A five-finger hand with one marker per phalanx (21 markers, millimetres)::

        world ─T─ hand_position ─R─ hand ─┬─T─ 6 dorsum / wrist markers [position]
                                          └─ per finger f (thumb: cmc, mcp, ip; others mcp, pip, dip):
            hand ─T─ f_knuckle [─H(z)─ thumb_base.direction ─H(x)─ thumb_base.pronation]
                 ─H(z)─ f_mcp.abduction ─H(y)─ f_mcp.flexion ─┬─T─ f_proximal_marker [position]
                                                               └─S(x)─ f_proximal
                 ─H(y)─ f_pip.flexion ─┬─T─ f_middle_marker [position]
                                       └─S(x)─ f_middle
                 ─H(y)─ f_dip.flexion ─T─ f_tip [position]

    Hand frame: origin at the wrist, x distal, y radial, z dorsal; a hinge about y flexes
    (positive towards the palm), about z abducts (positive radially). Time-varying: the hand's
    translation (3, mm) and rotation vector (3, rad) and 4 angles per finger (20); constants:
    the 6 dorsum markers' offsets, per finger the knuckle's offset in the hand frame, the two
    bone lengths (slides) and three marker offsets, and the thumb base's two orientation angles
    (82 constants). Entries read ``index_mcp.flexion.angle``, ``index_mcp.abduction.angle``,
    ``index_pip.flexion.angle``, ``index_proximal.length.x``, ``index_tip.offset.y``,
    ``thumb_base.pronation.angle``.

    Anatomy: finger bones 21-48 mm, markers 5.5-9 mm dorsal of the bone (the distal one at 60%
    of the distal phalanx). What no movement determines (``observability(model)``: full system
    identification fails with a 9-dimensional null space; the prior decides): each tip
    marker's offset about the last hinge trades off against that hinge's zero (5 directions: one
    marker on the distal phalanx); the hand frame's origin against every offset in it (3: all of
    them are estimated, the base translation compensates); and a turn of the hand frame about
    its z axis against the zeros of the four abduction hinges and the thumb's direction (1) —
    the gauge freedoms of a real hand recording with every offset estimated.
    """
    segs = [Segment("world", None),
            Segment("hand_position", "world", "translation", category="time-varying"),
            Segment("hand", "hand_position", "rotation", category="time-varying")]
    for name in _DORSUM_MARKERS:
        segs.append(Segment(name, "hand", "translation", category="constant", sensor="position"))
    for f in HAND_FINGERS:
        j1, j2, j3 = _hand_joints(f)
        b1, b2, b3 = _hand_bones(f)
        segs.append(Segment(f"{f}_knuckle", "hand", "translation", category="constant"))
        parent = f"{f}_knuckle"
        if f == "thumb":
            segs += [Segment("thumb_base.direction", parent, "hinge", "z", "constant"),
                     Segment("thumb_base.pronation", "thumb_base.direction", "hinge", "x", "constant")]
            parent = "thumb_base.pronation"
        segs += [
            Segment(f"{f}_{j1}.abduction", parent, "hinge", "z", "time-varying"),
            Segment(f"{f}_{j1}.flexion", f"{f}_{j1}.abduction", "hinge", "y", "time-varying"),
            Segment(f"{f}_{b1}_marker", f"{f}_{j1}.flexion", "translation", category="constant",
                    sensor="position"),
            Segment(f"{f}_{b1}", f"{f}_{j1}.flexion", "slide", "x", "constant"),
            Segment(f"{f}_{j2}.flexion", f"{f}_{b1}", "hinge", "y", "time-varying"),
            Segment(f"{f}_{b2}_marker", f"{f}_{j2}.flexion", "translation", category="constant",
                    sensor="position"),
            Segment(f"{f}_{b2}", f"{f}_{j2}.flexion", "slide", "x", "constant"),
            Segment(f"{f}_{j3}.flexion", f"{f}_{b2}", "hinge", "y", "time-varying"),
            Segment(f"{f}_tip", f"{f}_{j3}.flexion", "translation", category="constant",
                    sensor="position"),
        ]
    model = KinematicModel.from_segments(segs)
    x = np.zeros(model.nX)
    rng_ = np.full((model.nX, 2), np.nan)

    def put(name: str, value) -> None:
        i = model.state_index(name)
        v = np.atleast_1d(np.asarray(value, float))
        x[i:i + v.size] = v

    for name, off in _DORSUM_MARKERS.items():
        put(f"{name}.offset.x", off)
    h1, h2, h3 = _MARKER_HEIGHT
    for f in HAND_FINGERS:
        j1, j2, j3 = _hand_joints(f)
        b1, b2, _ = _hand_bones(f)
        L1, L2 = _BONE_LENGTHS[f]
        put(f"{f}_knuckle.offset.x", _KNUCKLE_IN_HAND[f])
        put(f"{f}_{b1}.length.x", L1)
        put(f"{f}_{b2}.length.x", L2)
        put(f"{f}_{b1}_marker.offset.x", (0.5 * L1, 0.0, h1))
        put(f"{f}_{b2}_marker.offset.x", (0.5 * L2, 0.0, h2))
        put(f"{f}_tip.offset.x", (0.6 * _DISTAL_LENGTHS[f], 0.0, h3))
        ranges = _FLEXION_RANGE_DEG.get(f, _FINGER_FLEXION_RANGE_DEG)
        for joint, (lo, hi) in zip((f"{j1}.flexion", f"{j2}.flexion", f"{j3}.flexion"), ranges):
            rng_[model.state_index(f"{f}_{joint}.angle")] = np.deg2rad((lo, hi))
        rng_[model.state_index(f"{f}_{j1}.abduction.angle")] = np.deg2rad(_ABDUCTION_RANGE_DEG)
    put("thumb_base.direction.angle", _THUMB_DIRECTION)
    put("thumb_base.pronation.angle", _THUMB_PRONATION)
    has_range = ~np.isnan(rng_[:, 0])
    x[has_range] = rng_[has_range].mean(axis=1)
    std = np.zeros(model.nX)
    std[model.state_index("hand_position.offset.x"):][:3] = 25.0  # mm
    std[model.state_index("hand.rotvec.x"):][:3] = 0.25  # rad (~14°)
    for a in (x, std, rng_):
        a.setflags(write=False)
    return HandSetup(model, x, std, rng_)


def hand_motion(setup: HandSetup, n_frames: int, rng: np.random.Generator) -> np.ndarray:
    """(T, nX) true states of a grasping hand: the constants at ``setup.x_base``; the hand base
    moving (Gaussian, ``setup.motion_std``, translation 0.3 Hz and rotation 0.5 Hz low-pass);
    every angle inside its ``setup.angle_range`` through a logistic map of a mix of signals
    (:func:`smooth_random_motion`, unit std): a grasp common to all fingers (0.4 Hz low-pass,
    weight 1.0), one per finger (1 Hz, 0.5) and one per joint (2 Hz, 0.4)::

        θ(t) = lo + (hi - lo) · σ(1.4 · (1.0 g(t) + 0.5 f(t) + 0.4 j(t))),   σ(u) = 1 / (1 + e^-u)

    Abduction uses ``-g`` (the fingers close together as they grasp).
    """
    m = setup.model
    dt = setup.dt
    X = np.tile(np.asarray(setup.x_base, float), (n_frames, 1))
    moving = np.flatnonzero(setup.motion_std > 0)
    base = np.concatenate([
        smooth_random_motion(rng, n_frames, setup.motion_std[moving[:3]], dt=dt, cutoff_hz=0.3),
        smooth_random_motion(rng, n_frames, setup.motion_std[moving[3:]], dt=dt, cutoff_hz=0.5)], axis=1)
    X[:, moving] += base
    grasp = smooth_random_motion(rng, n_frames, [1.0], dt=dt, cutoff_hz=0.4)[:, 0]
    per_finger = smooth_random_motion(rng, n_frames, np.ones(len(HAND_FINGERS)), dt=dt, cutoff_hz=1.0)
    angles = np.flatnonzero(~np.isnan(setup.angle_range[:, 0]))
    per_joint = smooth_random_motion(rng, n_frames, np.ones(angles.size), dt=dt, cutoff_hz=2.0)
    for k, i in enumerate(angles):
        name = m.state_names[i]
        finger = HAND_FINGERS.index(name.split("_", 1)[0])
        g = -grasp if ".abduction." in name else grasp
        u = 1.4 * (1.0 * g + 0.5 * per_finger[:, finger] + 0.4 * per_joint[:, k])
        lo, hi = setup.angle_range[i]
        X[:, i] = lo + (hi - lo) / (1.0 + np.exp(-u))
    return X


def simulate_five_finger_hand(n_frames: int = 1000, seed: int | np.random.Generator | None = 0, *,
                              ratio: float | None = None, missing_fraction: float = 0.0,
                              constant_error: bool = True,
                              setup: HandSetup | None = None) -> tuple[HandSetup, Simulation, Priors]:
    """A trial of :func:`five_finger_hand`: motion from :func:`hand_motion` (100 Hz), markers
    with ``setup.position_noise`` (1 mm) Gaussian noise, ``missing_fraction`` of the
    marker-frames removed at random.

    Priors (``setup.priors(ratio)``; ``ratio`` None is the setup's 50, 1 the original's): the
    time-varying prior mean is zero (the hand at the origin, fingers straight); with
    ``constant_error`` the constants' prior mean is a calibration that is off the way a real
    one is: every offset and bone length by N(0, 3²) mm, the thumb base's angles by N(0, 3°²).
    Returns (setup, simulation, priors).
    """
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    if n_frames < 1:
        raise OptionError(f"n_frames must be >= 1, got {n_frames}")
    hand = five_finger_hand() if setup is None else setup
    m = hand.model
    X = hand_motion(hand, n_frames, rng)
    sim = _measure(m, X, dt=hand.dt, position_noise=hand.position_noise, angle_noise=0.0,
                   missing_fraction=missing_fraction, rng=rng)
    x0 = np.zeros(m.nX)
    c = m.constant_indices
    x0[c] = hand.x_base[c]
    if constant_error:
        err_std = np.where(m.state_spatial[c] == 2, np.deg2rad(3.0), 3.0)
        x0[c] += err_std * rng.standard_normal(c.size)
    return hand, sim, hand.priors(ratio, x0=x0)
