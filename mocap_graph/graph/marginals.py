"""Marginal covariances of every frame and of the constants from an eliminated Bayes net.

Eliminating frames in time order and the constants last (the solvers' ordering) leaves, for each
frame, a Gaussian conditional on its separator ``s_k ⊆ {X_{k+1}, W}``

    R_k δX_k + S_k δs_k = d_k,         so   δX_k = R_k⁻¹ d_k + G_k δs_k + R_k⁻¹ ν,  G_k = -R_k⁻¹ S_k,

and for the constants ``R_w δW = d_w``. Walking the net backwards,

    Σ_W   = R_w⁻¹ R_w⁻ᵀ,
    Σ_k   = R_k⁻¹ R_k⁻ᵀ + G_k Σ_{s_k} G_kᵀ,
    Σ_kW  = G_k Σ_{s_k, W},
    Σ_k,k+1 = G_k Σ_{s_k, X_{k+1}},

where ``Σ_{s_k}`` is assembled from the already computed ``Σ_{k+1}``, ``Σ_{k+1,W}`` and ``Σ_W``.
This is what a Bayes tree's marginals do for this chain-plus-hub structure, in O(T) with a few
small dense products per frame (GTSAM's generic ``Marginals`` grows faster than linearly here:
see README, "Performance"). ``tests/test_graph_smoother.py`` checks it against ``gtsam.Marginals``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

__all__ = ["ConditionalBlock", "conditionals_from_bayes_net", "backward_covariances"]


@dataclass(frozen=True)
class ConditionalBlock:
    """``R δx + Σ_j S_j δs_j = d`` for frontal key ``key`` and separator keys ``sep``."""

    key: int
    R: np.ndarray
    sep: tuple[int, ...]
    S: tuple[np.ndarray, ...]
    d: np.ndarray


def conditionals_from_bayes_net(bn, dims: dict[int, int]) -> list[ConditionalBlock]:
    """The conditionals of a ``gtsam.GaussianBayesNet`` (one frontal variable each), in
    elimination order. ``dims`` maps keys to dimensions (the wrapper does not expose them)."""
    out = []
    for i in range(bn.size()):
        c = bn.at(i)
        keys = [int(k) for k in c.keys()]
        S_all = c.S()
        blocks, col = [], 0
        for k in keys[1:]:  # GTSAM keeps the separator blocks contiguous, in key order
            blocks.append(S_all[:, col:col + dims[k]])
            col += dims[k]
        assert col == S_all.shape[1], "separator dimensions do not add up"
        out.append(ConditionalBlock(keys[0], c.R(), tuple(keys[1:]), tuple(blocks), c.d()))
    return out


def backward_covariances(conds: list[ConditionalBlock], w_key: int | None, dims: dict[int, int],
                         want_lag_one: bool = False):
    """Marginal covariances from conditionals in elimination order (see module docstring).

    ``dims`` maps every key to its dimension. Returns ``(cov, cov_w, Sigma_W, lag1)``:
    ``cov[key]`` (n_k, n_k), ``cov_w[key]`` (n_k, nW) cross-covariance with the constants,
    ``Sigma_W`` (nW, nW) or None, and (if asked) ``lag1[key]`` = Cov(X_k, X_next).
    """
    cov: dict[int, np.ndarray] = {}
    cov_w: dict[int, np.ndarray] = {}
    lag1: dict[int, np.ndarray] = {}
    nW = dims.get(w_key, 0) if w_key is not None else 0
    Sigma_W = None
    for c in reversed(conds):
        Ri = scipy.linalg.solve_triangular(c.R, np.eye(c.R.shape[0]), lower=False)
        own = Ri @ Ri.T
        if c.key == w_key:
            assert not c.sep, "the constants must be eliminated last"
            Sigma_W = own
            continue
        if not c.sep:
            cov[c.key] = own
            cov_w[c.key] = np.zeros((own.shape[0], nW))
            continue
        # separator: at most one frame variable and the constants
        xs = [k for k in c.sep if k != w_key]
        assert len(xs) <= 1, f"unexpected separator {c.sep}: the ordering must be frames then constants"
        # Σ_s in the conditional's separator order
        blocks = {}
        for a in c.sep:
            for b in c.sep:
                if a == b:
                    blocks[a, b] = Sigma_W if a == w_key else cov[a]
                elif a == w_key:
                    blocks[a, b] = cov_w[b].T
                else:
                    blocks[a, b] = cov_w[a]
        Ssep = np.block([[blocks[a, b] for b in c.sep] for a in c.sep])
        S = np.hstack(c.S)
        G = -Ri @ S
        GS = G @ Ssep
        cov[c.key] = own + GS @ G.T
        col = 0
        cw = np.zeros((own.shape[0], nW))
        for a in c.sep:
            n = dims[a]
            if a == w_key:
                cw = GS[:, col:col + n]
            elif want_lag_one:
                lag1[c.key] = GS[:, col:col + n]
            col += n
        cov_w[c.key] = cw
    return cov, cov_w, Sigma_W, lag1
