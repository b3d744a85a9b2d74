"""The benchmark suite (issue 4): every estimator on the hand recording and on synthetic problems,
side by side, in one command.

    python bench/run.py [--quick] [--out bench/results/bench.json] [--repeats 3] [--no-peers]

Problems (``PROBLEMS``):

- ``hand``: the real hand recording (``seed/hand_data.mat``, 1 000 frames at 66 Hz, 14 markers,
  nX = 61), the seed's settings: dt = 1/66, datS = [10, 50], datR = [0, 50], datV = 1,
  ratio = 1, x0 = 0, mode 3;
- ``hand_sim_<T>``: the hand model at T = 1 000, 5 000, 20 000 frames, simulated
  (:func:`mocap_graph.simulate.simulate`) around the Gauss-Newton filter's estimate of the real
  recording (constants at its final state, each time-varying entry with the mean and standard
  deviation of its filtered trajectory), 1 mm marker noise, the recording's fraction of missing
  markers; same priors as ``hand``;
- ``gait_sim_<T>``: the whole-body model (OpenSim gait2354 imported, nX = 209, 23 coordinates,
  39 markers) at T = 1 000, 10 000 frames, the trial of ``bench_peers.py`` (100 Hz, 2 mm noise),
  mode 1 (coordinates estimated, the 186 constants known);
- ``example1``, ``example2``: the original's examples 1 and 2 (reference inputs), filters only,
  to set against the original's Octave timings (docs/method.md, 'Reference outputs and timings of
  the original').

Estimators: ``ekf`` (:func:`mocap_graph.extended_kalman_filter`, the seed's ``estimate_ekf``),
``gn`` (:func:`mocap_graph.gauss_newton_filter`, ``estimate``), ``incremental``
(:func:`mocap_graph.estimate_incremental`; per-frame time = median of
``IncrementalResult.frame_seconds`` over the first and the last 1 000 frames), ``smoother``
(:func:`mocap_graph.smooth` end to end from ``x0``: filter initialisation, Gauss-Newton solve and
all marginals; ``SmootherResult.timings`` splits it).

Method. Each (problem, estimator) case runs in its own child process (``--worker``), so that
peak memory is the child's peak resident set (``VmHWM``: numba's and GTSAM's allocations are
invisible to tracemalloc) and no case inherits another's threads (GTSAM's TBB workers, BLAS
pools) or heap. In the child: build the problem, one warm-up run on the first 200 frames (numba
loads or compiles its kernels, GTSAM allocates), then ``--repeats`` timed runs; the medians are
reported. Threads are left as a user would have them (the graph solvers limit BLAS to one thread
themselves); ``OPENBLAS_CORETYPE`` and friends are reported, never changed.

The peers (biorbd's EKF, OpenSim's IK; optional extra ``compare``) run through
``bench_peers.py`` in a child process of the same run; a peer that is not installed is
reported as skipped, with the reason. The original's Octave timings (docs/method.md) are reference
rows. Writes JSON (``--out``) and a Markdown table (``--markdown``, default next to the JSON).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RESULT_TAG = "BENCH-RESULT "

ESTIMATORS = ("ekf", "gn", "incremental", "smoother")
ESTIMATOR_NAMES = {"ekf": "estimate_ekf (EKF)", "gn": "estimate (Gauss-Newton filter)",
                   "incremental": "incremental solver", "smoother": "batch smoother + marginals"}

#: The original toolbox under GNU Octave 7.3 on this kind of machine (docs/method.md, 'Reference
#: outputs and timings of the original').
OCTAVE_REFERENCE = [
    dict(problem="hand", frames=1000, estimator="gn", seconds=160.0),
    dict(problem="hand", frames=1000, estimator="ekf", seconds=47.0),
    dict(problem="example1", frames=500, estimator="gn", seconds=4.2),
    dict(problem="example1", frames=500, estimator="ekf", seconds=1.5),
    dict(problem="example2", frames=400, estimator="gn", seconds=17.0, note="14-20 s"),
    dict(problem="example2", frames=400, estimator="ekf", seconds=3.0),
]


# ============================================================================ problems (child side)
def _hand_setup():
    import numpy as np

    from mocap_graph.data import load_mat
    from mocap_graph.model import KinematicModel
    from mocap_graph.priors import compressed_priors

    Y = np.ascontiguousarray(load_mat("seed/hand_data.mat")["data"].T)
    model = KinematicModel.from_segment_matrix(load_mat("reference/ref_hand.mat")["segment"])
    priors = compressed_priors(model, 1 / 66, [10, 50], [0, 50], 1, 1)
    return model, Y, priors


def problem_hand(frames: int | None):
    model, Y, priors = _hand_setup()
    if frames:
        Y = Y[:frames]
    return dict(model=model, Y=Y, priors=priors, mode=3, description="real hand recording")


def problem_hand_sim(frames: int):
    import numpy as np

    from mocap_graph.filters import run_filter
    from mocap_graph.simulate import simulate

    model, Y, priors = _hand_setup()
    est = run_filter(model, Y, priors, mode=3)  # the Gauss-Newton filter on the real recording
    tv = model.time_varying_indices
    x_base = est.X[-1].copy()  # constants: where the filter has converged
    x_base[tv] = est.X[:, tv].mean(axis=0)
    std = np.zeros(model.nX)
    std[tv] = est.X[:, tv].std(axis=0)
    first_rows = np.array([model.sensor_y_rows(i).start for i in range(model.n_sensors)])
    missing = float(np.isnan(Y[:, first_rows]).mean())
    sim = simulate(model, frames, x_base=x_base, motion_std=std, dt=1 / 66, position_noise=1.0,
                   angle_noise=0.0, missing_fraction=missing, seed=1)
    return dict(model=model, Y=sim.Y, priors=priors, mode=3,
                description=f"hand model simulated around the filter's estimate of the recording, "
                            f"1 mm noise, {100 * missing:.2f}% markers missing")


def problem_gait_sim(frames: int):
    import numpy as np

    sys.path.insert(0, str(ROOT / "bench"))
    from bench_peers import make_trial, observed_coordinates

    from mocap_graph.priors import compressed_priors

    rate, noise = 100.0, 0.002
    imp, X_true, Y, dt, _ = make_trial(frames, rate, 0.25, 0.1, noise, seed=0)
    rot = [c.state_index for c in observed_coordinates(imp) if c.rotational]
    datR = float(np.sqrt(np.mean(np.diff(X_true[:, rot], axis=0) ** 2)) / np.sqrt(dt))
    model = imp.model
    priors = compressed_priors(model, dt, datS=[1e-6, 1.0], datR=[0.0, datR], datV=noise, ratio=1.0,
                               x0=imp.x0)
    return dict(model=model, Y=Y, priors=priors, mode=1,
                description="gait2354 imported, bench_peers.py trial (100 Hz, 2 mm noise), mode 1")


def problem_example(name: str):
    import numpy as np

    from mocap_graph.data import load_mat
    from mocap_graph.model import KinematicModel
    from mocap_graph.priors import Priors

    d = load_mat(f"reference/{name}.mat")
    model = KinematicModel.from_segment_matrix(d["segment"])
    priors = Priors(np.asarray(d["x0"], float).ravel(), d["S"], d["R"], d["V"])
    mode = int(np.asarray(d["mode"]).ravel()[0])
    return dict(model=model, Y=np.ascontiguousarray(np.asarray(d["Y"], float).T), priors=priors,
                mode=mode, description=f"the original's {name} (reference inputs)")


def build_problem(name: str):
    if name == "hand":
        return problem_hand(None)
    if name.startswith("hand_quick_"):
        return problem_hand(int(name.rsplit("_", 1)[1]))
    if name.startswith("hand_sim_"):
        return problem_hand_sim(int(name.rsplit("_", 1)[1]))
    if name.startswith("gait_sim_"):
        return problem_gait_sim(int(name.rsplit("_", 1)[1]))
    if name == "example1":
        return problem_example("ref_example1")
    if name == "example2":
        return problem_example("ref_example2_rep1")
    raise ValueError(f"unknown problem {name!r}")


# ============================================================================ one case (child side)
def _status_kb(field: str) -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(field + ":"):
                return float(line.split()[1])
    return float("nan")


def run_once(estimator: str, p: dict, Y):
    """Run ``estimator`` on frames ``Y``; returns (seconds, details)."""
    import numpy as np

    from mocap_graph import (
        estimate_incremental,
        extended_kalman_filter,
        gauss_newton_filter,
        smooth,
    )

    model, priors, mode = p["model"], p["priors"], p["mode"]
    t0 = time.perf_counter()
    if estimator == "ekf":
        est = extended_kalman_filter(model, Y, priors, mode=mode)
        sec = time.perf_counter() - t0
        return sec, dict(iterations=float(np.mean(est.iterations)))
    if estimator == "gn":
        est = gauss_newton_filter(model, Y, priors, mode=mode)
        sec = time.perf_counter() - t0
        return sec, dict(iterations=float(np.mean(est.iterations)))
    if estimator == "incremental":
        res = estimate_incremental(model, Y, priors, mode=mode)
        sec = time.perf_counter() - t0
        fs = np.asarray(res.frame_seconds)
        n = min(1000, fs.size)
        return sec, dict(iterations=float(np.mean(res.iterations)),
                         first_ms_per_frame=1e3 * float(np.median(fs[:n])),
                         last_ms_per_frame=1e3 * float(np.median(fs[-n:])),
                         mean_ms_per_frame_updates=1e3 * float(np.mean(fs)),
                         finish_seconds=sec - float(np.sum(fs)))
    if estimator == "smoother":
        res = smooth(model, Y, priors, mode=mode)
        sec = time.perf_counter() - t0
        return sec, dict(iterations=len(res.history), converged=bool(res.converged),
                         timings={k: float(v) for k, v in res.timings.items()})
    raise ValueError(f"unknown estimator {estimator!r}")


def worker(spec: dict) -> dict:
    """Child process: one (problem, estimator) case."""
    sys.path.insert(0, str(ROOT))
    t_build = time.perf_counter()
    p = build_problem(spec["problem"])
    t_build = time.perf_counter() - t_build
    Y = p["Y"]
    T = int(Y.shape[0])
    rss0 = _status_kb("VmRSS")
    # warm-up on a prefix: numba loads (or compiles) its kernels, GTSAM allocates
    w_sec, _ = run_once(spec["estimator"], p, Y[: min(T, 200)])
    runs = []
    for _ in range(spec["repeats"]):
        sec, det = run_once(spec["estimator"], p, Y)
        runs.append(dict(seconds=sec, **det))
    med = statistics.median(r["seconds"] for r in runs)
    out = dict(problem=spec["problem"], estimator=spec["estimator"], frames=T, nX=int(p["model"].nX),
               nR=int(p["model"].nR), mode=int(p["mode"]), description=p["description"],
               seconds=med, frames_per_second=T / med, ms_per_frame=1e3 * med / T,
               runs=[r["seconds"] for r in runs], warmup_seconds=w_sec, build_seconds=t_build,
               peak_rss_mb=_status_kb("VmHWM") / 1024, baseline_rss_mb=rss0 / 1024)
    # medians of the per-run details
    for key in runs[0]:
        if key == "seconds":
            continue
        vals = [r[key] for r in runs]
        if isinstance(vals[0], dict):
            out[key] = {k: statistics.median(v[k] for v in vals) for k in vals[0]}
        elif isinstance(vals[0], bool):
            out[key] = all(vals)
        else:
            out[key] = statistics.median(vals)
    return out


# ============================================================================ parent side
def machine() -> dict:
    from importlib import metadata

    info = dict(platform=platform.platform(), python=platform.python_version(),
                logical_cpus=os.cpu_count(),
                usable_cpus=len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None)
    try:
        with open("/proc/cpuinfo") as fh:
            txt = fh.read()
        info["cpu_model"] = next(ln.split(":", 1)[1].strip() for ln in txt.splitlines()
                                 if ln.startswith("model name"))
    except (OSError, StopIteration):
        info["cpu_model"] = platform.processor() or platform.machine()
    try:
        with open("/proc/meminfo") as fh:
            kb = next(float(ln.split()[1]) for ln in fh if ln.startswith("MemTotal"))
        info["ram_gb"] = round(kb / 1024**2, 1)
    except (OSError, StopIteration):
        pass
    for pkg in ("numpy", "scipy", "numba", "gtsam", "threadpoolctl", "biorbd", "opensim"):
        try:
            info[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            info[pkg] = None
    info["env"] = {k: os.environ[k] for k in sorted(os.environ)
                   if k.startswith(("OPENBLAS", "OMP_", "MKL_", "NUMBA_", "TBB"))}
    try:
        import numpy  # noqa: F401  (load numpy's BLAS so that it is listed)
        import scipy.linalg  # noqa: F401
        from threadpoolctl import threadpool_info

        info["blas"] = [dict(api=i.get("internal_api"), threads=i.get("num_threads"),
                             arch=i.get("architecture"), lib=Path(i.get("filepath", "")).name)
                        for i in threadpool_info()]
    except Exception as exc:  # pragma: no cover - informative only
        info["blas"] = f"unavailable: {exc}"
    return info


def run_child(args: list[str], timeout: float) -> tuple[dict | None, str]:
    """Run ``python bench/run.py <args>``; returns (parsed result or None, error text)."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    try:
        proc = subprocess.run([sys.executable, str(Path(__file__).resolve()), *args], env=env,
                              capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return None, f"timed out after {timeout:.0f} s"
    for line in reversed(proc.stdout.splitlines()):
        if line.startswith(RESULT_TAG):
            return json.loads(line[len(RESULT_TAG):]), ""
    return None, f"exit code {proc.returncode}: {(proc.stderr or proc.stdout).strip()[-2000:]}"


def case_list(quick: bool) -> list[tuple[str, tuple[str, ...]]]:
    if quick:
        return [("hand_quick_200", ESTIMATORS), ("hand_sim_300", ESTIMATORS),
                ("gait_sim_100", ESTIMATORS), ("example1", ("ekf", "gn"))]
    return [("hand", ESTIMATORS), ("hand_sim_1000", ESTIMATORS), ("hand_sim_5000", ESTIMATORS),
            ("hand_sim_20000", ESTIMATORS), ("gait_sim_1000", ESTIMATORS),
            ("gait_sim_10000", ESTIMATORS), ("example1", ("ekf", "gn")), ("example2", ("ekf", "gn"))]


def run_peers(frames: int, repeats: int, timeout: float) -> dict:
    """``bench_peers.py`` in a child process; its JSON (peers and ours on the same trial)."""
    out = ROOT / "bench" / "results" / f"peers_{frames}.json"
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    t0 = time.perf_counter()
    try:
        proc = subprocess.run([sys.executable, str(ROOT / "bench" / "bench_peers.py"), "--frames", str(frames),
                               "--repeats", str(repeats), "--out", str(out)], env=env,
                              capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return dict(skipped=f"bench_peers.py timed out after {timeout:.0f} s")
    if proc.returncode != 0 or not out.exists():
        return dict(skipped=f"bench_peers.py failed (exit {proc.returncode}): {proc.stderr.strip()[-1500:]}")
    rep = json.loads(out.read_text())
    rep["wall_seconds"] = time.perf_counter() - t0
    rep["json"] = str(out.relative_to(ROOT))
    return rep


def acceptance(rows: list[dict]) -> list[dict]:
    """The issue's acceptance targets, evaluated on the measured rows."""
    def get(problem, estimator):
        return next((r for r in rows if r["problem"] == problem and r["estimator"] == estimator
                     and "error" not in r), None)

    checks = []

    def add(name, target, value, ok, unit=""):
        checks.append(dict(check=name, target=target, measured=value, unit=unit,
                           holds=None if ok is None else bool(ok)))

    hand = "hand" if get("hand", "ekf") else "hand_quick_200"
    for est, lim in (("ekf", 3000), ("gn", 1000)):
        r = get(hand, est)
        add(f"{hand} {ESTIMATOR_NAMES[est]} frames/s", f">= {lim}", r and r["frames_per_second"],
            r and r["frames_per_second"] >= lim, "frames/s")
    r = get(hand, "smoother")
    add(f"{hand} batch smoother end to end", "<= 2 s", r and r["seconds"], r and r["seconds"] <= 2.0, "s")
    sims = sorted(((int(r["problem"].rsplit("_", 1)[1]), r) for r in rows
                   if r["problem"].startswith("hand_sim_") and "error" not in r), key=lambda tr: tr[0])
    sm = [(T, r) for T, r in sims if r["estimator"] == "smoother"]
    if len(sm) >= 2:
        (T0, a), (T1, b) = sm[0], sm[-1]
        ratio = b["ms_per_frame"] / a["ms_per_frame"]
        add(f"smoother time per frame, {T1} vs {T0} hand frames", "<= 1.3x", ratio, ratio <= 1.3, "x")
    inc = [(T, r) for T, r in sims if r["estimator"] == "incremental"]
    if inc:
        T1, b = inc[-1]
        ratio = b["last_ms_per_frame"] / b["first_ms_per_frame"]
        add(f"incremental per-frame median, last vs first 1000 of {T1} frames", "<= 1.3x", ratio,
            ratio <= 1.3, "x")
        add(f"incremental per-frame median, last 1000 of {T1} frames", "<= 5 ms", b["last_ms_per_frame"],
            b["last_ms_per_frame"] <= 5.0, "ms")
        big = [r for T, r in sims if T == T1]
        peak = max(r["peak_rss_mb"] for r in big)
        add(f"peak memory at {T1} hand frames (worst estimator: "
            f"{max(big, key=lambda r: r['peak_rss_mb'])['estimator']})", "<= 2048 MB", peak, peak <= 2048, "MB")
    return checks


def markdown(report: dict) -> str:
    m = report["machine"]
    lines = [f"Machine: {m.get('cpu_model')}, {m.get('usable_cpus')} usable cores, {m.get('ram_gb')} GB RAM; "
             f"Python {m['python']}, numpy {m['numpy']}, numba {m['numba']}, gtsam {m['gtsam']}"
             + (f"; env {m['env']}" if m.get("env") else "") + ".",
             f"Medians of {report['settings']['repeats']} runs after a warm-up; each case in its own "
             "process; peak memory = the process's peak resident set (VmHWM).", "",
             "| problem | frames | estimator | frames/s | ms/frame | iterations | peak RSS (MB) | notes |",
             "|---|---:|---|---:|---:|---:|---:|---|"]
    for r in report["results"]:
        if "error" in r:
            lines.append(f"| {r['problem']} | | {ESTIMATOR_NAMES[r['estimator']]} | failed | | | | {r['error'][:80]} |")
            continue
        notes = []
        if r["estimator"] == "incremental":
            notes.append(f"per frame {r['first_ms_per_frame']:.2f} ms (first 1000), "
                         f"{r['last_ms_per_frame']:.2f} ms (last 1000)")
        if r["estimator"] == "smoother":
            t = r["timings"]
            notes.append(f"{r['seconds']:.2f} s = init {t['init']:.2f} + solve {t['solve']:.2f} + "
                         f"marginals {t['marginals']:.2f}")
        it = r.get("iterations")
        lines.append(f"| {r['problem']} (nX {r['nX']}) | {r['frames']} | {ESTIMATOR_NAMES[r['estimator']]} | "
                     f"{r['frames_per_second']:,.0f} | {r['ms_per_frame']:.3f} | "
                     f"{'' if it is None else f'{it:.2f}'} | {r['peak_rss_mb']:,.0f} | {'; '.join(notes)} |")
    for o in report["octave_reference"]:
        note = o.get("note", f"{o['seconds']:g} s")
        lines.append(f"| {o['problem']} | {o['frames']} | original toolbox, Octave 7.3: "
                     f"{ESTIMATOR_NAMES[o['estimator']]} | {o['frames'] / o['seconds']:.1f} | "
                     f"{1e3 * o['seconds'] / o['frames']:.0f} | | | {note} (docs/method.md) |")
    peers = report.get("peers")
    if peers:
        lines += ["", "Peers (bench_peers.py, same run): one synthetic gait2354 trial, "
                  + (f"{peers['trial']['frames']} frames at {peers['trial']['rate']:g} Hz, "
                     f"{peers['trial']['coordinates']} coordinates, {peers['trial']['markers']} markers, "
                     f"{1000 * peers['trial']['noise_m']:g} mm noise" if "trial" in peers else ""), "",
                  "| estimator | frames/s | ms/frame | joint-angle RMSE (deg) | pelvis RMSE (mm) |",
                  "|---|---:|---:|---:|---:|"]
        if "skipped" in peers:
            lines.append(f"| peers | skipped: {peers['skipped'][:200]} | | | |")
        for r in peers.get("results", []):
            if "skipped" in r:
                lines.append(f"| {r['estimator']} | skipped: {r['skipped'][:120]} | | | |")
            else:
                lines.append(f"| {r['estimator']} | {r['frames_per_second']:,.0f} | {r['ms_per_frame']:.3f} | "
                             f"{r['angle_rmse_deg']:.3f} | {r['translation_rmse_mm']:.3f} |")
    if report.get("acceptance"):
        lines += ["", "| acceptance target | target | measured | holds |", "|---|---|---:|---|"]
        for c in report["acceptance"]:
            v = "n/a" if c["measured"] is None else f"{c['measured']:,.3g} {c['unit']}"
            holds = "n/a" if c["holds"] is None else ("yes" if c["holds"] else "**no**")
            lines.append(f"| {c['check']} | {c['target']} | {v} | {holds} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a small sanity run (seconds, used by the tests)")
    ap.add_argument("--out", default=None, help="JSON output (default bench/results/bench.json, "
                                                "bench/results/bench_quick.json with --quick)")
    ap.add_argument("--markdown", default=None, help="Markdown table (default: the JSON path with .md)")
    ap.add_argument("--repeats", type=int, default=None, help="timed runs per case (default 3; 1 with --quick)")
    ap.add_argument("--only", default=None, help="comma-separated problem names to run (e.g. hand,gait_sim_1000)")
    ap.add_argument("--no-peers", action="store_true", help="skip bench_peers.py")
    ap.add_argument("--peer-frames", type=int, default=None, help="frames of the peers' trial (1000; 50 with --quick)")
    ap.add_argument("--timeout", type=float, default=3600.0, help="seconds per case")
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)

    if args.worker is not None:
        print(RESULT_TAG + json.dumps(worker(json.loads(args.worker))), flush=True)
        return {}

    repeats = args.repeats or (1 if args.quick else 3)
    out = Path(args.out or ROOT / "bench" / "results" / ("bench_quick.json" if args.quick else "bench.json"))
    md_path = Path(args.markdown) if args.markdown else out.with_suffix(".md")
    cases = case_list(args.quick)
    if args.only:
        keep = set(args.only.split(","))
        cases = [c for c in cases if c[0] in keep]
    t_all = time.perf_counter()
    rows = []
    print(f"{'problem':<16} {'frames':>6} {'estimator':<28} {'frames/s':>10} {'ms/frame':>9} {'iters':>6} "
          f"{'peak MB':>8}  notes", flush=True)
    for problem, estimators in cases:
        for est in estimators:
            spec = dict(problem=problem, estimator=est, repeats=repeats)
            res, err = run_child(["--worker", json.dumps(spec)], args.timeout)
            if res is None:
                res = dict(problem=problem, estimator=est, error=err)
                print(f"{problem:<16} {'':>6} {ESTIMATOR_NAMES[est]:<28} FAILED: {err[-300:]}", flush=True)
            else:
                note = ""
                if est == "incremental":
                    note = f"first {res['first_ms_per_frame']:.2f} / last {res['last_ms_per_frame']:.2f} ms/frame"
                elif est == "smoother":
                    t = res["timings"]
                    note = (f"init {t['init']:.2f} + solve {t['solve']:.2f} + marginals "
                            f"{t['marginals']:.2f} s")
                it = res.get("iterations")
                print(f"{problem:<16} {res['frames']:>6} {ESTIMATOR_NAMES[est]:<28} {res['frames_per_second']:>10,.0f} "
                      f"{res['ms_per_frame']:>9.3f} {'' if it is None else f'{it:6.2f}':>6} {res['peak_rss_mb']:>8,.0f}  {note}",
                      flush=True)
            rows.append(res)
    for o in OCTAVE_REFERENCE:
        print(f"{o['problem']:<16} {o['frames']:>6} {'Octave: ' + ESTIMATOR_NAMES[o['estimator']]:<28} "
              f"{o['frames'] / o['seconds']:>10,.1f} {1e3 * o['seconds'] / o['frames']:>9.1f}  (docs/method.md)")
    peers = None
    if not args.no_peers:
        frames = args.peer_frames or (50 if args.quick else 1000)
        peers = run_peers(frames, repeats, args.timeout)
        if "skipped" in peers:
            print(f"peers: skipped: {peers['skipped']}")
        for r in peers.get("results", []):
            if "skipped" in r:
                print(f"peer {r['estimator']:<56} skipped: {r['skipped']}")
            else:
                print(f"peer {r['estimator']:<56} {r['frames_per_second']:>10,.0f} fps  angle RMSE "
                      f"{r['angle_rmse_deg']:.3f} deg")
    report = dict(settings=dict(quick=args.quick, repeats=repeats, warmup="one run on the first 200 frames",
                                command=" ".join([Path(sys.argv[0]).name] + (argv if argv is not None else sys.argv[1:]))),
                  machine=machine(), results=rows,
                  octave_reference=[dict(o, frames_per_second=o["frames"] / o["seconds"]) for o in OCTAVE_REFERENCE],
                  peers=peers, total_seconds=None)
    report["acceptance"] = acceptance(rows)
    report["total_seconds"] = time.perf_counter() - t_all
    print()
    for c in report["acceptance"]:
        v = c["measured"]
        print(f"  {'PASS' if c['holds'] else ('n/a ' if c['holds'] is None else 'FAIL')}  {c['check']}: "
              f"{'n/a' if v is None else f'{v:.3g}'} {c['unit']} (target {c['target']})")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2))
    md_path.write_text(markdown(report))
    print(f"\nwrote {out} and {md_path} ({report['total_seconds']:.0f} s)")
    return report


if __name__ == "__main__":
    main()
