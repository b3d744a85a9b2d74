"""Experiment design: which extra sensor or calibration posture would best pin down the constants?

Each candidate changes the model and/or the frames, and so the constants' information. With the
frames treated as independent apart from the shared constants (as in
:func:`~mocap_graph.observability.frames_information`, linearised at given states ``X`` (T, nX),
e.g. a filter or smoother estimate of a real recording), the constants' posterior covariance with
and without the candidate is

    Σ = (Σ₀⁻¹ + Σ_k J̃_wkᵀ J̃_wk)⁻¹   restricted to the model's original constants

(a candidate that adds constants, such as a new marker's offset, has them marginalised out with
their own prior). Candidates are ranked by the information gain about the original constants,

    gain = ½ log₂ det Σ_base / det Σ_candidate   (bits),

which is unit-free, and the table also shows each candidate's largest per-constant reduction of
the posterior std and how many constants it moves out of "unidentified".

Candidates:

- :class:`ExtraMarker`: a position sensor on a new constant-offset segment attached to an
  existing one (seen in every frame);
- :class:`ExtraOrientationSensor`: a quaternion sensor on a new constant-rotation segment;
- :class:`Goniometer`: a goniometer on an existing hinge, read in every frame;
- :class:`CalibrationPosture`: one extra frame in which the listed hinge angles are read by a
  goniometer (or known by construction, e.g. a flat hand) and every existing sensor is seen.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Union

import numpy as np

from ..errors import OptionError
from ..model import Category, JointType, KinematicModel, SensorType
from ..priors import Priors, check_priors
from .identifiability import _condition_keep, constants_prior_covariance, frames_information

__all__ = [
    "CalibrationPosture",
    "Candidate",
    "CandidateRanking",
    "CandidateScore",
    "ExtraMarker",
    "ExtraOrientationSensor",
    "Goniometer",
    "rank_candidates",
]


@dataclass(frozen=True)
class ExtraMarker:
    """A new position marker on segment ``parent`` at ``offset`` (its frame; the linearisation
    point of the new, estimated offset constants), noise std ``noise_std`` per axis, offset prior
    std ``prior_std``."""

    parent: str
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    noise_std: float = 1.0
    prior_std: float = 10.0
    name: str | None = None

    @property
    def label(self) -> str:
        return self.name or f"marker on {self.parent}"


@dataclass(frozen=True)
class ExtraOrientationSensor:
    """A new orientation (quaternion) sensor on segment ``parent``, with an estimated constant
    mounting rotation (angle-axis ``rotvec``, prior std ``prior_std`` rad); ``noise_std`` rad."""

    parent: str
    rotvec: tuple[float, float, float] = (0.0, 0.0, 0.0)
    noise_std: float = 0.02
    prior_std: float = 1.0
    name: str | None = None

    @property
    def label(self) -> str:
        return self.name or f"orientation sensor on {self.parent}"


@dataclass(frozen=True)
class Goniometer:
    """A goniometer on the hinge segment ``hinge`` (segment name, or its angle's state name),
    read in every frame with noise std ``noise_std`` rad."""

    hinge: str
    noise_std: float = np.deg2rad(2.0)
    name: str | None = None

    @property
    def label(self) -> str:
        return self.name or f"goniometer on {self.hinge}"


@dataclass(frozen=True)
class CalibrationPosture:
    """One extra frame, at the posture of recorded frame ``frame`` with the hinge angles in
    ``readings`` (segment or state name -> angle in rad, or None to keep that frame's value)
    read by a goniometer (noise std ``noise_std``); every existing sensor is seen."""

    readings: Mapping[str, float | None]
    frame: int = 0
    noise_std: float = np.deg2rad(2.0)
    name: str | None = None

    @property
    def label(self) -> str:
        return self.name or ("calibration posture: " + ", ".join(self.readings))


Candidate = Union[ExtraMarker, ExtraOrientationSensor, Goniometer, CalibrationPosture]


@dataclass(frozen=True)
class CandidateScore:
    """One candidate's effect on the original constants: ``gain_bits`` (½ log₂ det ratio of the
    posterior covariances), ``posterior_std`` (nW,), ``std_reduction`` (nW,) = 1 - std_with /
    std_without, ``newly_identified`` names that stop being unidentified."""

    label: str
    candidate: Candidate = field(repr=False)
    gain_bits: float
    posterior_std: np.ndarray = field(repr=False)
    std_reduction: np.ndarray = field(repr=False)
    best_constant: str
    newly_identified: tuple[str, ...]


@dataclass(frozen=True)
class CandidateRanking:
    """Candidates ranked by information gain about the constants (best first)."""

    names: tuple[str, ...]
    base_posterior_std: np.ndarray = field(repr=False)
    prior_std: np.ndarray = field(repr=False)
    scores: tuple[CandidateScore, ...]
    unidentified_ratio: float = 0.9

    @property
    def best(self) -> CandidateScore:
        return self.scores[0]

    def report(self) -> str:
        w = max([len(s.label) for s in self.scores] + [9])
        lines = ["Candidates ranked by information gain about the constants (frames independent "
                 "apart from the shared constants)",
                 f"{'#':>2} {'candidate':<{w}} {'gain':>8}  {'largest std reduction':<34} newly identified"]
        for k, s in enumerate(self.scores):
            i = self.names.index(s.best_constant)
            red = f"{100 * s.std_reduction[i]:5.1f}% ({s.best_constant})"
            lines.append(f"{k + 1:>2} {s.label:<{w}} {s.gain_bits:>6.2f} b  {red:<34} "
                         f"{', '.join(s.newly_identified) or '-'}")
        return "\n".join(lines)

    __str__ = report


# --------------------------------------------------------------------------- augmentation
def _hinge_segment(model: KinematicModel, name: str) -> int:
    if name in model.names:
        s = model.names.index(name)
    elif name in model.state_names:
        i = model.state_names.index(name)
        s = int(np.flatnonzero((model.x_start == i) & (model.x_size > 0))[0])
    else:
        raise OptionError(f"no segment or state entry named {name!r}")
    if model.joint[s] != JointType.HINGE:
        raise OptionError(f"{name!r}: a goniometer needs a hinge joint, segment {model.names[s]!r} "
                          f"has a {JointType(model.joint[s]).name.lower()} joint")
    if model.sensor[s] != SensorType.NONE:
        raise OptionError(f"segment {model.names[s]!r} already carries a sensor")
    return s


@dataclass(frozen=True)
class _Problem:
    """A model with its linearisation frames, noise, observed rows and constants' prior."""

    model: KinematicModel
    X: np.ndarray  # (T, nX)
    V: np.ndarray  # (nR, nR)
    observed: np.ndarray  # (T, nR)
    prior_W: np.ndarray  # (nW, nW)

    def posterior_W(self) -> np.ndarray:
        """Posterior covariance of the constants that are not known (the known ones are left
        out: the prior conditioned on them, the data information's sub-block)."""
        keep = ~self.model.known[self.model.constant_indices]
        data = frames_information(self.model, self.X, self.V, observed=self.observed)
        info = np.linalg.inv(_condition_keep(self.prior_W, keep)) + data[np.ix_(keep, keep)]
        return np.linalg.inv(info)


def _augment(base: _Problem, cand: Candidate) -> _Problem:
    m = base.model
    mat = m.to_segment_matrix()
    names = list(m.names)
    X, V, obs, P = base.X, base.V, base.observed, base.prior_W
    T = X.shape[0]
    new_w_prior: list[float] = []
    new_x: list[float] = []
    new_rows_noise: list[float] = []
    extra_frame = None
    if isinstance(cand, (ExtraMarker, ExtraOrientationSensor)):
        if cand.parent not in m.names:
            raise OptionError(f"{cand.label}: no segment named {cand.parent!r}")
        par = m.names.index(cand.parent) + 1
        if isinstance(cand, ExtraMarker):
            row = [par, JointType.TRANSLATION, SensorType.POSITION, 0, Category.CONSTANT]
            new_x, noise, kind = list(cand.offset), [cand.noise_std] * 3, "marker"
        else:
            row = [par, JointType.ROTATION, SensorType.QUATERNION, 0, Category.CONSTANT]
            new_x, noise, kind = list(cand.rotvec), [cand.noise_std] * 3, "imu"
        mat = np.vstack([mat, row])
        base_name = f"{kind}_on_{cand.parent}"
        nm, k = base_name, 1
        while nm in names:
            k += 1
            nm = f"{base_name}_{k}"
        names.append(nm)
        new_w_prior = [cand.prior_std**2] * 3
        new_rows_noise = noise
    elif isinstance(cand, Goniometer):
        s = _hinge_segment(m, cand.hinge)
        mat[s, 2] = SensorType.GONIOMETER
        new_rows_noise = [cand.noise_std]
    elif isinstance(cand, CalibrationPosture):
        if not cand.readings:
            raise OptionError("a calibration posture needs at least one hinge reading")
        if not (0 <= cand.frame < T):
            raise OptionError(f"calibration posture frame {cand.frame} is outside 0..{T - 1}")
        extra_frame = X[cand.frame].copy()
        for h, val in cand.readings.items():
            s = _hinge_segment(m, h)
            mat[s, 2] = SensorType.GONIOMETER
            if val is not None:
                extra_frame[m.x_start[s]] = float(val)
        new_rows_noise = [cand.noise_std] * len(cand.readings)
    else:
        raise OptionError(f"unknown candidate type {type(cand).__name__}")
    # new entries (if any) are appended at the end of the layout and are not known
    m2 = KinematicModel.from_segment_matrix(mat, names).with_known(np.flatnonzero(m.known).tolist())
    # states: new entries (if any) are appended at the end of the layout
    X2 = np.hstack([X, np.tile(np.asarray(new_x, float), (T, 1))]) if new_x else X
    # residual rows: old rows by name, new rows after
    old_pos = np.array([m2.residual_names.index(n) for n in m.residual_names], int)
    new_pos = np.setdiff1d(np.arange(m2.nR), old_pos)
    V2 = np.zeros((m2.nR, m2.nR))
    V2[np.ix_(old_pos, old_pos)] = V
    V2[new_pos, new_pos] = np.asarray(new_rows_noise, float) ** 2
    obs2 = np.zeros((T, m2.nR), bool)
    obs2[:, old_pos] = obs
    obs2[:, new_pos] = extra_frame is None  # permanent sensors are seen in every frame
    if extra_frame is not None:
        X2 = np.vstack([X2, extra_frame])
        obs2 = np.vstack([obs2, np.ones((1, m2.nR), bool)])
    nW_old = m.nW
    P2 = np.zeros((m2.nW, m2.nW))
    P2[:nW_old, :nW_old] = P
    if new_w_prior:
        P2[nW_old:, nW_old:] = np.diag(new_w_prior)
    return _Problem(m2, X2, V2, obs2, P2)


def rank_candidates(model: KinematicModel, candidates: Sequence[Candidate], priors: Priors, X, *,
                    observed=None, unidentified_ratio: float = 0.9) -> CandidateRanking:
    """Rank ``candidates`` by how much they shrink the posterior uncertainty of the constants.

    ``X`` (T, nX): the states to linearise at (a recording's estimate, e.g. from
    :func:`~mocap_graph.observability.filter_linearisation`, or simulated postures);
    ``observed`` (T, nR) the rows seen in each frame (default: all); ``priors`` give the
    constants' prior and the noise ``V`` of the existing sensors. New constants are appended at
    the end of the state layout; the gain is measured on the original constants only.
    """
    pr = check_priors(model, priors)
    X = np.atleast_2d(np.asarray(X, float))
    obs = np.ones((X.shape[0], model.nR), bool) if observed is None else np.asarray(observed, bool)
    base = _Problem(model, X, pr.V, obs, constants_prior_covariance(model, pr))
    S_base = base.posterior_W()
    std_base = np.sqrt(np.diag(S_base))
    prior_std = np.sqrt(np.diag(_condition_keep(base.prior_W, ~model.known[model.constant_indices])))
    names = tuple(model.state_names[i] for i in model.free_constant_indices)  # known: left out
    _, logdet_base = np.linalg.slogdet(S_base)
    scores = []
    for c in candidates:
        S = _augment(base, c).posterior_W()[: len(names), : len(names)]
        _, logdet = np.linalg.slogdet(S)
        std = np.sqrt(np.diag(S))
        red = 1.0 - std / std_base
        was = std_base / prior_std > unidentified_ratio
        now = std / prior_std > unidentified_ratio
        scores.append(CandidateScore(
            c.label, c, float(0.5 * (logdet_base - logdet) / np.log(2.0)), std, red,
            names[int(np.argmax(red))], tuple(n for n, a, b in zip(names, was, now) if a and not b)))
    scores.sort(key=lambda s: -s.gain_bits)
    return CandidateRanking(names, std_base, prior_std, tuple(scores), unidentified_ratio)
