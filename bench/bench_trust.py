"""Speed of the trustworthy smoother (issue 9): the batch smoother against the Gauss-Newton filter
on one long synthetic five-finger hand, and the filters' speed with BLAS limited to one thread
against all threads while a parallel load runs.

    python bench/bench_trust.py [--frames 6000] [--filter-frames 6000] [--load-seconds 120]
                                [--calibrated] [--no-load] [--out bench/results/bench_trust.json]

1. **Smoother vs filter, same data, same run.** One seeded trial of
   :func:`mocap_graph.simulate_five_finger_hand` (``--frames`` 6 000 at 100 Hz, 21 markers,
   ratio 50): the Gauss-Newton filter and the default smoother (``mocap_graph.smooth``, end to
   end: start selection, solve, marginals). Reported: wall time, iterations (smoother: Gauss-
   Newton iterations; filter: mean per frame), converged, stop reason, the time ratio (target:
   at most 8x the filter's). A warm-up on 200 frames first (numba kernels, GTSAM allocations).
   ``--calibrated``: the hand's constants held at their true values (``trust_study.trial_data``),
   so only the frames are estimated. ``--no-load`` stops after this part.
2. **Filters under a parallel load.** A second process multiplies 400 x 400 numpy matrices in a
   loop (its BLAS with all threads) for at most ``--load-seconds``; meanwhile the EKF and the
   Gauss-Newton filter run on the hand data (``--filter-frames``) with BLAS limited to one
   thread (``threadpoolctl.threadpool_limits(1, "blas")``) and with all threads (the default),
   best of ``--repeats`` runs each, after a quiet baseline (all threads, no load). The load
   runs for ``--load-seconds`` or 8x the quiet measurement, whichever is longer, and is killed
   at the end (by its pid).

Prints a table and writes JSON (``machine`` as in ``bench/run.py``).
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

import mocap_graph as mg  # noqa: E402

LOAD_CODE = """
import sys, time
import numpy as np
stop = time.time() + float(sys.argv[1])
a = np.random.default_rng(0).standard_normal((400, 400))
n = 0
while time.time() < stop:
    a = a @ a
    a /= np.abs(a).max()
    n += 1
print(n, flush=True)
"""


def smoother_vs_filter(n_frames: int, seed: int = 0, calibrated: bool = False) -> dict:
    from trust_study import trial_data  # the trust study's trials: the same family and options

    m, sim, priors = trial_data(seed, 50.0, n_frames, None, calibrated)
    warm = sim.Y[:200]
    mg.gauss_newton_filter(m, warm, priors)
    mg.smooth(m, warm, priors)
    t0 = time.perf_counter()
    f = mg.gauss_newton_filter(m, sim.Y, priors)
    t_f = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = mg.smooth(m, sim.Y, priors)
    t_s = time.perf_counter() - t0
    p = res.problem
    F_f = float(p.objective([f.X[:, p.p_idx]], f.X[-1, p.w_idx]))
    return dict(frames=n_frames, calibrated=bool(calibrated), nX=m.nX, nR=m.nR, filter_seconds=t_f,
                filter_iterations_per_frame=float(np.mean(f.iterations)),
                smoother_seconds=t_s, smoother_iterations=len(res.history),
                smoother_converged=bool(res.converged),
                stop_reason=str(res.info.get("stop_reason", "")) or None,
                smoother_gradient_norm=float(res.gradient_norm), smoother_start=res.start,
                smoother_timings={k: float(v) for k, v in res.timings.items()},
                smoother_objective=float(res.objective), filter_objective=F_f,
                time_ratio=t_s / t_f)


def _filters(m, Y, priors, repeats: int) -> dict:
    out = {}
    for name, fn in (("ekf", mg.extended_kalman_filter), ("gn", mg.gauss_newton_filter)):
        best = min(_timed(fn, m, Y, priors) for _ in range(repeats))
        out[name] = dict(seconds=best, frames_per_second=Y.shape[0] / best)
    return out


def _timed(fn, *args) -> float:
    t0 = time.perf_counter()
    fn(*args)
    return time.perf_counter() - t0


def filters_under_load(n_frames: int, load_seconds: float, repeats: int, seed: int = 1) -> dict:
    from threadpoolctl import threadpool_info, threadpool_limits

    setup, sim, priors = mg.simulate_five_finger_hand(n_frames, seed=seed)
    m = setup.model
    mg.gauss_newton_filter(m, sim.Y[:200], priors)  # warm-up
    mg.extended_kalman_filter(m, sim.Y[:200], priors)
    blas_threads = [i.get("num_threads") for i in threadpool_info() if i.get("user_api") == "blas"]
    quiet = _filters(m, sim.Y, priors, repeats)
    # the load must outlast both measurements (each filter slows down under it): bound it by
    # ``load_seconds`` or 8x the quiet time, whichever is longer; it is killed when done anyway
    need = 8.0 * 2 * repeats * sum(v["seconds"] for v in quiet.values()) + 10.0
    load_seconds = max(load_seconds, need)
    load = subprocess.Popen([sys.executable, "-c", LOAD_CODE, str(load_seconds)],
                            stdout=subprocess.PIPE, text=True)
    try:
        time.sleep(1.0)  # let the load start its BLAS threads
        with threadpool_limits(limits=1, user_api="blas"):
            one = _filters(m, sim.Y, priors, repeats)
        every = _filters(m, sim.Y, priors, repeats)
        still_running = load.poll() is None
    finally:
        if load.poll() is None:
            os.kill(load.pid, signal.SIGTERM)
        try:
            out, _ = load.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            os.kill(load.pid, signal.SIGKILL)
            out, _ = load.communicate()
    return dict(frames=n_frames, blas_threads=blas_threads, load_seconds_max=load_seconds,
                load_ran_throughout=still_running, load_products=(out or "").strip() or None,
                quiet_all_threads=quiet, load_one_thread=one, load_all_threads=every)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=6000)
    ap.add_argument("--filter-frames", type=int, default=6000)
    ap.add_argument("--load-seconds", type=float, default=120.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--calibrated", action="store_true",
                    help="the hand's 82 constants held at their true values (a calibrated model)")
    ap.add_argument("--no-load", action="store_true", help="skip part 2 (the filters under a load)")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "bench_trust.json"))
    args = ap.parse_args(argv)
    from run import machine

    t_all = time.perf_counter()
    sv = smoother_vs_filter(args.frames, calibrated=args.calibrated)
    print(f"five-finger hand, {sv['frames']} frames (nX {sv['nX']}, nR {sv['nR']}), constants "
          f"{'known (calibrated)' if args.calibrated else 'estimated'}")
    print(f"  {'estimator':<28} {'seconds':>9} {'iterations':>11} {'converged':>10}  stop")
    print(f"  {'Gauss-Newton filter':<28} {sv['filter_seconds']:>9.2f} {sv['filter_iterations_per_frame']:>11.2f} "
          f"{'':>10}  (mean iterations per frame)")
    print(f"  {'default smoother':<28} {sv['smoother_seconds']:>9.2f} {sv['smoother_iterations']:>11d} "
          f"{str(sv['smoother_converged']):>10}  {sv['stop_reason']} (gradient norm "
          f"{sv['smoother_gradient_norm']:.3g}, start {sv['smoother_start']!r})")
    print(f"  smoother / filter time {sv['time_ratio']:.2f}x (target <= 8x); objective smoother "
          f"{sv['smoother_objective']:.6g}, filter trajectory {sv['filter_objective']:.6g}", flush=True)
    checks = [dict(check="smoother on the hand converged", holds=sv["smoother_converged"],
                   measured=f"{sv['smoother_iterations']} iterations, {sv['stop_reason']}"),
              dict(check="smoother time <= 8x the Gauss-Newton filter's", holds=sv["time_ratio"] <= 8.0,
                   measured=f"{sv['time_ratio']:.2f}x")]
    from trust_study import finish_report

    if args.no_load:
        report = dict(settings=vars(args), machine=machine(), smoother_vs_filter=sv,
                      acceptance=checks, total_seconds=time.perf_counter() - t_all)
        return finish_report(report, checks, args.out)
    ld = filters_under_load(args.filter_frames, args.load_seconds, args.repeats)
    print(f"\nfilters on {ld['frames']} hand frames, frames/s (best of {args.repeats}); BLAS threads "
          f"{ld['blas_threads']}; parallel load: numpy 400x400 products in a second process")
    print(f"  {'estimator':<10} {'quiet, all':>12} {'load, 1 thread':>15} {'load, all':>12}")
    for name in ("ekf", "gn"):
        print(f"  {name:<10} {ld['quiet_all_threads'][name]['frames_per_second']:>12,.0f} "
              f"{ld['load_one_thread'][name]['frames_per_second']:>15,.0f} "
              f"{ld['load_all_threads'][name]['frames_per_second']:>12,.0f}")
    if not ld["load_ran_throughout"]:
        print("  (the load ended before the measurements did: raise --load-seconds)")
    report = dict(settings=vars(args), machine=machine(), smoother_vs_filter=sv, filters_under_load=ld,
                  acceptance=checks, total_seconds=time.perf_counter() - t_all)
    return finish_report(report, checks, args.out)


if __name__ == "__main__":
    main()
