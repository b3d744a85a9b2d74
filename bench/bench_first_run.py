"""Time to first result in a fresh virtual environment: ``pip install <tree>`` (timed on its own,
reported apart), then ``python -m mocap_graph demo`` twice (the first result, then a second run).

    python bench/bench_first_run.py [--before REV] [--out bench/results/first_run.json]

Each tree gets its own new venv (``python -m venv``; packages from pip's cache or the registry)
and its own empty numba cache (``NUMBA_CACHE_DIR``, which the install's build step and the demo
both use), so nothing compiled earlier on this machine is reused. ``--before REV`` also installs
the package at git revision ``REV`` (checked out with ``git worktree``), in the same run, before
this tree. The demo runs in an empty folder with no ``MOCAP_GRAPH_*`` variables, as a newcomer's.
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


def _timed(cmd: list[str], env: dict, cwd: Path) -> tuple[float, float, str]:
    """(wall s, CPU s of the children, combined output) of one command; raises on failure."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    r = subprocess.run(cmd, env=env, cwd=str(cwd), capture_output=True, text=True)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if r.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({r.returncode}):\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, r.stdout + r.stderr


def _tree(label: str, src: Path, work: Path) -> dict:
    venv = work / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    py = str(venv / "bin" / "python")
    env = {k: v for k, v in os.environ.items() if not k.startswith(("MOCAP_GRAPH_", "PYTHONPATH", "VIRTUAL_ENV"))}
    env.update(NUMBA_CACHE_DIR=str(work / "numba-cache"), MPLBACKEND="Agg")
    _timed([py, "-m", "pip", "install", "-q", "--upgrade", "pip"], env, work)
    install_wall, install_cpu, _ = _timed([py, "-m", "pip", "install", "-q", f"{src}[plot]"], env, work)
    runs = []
    for k in (1, 2):
        run_dir = work / f"run{k}"
        run_dir.mkdir()
        wall, cpu, out = _timed([py, "-m", "mocap_graph", "demo"], env, run_dir)
        runs.append({"wall_s": wall, "cpu_s": cpu, "compiled": "compiling" in out})
    row = {"label": label, "install_wall_s": install_wall, "install_cpu_s": install_cpu,
           "first_wall_s": runs[0]["wall_s"], "first_cpu_s": runs[0]["cpu_s"],
           "first_compiled": runs[0]["compiled"], "second_wall_s": runs[1]["wall_s"],
           "second_cpu_s": runs[1]["cpu_s"]}
    print(f"  {label}: install {install_wall:.0f} s, first demo {runs[0]['wall_s']:.1f} s, "
          f"second {runs[1]['wall_s']:.1f} s", flush=True)
    return row


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--before", default=None, metavar="REV", help="also time the package at this git revision")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "first_run.json"))
    args = ap.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp_p = Path(tmp)
        trees = [("this tree", ROOT)]
        if args.before:
            wt = tmp_p / "before-src"
            subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "-q", "--detach", str(wt), args.before], check=True)
            trees.insert(0, (f"before ({args.before})", wt))
        try:
            for i, (label, src) in enumerate(trees):
                work = tmp_p / f"tree{i}"
                work.mkdir()
                rows.append(_tree(label, src, work))
        finally:
            if args.before:
                subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tmp_p / "before-src")], check=False)
    print()
    print(f"{'package':<24} {'install s':>10} {'first demo s':>13} {'(CPU s)':>8} {'compiled?':>10} {'second s':>9}")
    for r in rows:
        print(f"{r['label']:<24} {r['install_wall_s']:>10.0f} {r['first_wall_s']:>13.1f} {r['first_cpu_s']:>8.1f} "
              f"{'yes' if r['first_compiled'] else 'no':>10} {r['second_wall_s']:>9.1f}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"machine": f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}",
                               "python": sys.version.split()[0], "rows": rows}, indent=2))
    print(f"wrote {out}")
    return rows


if __name__ == "__main__":
    main()
