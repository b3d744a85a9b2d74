"""Linear-algebra helpers of the observability tests: null spaces with a scale-aware rank
tolerance and a canonical (run-to-run stable) basis of a subspace.

The rank decision rule (docs/observability.md, "The rank decision"): a matrix ``A`` (m, n) is
judged on ``A D`` with ``D = diag(1/d_j)``, where ``d_j`` is the norm of the column of the
*unprojected* Jacobian the column comes from (its units), and a singular value counts as zero
when it is at most ``rank_tol · σ_ref``, ``σ_ref`` the largest singular value of the unprojected
``J D``. For an unprojected matrix (tests 1 and 2) ``A = J`` and this is plain equilibration.
For a projected residue (test 3: what the time-varying entries cannot compensate) the scale and
the reference come from the unprojected constants' Jacobian, never from the residue: a residue
that is rounding noise must stay noise, not be blown up to unit length. The null space is
invariant under the change of variables, ``null(A) = D null(A D)``, and the singular values of
``A D`` no longer depend on the units of the parameters (millimetres against radians), so one
relative tolerance fits every model.

A column whose norm is below ``1e-14`` of the largest (a parameter no sensor depends on) is
scaled by the largest norm instead, so it stays (numerically) zero and comes out null; nothing is
ever divided by a zero norm.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "batched_rank",
    "canonical_basis",
    "column_scale",
    "largest_loading_sign",
    "null_space",
    "orthonormalize",
    "reference_singular_value",
    "uncompensable_part",
]

_NEGLIGIBLE_COLUMN = 1e-14


def column_scale(A: np.ndarray) -> np.ndarray:
    """(..., n) column norms of A (..., m, n), negligible columns (below ``1e-14`` of the
    largest) given the largest norm (1 when every column is zero), so the scale is never 0."""
    A = np.asarray(A, float)
    norms = np.sqrt(np.sum(A * A, axis=-2))
    if norms.size == 0:
        return norms
    big = norms.max(axis=-1, keepdims=True)
    fill = np.where(big > 0, big, 1.0)
    return np.where(norms > _NEGLIGIBLE_COLUMN * big, norms, fill)


def _singular_values(A: np.ndarray, compute_v: bool) -> tuple[np.ndarray, np.ndarray | None]:
    """Singular values (and right vectors Vt, full when m < n) of A (m, n); a tall A goes through
    its triangular factor first (same singular values and right vectors, much cheaper SVD)."""
    m, n = A.shape
    if m == 0:
        return np.zeros(0), np.eye(n)
    if m > 2 * n:
        A = np.asarray(np.linalg.qr(A, mode="r"))
    if not compute_v:
        return np.linalg.svd(A, compute_uv=False), None
    _, s, Vt = np.linalg.svd(A, full_matrices=m < n)
    return s, Vt


def null_space(A: np.ndarray, rank_tol: float, *, scale: np.ndarray | None = None,
               reference: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal basis (n, k) of the null space of A (m, n) and the scaled singular values (n,).

    ``scale`` (n,): the column scale ``d`` (default: A's own column norms, see
    :func:`column_scale`); give the unprojected Jacobian's when A is a projected residue.
    ``reference``: ``σ_ref`` (default: the largest singular value of ``A D``); give the
    unprojected ``J D``'s with a projected A. A direction is null when its singular value of
    ``A D`` is at most ``rank_tol · σ_ref``; with ``σ_ref = 0`` every direction is null.
    """
    A = np.asarray(A, float)
    m, n = A.shape
    if n == 0:
        return np.zeros((0, 0)), np.zeros(0)
    d = column_scale(A) if scale is None else np.asarray(scale, float)
    if d.shape != (n,) or not np.all(d > 0):
        raise ValueError(f"scale must be {n} positive column norms, got {d!r}")
    s, Vt = _singular_values(A / d, compute_v=True)
    assert Vt is not None
    s_full = np.zeros(n)
    s_full[: s.size] = s
    ref = float(s_full.max()) if reference is None else float(reference)
    null = s_full <= rank_tol * ref if ref > 0 else np.ones(n, bool)
    Ns = Vt[null].T  # (n, k) null space of A D
    N = Ns / d[:, None]  # back to the original variables: null(A) = D null(A D)
    return orthonormalize(N), s_full


def reference_singular_value(A: np.ndarray, scale: np.ndarray | None = None) -> float:
    """Largest singular value of ``A D`` (A (m, n), ``D = diag(1/scale)``, default scale: A's own
    column norms): the ``σ_ref`` of the rank decision rule; 0 for an empty or zero matrix."""
    A = np.asarray(A, float)
    if A.size == 0:
        return 0.0
    d = column_scale(A) if scale is None else np.asarray(scale, float)
    s, _ = _singular_values(A / d, compute_v=False)
    return float(s.max()) if s.size else 0.0


def batched_rank(A: np.ndarray, rank_tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Ranks (n_samples,) of a stack A (n_samples, m, n) of unprojected matrices and their
    equilibrated singular values (n_samples, n), each sample judged on its own scale."""
    A = np.asarray(A, float)
    S, m, n = A.shape
    if n == 0 or m == 0:
        return np.zeros(S, int), np.zeros((S, n))
    d = column_scale(A)
    s = np.linalg.svd(A / d[:, None, :], compute_uv=False)
    s_full = np.zeros((S, n))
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
    for j in range(N.shape[1]):
        v = N[:, j].copy()
        n0 = float(np.linalg.norm(v))
        if not n0 > 0:  # a zero (or non-finite) column adds nothing
            continue
        for _ in range(2):  # twice is enough (Kahan)
            for u in out:
                v -= (u @ v) * u
        nv = float(np.linalg.norm(v))
        if nv > tol * n0:  # relative to the column's own length: units do not matter
            out.append(v / nv)
    return np.array(out).T if out else np.zeros((N.shape[0], 0))


def canonical_basis(N: np.ndarray, tol: float = 1e-9, pivot_tol: float = 1e-6) -> np.ndarray:
    """An orthonormal basis of span(N) (n, k) that depends only on the subspace, not on how it
    was computed.

    With ``P`` the orthogonal projector onto the subspace (unique), the parameters are visited
    in state order and each one whose unit vector projects onto what is left of the subspace
    with norm above ``pivot_tol`` gives the next basis vector, that projection normalised; it is
    then removed from the subspace (deflation). So the first direction is the one most aligned
    with the first parameter the subspace involves, the next the one most aligned with the next
    such parameter among the directions orthogonal to it, and so on. Unlike a reduced row
    echelon form, no small pivot is ever divided by, so the basis stays orthonormal on large,
    ill-conditioned subspaces. Loadings below ``tol`` of a direction's largest are set to exactly
    zero (a parameter the direction does not involve shows 0); each direction is signed so its
    largest loading is positive.
    """
    N = np.asarray(N, float)
    n, k = N.shape
    if k == 0:
        return np.zeros((n, 0))
    R = orthonormalize(N)  # (n, r) orthonormal basis of what is left of the subspace
    out: list[np.ndarray] = []
    for col in range(n):
        if R.shape[1] == 0:
            break
        a = R[col].copy()  # P e_col = R a
        na = float(np.linalg.norm(a))
        if na <= pivot_tol:
            continue
        a /= na
        out.append(R @ a)
        # deflate: an orthonormal basis of span(R) ∩ (R a)⟂ is R times a basis of a⟂
        H = np.linalg.qr(a[:, None], mode="complete")[0]
        R = R @ H[:, 1:]
    C = np.array(out).T
    big = np.abs(C).max(axis=0, keepdims=True)
    C[np.abs(C) <= tol * big] = 0.0
    C /= np.linalg.norm(C, axis=0, keepdims=True)
    C *= largest_loading_sign(C)[None, :]
    return C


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
    if Jp.shape[2] == 0 or Jp.shape[1] == 0:
        return Jw.copy()
    d = column_scale(Jp)
    U, s, _ = np.linalg.svd(Jp / d[:, None, :], full_matrices=False)
    keep = (s > rank_tol * s[:, :1]) & (s[:, :1] > 0)
    Q = U * keep[:, None, :]
    return Jw - Q @ (np.swapaxes(Q, 1, 2) @ Jw)
