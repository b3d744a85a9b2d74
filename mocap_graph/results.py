"""Named estimation results.

An :class:`Estimate` holds what every estimator returns, frames first:

- ``X`` (T, nX) states, ``Err`` (T, nX) standard errors,
- ``residual`` (T, nR) NaN on unobserved rows, ``prediction`` (T, nY) for every sensor (including
  frames where the sensor was missing: that is the model's gap filling),
- ``cost`` (T,) the per-frame objective as the estimator defines it,
- ``S_last`` (nX, nX) covariance of the last frame's full state,

and reads by name: ``est["forearm.angle"]`` is that entry's trajectory, ``est.stderr(name)`` its
standard error, ``est.constants`` the constant entries' final values with standard errors.

Orientations (``docs/rotations.md``): ``est.orientation(segment)`` is the (T, 4) unit quaternion
(scalar first) of a rotation or hinge joint relative to its parent (``world=True``: of the
segment in the world), and ``est.orientation_stderr(segment)`` the (T, 3) standard errors in
radians about the segment's own axes. With manifold rotations (``info["rotations"]``) the latter
are the tangent-space standard errors the estimator reports for the joint's three entries.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import ModelError
from .model import Category, JointType, KinematicModel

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

    @property
    def rotations(self) -> str:
        """How rotation joints were updated: ``"manifold"`` or ``"additive"`` (the seed's)."""
        return str(self.info.get("rotations", "additive"))

    def _rotational_segment(self, segment: str) -> tuple[int, int]:
        m = self.model
        k = m.segment_index(segment)
        jt = int(m.joint[k])
        if jt not in (JointType.ROTATION, JointType.HINGE):
            raise ModelError(f"segment {segment!r} has a {JointType(jt).name.lower()} joint; "
                             "orientation() relative to the parent needs a rotation or hinge "
                             "joint (use world=True for any segment)")
        return k, jt

    def orientation(self, segment: str, *, world: bool = False) -> np.ndarray:
        """(T, 4) unit quaternions ``[w, x, y, z]`` of segment ``segment``'s joint rotation
        relative to its parent, ``Exp(v)`` for a rotation joint (whatever the chart's wrapping)
        or ``quat(θ e_axis)`` for a hinge; ``world=True``: the segment's orientation in the world
        frame ``q_world_segment`` (any segment). The sign is chosen with ``w >= 0``."""
        from .kinematics import forward_kinematics
        from .manifold import exp_quat

        if world:
            q = forward_kinematics(self.model, self.X).q_world_segment[:, self.model.segment_index(segment)]
        else:
            k, jt = self._rotational_segment(segment)
            i0 = int(self.model.x_start[k])
            if jt == JointType.ROTATION:
                q = exp_quat(self.X[:, i0:i0 + 3])
            else:
                v = np.zeros((self.n_frames, 3))
                v[:, int(self.model.axis[k])] = self.X[:, i0]
                q = exp_quat(v)
        return np.where(q[:, :1] < 0, -q, q)

    def orientation_stderr(self, segment: str) -> np.ndarray:
        """(T, 3) standard errors (rad) of a rotation or hinge joint's rotation about the
        segment's own axes (the right perturbation ``R·Exp(δ)``; for a hinge only its axis has
        one, the others are 0).

        With manifold rotations these are the estimator's standard errors of the joint's three
        entries. With the seed's additive rotation vector ``v`` they are propagated,
        ``δ = J_r(v) dv``, from the per-entry variances only (the estimators keep a per-frame
        covariance of the last frame only, so the cross-covariances of v's components are
        ignored here: an approximation).
        """
        k, jt = self._rotational_segment(segment)
        i0 = int(self.model.x_start[k])
        if jt == JointType.HINGE:
            out = np.zeros((self.n_frames, 3))
            out[:, int(self.model.axis[k])] = self.Err[:, i0]
            return out
        err = self.Err[:, i0:i0 + 3]
        if self.rotations == "manifold":
            return err.copy()
        from .manifold import right_jacobian

        Jr = right_jacobian(self.X[:, i0:i0 + 3])
        return np.sqrt(np.einsum("tij,tj->ti", Jr**2, err**2))

    def rms_residual(self) -> np.ndarray:
        """(nR,) RMS of each residual row over the frames where it was observed (NaN for a row
        never observed)."""
        r2 = self.residual**2
        n = np.sum(~np.isnan(r2), axis=0)
        total = np.nansum(r2, axis=0)
        return np.sqrt(np.divide(total, n, out=np.full(total.shape, np.nan), where=n > 0))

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
