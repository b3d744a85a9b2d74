"""The smoother's per-frame outlier check (``reassign_blame``): the vectorised search against the
one-candidate-at-a-time search it replaced, interleaved in one process on the same trial.

    python bench/bench_blame.py [--frames 1000] [--rounds 2] [--out bench/results/blame.json]

The trial is ``bench_noise.synthetic("arm", frames, 0)`` (a 3-link arm with per-marker noise and
drift rates 10x apart) smoothed at EM's starting priors, where many samples are flagged and the
per-frame check does the most work. The one-at-a-time search is the test oracle
``tests/blame_reference.py``. Reports the smoother's wall time, the time inside
``reassign_blame``, the outliers and objective (the same for both: checked, exit 1 otherwise).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "bench"))


def main(argv=None) -> list[dict]:
    import blame_reference as ref
    from bench_noise import synthetic

    import mocap_graph as mg
    from mocap_graph.graph import smoother as sm

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--rounds", type=int, default=2, help="interleaved rounds of both searches")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "blame.json"))
    args = ap.parse_args(argv)

    model, sim, _, _, priors = synthetic("arm", args.frames, 0)
    vectorised = sm.reassign_blame

    def one_at_a_time(problem, Xp_list, w, masks, rule, prune=True):
        out, changed, _ = ref.reassign_blame(problem, Xp_list, w, masks, rule, prune)
        return out, changed

    spent: list[float] = []

    def timed(f):
        def g(*a, **k):
            t0 = time.perf_counter()
            r = f(*a, **k)
            spent.append(time.perf_counter() - t0)
            return r
        return g

    rows, results = [], []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        mg.smooth(model, sim.Y[:50], priors)  # compile / load the kernels
        try:
            for _ in range(args.rounds):
                for label, f in (("one at a time", one_at_a_time), ("vectorised", vectorised)):
                    sm.reassign_blame = timed(f)
                    spent.clear()
                    t0 = time.perf_counter()
                    res = mg.smooth(model, sim.Y, priors)
                    wall = time.perf_counter() - t0
                    rows.append({"search": label, "solve_s": wall, "blame_s": sum(spent), "calls": len(spent),
                                 "outliers": int(res.outliers[0].sum()), "objective": float(res.objective)})
                    results.append(res)
                    print(f"  {label}: solve {wall:.1f} s, reassign_blame {sum(spent):.2f} s", flush=True)
        finally:
            sm.reassign_blame = vectorised
    same = all(all(np.array_equal(a, b) for a, b in zip(results[0].outliers, r.outliers))
               and abs(r.objective - results[0].objective) <= 1e-9 * abs(results[0].objective)
               for r in results[1:])
    dX = max(float(np.max(np.abs(results[0].estimates[0].X - r.estimates[0].X))) for r in results[1:])
    print()
    print(f"{'search':<16} {'solve s':>8} {'blame s':>8} {'calls':>6} {'outliers':>9} {'objective':>14}")
    for r in rows:
        print(f"{r['search']:<16} {r['solve_s']:>8.1f} {r['blame_s']:>8.2f} {r['calls']:>6} {r['outliers']:>9} "
              f"{r['objective']:>14.4f}")
    print(f"same outliers and objective: {same}; largest state difference {dX:.1e}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"machine": f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}",
                               "frames": args.frames, "rows": rows, "same": same, "max_state_diff": dX}, indent=2))
    print(f"wrote {out}")
    if not same:
        raise SystemExit(1)
    return rows


if __name__ == "__main__":
    main()
