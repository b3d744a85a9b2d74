"""Memory of the smoother's measurement whitening with a structured V (issue 12, item 5).

A per-sensor block-diagonal V (each marker's 3 rows correlated) used to be stored as one
(T, nR, nR) whitening matrix per trial: T nR² floats (at 100 000 hand frames that dominated the
smoother's peak: 1.63 GB against 0.39 GB for a diagonal V). ``BlockWhitening`` keeps one small
matrix per block and distinct observed pattern plus a (T, n_blocks) index.

Measured here with ``tracemalloc`` (peak of Python-visible allocations, numpy included) over
building the problem (``GraphProblem.create``: the whitening of every frame) and one whole-trial
evaluation of the objective, for a diagonal V, the per-sensor V with the compact whitening
(what the solvers use) and the same V with the old dense whitening. Not a test (the numbers
depend on the machine's allocator only a little, but they take a while at 100 000 frames);
``tests/test_hostile_inputs.py`` checks that the compact and dense paths give the same numbers.

    python bench/bench_memory.py [--frames 100000]

Measured on the shared 2-core machine (loaded), five-finger hand (nR = 63), 2% of the markers
missing, commit ef8014f:

    frames   V                                   held after create   peak     objective
    20 000   diagonal                              10.2 MB            82 MB
             per-sensor, compact (now)              3.5 MB            83 MB    727078.5028
             per-sensor, dense (before)           635.1 MB           707 MB    727078.5028
    100 000  diagonal                              50.5 MB           410 MB
             per-sensor, compact (now)             16.9 MB           412 MB    3636663.077
             per-sensor, dense (before)          3175.3 MB          3534 MB    3636663.077
"""

from __future__ import annotations

import argparse
import json
import time
import tracemalloc

import numpy as np

import mocap_graph as mg
from mocap_graph.graph.factors import GraphProblem
from mocap_graph.priors import Priors


def per_sensor_V(model, V_diag: np.ndarray, rho: float = 0.3) -> np.ndarray:
    """Each sensor's rows correlated with coefficient ``rho`` (diagonal kept)."""
    V = V_diag.copy()
    for s in range(model.n_sensors):
        r0 = int(model.r_start[s])
        r1 = int(model.r_start[s + 1]) if s + 1 < model.n_sensors else model.nR
        sd = np.sqrt(np.diag(V_diag)[r0:r1])
        C = np.full((r1 - r0, r1 - r0), rho) + (1 - rho) * np.eye(r1 - r0)
        V[r0:r1, r0:r1] = C * np.outer(sd, sd)
    return V


def measure(model, Y, priors, X, compact: bool) -> dict:
    orig = GraphProblem._measurement_whitening
    if not compact:
        GraphProblem._measurement_whitening = lambda self, Y, compact=True: orig(self, Y, compact=False)  # type: ignore[method-assign]
    try:
        tracemalloc.start()
        base = tracemalloc.get_traced_memory()[0]
        t0 = time.perf_counter()
        prob = GraphProblem.create(model, [Y], priors)
        after_create = tracemalloc.get_traced_memory()[0] - base
        F = prob.objective([X[:, prob.p_idx]], X[0, prob.w_idx])
        seconds = time.perf_counter() - t0
        peak = tracemalloc.get_traced_memory()[1] - base
        tracemalloc.stop()
    finally:
        GraphProblem._measurement_whitening = orig  # type: ignore[method-assign]
    return {"held_after_create_MB": after_create / 1e6, "peak_MB": peak / 1e6, "objective": F,
            "seconds": seconds}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=100_000)
    ap.add_argument("--missing", type=float, default=0.02, help="fraction of marker-frames missing")
    args = ap.parse_args()
    hand, sim, pr = mg.simulate_five_finger_hand(1000, 0, missing_fraction=args.missing)
    reps = -(-args.frames // 1000)
    Y = np.tile(sim.Y, (reps, 1))[: args.frames]
    X = np.tile(sim.X_true, (reps, 1))[: args.frames]
    m = hand.model
    Vb = per_sensor_V(m, pr.V)
    rows = {
        "diagonal V": measure(m, Y, pr, X, True),
        "per-sensor V, compact whitening": measure(m, Y, Priors(pr.x0, pr.S0, pr.R, Vb), X, True),
        "per-sensor V, dense whitening (before)": measure(m, Y, Priors(pr.x0, pr.S0, pr.R, Vb), X, False),
    }
    print(f"five-finger hand, {args.frames} frames, nR = {m.nR}, {args.missing:.0%} markers missing")
    print(f"{'':42s} {'held MB':>9s} {'peak MB':>9s} {'seconds':>8s}  objective")
    for k, v in rows.items():
        print(f"{k:42s} {v['held_after_create_MB']:9.1f} {v['peak_MB']:9.1f} {v['seconds']:8.2f}  {v['objective']:.10g}")
    print(json.dumps({"frames": args.frames, "nR": m.nR, "rows": rows}))


if __name__ == "__main__":
    main()
