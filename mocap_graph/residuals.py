"""Residuals of position, quaternion and goniometer sensors, their Jacobians, and missing data.

For sensor segment ``s`` with world pose ``p_s, q_s``:

- position:    ``r = y - p_s``                               (3 rows), ``J = -Jp_s``
- quaternion:  ``r = vec(conj(q_s) ⊗ y)``                     (3 rows)
- goniometer:  ``r = y - θ_s`` (the segment's own hinge)     (1 row),  ``J = -1`` at ``θ_s``

Quaternion Jacobian. With world angular velocity ``ω = Jw_s dx``, ``dq_s = ½ [0, ω] ⊗ q_s``, so
``d conj(q_s) = -½ conj(q_s) ⊗ [0, ω]`` and, writing ``e = conj(q_s) ⊗ y = [e_w, e_v]`` and
``a = R_sᵀ ω`` (body frame), ``dr = -½ vec([0, a] ⊗ e) = -½ (e_w I - [e_v]_×) a``:

    J = -½ (e_w I - [e_v]_×) R_sᵀ Jw_s.

Replacing ``y`` by ``-y`` flips ``e``, hence ``r`` and ``J`` together: the cost does not depend on
the sign of the measured quaternion.

Missing data: a sensor whose *first* measured value is NaN is missing (all its rows NaN); any
other row whose residual is NaN (a NaN later component of a position; any NaN in a quaternion)
is dropped as well. ``observed = ~isnan(r)``.

``J`` always has all ``nX`` columns; estimators select the active ones. ``Jw_s`` is whatever
the kinematics give: with manifold rotation joints (kernel joint code 5) it is the derivative
with respect to their local perturbations, and so is ``J`` (nothing here changes).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

from ._signals import call_kernel
from .errors import DataShapeError
from .kinematics import _forward, _qmul, kernel_arrays
from .model import KinematicModel

__all__ = ["ResidualEvaluation", "check_measurements", "evaluate_residuals"]


@njit(cache=True)
def _residual_into(y, x, parent, joint, axis, x_start, x_end, coupling, coupling_table, col_of,
                   col_end, sens_seg, sens_type, y_start, r_start, with_jac, r, pred, J, p, q, R,
                   Jp, Jw):
    """Residual r (nR), prediction pred (nY) and, if with_jac, J (nR, nC) for one frame.

    Jacobian columns as in :func:`.kinematics._forward` (``col_of``, ``col_end``; identity map
    for all nX columns). p, q, R, Jp, Jw are workspaces (N,3), (N,4), (N,3,3), (N,3,nC),
    (N,3,nC); Jp/Jw zero once. J is fully overwritten.
    """
    _forward(x, parent, joint, axis, x_start, x_end, coupling, coupling_table, col_of, col_end,
             with_jac, p, q, R, Jp, Jw)
    nX = x.size
    if with_jac:
        J[:, :] = 0.0
    qc = np.empty(4)
    for i in range(sens_seg.size):
        s = sens_seg[i]
        st = sens_type[i]
        y0 = y_start[i]
        r0 = r_start[i]
        ncol = col_end[s]
        if st == 2:
            for j in range(3):
                pred[y0 + j] = p[s, j]
                r[r0 + j] = y[y0 + j] - p[s, j]
            if with_jac:
                for j in range(3):
                    for c in range(ncol):
                        J[r0 + j, c] = -Jp[s, j, c]
            nr = 3
        elif st == 4:
            for j in range(4):
                pred[y0 + j] = q[s, j]
            qc[0] = q[s, 0]
            qc[1] = -q[s, 1]
            qc[2] = -q[s, 2]
            qc[3] = -q[s, 3]
            e = _qmul(qc, y[y0:y0 + 4])
            r[r0] = e[1]
            r[r0 + 1] = e[2]
            r[r0 + 2] = e[3]
            if with_jac:
                # M = -1/2 (e_w I - [e_v]_x) R_s^T  (3 x 3), then J = M Jw_s
                ew, ex, ey, ez = e[0], e[1], e[2], e[3]
                A = np.empty((3, 3))
                A[0, 0] = ew
                A[0, 1] = ez
                A[0, 2] = -ey
                A[1, 0] = -ez
                A[1, 1] = ew
                A[1, 2] = ex
                A[2, 0] = ey
                A[2, 1] = -ex
                A[2, 2] = ew
                M = np.empty((3, 3))
                for a_ in range(3):
                    for b_ in range(3):
                        acc = 0.0
                        for m in range(3):
                            acc += A[a_, m] * R[s, b_, m]  # (R_s^T)[m, b_] = R[s, b_, m]
                        M[a_, b_] = -0.5 * acc
                for a_ in range(3):
                    for c in range(ncol):
                        J[r0 + a_, c] = (M[a_, 0] * Jw[s, 0, c] + M[a_, 1] * Jw[s, 1, c]
                                         + M[a_, 2] * Jw[s, 2, c])
            nr = 3
        else:  # goniometer on the segment's own hinge
            th = x[x_start[s]]
            pred[y0] = th
            r[r0] = y[y0] - th
            if with_jac and col_of[x_start[s]] >= 0:
                J[r0, col_of[x_start[s]]] = -1.0
            nr = 1
        if np.isnan(y[y0]):
            for j in range(nr):
                r[r0 + j] = np.nan
    return nX


@njit(cache=True, nogil=True)
def _residual_batch(Y, X, parent, joint, axis, x_start, x_end, coupling, coupling_table, sens_seg,
                    sens_type, y_start, r_start, nR, col_of, col_end, with_jac):
    """Residuals (T, nR), predictions (T, nY) and, if ``with_jac``, Jacobians (T, nR, nC) for
    every frame, in the columns of the column map ``col_of``, ``col_end``
    (:func:`.kinematics.column_map`; the identity map ``arange(nX)``, ``x_end`` gives all nX
    columns; estimators that need a few entries' derivatives ask for those: the whole-body
    model in mode 1, 23 of 209 columns, 9x less memory and Jacobian work). Without ``with_jac``
    the Jacobian is (T, nR, 0). One kernel for every case: each compiled top-level kernel
    optimises again the kinematics it calls, so fewer of them is a shorter first run
    (docs/method.md 'Compiled kernels')."""
    T = X.shape[0]
    n = parent.size
    nC = 0
    if with_jac:
        for c in col_of:
            if c >= 0:
                nC += 1
    rr = np.empty((T, nR))
    pp = np.empty((T, Y.shape[1]))
    JJ = np.zeros((T, nR, nC))
    p = np.empty((n, 3))
    q = np.empty((n, 4))
    R = np.empty((n, 3, 3))
    Jp = np.zeros((n, 3, nC))
    Jw = np.zeros((n, 3, nC))
    for t in range(T):
        _residual_into(Y[t], X[t], parent, joint, axis, x_start, x_end, coupling, coupling_table,
                       col_of, col_end, sens_seg, sens_type, y_start, r_start, with_jac, rr[t], pp[t],
                       JJ[t], p, q, R, Jp, Jw)
    return rr, pp, JJ


def batch_residuals(k: Any, Y: np.ndarray, X: np.ndarray, jacobian: bool,
                    columns: tuple[np.ndarray, np.ndarray] | None = None
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_residual_batch` with the kernel arrays ``k`` (:func:`kernel_arrays`): ``(r (T, nR),
    pred (T, nY), J (T, nR, nC))``, J in the columns ``columns = (col_of, col_end)`` of
    :func:`.kinematics.column_map` (default: all nX), (T, nR, 0) without ``jacobian``. ``Y``,
    ``X`` must be C-contiguous float64 (other layouts would be other compiled versions).
    Ctrl-C during the call is raised once it returns (:func:`._signals.call_kernel`)."""
    if columns is None:
        col_of, col_end = np.arange(X.shape[1], dtype=np.int64), k.x_end
    else:
        col_of, col_end = columns
    return call_kernel(_residual_batch, Y, X, k.parent, k.joint, k.axis, k.x_start, k.x_end,
                       k.coupling, k.coupling_table, k.sensor_segments, k.sensor_type, k.y_start,
                       k.r_start, k.nR, np.ascontiguousarray(col_of, dtype=np.int64),
                       np.ascontiguousarray(col_end, dtype=np.int64), bool(jacobian))


@dataclass(frozen=True)
class ResidualEvaluation:
    """Residuals of a state sequence against measurements.

    ``residual`` (T, nR) with NaN on unobserved rows, ``prediction`` (T, nY) (the model's
    predicted measurements, defined for every sensor), ``jacobian`` (T, nR, nX) = ∂r/∂x
    (None when not requested), ``observed`` (T, nR) bool.
    """

    residual: np.ndarray
    prediction: np.ndarray
    jacobian: np.ndarray | None
    observed: np.ndarray


#: Quaternion samples whose norm is off 1 by more than this are normalised, with a
#: :class:`~mocap_graph.errors.MocapGraphWarning`; within it they are used as given (a norm
#: ``1 ± ε`` scales the sample's weight by ``(1 ± ε)²``).
QUATERNION_NORM_TOLERANCE = 1e-3
#: Quaternion samples with a norm below this (all zeros, as writers mark a gap) are missing data.
QUATERNION_ZERO_NORM = 1e-9


def check_measurements(model: KinematicModel, Y, *, frames_axis: int = 0, min_frames: int = 0,
                       what: str = "measurements") -> np.ndarray:
    """Return ``Y`` as a C-contiguous float (T, nY) array or raise a :class:`DataShapeError`.

    ``frames_axis=0`` means ``Y`` is (T, nY); 1 means the toolbox's (nY, T). A single frame may
    be given as a vector. NaN is missing data; ±inf is rejected with the offending entry named;
    so is a complex or non-numeric array, and fewer than ``min_frames`` frames (``what`` names
    the array in messages, e.g. ``"trial 2"``).

    Quaternion sensors: a sample whose norm is below :data:`QUATERNION_ZERO_NORM` (all zeros)
    is missing data (set to NaN); one whose norm is off 1 by more than
    :data:`QUATERNION_NORM_TOLERANCE` is divided by its norm. Either is reported with one
    :class:`~mocap_graph.errors.MocapGraphWarning` per call naming the sensors; the caller's
    array is never modified.
    """
    if np.iscomplexobj(Y):
        raise DataShapeError(f"{what} must be real numbers, got a complex array (take the real part "
                             "explicitly if that is what you mean)")
    try:
        Y = np.asarray(Y, dtype=float)
    except (TypeError, ValueError) as exc:
        raise DataShapeError(f"{what} must be an array of numbers: {exc}") from None
    if Y.ndim == 1:
        Y = Y[None, :] if frames_axis == 0 else Y[:, None]
    if Y.ndim != 2:
        raise DataShapeError(f"measurements must be a 2-D array, got {Y.ndim} dimensions")
    if frames_axis == 1:
        Y = Y.T
    have = "have" if what.endswith("s") else "has"
    if Y.shape[1] != model.nY:
        raise DataShapeError(
            f"{what} {have} {Y.shape[1]} rows per frame, the model expects {model.nY} "
            f"({_sensor_summary(model)})")
    if Y.shape[0] < min_frames:
        raise DataShapeError(f"{what} {have} {Y.shape[0]} frames, at least {min_frames} needed "
                             f"(frames along axis {frames_axis} of a {'(T, nY)' if frames_axis == 0 else '(nY, T)'} array)")
    bad = np.isinf(Y)
    if bad.any():
        t, i = np.argwhere(bad)[0]
        raise DataShapeError(
            f"{what}: row {i + 1} ({model.measurement_names[i]}), frame {t + 1}: value {Y[t, i]} "
            "is infinite; use NaN for missing data")
    return _normalise_quaternions(model, _kernel_ready(Y), what)


def _kernel_ready(a: np.ndarray) -> np.ndarray:
    """``a`` as a C-contiguous, writable float array (a copy only when it is not one already).

    Numba compiles a kernel once per argument type, and a read-only array (a frozen result, a
    ``broadcast_to`` view) is another type: passing every array writable keeps one compiled
    version of each kernel (first-run compile time)."""
    return np.require(a, dtype=float, requirements=("C", "W"))


def _normalise_quaternions(model: KinematicModel, Y: np.ndarray, what: str) -> np.ndarray:
    """Quaternion samples of ``Y`` (T, nY): near-zero ones missing, non-unit ones normalised
    (:func:`check_measurements`); a copy when anything changes."""
    from .model import SensorType

    quat = [i for i, s in enumerate(model.sensor_segments) if model.sensor[s] == SensorType.QUATERNION]
    if not quat or Y.shape[0] == 0:
        return Y
    names = model.sensor_names()
    zeroed, scaled = [], []
    out = Y
    for i in quat:
        rows = model.sensor_y_rows(i)
        q = Y[:, rows]
        n = np.sqrt(np.sum(q * q, axis=1))  # NaN where any component is missing
        with np.errstate(invalid="ignore"):
            zero = n < QUATERNION_ZERO_NORM
            off = ~zero & (np.abs(n - 1.0) > QUATERNION_NORM_TOLERANCE)
        if zero.any() or off.any():
            if out is Y:
                out = Y.copy()
            out[np.flatnonzero(zero), rows] = np.nan
            out[np.ix_(np.flatnonzero(off), np.arange(rows.start, rows.stop))] = q[off] / n[off, None]
        if zero.any():
            zeroed.append(f"{names[i]} ({int(zero.sum())})")
        if off.any():
            scaled.append(f"{names[i]} ({int(off.sum())}, norms {float(n[off].min()):.4g} to {float(n[off].max()):.4g})")
    if zeroed or scaled:
        import warnings

        from .errors import MocapGraphWarning

        parts = []
        if zeroed:
            parts.append("all-zero quaternion samples treated as missing data: " + ", ".join(zeroed))
        if scaled:
            parts.append(f"quaternion samples with a norm off 1 by more than {QUATERNION_NORM_TOLERANCE:g} "
                         "normalised: " + ", ".join(scaled))
        warnings.warn(f"{what}: " + "; ".join(parts), MocapGraphWarning, stacklevel=3)
    return out


def _sensor_summary(model: KinematicModel) -> str:
    from collections import Counter

    from .model import SENSOR_Y_SIZE, SensorType

    c = Counter(SensorType(model.sensor[s]) for s in model.sensor_segments)
    parts = [f"{n} {st.name.lower()} sensor{'s' if n > 1 else ''} x {SENSOR_Y_SIZE[st]}"
             for st, n in c.items()]
    return " + ".join(parts) if parts else "no sensors"


def _check_states(model: KinematicModel, X) -> np.ndarray:
    X = np.asarray(X, dtype=float)
    if X.ndim == 1:
        X = X[None, :]
    if X.ndim != 2 or X.shape[1] != model.nX:
        raise DataShapeError(f"states must have {model.nX} entries per frame (model nX), got shape {X.shape}")
    if not np.all(np.isfinite(X)):
        t, i = np.argwhere(~np.isfinite(X))[0]
        raise DataShapeError(f"state entry {i + 1} ({model.state_names[i]}), frame {t + 1} is {X[t, i]}")
    return _kernel_ready(X)


def evaluate_residuals(model: KinematicModel, Y, X, *, jacobian: bool = True,
                       rotations: str = "additive") -> ResidualEvaluation:
    """Residuals, predictions and (optionally) Jacobians for measurements ``Y`` (T, nY) and
    states ``X`` (T, nX) (or single frames as vectors; ``X`` of one frame broadcasts).

    ``rotations``: ``"additive"`` (default) gives the Jacobian columns of rotation joints with
    respect to the rotation vector itself (``∂r/∂v``, the seed's); ``"manifold"`` with respect
    to the local right perturbation ``δ`` of ``Exp(v) Exp(δ)`` (``docs/rotations.md``).
    Residuals and predictions do not depend on it."""
    Y = check_measurements(model, Y)
    X = _check_states(model, X)
    if X.shape[0] == 1 and Y.shape[0] > 1:
        X = np.ascontiguousarray(np.broadcast_to(X, (Y.shape[0], model.nX)))
    if X.shape[0] != Y.shape[0]:
        raise DataShapeError(f"states have {X.shape[0]} frames, measurements {Y.shape[0]}")
    k = kernel_arrays(model, rotations)
    r, pred, J = batch_residuals(k, Y, X, jacobian)
    return ResidualEvaluation(r, pred, J if jacobian else None, ~np.isnan(r))
