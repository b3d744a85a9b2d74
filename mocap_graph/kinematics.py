"""Forward kinematics of the segment tree and its analytic Jacobians.

For segment ``k`` with parent ``a`` (parent frame ``p_a``, ``R_a``, ``q_a``):

=============  ==========================================  ===================
joint          child frame                                 parameters
=============  ==========================================  ===================
slide S        ``p_k = p_a + R_a (d e_axis)``, ``q_k = q_a``   ``d``
translation T  ``p_k = p_a + R_a t``, ``q_k = q_a``             ``t`` (3)
hinge H        ``q_k = q_a ⊗ quat(θ e_axis)``, ``p_k = p_a``   ``θ``
rotation R     ``q_k = q_a ⊗ quat(v)``, ``p_k = p_a``           ``v`` (3), angle-axis
=============  ==========================================  ===================

Jacobians are propagated down the tree in the world frame: ``Jp_k = ∂p_k/∂x`` (3 x nX) and the
angular Jacobian ``Jw_k`` (3 x nX) with ``dR_k = [Jw_k dx]_× R_k``:

- S/T:  ``Jp_k = Jp_a + Jw_a × u`` (column-wise cross, ``u = R_a t``) ``+ R_a ∂t/∂x``;
  ``Jw_k = Jw_a``.
- H:    ``Jw_k = Jw_a + R_a e_axis`` in column θ; ``Jp_k = Jp_a``.
- R:    ``Jw_k = Jw_a + R_a J_l(v)`` in columns v, with the SO(3) left Jacobian
  ``J_l(v) = I + (1 - cos φ)/φ² [v]_× + (φ - sin φ)/φ³ [v]_×²``, ``φ = |v|``;
  ``Jp_k = Jp_a``. This is the derivative with respect to the additive rotation vector
  (``rotations="additive"``, the seed's); it is singular at ``|v| = 2π``.
- R on the manifold (``rotations="manifold"``, kernel joint code 5, see
  ``docs/rotations.md``): the same pose, derivatives with respect to the local right
  perturbation ``δ`` (``q_k = q_a ⊗ Exp(v) ⊗ Exp(δ)``): ``Jw_k = Jw_a + R_k`` in columns v
  (the child's own axes in world), never singular.

Segment ``k`` depends only on entries of its ancestors, which come earlier in the state, so
column loops stop at the end of segment ``k``'s own entries.

Coupled entries (:meth:`~mocap_graph.model.KinematicModel.with_couplings`,
``docs/model-format.md``): before the pass, each dependent entry is computed from its
independent one, ``x_d = out_scale f(in_scale x_i + in_offset) + out_offset`` (``f`` piecewise
polynomial), in evaluation order; the pass runs on these values, and a dependent entry's direct
term above (``R_a e_axis`` of a slide or hinge, ``R_a e_j`` of a translation component) goes,
times ``∂x_d/∂x_r`` (the product of the slopes down its chain), into the column of the chain's
free entry ``r``; its own column stays zero. ``J(x) = J_uncoupled(xe) ∂xe/∂x`` exactly. A
segment's column extent ``x_end`` includes the free entries of its dependents (the knee's
translations come before the knee angle in the state).

The kernels are compiled with numba (``cache=True``: the first call in a new environment
compiles for a few seconds, later runs load from the cache). numba's cache checks only the
file a kernel is defined in: after editing this file, the cached kernels of ``residuals.py``
and ``filters.py`` (which compile ``_forward`` into themselves) keep the old code until their
own files change; run with ``NUMBA_CACHE_DIR`` set to an empty folder, or delete
``mocap_graph/__pycache__/*.nb*``, to test an edit here (measured: a deliberate error in
``_column`` went unnoticed by tests/test_coupled.py through the stale cache, and was caught with
a fresh one).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numba import njit

from .errors import DataShapeError, OptionError
from .model import KinematicModel

__all__ = [
    "Pose",
    "column_map",
    "forward_kinematics",
    "quat_conjugate",
    "quat_multiply",
    "quat_to_rotmat",
    "rotvec_to_quat",
]


# --------------------------------------------------------------------------- quaternion helpers
@njit(cache=True, inline="always")
def _qmul(a, b):
    """Hamilton product a ⊗ b of scalar-first quaternions."""
    out = np.empty(4)
    out[0] = a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3]
    out[1] = a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2]
    out[2] = a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1]
    out[3] = a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0]
    return out


@njit(cache=True, inline="always")
def _qrot(q, R):
    """Rotation matrix of unit quaternion q, written into R (3 x 3)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    R[0, 0] = 1.0 - 2.0 * (y * y + z * z)
    R[0, 1] = 2.0 * (x * y - w * z)
    R[0, 2] = 2.0 * (x * z + w * y)
    R[1, 0] = 2.0 * (x * y + w * z)
    R[1, 1] = 1.0 - 2.0 * (x * x + z * z)
    R[1, 2] = 2.0 * (y * z - w * x)
    R[2, 0] = 2.0 * (x * z - w * y)
    R[2, 1] = 2.0 * (y * z + w * x)
    R[2, 2] = 1.0 - 2.0 * (x * x + y * y)


@njit(cache=True, inline="always")
def _rotvec_quat(v0, v1, v2):
    """quat(v) = [cos(φ/2), sin(φ/2) v/φ], φ = |v|; series below φ = 1e-4 (error < 1e-17)."""
    phi2 = v0 * v0 + v1 * v1 + v2 * v2
    phi = np.sqrt(phi2)
    out = np.empty(4)
    if phi < 1e-4:
        s = 0.5 - phi2 / 48.0
        out[0] = 1.0 - phi2 / 8.0
    else:
        s = np.sin(0.5 * phi) / phi
        out[0] = np.cos(0.5 * phi)
    out[1] = s * v0
    out[2] = s * v1
    out[3] = s * v2
    return out


@njit(cache=True, inline="always")
def _left_jacobian(v0, v1, v2, Jl):
    """SO(3) left Jacobian J_l(v) = I + a [v]_× + b [v]_×², written into Jl (3 x 3)."""
    phi2 = v0 * v0 + v1 * v1 + v2 * v2
    if phi2 < 1e-8:
        a = 0.5 - phi2 / 24.0
        b = 1.0 / 6.0 - phi2 / 120.0
    else:
        phi = np.sqrt(phi2)
        a = (1.0 - np.cos(phi)) / phi2
        b = (phi - np.sin(phi)) / (phi2 * phi)
    # [v]_x and [v]_x^2 = v v^T - |v|^2 I
    Jl[0, 0] = 1.0 + b * (v0 * v0 - phi2)
    Jl[1, 1] = 1.0 + b * (v1 * v1 - phi2)
    Jl[2, 2] = 1.0 + b * (v2 * v2 - phi2)
    Jl[0, 1] = -a * v2 + b * v0 * v1
    Jl[1, 0] = a * v2 + b * v0 * v1
    Jl[0, 2] = a * v1 + b * v0 * v2
    Jl[2, 0] = -a * v1 + b * v0 * v2
    Jl[1, 2] = -a * v0 + b * v1 * v2
    Jl[2, 1] = a * v0 + b * v1 * v2


# --------------------------------------------------------------------------- coupled entries
@njit(cache=True, inline="always")
def _piece_value(tab, first, n, u):
    """(f(u), f'(u)) of the piecewise polynomial in rows ``first .. first+n-1`` of ``tab``
    (row: ``lo, ref, c_0 .. c_d``; the last piece with ``lo <= u``, the first below it)."""
    lo_i = first
    hi_i = first + n - 1
    # binary search for the last row with lo <= u
    while lo_i < hi_i:
        mid = (lo_i + hi_i + 1) // 2
        if tab[mid, 0] <= u:
            lo_i = mid
        else:
            hi_i = mid - 1
    du = u - tab[lo_i, 1]
    w = tab.shape[1]
    f = 0.0
    df = 0.0
    for m in range(w - 1, 1, -1):
        df = df * du + f
        f = f * du + tab[lo_i, m]
    return f, df


@njit(cache=True)
def _couple(x, coupling, coupling_table, xe, dep_of, slope):
    """Effective state ``xe`` (nX,) = ``x`` with each dependent entry computed from its
    independent one, in the order of ``coupling`` (rows ``dep, ind, root, ind_row, first, n``);
    ``dep_of[e]`` = the coupling row of entry e (-1: free) and ``slope[c]`` = ∂xe[dep]/∂x[root]
    (the chain rule down a chain of couplings). Header row ``first - 1`` of the table holds
    ``in_scale, in_offset, out_scale, out_offset``."""
    for i in range(x.size):
        xe[i] = x[i]
        dep_of[i] = -1
    for c in range(coupling.shape[0]):
        d = coupling[c, 0]
        ind = coupling[c, 1]
        up = coupling[c, 3]
        first = coupling[c, 4]
        h = first - 1
        u = coupling_table[h, 0] * xe[ind] + coupling_table[h, 1]
        f, df = _piece_value(coupling_table, first, coupling[c, 5], u)
        xe[d] = coupling_table[h, 2] * f + coupling_table[h, 3]
        g = coupling_table[h, 2] * df * coupling_table[h, 0]
        if up >= 0:
            g *= slope[up]
        slope[c] = g
        dep_of[d] = c


@njit(cache=True, inline="always")
def _column(e, col_of, dep_of, coupling, slope):
    """(column, weight) that entry e's direct Jacobian term goes to: its own column with weight
    1, or, for a dependent entry, its chain's free entry's column with weight ∂x_e/∂x_root."""
    if dep_of.size > 0:
        c = dep_of[e]
        if c >= 0:
            return col_of[coupling[c, 2]], slope[c]
    return col_of[e], 1.0


# --------------------------------------------------------------------------- the tree recursion
@njit(cache=True)
def _forward(x, parent, joint, axis, x_start, x_end, coupling, coupling_table, col_of, col_end,
             with_jac, p, q, R, Jp, Jw):
    """Fill p (N,3), q (N,4), R (N,3,3) and, if with_jac, Jp, Jw (N,3,nC) for one state x.

    Jacobian columns are those of :func:`column_map`: state entry i goes to column
    ``col_of[i]`` (skipped when -1), and segment k's columns are ``0 .. col_end[k] - 1``
    (identity map: ``col_of = arange(nX)``, ``col_end = x_end``, all nX columns). Only columns
    < col_end[k] of segment k are written (the others are zero by construction: a segment
    depends only on its ancestors' entries), so buffers can be reused between calls provided
    they were zero once.

    Performance: an estimator that needs derivatives with respect to a few entries only (a
    filter in mode 1 on the whole-body model: 23 of 209) asks for those columns, and the
    column loops below shrink accordingly (the Jacobian of the whole-body model: 9x fewer
    columns to propagate).

    Coupled entries (``coupling``, ``coupling_table``: :class:`KernelArrays`; zero rows for a
    model without couplings): the pose uses each dependent entry's function of its independent
    one, whatever ``x`` holds there, and its direct Jacobian term goes, times the chain's
    slope, into the column of the chain's free entry (``x_end`` reaches that column).
    """
    n = parent.size
    nc = coupling.shape[0]
    if nc > 0:
        xe = np.empty(x.size)
        dep_of = np.empty(x.size, np.int64)
        slope = np.empty(nc)
        _couple(x, coupling, coupling_table, xe, dep_of, slope)
    else:
        xe = x
        dep_of = np.empty(0, np.int64)
        slope = np.empty(0)
    p[0, :] = 0.0
    q[0, :] = 0.0
    q[0, 0] = 1.0
    R[0, :, :] = 0.0
    for i in range(3):
        R[0, i, i] = 1.0
    Jl = np.empty((3, 3))
    for k in range(1, n):
        a = parent[k]
        jt = joint[k]
        i0 = x_start[k]
        ncol = col_end[k]
        if jt == 1 or jt == 2:
            # translational joint: u = R_a t
            u0 = 0.0
            u1 = 0.0
            u2 = 0.0
            if jt == 1:
                ax = axis[k]
                d = xe[i0]
                u0 = R[a, 0, ax] * d
                u1 = R[a, 1, ax] * d
                u2 = R[a, 2, ax] * d
            else:
                for j in range(3):
                    t = xe[i0 + j]
                    u0 += R[a, 0, j] * t
                    u1 += R[a, 1, j] * t
                    u2 += R[a, 2, j] * t
            p[k, 0] = p[a, 0] + u0
            p[k, 1] = p[a, 1] + u1
            p[k, 2] = p[a, 2] + u2
            q[k, :] = q[a, :]
            R[k, :, :] = R[a, :, :]
            if with_jac:
                for c in range(col_end[a]):
                    w0 = Jw[a, 0, c]
                    w1 = Jw[a, 1, c]
                    w2 = Jw[a, 2, c]
                    Jw[k, 0, c] = w0
                    Jw[k, 1, c] = w1
                    Jw[k, 2, c] = w2
                    # Jw_a x u
                    Jp[k, 0, c] = Jp[a, 0, c] + w1 * u2 - w2 * u1
                    Jp[k, 1, c] = Jp[a, 1, c] + w2 * u0 - w0 * u2
                    Jp[k, 2, c] = Jp[a, 2, c] + w0 * u1 - w1 * u0
                for c in range(col_end[a], ncol):
                    for r_ in range(3):
                        Jp[k, r_, c] = 0.0
                        Jw[k, r_, c] = 0.0
                if jt == 1:
                    c, wt = _column(i0, col_of, dep_of, coupling, slope)
                    if c >= 0:
                        for r_ in range(3):
                            Jp[k, r_, c] += wt * R[a, r_, axis[k]]
                else:
                    for j in range(3):
                        c, wt = _column(i0 + j, col_of, dep_of, coupling, slope)
                        if c >= 0:
                            for r_ in range(3):
                                Jp[k, r_, c] += wt * R[a, r_, j]
        else:
            # rotational joint
            if jt == 3:
                h = 0.5 * xe[i0]
                dq = np.zeros(4)
                dq[0] = np.cos(h)
                dq[1 + axis[k]] = np.sin(h)
            else:
                dq = _rotvec_quat(xe[i0], xe[i0 + 1], xe[i0 + 2])
            q[k, :] = _qmul(q[a], dq)
            _qrot(q[k], R[k])
            p[k, :] = p[a, :]
            if with_jac:
                for c in range(col_end[a]):
                    for r_ in range(3):
                        Jp[k, r_, c] = Jp[a, r_, c]
                        Jw[k, r_, c] = Jw[a, r_, c]
                for c in range(col_end[a], ncol):
                    for r_ in range(3):
                        Jp[k, r_, c] = 0.0
                        Jw[k, r_, c] = 0.0
                if jt == 3:
                    c, wt = _column(i0, col_of, dep_of, coupling, slope)
                    if c >= 0:
                        for r_ in range(3):
                            Jw[k, r_, c] += wt * R[a, r_, axis[k]]
                elif jt == 5:
                    # manifold rotation: q_k = q_a ⊗ Exp(v) ⊗ Exp(δ), ω = R_k δ at δ = 0
                    for j in range(3):
                        c = col_of[i0 + j]
                        if c < 0:
                            continue
                        for r_ in range(3):
                            Jw[k, r_, c] += R[k, r_, j]
                else:
                    _left_jacobian(xe[i0], xe[i0 + 1], xe[i0 + 2], Jl)
                    for j in range(3):
                        c = col_of[i0 + j]
                        if c < 0:
                            continue
                        for r_ in range(3):
                            s = 0.0
                            for m in range(3):
                                s += R[a, r_, m] * Jl[m, j]
                            Jw[k, r_, c] += s
    return ncol


@njit(cache=True)
def _forward_batch(X, parent, joint, axis, x_start, x_end, coupling, coupling_table):
    """Positions (T,N,3) and quaternions (T,N,4) for states X (T,nX); no Jacobians."""
    T = X.shape[0]
    n = parent.size
    P = np.empty((T, n, 3))
    Q = np.empty((T, n, 4))
    R = np.empty((n, 3, 3))
    dummy = np.zeros((n, 3, 0))
    col_of = np.arange(X.shape[1])
    nojac = T < 0  # a runtime False: one compiled _forward for every caller
    for t in range(T):
        _forward(X[t], parent, joint, axis, x_start, x_end, coupling, coupling_table, col_of, x_end,
                 nojac, P[t], Q[t], R, dummy, dummy)
    return P, Q


@dataclass(frozen=True)
class Pose:
    """World-frame poses of every segment: ``p_world_segment`` (T, N, 3), ``q_world_segment`` (T, N, 4)."""

    p_world_segment: np.ndarray
    q_world_segment: np.ndarray


def forward_kinematics(model: KinematicModel, X) -> Pose:
    """Poses of all segments for states ``X`` of shape (nX,) or (T, nX).

    Returns a :class:`Pose` whose arrays have a leading frame axis (T = 1 for a single state).
    """
    X = np.asarray(X, dtype=float)
    if X.ndim == 1:
        X = X[None, :]
    if X.ndim != 2 or X.shape[1] != model.nX:
        raise DataShapeError(f"states must have {model.nX} entries per frame (model nX), got shape {X.shape}")
    k = kernel_arrays(model)
    P, Q = _forward_batch(np.require(X, dtype=float, requirements=("C", "W")), k.parent, k.joint, k.axis, k.x_start, k.x_end,
                          k.coupling, k.coupling_table)
    return Pose(P, Q)


@dataclass(frozen=True)
class KernelArrays:
    """The model's integer arrays, contiguous int64, as the numba kernels take them."""

    parent: np.ndarray
    joint: np.ndarray
    axis: np.ndarray
    x_start: np.ndarray
    x_end: np.ndarray  #: one past the last state column segment k depends on
    sensor_segments: np.ndarray
    sensor_type: np.ndarray
    y_start: np.ndarray
    r_start: np.ndarray
    nY: int
    nR: int
    #: (nc, 6) int64, one row per coupling in evaluation order: dependent entry, independent
    #: entry, the chain's free entry, the coupling row of the independent entry (-1: free),
    #: first table row of its pieces, number of pieces
    coupling: np.ndarray = field(default_factory=lambda: np.zeros((0, 6), np.int64))
    #: (rows, 2 + d + 1) float64: per coupling a header row ``in_scale, in_offset, out_scale,
    #: out_offset, 0...`` then its pieces ``lo, ref, c_0 .. c_d`` (zero-padded to the largest d)
    coupling_table: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))


_KERNEL_CACHE: dict[tuple[int, str], tuple[KinematicModel, KernelArrays]] = {}

#: Kernel joint code of a rotation joint held on the manifold (local Jacobian, same pose).
MANIFOLD_ROTATION = 5
ROTATIONS = ("additive", "manifold")


def check_rotations(rotations: str) -> str:
    """``rotations`` if it is ``"additive"`` or ``"manifold"``, else an :class:`OptionError`."""
    if rotations not in ROTATIONS:
        raise OptionError(f"rotations must be 'additive' or 'manifold', got {rotations!r}")
    return rotations


def kernel_arrays(model: KinematicModel, rotations: str = "additive") -> KernelArrays:
    """Kernel arrays of ``model``, computed once per model object and ``rotations``.

    ``rotations="manifold"`` replaces the rotation joints' code 4 by :data:`MANIFOLD_ROTATION`
    in ``joint``, so every kernel computes Jacobians with respect to the local perturbation of
    those joints (``docs/rotations.md``); ``"additive"`` (default) keeps the seed's.
    """
    check_rotations(rotations)
    hit = _KERNEL_CACHE.get((id(model), rotations))
    if hit is not None and hit[0] is model:
        return hit[1]
    i64 = lambda a: np.ascontiguousarray(np.asarray(a, dtype=np.int64))
    x_end = np.zeros(model.n_segments, dtype=np.int64)
    coupling, table = _coupling_arrays(model)
    seg_root_end = np.zeros(model.n_segments, dtype=np.int64)  # one past the roots of its dependents
    seg_of = np.repeat(np.arange(model.n_segments), model.x_size)
    for row in coupling:
        s = seg_of[row[0]]
        seg_root_end[s] = max(seg_root_end[s], row[2] + 1)
    for k in range(1, model.n_segments):
        # ancestors come first, so the largest column segment k depends on is its own last one;
        # segments without parameters inherit their parent's extent; a coupled entry's effect
        # goes into its free entry's column, which may come later.
        own = model.x_start[k] + model.x_size[k]
        x_end[k] = max(own, x_end[model.parent[k]], seg_root_end[k])
    joint = i64(model.joint).copy()
    if rotations == "manifold":
        joint[joint == 4] = MANIFOLD_ROTATION
    ka = KernelArrays(
        parent=i64(model.parent), joint=joint, axis=i64(model.axis),
        x_start=i64(model.x_start), x_end=x_end,
        sensor_segments=i64(model.sensor_segments),
        sensor_type=i64(model.sensor[model.sensor_segments]) if model.n_sensors else np.zeros(0, np.int64),
        y_start=i64(model.y_start), r_start=i64(model.r_start), nY=model.nY, nR=model.nR,
        coupling=coupling, coupling_table=table,
    )
    if len(_KERNEL_CACHE) > 64:
        _KERNEL_CACHE.clear()
    _KERNEL_CACHE[(id(model), rotations)] = (model, ka)
    return ka


def _coupling_arrays(model: KinematicModel) -> tuple[np.ndarray, np.ndarray]:
    """The kernels' ``coupling`` (nc, 6) and ``coupling_table`` arrays of ``model.couplings``."""
    cs = model.couplings
    width = 2 + max([c.function.coef.shape[1] for c in cs] + [4])
    row_of = {int(c.dependent): k for k, c in enumerate(cs)}
    coupling = np.zeros((len(cs), 6), np.int64)
    rows: list[np.ndarray] = []
    n_rows = 0
    for k, c in enumerate(cs):
        d, i = int(c.dependent), int(c.independent)
        root = i
        while root in row_of:
            root = int(cs[row_of[root]].independent)
        head = np.zeros(width)
        head[:4] = c.in_scale, c.in_offset, c.out_scale, c.out_offset
        rows.append(head[None, :])
        f = c.function
        pieces = np.zeros((f.lo.size, width))
        pieces[:, 0] = f.lo
        pieces[:, 1] = f.ref
        pieces[:, 2:2 + f.coef.shape[1]] = f.coef
        coupling[k] = d, i, root, row_of.get(i, -1), n_rows + 1, f.lo.size
        rows.append(pieces)
        n_rows += 1 + f.lo.size
    table = np.ascontiguousarray(np.vstack(rows)) if rows else np.zeros((0, width))
    return np.ascontiguousarray(coupling), table


def column_map(model: KinematicModel, columns) -> tuple[np.ndarray, np.ndarray]:
    """Jacobian column map of the kernels for the state entries ``columns`` (sorted, 0-based):
    ``col_of`` (nX,) the column of each entry (-1: not computed) and ``col_end`` (N,) the number
    of columns segment k depends on (those of entries < ``x_end[k]``)."""
    columns = np.asarray(columns, dtype=np.int64)
    assert np.all(np.diff(columns) > 0), "columns must be sorted and unique"
    col_of = np.full(model.nX, -1, dtype=np.int64)
    col_of[columns] = np.arange(columns.size)
    col_end = np.searchsorted(columns, kernel_arrays(model).x_end).astype(np.int64)
    return col_of, np.ascontiguousarray(col_end)


# --------------------------------------------------------------------------- plain-numpy helpers
def quat_multiply(a, b) -> np.ndarray:
    """Hamilton product of scalar-first quaternions, broadcasting over leading axes."""
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    w1, x1, y1, z1 = np.moveaxis(a, -1, 0)
    w2, x2, y2, z2 = np.moveaxis(b, -1, 0)
    return np.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
                     w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                     w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2], axis=-1)


def quat_conjugate(q) -> np.ndarray:
    q = np.array(q, dtype=float)
    q[..., 1:] *= -1.0
    return q


def rotvec_to_quat(v) -> np.ndarray:
    """quat(v) for angle-axis vectors v (..., 3)."""
    v = np.asarray(v, float)
    phi = np.linalg.norm(v, axis=-1, keepdims=True)
    small = phi < 1e-4
    s = np.where(small, 0.5 - phi**2 / 48.0, np.sin(0.5 * phi) / np.where(small, 1.0, phi))
    w = np.where(small, 1.0 - phi**2 / 8.0, np.cos(0.5 * phi))
    return np.concatenate([w, s * v], axis=-1)


def quat_to_rotmat(q) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of unit quaternions (..., 4)."""
    q = np.asarray(q, float)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)
