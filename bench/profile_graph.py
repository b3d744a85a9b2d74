"""Where the graph solvers spend their time: cProfile of the batch smoother and the incremental
solver on the synthetic hand problems of ``bench/run.py``.

    python bench/profile_graph.py [--frames 1000 20000] [--incremental-frames 3000] [--top 18]

For each run: wall time, the smoother's ``timings`` and iterations, then the functions with the
largest own time (``tottime``) and the largest cumulative time, so that Python-level work
(building ``JacobianFactor`` s, evaluating the objective) and GTSAM's elimination (a single
builtin call) can be told apart. Writes ``bench/results/profile_graph.txt``.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from run import build_problem


def profile(fn, top: int) -> tuple[float, str]:
    pr = cProfile.Profile()
    t0 = time.perf_counter()
    pr.enable()
    out = fn()
    pr.disable()
    sec = time.perf_counter() - t0
    s = io.StringIO()
    st = pstats.Stats(pr, stream=s)
    st.sort_stats("tottime").print_stats(top)
    st.sort_stats("cumulative").print_stats(top)
    text = "\n".join(ln for ln in s.getvalue().splitlines() if ln.strip())
    return sec, out, text


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, nargs="+", default=[1000, 20000])
    ap.add_argument("--incremental-frames", type=int, default=3000)
    ap.add_argument("--top", type=int, default=18)
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "profile_graph.txt"))
    args = ap.parse_args(argv)
    from mocap_graph import estimate_incremental, smooth

    report = []
    for T in args.frames:
        p = build_problem(f"hand_sim_{T}")
        smooth(p["model"], p["Y"][:200], p["priors"], mode=p["mode"])  # warm-up
        sec, res, text = profile(lambda: smooth(p["model"], p["Y"], p["priors"], mode=p["mode"]), args.top)
        head = (f"=== batch smoother, hand_sim_{T}: {sec:.2f} s under cProfile, "
                f"{len(res.history)} iterations, converged={res.converged}, timings "
                + ", ".join(f"{k} {v:.2f} s" for k, v in res.timings.items()))
        report += [head, text, ""]
        print(head, flush=True)
    T = args.incremental_frames
    p = build_problem(f"hand_sim_{T}")
    estimate_incremental(p["model"], p["Y"][:100], p["priors"], mode=p["mode"])
    sec, res, text = profile(lambda: estimate_incremental(p["model"], p["Y"], p["priors"], mode=p["mode"]),
                             args.top)
    head = (f"=== incremental solver, hand_sim_{T}: {sec:.2f} s under cProfile, "
            f"{1e3 * sec / T:.2f} ms/frame, mean iterations {res.iterations.mean():.2f}")
    report += [head, text, ""]
    print(head, flush=True)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(report))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
