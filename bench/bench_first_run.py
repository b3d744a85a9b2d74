"""Time to first result: ``python -m mocap_graph demo`` with an empty numba cache (what a fresh
virtual environment pays after ``pip install``), then again with the cache it wrote.

    python bench/bench_first_run.py [--before REV] [--out bench/results/first_run.json]

Each run is a fresh process with its own empty ``NUMBA_CACHE_DIR`` (install time excluded, the
same interpreter and packages). ``--before REV`` also runs the package of git revision ``REV``
(checked out with ``git worktree`` into a temporary folder and put first on ``PYTHONPATH``), side
by side in the same run.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _one(label: str, pythonpath: str | None, cache: Path, out_png: Path) -> dict:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), MPLBACKEND="Agg")
    env.pop("PYTHONPATH", None)
    if pythonpath:
        env["PYTHONPATH"] = pythonpath
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    subprocess.run([sys.executable, "-m", "mocap_graph", "demo", "--out", str(out_png)], env=env, check=True,
                   capture_output=True, text=True, cwd=str(out_png.parent))
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return {"label": label, "wall_s": wall, "cpu_s": (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)}


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--before", default=None, metavar="REV", help="also time the package at this git revision")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "first_run.json"))
    ap.add_argument("--rounds", type=int, default=1, help="cold runs per tree, interleaved (default 1)")
    args = ap.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp_p = Path(tmp)
        trees = [("this tree", None)]
        if args.before:
            wt = tmp_p / "before"
            subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "-q", "--detach", str(wt), args.before], check=True)
            trees.insert(0, (f"before ({args.before})", str(wt)))
        try:
            # cold runs of the trees interleaved, round after round (a shared machine's load
            # drifts: interleaving gives each tree the same share of it), then one warm run each
            caches = {}
            for rnd in range(args.rounds):
                for label, path in trees:
                    cache = tmp_p / f"cache-{rnd}-{len(rows)}"
                    caches[label] = cache
                    rows.append(dict(_one(label, path, cache, tmp_p / f"cold{len(rows)}.png"), cache="empty"))
            for label, path in trees:
                rows.append(dict(_one(label, path, caches[label], tmp_p / f"warm{len(rows)}.png"), cache="warm"))
        finally:
            if args.before:
                subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tmp_p / "before")], check=False)
    print(f"{'package':<28} {'numba cache':<12} {'wall s':>8} {'CPU s':>8}")
    for r in rows:
        print(f"{r['label']:<28} {r['cache']:<12} {r['wall_s']:>8.1f} {r['cpu_s']:>8.1f}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"machine": f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}", "rows": rows}, indent=2))
    print(f"wrote {out}")
    return rows


if __name__ == "__main__":
    main()
