"""SO(3) primitives for rotation joints held on the manifold (see ``docs/rotations.md``).

A rotation joint's three state entries are a *chart* of its rotation: the rotation vector
``v = Log(R)`` with ``|v| <= π``. Every derivative and every update is in the local right
perturbation ``δ ∈ R³`` (about the segment's own axes):

- exponential:  ``Exp(φ) = I + (sin θ/θ) [φ]_× + ((1 - cos θ)/θ²) [φ]_×²``,  ``θ = |φ|``;
- logarithm:    ``Log(R)``, the rotation vector of angle in ``[0, π]`` (computed from the unit
  quaternion ``q = quat(R)`` with ``q_w >= 0``: ``Log = 2 atan2(|q_v|, q_w) q_v/|q_v|``);
- retraction:   ``v ⊕ δ = Log(Exp(v) Exp(δ))``;
- minus:        ``v ⊖ v_ref = Log(Exp(v_ref)ᵀ Exp(v))`` (``(v_ref ⊕ d) = v`` for ``d = v ⊖ v_ref``);
- right Jacobian ``J_r(φ) = I - ((1 - cos θ)/θ²) [φ]_× + ((θ - sin θ)/θ³) [φ]_×²`` with
  ``Exp(φ + ε) ≈ Exp(φ) Exp(J_r(φ) ε)``; left Jacobian ``J_l(φ) = J_r(-φ) = J_r(φ)ᵀ``;
- inverse       ``J_r⁻¹(φ) = I + ½ [φ]_× + (1/θ² - cot(θ/2)/(2θ)) [φ]_×²``, regular for
  ``θ < 2π`` (so everywhere on the wrapped chart ``θ <= π``).

Derivatives of ``d = v ⊖ v_ref`` with respect to the local perturbations, at zero
(``v → v ⊕ δ``, ``v_ref → v_ref ⊕ ε``):

    ∂d/∂δ = J_r⁻¹(d),        ∂d/∂ε = -J_l⁻¹(d) = -J_r⁻¹(d)ᵀ.

(``Log(Exp(d) Exp(δ)) ≈ d + J_r⁻¹(d) δ`` and ``Log(Exp(-ε) Exp(d)) ≈ d - J_l⁻¹(d) ε``.)

State-level versions (``state_retract``, ``state_minus``, ``state_minus_jacobians``) act on a
vector whose rotation triplets start at the positions ``rot`` (int array) and that is plain
Euclidean elsewhere: ``x ⊕ δ`` adds outside the triplets, ``x ⊖ x_ref`` subtracts there.
Quaternions are scalar first. numpy versions broadcast over leading axes; the ``_nb_*``
versions are the numba kernels' scalar forms (same equations, one triplet at a time).
"""

from __future__ import annotations

import numpy as np
from numba import njit

# quat(Exp(v)) and the Hamilton product: the kinematics' own kernels (one implementation)
from .kinematics import _qmul as _nb_qmul
from .kinematics import _rotvec_quat as _nb_exp_quat
from .kinematics import quat_multiply as _qmul

__all__ = [
    "exp_quat",
    "left_jacobian_inverse",
    "log_quat",
    "minus",
    "retract",
    "right_jacobian",
    "right_jacobian_inverse",
    "rotation_triplets",
    "state_minus",
    "state_minus_jacobians",
    "state_retract",
    "wrap",
]

#: Below this angle the series forms are used (errors below 1e-16 relative).
_SMALL = 1e-4


# --------------------------------------------------------------------------- numpy versions
def _skew(v: np.ndarray) -> np.ndarray:
    """[v]_× (..., 3, 3)."""
    z = np.zeros(v.shape[:-1])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return np.stack([np.stack([z, -w, y], -1), np.stack([w, z, -x], -1), np.stack([-y, x, z], -1)], -2)


def exp_quat(v) -> np.ndarray:
    """``quat(Exp(v))`` = ``[cos(θ/2), sin(θ/2) v/θ]`` (..., 4) for rotation vectors (..., 3)."""
    v = np.asarray(v, float)
    th = np.linalg.norm(v, axis=-1, keepdims=True)
    small = th < _SMALL
    s = np.where(small, 0.5 - th**2 / 48.0, np.sin(0.5 * th) / np.where(small, 1.0, th))
    w = np.where(small, 1.0 - th**2 / 8.0, np.cos(0.5 * th))
    return np.concatenate([w, s * v], axis=-1)


def log_quat(q) -> np.ndarray:
    """``Log`` of unit quaternions (..., 4) -> rotation vectors (..., 3) with angle in [0, π]."""
    q = np.asarray(q, float)
    q = np.where(q[..., :1] < 0, -q, q)
    qv = q[..., 1:]
    n = np.linalg.norm(qv, axis=-1, keepdims=True)
    w = q[..., :1]
    small = n < 1e-8
    # angle = 2 atan2(n, w); factor angle / n, series 2/w (1 - n²/(3w²)) for tiny n (w ≈ 1 there)
    ws = np.where(small, w, 1.0)
    fac = np.where(small, 2.0 / ws * (1.0 - n**2 / (3.0 * ws**2)),
                   2.0 * np.arctan2(n, w) / np.where(small, 1.0, n))
    return fac * qv


def wrap(v) -> np.ndarray:
    """``Log(Exp(v))``: the same rotation with angle in [0, π] (..., 3)."""
    return log_quat(exp_quat(v))


def retract(v, delta) -> np.ndarray:
    """``v ⊕ δ = Log(Exp(v) Exp(δ))`` (..., 3)."""
    return log_quat(_qmul(exp_quat(v), exp_quat(delta)))


def minus(v, v_ref) -> np.ndarray:
    """``v ⊖ v_ref = Log(Exp(v_ref)ᵀ Exp(v))`` (..., 3)."""
    qr = exp_quat(v_ref)
    qr[..., 1:] *= -1.0
    return log_quat(_qmul(qr, exp_quat(v)))


def right_jacobian(phi) -> np.ndarray:
    """``J_r(φ)`` (..., 3, 3)."""
    phi = np.asarray(phi, float)
    th2 = np.sum(phi**2, axis=-1)[..., None, None]
    th = np.sqrt(th2)
    small = th < _SMALL
    ths = np.where(small, 1.0, th)
    a = np.where(small, 0.5 - th2 / 24.0, (1.0 - np.cos(ths)) / ths**2)
    b = np.where(small, 1.0 / 6.0 - th2 / 120.0, (ths - np.sin(ths)) / ths**3)
    K = _skew(phi)
    return np.eye(3) - a * K + b * (K @ K)


def right_jacobian_inverse(phi) -> np.ndarray:
    """``J_r⁻¹(φ)`` (..., 3, 3); regular for ``|φ| < 2π``."""
    phi = np.asarray(phi, float)
    th2 = np.sum(phi**2, axis=-1)[..., None, None]
    th = np.sqrt(th2)
    small = th < _SMALL
    ths = np.where(small, 1.0, th)
    c = np.where(small, 1.0 / 12.0 + th2 / 720.0,
                 1.0 / ths**2 - np.cos(0.5 * ths) / (2.0 * ths * np.sin(0.5 * ths)))
    K = _skew(phi)
    return np.eye(3) + 0.5 * K + c * (K @ K)


def left_jacobian_inverse(phi) -> np.ndarray:
    """``J_l⁻¹(φ) = J_r⁻¹(φ)ᵀ`` (..., 3, 3)."""
    return np.swapaxes(right_jacobian_inverse(phi), -1, -2)


def rotation_triplets(entries, starts) -> np.ndarray:
    """Positions within ``entries`` (sorted state indices) of the rotation triplets that start at
    the state indices ``starts`` and lie in ``entries`` (int64, sorted)."""
    entries = np.asarray(entries, dtype=np.int64)
    pos = {int(e): i for i, e in enumerate(entries)}
    out = np.array([pos[int(s)] for s in np.asarray(starts, dtype=np.int64) if int(s) in pos],
                   dtype=np.int64)
    for i in out:  # a joint's three entries are estimated together
        assert i + 2 < entries.size and entries[i + 2] == entries[i] + 2, "a rotation triplet is split"
    return np.ascontiguousarray(out)


def state_retract(x, delta, rot) -> np.ndarray:
    """``x ⊕ δ`` (..., n): ``x + δ`` outside the rotation triplets at positions ``rot``,
    ``Log(Exp(v) Exp(δ_v))`` on them. One vector goes through the compiled kernel (the graph
    solvers call this per frame: NumPy's per-call overhead on 3-vectors was most of the
    incremental solver's time)."""
    if np.ndim(x) == 1 and np.shape(x) == np.shape(delta):
        return _nb_state_retract(np.array(x, float), np.array(delta, float), np.array(rot, dtype=np.int64))
    out = np.asarray(x, float) + np.asarray(delta, float)
    for i in np.asarray(rot, dtype=np.int64):
        out[..., i:i + 3] = retract(np.asarray(x)[..., i:i + 3], np.asarray(delta)[..., i:i + 3])
    return out


def state_minus(x, x_ref, rot) -> np.ndarray:
    """``x ⊖ x_ref`` (..., n): ``x - x_ref`` outside the rotation triplets, ``Log(Exp(v_ref)ᵀ Exp(v))``
    on them (one vector: the compiled kernel, as :func:`state_retract`)."""
    if np.ndim(x) == 1 and np.shape(x) == np.shape(x_ref):
        return _nb_state_minus(np.array(x, float), np.array(x_ref, float), np.array(rot, dtype=np.int64))
    x = np.asarray(x, float)
    x_ref = np.asarray(x_ref, float)
    out = x - x_ref
    for i in np.asarray(rot, dtype=np.int64):
        out[..., i:i + 3] = minus(x[..., i:i + 3], x_ref[..., i:i + 3])
    return out


def state_minus_jacobians(d, rot) -> tuple[np.ndarray, np.ndarray]:
    """``(∂d/∂δ, ∂d/∂ε)`` (..., n, n) of ``d = x ⊖ x_ref`` with respect to the local perturbations
    of ``x`` and ``x_ref``: ``I`` and ``-I`` outside the triplets, ``J_r⁻¹(d_v)`` and
    ``-J_r⁻¹(d_v)ᵀ`` on them (one vector: the compiled kernel, as :func:`state_retract`)."""
    if np.ndim(d) == 1:
        Dx = _nb_minus_jacobian(np.array(d, float), np.array(rot, dtype=np.int64))
        return Dx, -Dx.T
    d = np.asarray(d, float)
    n = d.shape[-1]
    Dx = np.broadcast_to(np.eye(n), d.shape[:-1] + (n, n)).copy()
    Dr = -Dx.copy()
    for i in np.asarray(rot, dtype=np.int64):
        Ji = right_jacobian_inverse(d[..., i:i + 3])
        Dx[..., i:i + 3, i:i + 3] = Ji
        Dr[..., i:i + 3, i:i + 3] = -np.swapaxes(Ji, -1, -2)
    return Dx, Dr


# --------------------------------------------------------------------------- numba versions
@njit(cache=True, inline="always")
def _nb_log_quat_into(q, out, o):
    """Log of unit quaternion q written into out[o:o+3] (angle in [0, π])."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    n = np.sqrt(x * x + y * y + z * z)
    if n < 1e-8:
        fac = 2.0 / w * (1.0 - n * n / (3.0 * w * w))
    else:
        fac = 2.0 * np.arctan2(n, w) / n
    out[o] = fac * x
    out[o + 1] = fac * y
    out[o + 2] = fac * z


@njit(cache=True)
def _nb_right_jacobian_inverse_into(d0, d1, d2, D, o):
    """J_r⁻¹(d) written into the block D[o:o+3, o:o+3]."""
    th2 = d0 * d0 + d1 * d1 + d2 * d2
    th = np.sqrt(th2)
    if th < 1e-4:
        c = 1.0 / 12.0 + th2 / 720.0
    else:
        c = 1.0 / th2 - np.cos(0.5 * th) / (2.0 * th * np.sin(0.5 * th))
    # I + ½ [d]_x + c [d]_x², [d]_x² = d dᵀ - θ² I
    D[o, o] = 1.0 + c * (d0 * d0 - th2)
    D[o + 1, o + 1] = 1.0 + c * (d1 * d1 - th2)
    D[o + 2, o + 2] = 1.0 + c * (d2 * d2 - th2)
    D[o, o + 1] = -0.5 * d2 + c * d0 * d1
    D[o + 1, o] = 0.5 * d2 + c * d0 * d1
    D[o, o + 2] = 0.5 * d1 + c * d0 * d2
    D[o + 2, o] = -0.5 * d1 + c * d0 * d2
    D[o + 1, o + 2] = -0.5 * d0 + c * d1 * d2
    D[o + 2, o + 1] = 0.5 * d0 + c * d1 * d2


@njit(cache=True)
def _nb_state_retract(x, delta, rot):
    """x ⊕ δ for one vector (rotation triplets at positions rot)."""
    out = x + delta
    for i in rot:
        qa = _nb_exp_quat(x[i], x[i + 1], x[i + 2])
        qb = _nb_exp_quat(delta[i], delta[i + 1], delta[i + 2])
        _nb_log_quat_into(_nb_qmul(qa, qb), out, i)
    return out


@njit(cache=True)
def _nb_state_minus(x, x_ref, rot):
    """x ⊖ x_ref for one vector."""
    out = x - x_ref
    for i in rot:
        qr = _nb_exp_quat(x_ref[i], x_ref[i + 1], x_ref[i + 2])
        qr[1] = -qr[1]
        qr[2] = -qr[2]
        qr[3] = -qr[3]
        qx = _nb_exp_quat(x[i], x[i + 1], x[i + 2])
        _nb_log_quat_into(_nb_qmul(qr, qx), out, i)
    return out


@njit(cache=True)
def _nb_minus_jacobian(d, rot):
    """∂(x ⊖ x_ref)/∂δ_x (n, n) at d = x ⊖ x_ref: identity with J_r⁻¹(d_v) blocks."""
    n = d.size
    D = np.eye(n)
    for i in rot:
        _nb_right_jacobian_inverse_into(d[i], d[i + 1], d[i + 2], D, i)
    return D
