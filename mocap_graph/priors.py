"""Priors and noise: the initial covariance ``S0``, the Brownian-motion covariance ``R`` and the
measurement noise ``V``.

The seed's compressed description (docs/priors.md), ``prepare(segment, mode, dt, datS, datR, datV,
ratio)``:

- ``datS``, ``datR`` are **[constant, time-varying]** positional standard deviations (the first
  element is for constants; the original's header comment says the opposite, its code and every
  reference output use this order);
- angular entries (``spatial == 2``) use ``std / ratio``;
- ``S0 = diag(std_S²)``, ``R = diag(dt · std_R²)`` (Brownian motion ``x_{k+1} = x_k + w_k``),
- ``V = diag(datV²)`` on position rows and ``(datV / ratio)²`` on quaternion and goniometer rows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import DataShapeError, OptionError
from .model import Category, KinematicModel

__all__ = ["Priors", "check_priors", "compressed_priors", "constant_kinds", "physical_priors"]


@dataclass(frozen=True)
class Priors:
    """Gaussian prior and noise model of an estimation problem.

    ``x0`` (nX,) and ``S0`` (nX, nX) describe the state one step *before* the first frame (as in
    the original filter); ``R`` (nX, nX) is the per-frame Brownian covariance (normally zero for
    constants); ``V`` (nR, nR) is the measurement-noise covariance in the residual layout.
    """

    x0: np.ndarray
    S0: np.ndarray
    R: np.ndarray
    V: np.ndarray

    @property
    def std0(self) -> np.ndarray:
        return np.sqrt(np.diag(self.S0))


def _pair(value, name: str) -> tuple[float, float]:
    v = np.asarray(value, dtype=float).ravel()
    if v.size != 2:
        raise OptionError(f"{name} must be a pair [constant, time-varying] of standard deviations, got {v.size} values")
    if np.any(v < 0) or not np.all(np.isfinite(v)):
        raise OptionError(f"{name} must hold finite non-negative standard deviations, got {v.tolist()}")
    return float(v[0]), float(v[1])


def compressed_priors(model: KinematicModel, dt: float, datS, datR, datV: float, ratio: float,
                      x0=None) -> Priors:
    """``S0``, ``R``, ``V`` from the seed's compressed description (see module docstring).

    ``x0`` defaults to zeros (as in the seed's hand example).
    """
    dt = float(np.asarray(dt).ravel()[0])
    ratio = float(np.asarray(ratio).ravel()[0])
    datV = float(np.asarray(datV).ravel()[0])
    if dt <= 0:
        raise OptionError(f"dt must be positive, got {dt}")
    if ratio <= 0:
        raise OptionError(f"ratio must be positive, got {ratio}")
    if datV <= 0:
        raise OptionError(f"datV must be positive, got {datV}")
    s_const, s_tv = _pair(datS, "datS")
    r_const, r_tv = _pair(datR, "datR")
    tv = model.state_type == Category.TIME_VARYING
    ang = model.state_spatial == 2
    std_s = np.where(tv, s_tv, s_const) / np.where(ang, ratio, 1.0)
    std_r = np.where(tv, r_tv, r_const) / np.where(ang, ratio, 1.0)
    v = np.where(model.residual_spatial == 1, datV, datV / ratio)
    x0 = np.zeros(model.nX) if x0 is None else np.asarray(x0, float).ravel()
    return check_priors(model, Priors(x0, np.diag(std_s**2), np.diag(dt * std_r**2), np.diag(v**2)))


#: Relative tolerance of the definiteness checks: a covariance passes as positive
#: semidefinite when its smallest eigenvalue is >= -EIG_TOL x its largest (rounding of a
#: matrix product), and V as positive definite when it is > EIG_TOL x its largest.
EIG_TOL = 1e-10


def _eig_range(m: np.ndarray) -> tuple[float, float]:
    """(smallest, largest) eigenvalue of the symmetric ``m`` (its diagonal when diagonal)."""
    if m.size == 0:
        return np.inf, 0.0
    if np.count_nonzero(m - np.diag(np.diag(m))) == 0:
        d = np.diag(m)
        return float(d.min()), float(d.max())
    ev = np.linalg.eigvalsh(m)
    return float(ev[0]), float(ev[-1])


def as_covariance(name: str, mat, n: int, what: str, *, definite: str = "semi") -> np.ndarray:
    """``mat`` as an (n, n) covariance (a length-n vector is its diagonal), or a
    :class:`DataShapeError` naming the matrix, the expected shape (``what``: what n counts) and
    the offending entry: wrong shape, complex or non-finite, not symmetric, negative diagonal,
    and not positive semidefinite (``definite="semi"``: smallest eigenvalue below
    ``-EIG_TOL`` x the largest) or not positive definite (``"positive"``: smallest
    eigenvalue not above ``EIG_TOL`` x the largest; a diagonal matrix: not every entry > 0).
    The message gives the smallest eigenvalue (an indefinite noise matrix makes the
    objective unbounded below: a per-frame cost of -23.3 was seen)."""
    if np.iscomplexobj(mat):
        raise DataShapeError(f"{name} must be real, got a complex array")
    try:
        m = np.asarray(mat, float)
    except (TypeError, ValueError) as exc:
        raise DataShapeError(f"{name} must be an array of numbers: {exc}") from None
    if m.ndim == 1 and m.size == n:
        m = np.diag(m)
    if m.shape != (n, n):
        raise DataShapeError(f"{name} must be {n} x {n} ({what}), got shape {m.shape}")
    if not np.all(np.isfinite(m)):
        raise DataShapeError(f"{name} has non-finite entries")
    if not np.allclose(m, m.T, rtol=1e-10, atol=1e-12 * max(1.0, np.abs(m).max() if m.size else 0.0)):
        i, j = (int(v) for v in np.unravel_index(np.argmax(np.abs(m - m.T)), m.shape))
        raise DataShapeError(f"{name} must be symmetric: entry ({i + 1},{j + 1}) = {m[i, j]} but ({j + 1},{i + 1}) = {m[j, i]}")
    d = np.diag(m)
    if np.any(d < 0):
        i = int(np.flatnonzero(d < 0)[0])
        raise DataShapeError(f"{name} diagonal entry {i + 1} is negative ({d[i]})")
    lo, hi = _eig_range(0.5 * (m + m.T))
    if definite == "positive" and not lo > EIG_TOL * max(hi, 0.0):
        raise DataShapeError(f"{name} must be positive definite: its smallest eigenvalue is {lo:.3g} "
                             f"(largest {hi:.3g})")
    if lo < -EIG_TOL * max(hi, 0.0):
        raise DataShapeError(f"{name} must be positive semidefinite: its smallest eigenvalue is "
                             f"{lo:.3g} (largest {hi:.3g})")
    return np.ascontiguousarray(m)


#: Largest ratio of a prior standard deviation (``sqrt`` of the diagonal of ``S0 + R`` on the
#: estimated entries) to the smallest noise standard deviation (``sqrt`` of V's smallest
#: eigenvalue) the estimators accept. Beyond it float64 cannot carry the prior next to the
#: data. Measured on the 3-link arm: GTSAM's elimination in the smoother failed ("Indeterminate
#: linear system") at ratio 2e8 (datV 1e-6) and 5e9 (datS 1e8) and worked at 5e7 (datS 1e6);
#: the filters' matrices became singular at 5e9; the issue's datV 1e-12 and datS 1e10 are 2e14
#: and 5e11. The usual settings are below 1e4. A bound, not a guarantee: below it the
#: smoother's elimination can still fail (datV 1e-4 on a 40-frame arm trial, ratio 2e6) and
#: the filters can still meet a singular frame (then named in a DataShapeError).
MAX_SCALE_RATIO = 1e7


def check_scales(model: KinematicModel, priors: Priors, entries) -> None:
    """A :class:`DataShapeError` when the prior of ``entries`` (state indices) is more than
    :data:`MAX_SCALE_RATIO` times wider than the measurement noise (names both)."""
    entries = np.asarray(entries, dtype=np.int64)
    if entries.size == 0 or model.nR == 0:
        return
    var = np.diag(priors.S0)[entries] + np.diag(priors.R)[entries]
    i = int(entries[int(np.argmax(var))])
    sd_prior = float(np.sqrt(var.max()))
    lo, _ = _eig_range(0.5 * (priors.V + priors.V.T))
    sd_noise = float(np.sqrt(max(lo, 0.0)))
    if sd_noise > 0 and sd_prior / sd_noise <= MAX_SCALE_RATIO:
        return
    raise DataShapeError(
        f"the prior and noise scales are too far apart for float64: entry {i + 1} "
        f"({model.state_names[i]}) has prior standard deviation {sd_prior:.3g} (S0 + R) but V's "
        f"smallest standard deviation is {sd_noise:.3g} (ratio {sd_prior / max(sd_noise, 1e-300):.3g} "
        f"> {MAX_SCALE_RATIO:g}); bring datS/datR and datV (or S0, R, V) closer together")


def check_priors(model: KinematicModel, priors: Priors) -> Priors:
    """Validate shapes, symmetry, finiteness and definiteness (``S0``, ``R`` positive
    semidefinite, ``V`` positive definite: :func:`as_covariance`); returns float copies."""
    if np.iscomplexobj(priors.x0):
        raise DataShapeError("x0 must be real, got a complex array")
    try:
        x0 = np.asarray(priors.x0, float).ravel()
    except (TypeError, ValueError) as exc:
        raise DataShapeError(f"x0 must be an array of numbers: {exc}") from None
    if x0.size != model.nX:
        raise DataShapeError(f"x0 has {x0.size} entries, the model has nX = {model.nX}")
    if not np.all(np.isfinite(x0)):
        i = int(np.flatnonzero(~np.isfinite(x0))[0])
        raise DataShapeError(f"x0 entry {i + 1} ({model.state_names[i]}) is {x0[i]}")
    out = {name: as_covariance(name, mat, n, what)
           for name, mat, n, what in (("S0", priors.S0, model.nX, "nX"), ("R", priors.R, model.nX, "nX"))}
    V = as_covariance("V", priors.V, model.nR, "nR (residual rows)")
    if np.any(np.diag(V) <= 0):
        i = int(np.flatnonzero(np.diag(V) <= 0)[0])
        raise DataShapeError(f"V diagonal entry {i + 1} ({model.residual_names[i]}) must be positive, got {np.diag(V)[i]}")
    out["V"] = as_covariance("V", V, model.nR, "nR (residual rows)", definite="positive")
    return Priors(x0, out["S0"], out["R"], out["V"])


# ------------------------------------------------------------------------------ physical priors
#: Length units the physical priors convert millimetres to (state units of the model).
_MM_PER_UNIT = {"m": 1000.0, "cm": 10.0, "mm": 1.0}


def constant_kinds(model: KinematicModel) -> dict[str, np.ndarray]:
    """The constant entries by kind, as (nX,) bool masks (docs/priors.md, 'Physical priors'):

    - ``"marker_offset"``: translational entries of a constant joint whose segment carries a
      position sensor (a marker's attachment on its segment);
    - ``"segment_length"``: the other constant translational entries (joint locations, bone
      lengths);
    - ``"axis"``: constant rotational entries (joint-frame orientations, locked hinges).
    """
    const = model.state_type == Category.CONSTANT
    trans = model.state_spatial == 1
    seg_of = np.repeat(np.arange(model.n_segments), model.x_size)
    has_marker = np.asarray(model.sensor, int)[seg_of] == 2  # SensorType.POSITION
    return {"marker_offset": const & trans & has_marker,
            "segment_length": const & trans & ~has_marker,
            "axis": const & ~trans}


def physical_priors(model: KinematicModel, dt: float, *, units: str = "m", x0=None,
                    marker_noise_mm: float = 10.0, orientation_noise_deg: float = 2.0,
                    joint_speed_deg: float = 40.0, translation_speed_mm: float = 150.0,
                    initial_angle_deg: float = 90.0, initial_translation_mm: float = 1000.0,
                    marker_offset_mm: float = 20.0, segment_length_mm: float = 20.0,
                    axis_deg: float = 10.0) -> Priors:
    """``S0``, ``R``, ``V`` in physical units (the defaults of :func:`mocap_graph.fit.fit`).

    Every argument is a standard deviation; lengths are given in mm and converted to the
    model's ``units`` (``'m'``, ``'cm'`` or ``'mm'``), angles in degrees (converted to rad):

    - ``V``: ``marker_noise_mm`` on every position row, ``orientation_noise_deg`` on
      quaternion and goniometer rows (``V = diag(σ²)``);
    - ``R = dt · diag(q²)`` on the time-varying entries (Brownian motion
      ``x_{k+1} = x_k + w_k``, ``w_k ~ N(0, R)``): ``q = joint_speed_deg`` deg/√s on angles,
      ``translation_speed_mm`` mm/√s on translations; zero on constants;
    - ``S0``: ``initial_angle_deg`` / ``initial_translation_mm`` on the time-varying entries
      (the first frame's spread around ``x0``: broad, the data place the first frame);
      ``marker_offset_mm``, ``segment_length_mm``, ``axis_deg`` on the constants of each kind
      of :func:`constant_kinds`.

    ``x0`` (nX,) defaults to zeros. The defaults and the literature they come from are in
    docs/priors.md ('Physical priors'); they were not tuned to any recording.
    """
    if units not in _MM_PER_UNIT:
        raise OptionError(f"units must be one of {sorted(_MM_PER_UNIT)}, got {units!r}")
    dt = float(np.asarray(dt, float).ravel()[0])
    if not (np.isfinite(dt) and dt > 0):
        raise OptionError(f"dt must be a positive number of seconds, got {dt}")
    args = dict(marker_noise_mm=marker_noise_mm, orientation_noise_deg=orientation_noise_deg,
                joint_speed_deg=joint_speed_deg, translation_speed_mm=translation_speed_mm,
                initial_angle_deg=initial_angle_deg, initial_translation_mm=initial_translation_mm,
                marker_offset_mm=marker_offset_mm, segment_length_mm=segment_length_mm,
                axis_deg=axis_deg)
    for name, v in args.items():
        fv = float(v)
        if not np.isfinite(fv) or fv < 0 or (fv == 0 and name in ("marker_noise_mm", "orientation_noise_deg")):
            raise OptionError(f"physical_priors: {name} must be a finite standard deviation "
                              f"{'> 0' if name.endswith('noise_mm') or name.endswith('noise_deg') else '>= 0'}, got {v!r}")
    L = 1.0 / _MM_PER_UNIT[units]  # model units per mm
    A = np.pi / 180.0
    tv = model.state_type == Category.TIME_VARYING
    ang = model.state_spatial == 2
    kinds = constant_kinds(model)
    std_s = np.zeros(model.nX)
    std_s[tv & ang] = initial_angle_deg * A
    std_s[tv & ~ang] = initial_translation_mm * L
    std_s[kinds["marker_offset"]] = marker_offset_mm * L
    std_s[kinds["segment_length"]] = segment_length_mm * L
    std_s[kinds["axis"]] = axis_deg * A
    q = np.where(tv, np.where(ang, joint_speed_deg * A, translation_speed_mm * L), 0.0)
    v_std = np.where(model.residual_spatial == 1, marker_noise_mm * L, orientation_noise_deg * A)
    x0 = np.zeros(model.nX) if x0 is None else np.asarray(x0, float).ravel()
    return check_priors(model, Priors(x0, np.diag(std_s ** 2), np.diag(dt * q ** 2), np.diag(v_std ** 2)))
