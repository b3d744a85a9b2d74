"""Heavy contamination on the five-finger hand (issue "trust", acceptance 2), the long case moved
out of the test suite to keep CI short (tests/test_contamination.py keeps the 3-link arm cases
and the screens):

    python bench/bench_contamination.py [--seed 0] [--frames 400] [--out bench/results/contamination.json]

5% of the marker samples replaced by gross errors (10x the noise to 50 mm) and two 1 s label swaps
of neighbouring markers (``mocap_graph.validation.corrupt``); the default smoother's joint-angle
RMSE on the contaminated trial against its RMSE on the clean one (bound: 1.5x), the share of the
corrupted samples it flags, and the plain Gaussian smoother's RMSE for contrast. Prints a table,
writes JSON, exits 1 when the bound fails.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--frames", type=int, default=400)
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "contamination.json"))
    args = ap.parse_args(argv)
    sys.path.insert(0, str(ROOT / "tests"))
    from test_contamination import GAUSSIAN, _case, _quiet_smooth

    import numpy as np

    from mocap_graph import validation as val

    m, sim, pr, Y_bad, truth = _case("hand", args.seed, args.frames)
    rows = {}
    for label, Y, cfg in (("clean, default", sim.Y, None), ("contaminated, default", Y_bad, None),
                          ("contaminated, Gaussian", Y_bad, GAUSSIAN)):
        t = time.perf_counter()
        r = _quiet_smooth(m, Y, pr, cfg)
        # joint_angle_rmse is in radians (before 2026-12-13 this row stored radians under this name)
        rows[label] = {"angle_rmse_deg": float(np.rad2deg(val.joint_angle_rmse(r.estimate, sim.X_true))),
                       "seconds": time.perf_counter() - t, "converged": bool(r.converged)}
        if label == "contaminated, default":
            rows[label]["flagged_share"] = float((r.outliers[0] & truth).sum() / truth.sum())
    ratio = rows["contaminated, default"]["angle_rmse_deg"] / rows["clean, default"]["angle_rmse_deg"]
    print(f"five-finger hand, {args.frames} frames, seed {args.seed}")
    print(f"{'smoother':<26} {'angle RMSE deg':>15} {'s':>7} converged")
    for k, v in rows.items():
        print(f"{k:<26} {v['angle_rmse_deg']:>15.3f} {v['seconds']:>7.1f} {v['converged']}")
    ok = ratio <= 1.5 and rows["contaminated, default"]["flagged_share"] >= 0.9
    print(f"contaminated / clean: {ratio:.3f} (bound 1.5); corrupted samples flagged: "
          f"{rows['contaminated, default']['flagged_share']:.3f} (bound 0.9): {'holds' if ok else 'FAILS'}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"seed": args.seed, "frames": args.frames, "rows": rows, "ratio": ratio,
                               "holds": ok}, indent=2))
    print(f"wrote {out}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
