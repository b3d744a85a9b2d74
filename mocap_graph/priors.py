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

__all__ = ["Priors", "check_priors", "compressed_priors"]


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


def as_covariance(name: str, mat, n: int, what: str) -> np.ndarray:
    """``mat`` as an (n, n) covariance (a length-n vector is its diagonal), or a
    :class:`DataShapeError` naming the matrix, the expected shape (``what``: what n counts) and
    the offending entry: wrong shape, non-finite, not symmetric, negative diagonal."""
    m = np.asarray(mat, float)
    if m.ndim == 1 and m.size == n:
        m = np.diag(m)
    if m.shape != (n, n):
        raise DataShapeError(f"{name} must be {n} x {n} ({what}), got shape {m.shape}")
    if not np.all(np.isfinite(m)):
        raise DataShapeError(f"{name} has non-finite entries")
    if not np.allclose(m, m.T, rtol=1e-10, atol=1e-12 * max(1.0, np.abs(m).max())):
        i, j = (int(v) for v in np.unravel_index(np.argmax(np.abs(m - m.T)), m.shape))
        raise DataShapeError(f"{name} must be symmetric: entry ({i + 1},{j + 1}) = {m[i, j]} but ({j + 1},{i + 1}) = {m[j, i]}")
    d = np.diag(m)
    if np.any(d < 0):
        i = int(np.flatnonzero(d < 0)[0])
        raise DataShapeError(f"{name} diagonal entry {i + 1} is negative ({d[i]})")
    return np.ascontiguousarray(m)


def check_priors(model: KinematicModel, priors: Priors) -> Priors:
    """Validate shapes, symmetry and finiteness; returns float copies."""
    x0 = np.asarray(priors.x0, float).ravel()
    if x0.size != model.nX:
        raise DataShapeError(f"x0 has {x0.size} entries, the model has nX = {model.nX}")
    if not np.all(np.isfinite(x0)):
        i = int(np.flatnonzero(~np.isfinite(x0))[0])
        raise DataShapeError(f"x0 entry {i + 1} ({model.state_names[i]}) is {x0[i]}")
    out = {name: as_covariance(name, mat, n, what)
           for name, mat, n, what in (("S0", priors.S0, model.nX, "nX"), ("R", priors.R, model.nX, "nX"),
                                      ("V", priors.V, model.nR, "nR (residual rows)"))}
    if np.any(np.diag(out["V"]) <= 0):
        i = int(np.flatnonzero(np.diag(out["V"]) <= 0)[0])
        raise DataShapeError(f"V diagonal entry {i + 1} ({model.residual_names[i]}) must be positive, got {np.diag(out['V'])[i]}")
    return Priors(x0, out["S0"], out["R"], out["V"])
