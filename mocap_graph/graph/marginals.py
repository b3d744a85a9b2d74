"""Back-substitution and marginal covariances from the conditionals of an eliminated chain.

Eliminating a trial's frames in time order (the constants ``W`` last) leaves, per frame, a
Gaussian conditional on at most the next frame and the constants:

    R_k δX_k + S_k δX_{k+1} + U_k δW = d_k                               (R_k upper triangular)

stored as arrays of a :class:`ConditionalChain`, and for the constants ``R_w δW = d_w``.

Back-substitution (newest frame first): ``δX_k = R_k⁻¹ (d_k - S_k δX_{k+1} - U_k δW)``.

Marginal covariances, with ``G_k = -R_k⁻¹ [S_k  U_k]`` and ``Σ_W = R_w⁻¹ R_w⁻ᵀ``:

    Σ_k   = R_k⁻¹ R_k⁻ᵀ + G_k Σ_{k+1,W} G_kᵀ,      Σ_{k+1,W} = [[Σ_{k+1}, C_{k+1}], [C_{k+1}ᵀ, Σ_W]]
    C_k   = Cov(X_k, W) = -R_k⁻¹ (S_k C_{k+1} + U_k Σ_W).

This is what a Bayes tree's marginals compute for this chain-plus-hub structure, in O(T) small
dense products (``gtsam.Marginals`` grows faster than linearly here; README "Performance").
Back-substitution is compiled with numba; the covariance recursion is NumPy + LAPACK. ``tests/test_graph_factors.py`` checks them against
``gtsam.Marginals``; the linear-Gaussian tests against a Kalman filter + RTS smoother.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.linalg.lapack import dtrtri

__all__ = [
    "ChainBuilder",
    "ConditionalBlock",
    "ConditionalChain",
    "back_substitute",
    "chain_covariances",
    "chain_from_blocks",
    "chain_lag_covariances",
]


@dataclass(frozen=True)
class ConditionalBlock:
    """``R δx + Σ_j S_j δs_j = d`` for frontal key ``key`` and separator keys ``sep``."""

    key: int
    R: np.ndarray
    sep: tuple[int, ...]
    S: tuple[np.ndarray, ...]
    d: np.ndarray


@dataclass(frozen=True)
class ConditionalChain:
    """One trial's conditionals, frames in time order: ``R`` (T, n, n), ``S`` (T, n, n) on the
    next frame (zero for the last), ``U`` (T, n, nW) on the constants, ``d`` (T, n)."""

    R: np.ndarray
    S: np.ndarray
    U: np.ndarray
    d: np.ndarray

    @property
    def n_frames(self) -> int:
        return int(self.R.shape[0])


class ChainBuilder:
    """The arrays of a :class:`ConditionalChain` of frames ``keys`` (time order), filled one
    conditional at a time (any order): from :class:`ConditionalBlock` s (:meth:`add_block`) or
    straight from an eliminated ``gtsam.GaussianBayesNet`` (:meth:`add_bayes_net`, one call per
    conditional into its ``[R S d]``, without the intermediate blocks)."""

    def __init__(self, keys, n: int, w_key: int | None, nW: int) -> None:
        T = len(keys)
        self.pos = {int(k): i for i, k in enumerate(keys)}
        self.n, self.w_key, self.nW = n, w_key, nW
        self.R = np.zeros((T, n, n))
        self.S = np.zeros((T, n, n))
        self.U = np.zeros((T, n, nW))
        self.d = np.zeros((T, n))

    def _separator(self, i: int, key: int, sk: int, blk: np.ndarray) -> None:
        if self.w_key is not None and sk == self.w_key:
            self.U[i] = blk
        else:
            assert self.pos.get(sk) == i + 1, f"separator {sk} of frame {key} is not the next frame"
            self.S[i] = blk

    def add_block(self, c: ConditionalBlock) -> None:
        i = self.pos[c.key]
        self.R[i] = c.R
        self.d[i] = c.d
        for sk, blk in zip(c.sep, c.S):
            self._separator(i, c.key, sk, blk)

    def add_bayes_net(self, bn) -> None:
        """Every conditional of ``bn`` (one frontal frame each, separators: the next frame
        and/or the constants). ``augmentedJacobianUnweighted()`` is ``[R S d]`` as stored,
        a copy, with the separator blocks contiguous in key order."""
        n, nW, w_key = self.n, self.nW, self.w_key
        for j in range(bn.size()):
            c = bn.at(j)
            keys = c.keys()
            key = int(keys[0])
            i = self.pos[key]
            Ab = c.augmentedJacobianUnweighted()
            self.R[i] = Ab[:, :n]
            self.d[i] = Ab[:, -1]
            col = n
            for sk in keys[1:]:
                width = nW if w_key is not None and sk == w_key else n
                self._separator(i, key, sk, Ab[:, col:col + width])
                col += width
            assert col == Ab.shape[1] - 1, "separator dimensions do not add up"

    def chain(self) -> ConditionalChain:
        return ConditionalChain(self.R, self.S, self.U, self.d)


def chain_from_blocks(blocks: list[ConditionalBlock], keys, n: int, w_key: int | None, nW: int) -> ConditionalChain:
    """Arrange conditionals (any order) of frames ``keys`` (time order) into a chain."""
    b = ChainBuilder(keys, n, w_key, nW)
    for c in blocks:
        b.add_block(c)
    return b.chain()


def conditionals_of(bn, dims: dict[int, int]) -> list[ConditionalBlock]:
    """The conditionals of a ``gtsam.GaussianBayesNet`` (one frontal variable each); ``dims``
    maps keys to dimensions (the wrapper does not expose them)."""
    out = []
    for i in range(bn.size()):
        c = bn.at(i)
        keys = [int(k) for k in c.keys()]
        # R(), S(), d() are views into the conditional's storage, freed with the Bayes net:
        # copy them now
        S_all = np.array(c.S(), copy=True)
        blocks, col = [], 0
        for k in keys[1:]:  # GTSAM keeps the separator blocks contiguous, in key order
            blocks.append(S_all[:, col:col + dims[k]])
            col += dims[k]
        assert col == S_all.shape[1], "separator dimensions do not add up"
        out.append(ConditionalBlock(keys[0], np.array(c.R(), copy=True), tuple(keys[1:]), tuple(blocks),
                                    np.array(c.d(), copy=True)))
    return out


@njit(cache=True)
def _upper_solve(R, b):
    n = b.size
    x = np.empty(n)
    for i in range(n - 1, -1, -1):
        s = b[i]
        for j in range(i + 1, n):
            s -= R[i, j] * x[j]
        x[i] = s / R[i, i]
    return x


@njit(cache=True)
def _back_substitute(R, S, U, d, dW):
    T, n = d.shape
    dX = np.empty((T, n))
    for t in range(T - 1, -1, -1):
        rhs = d[t] - U[t] @ dW
        if t < T - 1:
            rhs -= S[t] @ dX[t + 1]
        dX[t] = _upper_solve(R[t], rhs)
    return dX


def back_substitute(chain: ConditionalChain, dW: np.ndarray) -> np.ndarray:
    """δX (T, n) of a chain given the constants' step δW (nW,)."""
    from .._signals import _DeferredInterrupt

    with _DeferredInterrupt():  # Ctrl-C raised when the compiled call returns
        return _back_substitute(chain.R, chain.S, chain.U, chain.d, np.ascontiguousarray(dW, dtype=float))


def _upper_inverse(R: np.ndarray) -> np.ndarray:
    """``R⁻¹`` of an upper-triangular ``R`` (LAPACK ``dtrtri``)."""
    Ri, info = dtrtri(R, lower=0)
    if info != 0:  # a zero on the diagonal: the conditional is singular
        raise np.linalg.LinAlgError(f"singular triangular factor (dtrtri info {info})")
    return Ri


def _covariance_recursion(chain: ConditionalChain, Sigma_W: np.ndarray, lag: bool
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """The backward recursion of the module docstring, newest frame first:

        G_k = -R_k⁻¹ [S_k  U_k],   A_k = G_k Σ_{k+1,W} [I; 0],   B_k = C_k = G_k Σ_{k+1,W} [0; I]
        Σ_k = R_k⁻¹ R_k⁻ᵀ + A_k (-R_k⁻¹ S_k)ᵀ + B_k (-R_k⁻¹ U_k)ᵀ,     lag_k = A_k

    NumPy with LAPACK's triangular inverse: O(T) products of (n x n) and (n x nW) blocks, each
    one BLAS call, so a Python loop costs about what a compiled one does (measured: 6 000 frames,
    n 61, nW 60, within load noise of the former numba kernel) and nothing to compile on the
    first run (about 7 s of numba compilation saved, docs/method.md 'Compiled kernels')."""
    R, S, U = chain.R, chain.S, chain.U
    T, n, _ = R.shape
    nW = U.shape[2]
    cov = np.empty((T, n, n))
    cw = np.empty((T, n, nW))
    lags = np.zeros((max(T - 1, 0), n, n)) if lag else None
    for t in range(T - 1, -1, -1):
        Ri = _upper_inverse(R[t])
        own = Ri @ Ri.T
        Gw = -(Ri @ U[t])
        if t < T - 1:
            Gs = -(Ri @ S[t])
            A = Gs @ cov[t + 1] + Gw @ cw[t + 1].T  # G Σ_sep, first block column
            B = Gs @ cw[t + 1] + Gw @ Sigma_W  # G Σ_sep, W block column
            c = own + A @ Gs.T + B @ Gw.T
            if lags is not None:
                lags[t] = A
        else:
            B = Gw @ Sigma_W
            c = own + B @ Gw.T
        cw[t] = B
        cov[t] = 0.5 * (c + c.T)
    return cov, cw, lags


def chain_covariances(chain: ConditionalChain, Sigma_W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Marginal covariances (T, n, n) of every frame and cross-covariances (T, n, nW) with the
    constants, given the constants' marginal covariance ``Sigma_W`` (nW, nW)."""
    cov, cw, _ = _covariance_recursion(chain, np.ascontiguousarray(Sigma_W, dtype=float), False)
    return cov, cw


def chain_lag_covariances(chain: ConditionalChain, Sigma_W: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`chain_covariances` and the lag-one cross covariances of consecutive frames, from
    the same backward recursion: ``(cov (T, n, n), cw (T, n, nW), lag (T-1, n, n))`` with

        lag_k = Cov(X_k, X_{k+1}) = G_k Σ_{k+1,W} [I; 0] = -R_k⁻¹ (S_k Σ_{k+1} + U_k C_{k+1}ᵀ)

    (``X_k = G_k [X_{k+1}; W] + ε_k`` with ``ε_k`` independent of ``(X_{k+1}, W)``). The E-step of
    :func:`mocap_graph.noise.estimate_noise` needs them for ``E[(X_{k+1} - X_k)²]``."""
    cov, cw, lags = _covariance_recursion(chain, np.ascontiguousarray(Sigma_W, dtype=float), True)
    assert lags is not None
    return cov, cw, lags


def upper_covariance(R: np.ndarray) -> np.ndarray:
    """``R⁻¹ R⁻ᵀ`` for upper-triangular ``R``."""
    if R.size == 0:
        return np.zeros((0, 0))
    Ri = _upper_inverse(np.ascontiguousarray(R, dtype=float))
    return Ri @ Ri.T
