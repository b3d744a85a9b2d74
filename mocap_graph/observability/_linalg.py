"""Linear-algebra helpers of the observability tests: null spaces with a rank tolerance and a
canonical (run-to-run stable) basis of a subspace.

Rank decisions are made on column-equilibrated matrices: ``A D`` with ``D = diag(1/‖a_j‖)``
(zero columns keep scale 1). The null space is invariant under this change of variables up to
``null(A) = D null(A D)``, but the singular values of ``A D`` no longer depend on the units of the
parameters (millimetres against radians), so one relative tolerance fits every model.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "batched_rank",
    "canonical_basis",
    "largest_loading_sign",
    "null_space",
    "orthonormalize",
    "uncompensable_part",
]


def _column_scale(A: np.ndarray) -> np.ndarray:
    """(..., n) column norms of A (..., m, n), with zero columns given scale 1."""
    norms = np.sqrt(np.sum(A * A, axis=-2))
    if norms.size == 0:
        return norms
    big = norms.max(axis=-1, keepdims=True)
    # numerically zero columns keep scale 1, so they stay (numerically) zero and come out null
    return np.where(norms > 1e-14 * big, norms, 1.0)


def null_space(A: np.ndarray, rank_tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal basis (n, k) of the null space of A (m, n) and the equilibrated singular values.

    A direction is null when its singular value of ``A D`` is at most ``rank_tol · σ_max``
    (``σ_max`` the largest; an all-zero matrix has a null space of dimension n).
    """
    A = np.asarray(A, float)
    m, n = A.shape
    if n == 0:
        return np.zeros((0, 0)), np.zeros(0)
    d = _column_scale(A)
    As = A / d
    # full V only when m < n (the rows of Vt beyond m are null directions); never a full U,
    # which for a tall stacked matrix (n_samples·nR rows) would be huge
    if m > 2 * n:
        # tall: the triangular factor has the same singular values and right vectors, and its
        # SVD is (much) cheaper than LAPACK's on the tall matrix itself
        As = np.linalg.qr(As, mode="r")
    _, s, Vt = np.linalg.svd(As, full_matrices=m < n)
    s_full = np.zeros(n)
    s_full[: s.size] = s
    smax = s_full.max() if s_full.size else 0.0
    null = s_full <= rank_tol * smax if smax > 0 else np.ones(n, bool)
    Ns = Vt[null].T  # (n, k) null space of A D
    N = Ns / d[:, None]  # back to the original variables: null(A) = D null(A D)
    return orthonormalize(N), s_full


def batched_rank(A: np.ndarray, rank_tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Ranks (n_samples,) of a stack A (n_samples, m, n) and equilibrated singular values."""
    A = np.asarray(A, float)
    if A.shape[-1] == 0:
        return np.zeros(A.shape[0], int), np.zeros((A.shape[0], 0))
    d = _column_scale(A)
    s = np.linalg.svd(A / d[:, None, :], compute_uv=False)
    n = A.shape[-1]
    s_full = np.zeros((A.shape[0], n))
    s_full[:, : s.shape[1]] = s
    smax = s_full.max(axis=1, keepdims=True)
    rank = np.sum(s_full > rank_tol * smax, axis=1)
    rank = np.where(smax[:, 0] > 0, rank, 0)
    return rank, s_full


def orthonormalize(N: np.ndarray, tol: float = 1e-12) -> np.ndarray:
    """Orthonormal basis of the column span of N (n, k), Gram-Schmidt in column order
    (so the first basis vector is along the first column)."""
    N = np.asarray(N, float)
    if N.size == 0:
        return np.zeros((N.shape[0], 0))
    out: list[np.ndarray] = []
    scale = max(1.0, float(np.abs(N).max()))
    for j in range(N.shape[1]):
        v = N[:, j].copy()
        for _ in range(2):  # twice is enough (Kahan)
            for u in out:
                v -= (u @ v) * u
        nv = np.linalg.norm(v)
        if nv > tol * scale:
            out.append(v / nv)
    return np.array(out).T if out else np.zeros((N.shape[0], 0))


def canonical_basis(N: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """A basis of span(N) (n, k) that depends only on the subspace, not on how it was computed.

    The reduced row echelon form of ``Nᵀ`` is unique for a subspace: its rows are the basis,
    ordered by pivot (the first parameter each direction involves, in state order), each row
    normalised to unit length and signed so that its largest-magnitude loading is positive.
    Entries below ``tol`` (relative) are set to exactly zero, so a parameter a direction does not
    involve shows a zero loading.
    """
    N = np.asarray(N, float)
    n, k = N.shape
    if k == 0:
        return np.zeros((n, 0))
    M = orthonormalize(N).T.copy()  # (k, n) rows span the subspace
    k = M.shape[0]
    row = 0
    for col in range(n):
        if row == k:
            break
        piv = row + int(np.argmax(np.abs(M[row:, col])))
        if abs(M[piv, col]) <= tol:
            M[row:, col] = 0.0
            continue
        M[[row, piv]] = M[[piv, row]]
        M[row] /= M[row, col]
        for r in range(k):
            if r != row:
                M[r] -= M[r, col] * M[row]
        row += 1
    M[np.abs(M) <= tol * max(1.0, float(np.abs(M).max()))] = 0.0
    M = M[:row]
    M /= np.linalg.norm(M, axis=1, keepdims=True)
    M *= largest_loading_sign(M.T)[:, None]
    return M.T


def largest_loading_sign(V: np.ndarray, tie: float = 1e-9) -> np.ndarray:
    """(k,) signs making each column of V (n, k) have a positive largest loading. Loadings within
    ``tie`` (relative) of the largest count as ties, broken by parameter order, so that equal and
    opposite loadings (±1/√2) get a sign that does not depend on rounding."""
    a = np.abs(V)
    first = np.argmax(a >= (1.0 - tie) * a.max(axis=0, keepdims=True), axis=0)
    sg = np.sign(V[first, np.arange(V.shape[1])])
    return np.where(sg == 0, 1.0, sg)


def uncompensable_part(Jp: np.ndarray, Jw: np.ndarray, rank_tol: float) -> np.ndarray:
    """Per sample, the part of ``J_w`` that the time-varying entries cannot compensate:
    ``J̃_w = (I - Q Qᵀ) J_w`` with ``Q`` an orthonormal basis of ``range(J_p)``.

    ``Jp`` (S, m, nP), ``Jw`` (S, m, nW) -> (S, m, nW). ``Σ_i J̃_wiᵀ J̃_wi`` is the Schur complement
    of the time-varying blocks in the stacked information matrix (the information about the
    constants once every sample's time-varying entries are eliminated). The rank of each ``J_p``
    is decided on its equilibrated columns with ``rank_tol``.
    """
    if Jp.shape[2] == 0:
        return Jw.copy()
    d = np.sqrt(np.sum(Jp * Jp, axis=1))
    big = d.max(axis=1, keepdims=True)
    d = np.where(d > 1e-14 * np.maximum(big, 1e-300), d, 1.0)
    U, s, _ = np.linalg.svd(Jp / d[:, None, :], full_matrices=False)
    keep = s > rank_tol * np.maximum(s[:, :1], 1e-300)
    Q = U * keep[:, None, :]
    return Jw - Q @ (np.swapaxes(Q, 1, 2) @ Jw)
