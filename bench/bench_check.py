"""Time ``check`` (the exact observability test) on the original's three examples.

    python bench/bench_check.py [--out bench/results/check.json]

Prints a table and writes JSON. Target from issue 5: the hand model in under 2 s.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mocap_graph.data import load_mat  # noqa: E402
from mocap_graph.model import KinematicModel  # noqa: E402
from mocap_graph.observability import check  # noqa: E402


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "check.json"))
    args = ap.parse_args(argv)
    rows = []
    print(f"{'model':<20} {'nX':>4} {'nW':>4} {'median ms':>10} {'worst ms':>9}")
    for name in ("ref_example1", "ref_example2_rep1", "ref_hand"):
        model = KinematicModel.from_segment_matrix(load_mat(f"reference/{name}.mat")["segment"])
        check(model, seed=0, verbose=False)  # warm-up: numba cache, BLAS threads
        times = []
        for k in range(args.repeats):
            t = time.perf_counter()
            check(model, seed=k + 1, verbose=False)
            times.append(time.perf_counter() - t)
        row = {"model": name, "nX": model.nX, "nW": model.nW, "median_s": statistics.median(times),
               "worst_s": max(times), "repeats": args.repeats}
        rows.append(row)
        print(f"{name:<20} {model.nX:>4} {model.nW:>4} {row['median_s'] * 1e3:>10.1f} {row['worst_s'] * 1e3:>9.1f}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(rows, indent=2))
    print(f"wrote {out}")
    return rows


if __name__ == "__main__":
    main()
