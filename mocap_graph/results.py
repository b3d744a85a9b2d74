"""Named estimation results.

An :class:`Estimate` holds what every estimator returns, frames first:

- ``X`` (T, nX) states, ``Err`` (T, nX) standard errors,
- ``residual`` (T, nR) NaN on unobserved rows, ``prediction`` (T, nY) for every sensor (including
  frames where the sensor was missing: that is the model's gap filling),
- ``cost`` (T,) the per-frame objective as the estimator defines it,
- ``S_last`` (nX, nX) covariance of the last frame's full state,

and reads by name: ``est["forearm.angle"]`` is that entry's trajectory, ``est.stderr(name)`` its
standard error, ``est.constants`` the constant entries' final values with standard errors.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .model import Category, KinematicModel

__all__ = ["Estimate"]


@dataclass(frozen=True, eq=False)
class Estimate:
    """Result of an estimator; see the module docstring for the fields and their shapes."""

    model: KinematicModel
    method: str
    X: np.ndarray
    Err: np.ndarray
    residual: np.ndarray
    prediction: np.ndarray
    cost: np.ndarray
    S_last: np.ndarray
    iterations: np.ndarray | None = None
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return int(self.X.shape[0])

    def __getitem__(self, name: str) -> np.ndarray:
        """Trajectory (T,) of the state entry called ``name``."""
        return self.X[:, self.model.state_index(name)]

    def stderr(self, name: str) -> np.ndarray:
        """Standard error (T,) of the state entry called ``name``."""
        return self.Err[:, self.model.state_index(name)]

    @property
    def constants(self) -> dict[str, tuple[float, float]]:
        """``{name: (value, standard error)}`` of the constant entries at the last frame."""
        c = self.model.constant_indices
        return {self.model.state_names[i]: (float(self.X[-1, i]), float(self.Err[-1, i])) for i in c}

    def rms_residual(self) -> np.ndarray:
        """(nR,) RMS of each residual row over the frames where it was observed."""
        with np.errstate(invalid="ignore"):
            return np.sqrt(np.nanmean(self.residual**2, axis=0))

    def to_toolbox(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(X, Err, S, Res, Pred, Cost)`` shaped as the toolbox returns them (columns = frames),
        predictions of missing sensors set to NaN as in the original."""
        pred = self.prediction.copy()
        m = self.model
        missing = np.isnan(self.residual)
        for i in range(m.n_sensors):
            first_r = int(m.r_start[i])
            pred[missing[:, first_r], m.sensor_y_rows(i)] = np.nan
        return (self.X.T.copy(), self.Err.T.copy(), self.S_last.copy(), self.residual.T.copy(),
                pred.T, self.cost[None, :].copy())

    def summary(self, truth: np.ndarray | None = None) -> str:
        """A short table: per state entry the final value and standard error; with ``truth``
        (T, nX), the RMSE and the fraction within ±1.96 standard errors."""
        m = self.model
        lines = [f"{self.method}: {self.n_frames} frames, total cost {np.nansum(self.cost):.4g}"]
        hdr = f"  {'entry':<28} {'kind':<5} {'final':>10} {'stderr':>9}"
        if truth is not None:
            hdr += f" {'RMSE':>9} {'in 95%':>7}"
        lines.append(hdr)
        for i, name in enumerate(m.state_names):
            kind = "tv" if m.state_type[i] == Category.TIME_VARYING else "const"
            row = f"  {name:<28} {kind:<5} {self.X[-1, i]:>10.4g} {self.Err[-1, i]:>9.3g}"
            if truth is not None:
                e = self.X[:, i] - truth[:, i]
                cov = np.mean(np.abs(e) <= 1.96 * self.Err[:, i])
                row += f" {np.sqrt(np.mean(e**2)):>9.3g} {cov:>7.2f}"
            lines.append(row)
        return "\n".join(lines)

    def __repr__(self) -> str:
        return f"Estimate({self.method!r}, {self.n_frames} frames, nX={self.model.nX})"
