"""The two-state Viterbi path of the label-swap search
(:func:`~mocap_graph.graph.smoother.swapped_stretches`).

States ``σ_t ∈ {0 kept, 1 exchanged}`` over ``t = 0 … n-1``; per frame the cost ``keep_t`` of
the pair's sign continuing from the frame before, ``flip_t`` of it reversing, ``switch_t`` of a
reversal (``inf`` where none is allowed) and ``stay_cost`` per exchanged frame. With
``C_0(0) = C_0(1) = 0`` (frame 0's costs are not counted), for ``t ≥ 1``:

    C_t(0) = min( C_{t-1}(0) + keep_t,               C_{t-1}(1) + flip_t + switch_t )
    C_t(1) = min( C_{t-1}(1) + keep_t + stay_cost,   C_{t-1}(0) + flip_t + switch_t + stay_cost )

the back-pointer ``b_t(s)`` naming the minimising previous state (the one staying in ``s`` on
a tie); then ``σ_{n-1} = 0`` if ``C_{n-1}(0) ≤ C_{n-1}(1)`` else ``1``, and ``σ_{t-1} = b_t(σ_t)``.

A module of its own: every module in :data:`mocap_graph._jit.KERNEL_MODULES` is hashed into the
kernel cache's name, so the smoother itself stays out of that list.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["two_state_viterbi"]


@njit(cache=True)
def two_state_viterbi(keep: np.ndarray, flip: np.ndarray, switch: np.ndarray,
                      stay_cost: float) -> np.ndarray:
    """(n,) int8: the path ``σ`` minimising the module docstring's recursion for the (n,) costs
    ``keep``, ``flip``, ``switch`` and the scalar ``stay_cost``. Sums are formed left to right and
    ties resolved as written there, as a plain Python loop over the same recursion does
    (``tests/test_contamination.py`` compares the two)."""
    n = keep.shape[0]
    state = np.zeros(n, dtype=np.int8)
    if n == 0:
        return state
    back = np.zeros((n, 2), dtype=np.int8)
    cost0 = 0.0
    cost1 = 0.0
    for t in range(1, n):
        c00 = cost0 + keep[t]
        c10 = cost1 + flip[t] + switch[t]
        c11 = cost1 + keep[t] + stay_cost
        c01 = cost0 + flip[t] + switch[t] + stay_cost
        back[t, 0] = 0 if c00 <= c10 else 1
        back[t, 1] = 1 if c11 <= c01 else 0
        # as Python's min(c00, c10), min(c11, c01): the first unless the second is smaller
        cost0 = c10 if c10 < c00 else c00
        cost1 = c01 if c01 < c11 else c11
    state[n - 1] = 0 if cost0 <= cost1 else 1
    for t in range(n - 1, 0, -1):
        state[t - 1] = back[t, state[t]]
    return state
