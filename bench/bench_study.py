"""A whole study serial vs on a local Dask cluster, the per-task scheduler overhead, and a
projection for a 1 000-trial cohort on 64 workers.

    python bench/bench_study.py [--subjects 6] [--trials 3] [--frames 400] [--workers 2]
                                [--out bench/results/study.json]

The study is :func:`mocap_graph.study.write_synthetic_study` (one task per subject, its trials
share one calibration). Same work side by side: the serial run and the cluster run fit the same
files (the second is checked to give the same numbers). The overhead is measured with no-op
tasks on the same cluster. Projection: measured seconds per trial x 1 000 / 64 workers, plus the
measured per-task overhead x tasks / workers, assuming the cohort's trials cost what ours do.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mocap_graph.study import run_study, write_synthetic_study  # noqa: E402


def _noop(i: int) -> int:
    return i


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--subjects", type=int, default=6)
    ap.add_argument("--trials", type=int, default=3)
    ap.add_argument("--frames", type=int, default=400)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "study.json"))
    args = ap.parse_args(argv)
    import distributed

    with tempfile.TemporaryDirectory() as tmp:
        tmp_p = Path(tmp)
        man = write_synthetic_study(tmp_p / "study", n_subjects=args.subjects, n_trials=args.trials,
                                    frames=args.frames, seed=0)
        # warm-up (numba cache) on a one-subject copy, so neither side pays compilation
        warm = write_synthetic_study(tmp_p / "warm", n_subjects=1, n_trials=1, frames=50, seed=9)
        run_study(warm, tmp_p / "warm_out", client="serial", report=False)

        t = time.perf_counter()
        ser = run_study(man, tmp_p / "serial", client="serial", report=False)
        t_serial = time.perf_counter() - t

        t = time.perf_counter()
        cluster = distributed.LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True,
                                           host="127.0.0.1", dashboard_address=None,
                                           env={"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"})
        client = distributed.Client(cluster)
        t_start = time.perf_counter() - t
        try:
            t = time.perf_counter()
            par = run_study(man, tmp_p / "dask", client=client, report=False)
            t_dask = time.perf_counter() - t
            n_noop = 200
            client.gather(client.map(_noop, range(20), pure=False))  # warm
            t = time.perf_counter()
            client.gather(client.map(_noop, range(n_noop), pure=False))
            overhead = (time.perf_counter() - t) / n_noop
        finally:
            client.close()
            cluster.close()
        same = True
        for s in (r["subject"] for r in ser.rows):
            a = np.load(tmp_p / "serial" / "subjects" / s / "fit.npz")
            b = np.load(tmp_p / "dask" / "subjects" / s / "fit.npz")
            same &= all(np.array_equal(a[k], b[k], equal_nan=a[k].dtype.kind == "f") for k in a.files)
    n_tr = len(ser.rows)
    per_trial = t_serial / n_tr
    tasks_1000 = 1000 / args.trials
    projection = per_trial * 1000 / 64 + overhead * tasks_1000 / 64
    row = {"machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}",
           "subjects": args.subjects, "trials_per_subject": args.trials, "frames": args.frames,
           "trials": n_tr, "workers": args.workers, "serial_s": t_serial, "dask_s": t_dask,
           "cluster_start_s": t_start, "speedup": t_serial / t_dask, "per_trial_s": per_trial,
           "scheduler_overhead_per_task_ms": overhead * 1e3, "bit_identical": bool(same),
           "projection_1000_trials_64_workers_s": projection, "failed": list(ser.failed) + list(par.failed)}
    print(f"{'run':<34} {'wall s':>8}")
    print(f"{'serial (this process)':<34} {t_serial:>8.1f}")
    print(f"{f'local cluster, {args.workers} workers':<34} {t_dask:>8.1f}   (+{t_start:.1f} s to start it)")
    print(f"speedup {row['speedup']:.2f}x; {per_trial:.2f} s per trial ({args.frames} frames); "
          f"scheduler overhead {overhead * 1e3:.2f} ms per task; bit-identical: {same}")
    print(f"projection, 1 000 trials on 64 workers: {projection / 60:.1f} min "
          f"({per_trial:.2f} s x 1000 / 64 + {overhead * 1e3:.1f} ms x {tasks_1000:.0f} tasks / 64)")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(row, indent=2))
    print(f"wrote {out}")
    return row


if __name__ == "__main__":
    main()
