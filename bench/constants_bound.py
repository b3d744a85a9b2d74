"""How low can the trust study's withheld-sample ratio go when the constants are estimated? A
smoother told the true constants, against the filter that estimates them.

    python bench/constants_bound.py [--trials 30] [--frames 1000] [--settings ratio50,original]
                                    [--first-seed K] [--out bench/results/constants_bound.json]
    python bench/constants_bound.py --merge part1.json part2.json --out whole.json

The trust study (``bench/trust_study.py``) divides the default smoother's errors at 10% withheld
marker samples by the Gauss-Newton filter's, both estimating the 82 constants of the synthetic
five-finger hand from the family's priors. Its ``oracle_rms_ratio`` (the noise-free truth's RMS
over the filter's) is a floor no estimator can beat, but not one an estimator can reach: the
truth knows every frame's angles exactly. This script puts a reachable reference beside it, on
the same trials, the same withheld samples (``trust_study.training_data``) and the same filter
in the denominator:

- ``known_smoother_*``: the default smoother with the constants held at their true values
  (``trust_study.trial_data(..., calibrated=True)``). It knows more than any estimator of the
  constants can, so the expected squared error of its predictions is, up to the smoother's
  own nonlinearity, a lower bound for every smoother that estimates them:
  ``E‖y - E[y | Y, W]‖² ≤ E‖y - g(Y)‖²`` for any predictor ``g``, and the calibrated smoother is
  (close to) ``E[y | Y, W]``. Per trial it is a reference, not a bound; over 30 trials its
  median is the ratio an ideal estimator of the constants could expect.
- ``known_filter_*``: the Gauss-Newton filter with the true constants (how much of the estimated
  filter's error is the constants').
- ``oracle_*``: the noise-free truth, as in the trust study.

Every ratio is over the estimating filter's statistic (``filter_rms``, ``filter_median``,
``filter_p99``), so ``known_rms_ratio`` compares directly with the study's ``rms_ratio``.
Summary lines per setting: the median of each ratio and how many trials are above 0.7 (ratio
50), and for the original's settings (ratio 1) how many trials would meet the study's
median-error and 99th-percentile points with the true constants. Prints a table and writes JSON
(same layout as ``bench/run.py``: settings, machine, rows, summary, total_seconds).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

import mocap_graph as mg  # noqa: E402
from mocap_graph import validation as val  # noqa: E402
from trust_study import SETTINGS, WITHHELD_FRACTION, timed_smooth, training_data, trial_data  # noqa: E402


def _stats(prefix: str, e) -> dict:
    return {f"{prefix}_rms": float(e.rms), f"{prefix}_median": float(e.median), f"{prefix}_p99": float(e.p99)}


def run_trial(seed: int, setting: str, n_frames: int) -> dict:
    """One seed, one setting: the estimating filter, the filter and smoother with the true
    constants, and the truth, at the trust study's withheld samples of that seed."""
    ratio = SETTINGS[setting]
    m, sim, priors = trial_data(seed, ratio, n_frames)
    mk, sim_k, priors_k = trial_data(seed, ratio, n_frames, calibrated=True)
    if not np.array_equal(sim.Y, sim_k.Y, equal_nan=True):
        raise RuntimeError(f"seed {seed}: the calibrated trial simulated other data than the estimated one")
    Y_train, mask = training_data(seed, m, sim)
    row: dict = dict(seed=seed, setting=setting, ratio=ratio, frames=n_frames, withheld=int(mask.sum()),
                     constants_estimated=int(np.count_nonzero(~m.known[m.constant_indices])),
                     constants_known_model=int(np.count_nonzero(~mk.known[mk.constant_indices])))
    t0 = time.perf_counter()
    f = mg.gauss_newton_filter(m, Y_train, priors)
    row["filter_seconds"] = time.perf_counter() - t0
    fk = mg.gauss_newton_filter(mk, Y_train, priors_k)
    sk, row["known_smoother_seconds"], row["known_smoother_warnings"] = timed_smooth(mk, Y_train, priors_k)
    row.update(known_smoother_converged=bool(sk.converged), known_smoother_iterations=len(sk.history))
    row.update(_stats("filter", val.prediction_errors(f, sim.Y, mask)))
    row.update(_stats("known_filter", val.prediction_errors(fk, sim.Y, mask)))
    row.update(_stats("known_smoother", val.prediction_errors(sk.estimate, sim.Y, mask)))
    row.update(_stats("oracle", val.prediction_errors(sim.Y_clean, sim.Y, mask, model=m)))
    for who in ("known_smoother", "known_filter", "oracle"):
        short = "known" if who == "known_smoother" else who
        for k in ("rms", "median", "p99"):
            row[f"{short}_{k}_ratio"] = row[f"{who}_{k}"] / row[f"filter_{k}"]
    row["filter_angle_rmse_deg"] = float(np.rad2deg(val.joint_angle_rmse(f, sim.X_true)))
    row["known_smoother_angle_rmse_deg"] = float(np.rad2deg(val.joint_angle_rmse(sk.estimate, sim.X_true)))
    return row


def summary(rows: list[dict], settings) -> list[dict]:
    """Per setting: medians of the ratios over the estimating filter, and the trust study's
    points as the smoother with the true constants would meet them."""
    out = []
    for s in settings:
        rs = [r for r in rows if r["setting"] == s]
        if not rs:
            continue
        n = len(rs)
        line = dict(setting=s, trials=n)
        for k in ("known_rms_ratio", "known_filter_rms_ratio", "oracle_rms_ratio"):
            v = [r[k] for r in rs]
            line[k + "_median"] = statistics.median(v)
            line[k + "_above_0.7"] = sum(x > 0.7 for x in v)
        line["known_smoother_converged"] = sum(r["known_smoother_converged"] for r in rs)
        line["known_median_ratio_le_1"] = sum(r["known_median_ratio"] <= 1.0 for r in rs)
        line["known_p99_ratio_le_1.5"] = sum(r["known_p99_ratio"] <= 1.5 for r in rs)
        line["known_p99_ratio_worst"] = max(r["known_p99_ratio"] for r in rs)
        out.append(line)
    return out


def merge(paths: list[str]) -> dict:
    """Parts run on separate cores (``--first-seed``) joined into one report: the parts must share
    frames, settings and the withheld fraction, and no seed may repeat; the summary is recomputed
    over the joined rows."""
    parts = [(p, json.loads(Path(p).read_text())) for p in paths]
    first_path, first = parts[0]
    keys = ("frames", "settings", "withheld_fraction")
    rows: list[dict] = []
    seen: dict[tuple, str] = {}
    for p, rep in parts:
        for k in keys:
            if rep["settings"][k] != first["settings"][k]:
                raise ValueError(f"{p}: settings.{k} is {rep['settings'][k]!r}, "
                                 f"but {first_path} has {first['settings'][k]!r}")
        for r in rep["rows"]:
            if (r["seed"], r["setting"]) in seen and seen[r["seed"], r["setting"]] != p:
                raise ValueError(f"{p}: seed {r['seed']} is also in {seen[r['seed'], r['setting']]}")
            seen[r["seed"], r["setting"]] = p
        rows += rep["rows"]
    rows.sort(key=lambda r: (r["seed"], first["settings"]["settings"].index(r["setting"])))
    seeds = sorted({r["seed"] for r in rows})
    settings = dict({k: first["settings"][k] for k in keys}, seeds=seeds, trials=len(seeds), merged=list(paths))
    return dict(settings=settings, machine=first["machine"], rows=rows,
                summary=summary(rows, first["settings"]["settings"]),
                total_seconds=sum(rep["total_seconds"] for _, rep in parts))


def format_row(r: dict) -> str:
    return (f"{r['seed']:>4} {r['setting']:>8} {r['filter_rms']:>7.3f} {r['known_filter_rms']:>7.3f} "
            f"{r['known_smoother_rms']:>7.3f} {r['oracle_rms']:>7.3f} {r['known_rms_ratio']:>6.3f} "
            f"{r['oracle_rms_ratio']:>6.3f} {r['known_median_ratio']:>6.3f} {r['known_p99_ratio']:>6.3f} "
            f"{r['known_smoother_iterations']:>5}")


HEADER = (f"{'seed':>4} {'setting':>8} {'filter':>7} {'kfilter':>7} {'ksmooth':>7} {'truth':>7} "
          f"{'k/f':>6} {'t/f':>6} {'kmed':>6} {'kp99':>6} {'iters':>5}   (RMS mm; ratios over the estimating filter)")


def _write(report: dict, out: str) -> None:
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    Path(out).write_text(json.dumps(report, indent=1, default=float))
    print(f"wrote {out}")


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=30)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--settings", default="ratio50,original")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "constants_bound.json"))
    ap.add_argument("--merge", nargs="+", metavar="PART", help="join parts written by earlier runs")
    args = ap.parse_args(argv)
    if args.merge:
        for p in args.merge:
            if not Path(p).is_file():
                ap.error(f"--merge: {p} is not a file")
        report = merge(args.merge)
        print(HEADER)
        for r in report["rows"]:
            print(format_row(r))
        for line in report["summary"]:
            print(json.dumps(line))
        _write(report, args.out)
        return report
    settings = tuple(s.strip() for s in args.settings.split(",") if s.strip())
    for s in settings:
        if s not in SETTINGS:
            ap.error(f"--settings: unknown setting {s!r} (one of {', '.join(SETTINGS)})")
    if args.trials < 1 or args.frames < 2:
        ap.error(f"--trials must be >= 1 and --frames >= 2, got {args.trials} and {args.frames}")
    t0 = time.perf_counter()
    rows = []
    print(HEADER, flush=True)
    for seed in range(args.first_seed, args.first_seed + args.trials):
        for s in settings:
            rows.append(run_trial(seed, s, args.frames))
            print(format_row(rows[-1]), flush=True)
    lines = summary(rows, settings)
    for line in lines:
        print(json.dumps(line), flush=True)
    from run import machine  # bench/run.py: the same machine record
    report = dict(settings=dict(trials=args.trials, first_seed=args.first_seed, frames=args.frames,
                                settings=list(settings), withheld_fraction=WITHHELD_FRACTION),
                  machine=machine(), rows=rows, summary=lines, total_seconds=time.perf_counter() - t0)
    _write(report, args.out)
    return report


if __name__ == "__main__":
    main()
