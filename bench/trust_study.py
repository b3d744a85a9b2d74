"""The trust study (issue 9): is the default batch smoother at least as good as the Gauss-Newton
filter on every trial, and does it stay put when the data go wrong?

    python bench/trust_study.py [--trials 30] [--frames 1000] [--settings ratio50,original]
                                [--outlier-trials 3] [--no-outliers] [--out bench/results/trust_study.json]
                                [--first-seed K] [--noise MM] [--calibrated]
    python bench/trust_study.py --merge part1.json part2.json --out study.json

**Cross-validation study** (:func:`run_trust_study`). Per seed, a synthetic five-finger hand
(:func:`mocap_graph.simulate_five_finger_hand`: 21 markers, 100 Hz, 1 mm noise, constants
initialised with a few mm of calibration error); 10% of the marker samples withheld at random
(:func:`mocap_graph.validation.withhold`). Per setting (``ratio50``: dt 1/100, datS [10, 50],
datR [0, 50], datV 1, ratio 50; ``original``: the same with ratio 1, the original's hand
settings), on the training data: the Gauss-Newton filter and the default smoother
(``mocap_graph.smooth(model, Y_train, priors)``). Reported per trial: converged, iterations,
the stopping reason when ``result.info`` has one, the smoother's objective and the objective of
the filter's trajectory in the same graph (``result.problem.objective`` at the filter's states,
constants at its last frame), RMS / median / 99th percentile of the withheld-sample errors of
both and their ratios, wall times. Then the acceptance lines (:func:`acceptance`).

**Outlier study** (:func:`run_outlier_study`). On the 3-link arm (``simulate_three_link``,
400 frames) and the hand (ratio 50): joint-angle RMSE (time-varying angular entries, rad) of
the default smoother and of the plain Gaussian smoother (``SmootherConfig(robust=None,
outliers=None)``: no robust loss, no outlier rejection) on the
clean data, on data with 5% of the marker samples replaced by gross errors (10x the noise to
50 mm) plus two 1 s label swaps of neighbouring markers (:func:`mocap_graph.validation.corrupt`),
and with a single glitch of 1e3, 1e6, 1e12 in one sample (:func:`mocap_graph.validation.glitch`).

**The floor no estimator goes below.** The withheld samples are noisy, so their errors have a
floor: the noise itself (with 1 mm per axis, an RMS of about sqrt(3) = 1.73 mm). Every trial
also reports the errors of the noise-free truth at the same samples (``oracle_*``, from
``simulation.Y_clean``) and ``oracle_rms_ratio`` = oracle RMS / filter RMS, the smallest RMS
ratio any estimator can expect on that trial. ``--noise`` sets the markers' noise (mm; the
family's 1 mm by default) and ``--calibrated`` holds the 82 constants at their true values (a
calibrated model) instead of estimating them from the family's priors.

A long study runs in parts on separate cores (``--first-seed 15 --trials 15``, one ``--out`` each)
joined by ``--merge part1.json part2.json --out study.json`` (:func:`merge_studies`: the parts
must share frames, settings, noise and calibration, and no seed may repeat; the acceptance lines
are recomputed over the joined rows).

Everything runs in this process, one trial after another (the estimators limit BLAS to one
thread themselves). Prints a table and writes JSON (same layout as ``bench/run.py``: settings,
machine, rows, acceptance, total_seconds).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import time
import traceback
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

import mocap_graph as mg  # noqa: E402
from mocap_graph.simulate import HandSetup, five_finger_hand  # noqa: E402
from mocap_graph import validation as val  # noqa: E402

#: name -> ratio of the compressed priors (everything else: the original's hand settings at 100 Hz)
SETTINGS = {"ratio50": 50.0, "original": 1.0}
WITHHELD_FRACTION = 0.10
#: the family's marker noise (mm) when ``--noise`` is not given (HandSetup's default)
FAMILY_NOISE = next(f.default for f in dataclasses.fields(HandSetup) if f.name == "position_noise")
GLITCH_SIZES = (1e3, 1e6, 1e12)


def _stop_reason(info: dict) -> str | None:
    """The smoother's stopping reason, if the smoother reports one (key names vary)."""
    for key in ("stop_reason", "stopping_reason", "termination", "stop", "reason"):
        if key in info:
            return str(info[key])
    return None


def _filter_objective(res, f) -> float:
    """The objective of the filter's trajectory in the smoother's graph: its states frame by
    frame, the constants at its last frame (where they have converged)."""
    p = res.problem
    return float(res.problem.objective([f.X[:, p.p_idx]], f.X[-1, p.w_idx]))


def trial_data(seed: int, ratio: float, n_frames: int, noise: float | None = None,
               calibrated: bool = False):
    """(model, simulation, priors) of one trial: :func:`mocap_graph.simulate_five_finger_hand`
    with the markers' noise ``noise`` (mm; None: the family's) and, with ``calibrated``, the
    constants held at their true values (``model.with_known``, prior mean at the truth)."""
    setup = five_finger_hand()
    if noise is not None:
        setup = dataclasses.replace(setup, position_noise=float(noise))
    _, sim, priors = mg.simulate_five_finger_hand(n_frames, seed=seed, ratio=ratio, setup=setup)
    m = setup.model
    if calibrated:
        c = m.constant_indices
        m = m.with_known(sorted(set(np.flatnonzero(m.known).tolist()) | set(c.tolist())))
        x0 = np.array(priors.x0, float)
        x0[c] = setup.x_base[c]
        priors = setup.priors(ratio, x0=x0)
    return m, sim, priors


def training_data(seed: int, model, sim):
    """(Y_train, mask): the trial's marker samples with 10% withheld at random (``mask`` True at
    the withheld ones), drawn from the trial's seed — the same samples whatever the setting."""
    return val.withhold(model, sim.Y, WITHHELD_FRACTION, seed=10_000 + seed)


def timed_smooth(model, Y, priors) -> tuple:
    """``(result, seconds, warnings)`` of the default smoother; ``warnings`` as
    ``"Category: message"`` strings (every one recorded, none shown)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        t0 = time.perf_counter()
        res = mg.smooth(model, Y, priors)
        seconds = time.perf_counter() - t0
    return res, seconds, [f"{w.category.__name__}: {w.message}" for w in caught]


def run_trial(seed: int, setting: str, n_frames: int, noise: float | None = None,
              calibrated: bool = False) -> dict:
    """One seed, one setting: the filter and the default smoother on 90% of the samples."""
    ratio = SETTINGS[setting]
    m, sim, priors = trial_data(seed, ratio, n_frames, noise, calibrated)
    Y_train, mask = training_data(seed, m, sim)
    row: dict = dict(seed=seed, setting=setting, ratio=ratio, frames=n_frames,
                     noise=float(FAMILY_NOISE if noise is None else noise),
                     calibrated=bool(calibrated),
                     withheld=int(mask.sum()))
    t0 = time.perf_counter()
    f = mg.gauss_newton_filter(m, Y_train, priors)
    row["filter_seconds"] = time.perf_counter() - t0
    res, row["smoother_seconds"], row["warnings"] = timed_smooth(m, Y_train, priors)
    row.update(converged=bool(res.converged), iterations=len(res.history),
               stop_reason=_stop_reason(res.info), smoother_objective=float(res.objective),
               filter_objective=_filter_objective(res, f),
               measurement_chi2=res.info.get("measurement_chi2"),
               gradient_norm=float(getattr(res, "gradient_norm", float("nan"))),
               restarts=len(res.info.get("restarts", [])))
    ef, es = (val.prediction_errors(e, sim.Y, mask) for e in (f, res.estimate))
    for who, e in (("filter", ef), ("smoother", es)):
        row[f"{who}_rms"], row[f"{who}_median"], row[f"{who}_p99"] = e.rms, e.median, e.p99
        row[f"{who}_angle_rmse_deg"] = float(np.rad2deg(val.joint_angle_rmse(
            f if who == "filter" else res.estimate, sim.X_true)))
    eo = val.prediction_errors(sim.Y_clean, sim.Y, mask, model=m)  # the noise-free truth
    row["oracle_rms"], row["oracle_median"], row["oracle_p99"] = eo.rms, eo.median, eo.p99
    for k in ("rms", "median", "p99"):
        row[f"{k}_ratio"] = row[f"smoother_{k}"] / row[f"filter_{k}"]
    row["oracle_rms_ratio"] = row["oracle_rms"] / row["filter_rms"]
    return row


def run_trust_study(n_trials: int = 30, n_frames: int = 1000,
                    settings: tuple[str, ...] = ("ratio50", "original"), seeds=None,
                    progress: bool = False, partial: str | None = None,
                    noise: float | None = None, calibrated: bool = False) -> dict:
    """The cross-validation study; returns ``{"rows": [...], "acceptance": [...],
    "seconds": ...}``. ``seeds`` defaults to ``range(n_trials)``. With ``partial`` (a path), every
    finished row is appended to that file as one JSON line (a long run leaves what finished)."""
    seeds = list(range(n_trials)) if seeds is None else list(seeds)
    for s in settings:
        if s not in SETTINGS:
            raise ValueError(f"unknown setting {s!r} (one of {', '.join(SETTINGS)})")
    t_all = time.perf_counter()
    rows = []
    for seed in seeds:
        for s in settings:
            try:
                row = run_trial(seed, s, n_frames, noise, calibrated)
            except Exception as exc:  # a crash is a result too: record it, keep going
                row = dict(seed=seed, setting=s, frames=n_frames,
                           error=f"{type(exc).__name__}: {exc}", traceback=traceback.format_exc())
            rows.append(row)
            if partial:
                with open(partial, "a", encoding="utf-8") as fh:
                    fh.write(json.dumps(row, default=float) + "\n")
            if progress:
                print(format_row(row), flush=True)
    return dict(rows=rows, acceptance=acceptance(rows, settings),
                seconds=time.perf_counter() - t_all)


def acceptance(rows: list[dict], settings) -> list[dict]:
    """The issue's acceptance points on the trust-study rows; each ``{"check", "holds",
    "measured"}`` (a trial that raised fails every point it belongs to)."""
    out = []

    def add(check: str, holds: bool, measured: str) -> None:
        out.append(dict(check=check, holds=bool(holds), measured=measured))

    for s in settings:
        rs = [r for r in rows if r["setting"] == s]
        bad = [r for r in rs if "error" in r]
        ok = [r for r in rs if "error" not in r]
        n = len(rs)
        conv = sum(r["converged"] for r in ok)
        it = [r["iterations"] for r in ok]
        add(f"[{s}] every trial converges within the cap", conv == n,
            f"{conv}/{n} converged, {len(bad)} raised; iterations median {statistics.median(it) if it else 'n/a'}, "
            f"max {max(it) if it else 'n/a'}")
        below = [r for r in ok if r["smoother_objective"] <= r["filter_objective"]]
        ratios = [r["smoother_objective"] / r["filter_objective"] for r in ok]
        add(f"[{s}] smoother objective <= filter trajectory's on every trial", len(below) == n,
            f"{len(below)}/{n}; smoother/filter objective worst {max(ratios) if ratios else float('nan'):.3g}, "
            f"median {statistics.median(ratios) if ratios else float('nan'):.3g}")
        if s == "ratio50":
            rr = [r["rms_ratio"] for r in ok]
            every = sum(r["smoother_rms"] < r["filter_rms"] for r in ok)
            add("[ratio50] withheld-sample RMS: smoother < filter on every trial", every == n,
                f"{every}/{n}; ratio worst {max(rr) if rr else float('nan'):.3g}")
            med = statistics.median(rr) if rr else float("nan")
            oracle = [r["oracle_rms_ratio"] for r in ok if "oracle_rms_ratio" in r]
            floor = (f"; the noise-free truth's ratio (the floor) median {statistics.median(oracle):.3g}, "
                     f"above 0.7 on {sum(v > 0.7 for v in oracle)}/{len(oracle)}") if oracle else ""
            add("[ratio50] median RMS ratio smoother/filter <= 0.7", bool(rr) and med <= 0.7 and not bad,
                f"{med:.3g}{floor}")
        if s == "original":
            need = int(np.ceil(0.9 * n))  # 27 of 30
            k = sum(r["smoother_median"] <= r["filter_median"] for r in ok)
            add(f"[original] withheld-sample median: smoother <= filter on >= {need} of {n} trials",
                k >= need, f"{k}/{n}; median ratio worst {max((r['median_ratio'] for r in ok), default=float('nan')):.3g}")
            p = [r["p99_ratio"] for r in ok]
            k99 = sum(v <= 1.5 for v in p)
            add("[original] withheld-sample 99th percentile: smoother <= 1.5x filter on every trial",
                k99 == n, f"{k99}/{n}; ratio worst {max(p) if p else float('nan'):.3g}")
    return out


# ============================================================================ outliers
def _rmse(res, sim) -> float:
    return float(val.joint_angle_rmse(res.estimate, sim.X_true))


def _smooth_safely(model, Y, priors, config=None) -> dict:
    """The smoother's RMSE-ready result, or the exception it raised (and warnings it gave)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        t0 = time.perf_counter()
        try:
            res = mg.smooth(model, Y, priors, config=config)
        except Exception as exc:
            return dict(error=f"{type(exc).__name__}: {exc}", seconds=time.perf_counter() - t0,
                        warnings=[str(w.message) for w in caught])
    return dict(result=res, seconds=time.perf_counter() - t0, warnings=[str(w.message) for w in caught],
                converged=bool(res.converged), iterations=len(res.history))


def plain_gaussian_config() -> mg.SmootherConfig:
    """The smoother without any outlier handling: no robust loss and, where the smoother has
    one, no outlier rejection (``SmootherConfig(robust=None, outliers=None)``)."""
    names = {f.name for f in dataclasses.fields(mg.SmootherConfig)}
    extra = {"outliers": None} if "outliers" in names else {}
    return mg.SmootherConfig(robust=None, **extra)


def outlier_trial(problem: str, seed: int, n_frames: int | None = None) -> dict:
    """Clean, corrupted and glitched data of one seeded trial of ``problem`` ("arm" or "hand"):
    joint-angle RMSE (rad) of the default and of the plain Gaussian smoother."""
    if problem == "arm":
        arm, sim, priors = mg.simulate_three_link(n_frames or 400, seed=seed)
        model, noise, dt = arm.model, arm.datV, arm.dt
    else:
        hand, sim, priors = mg.simulate_five_finger_hand(n_frames or 1000, seed=seed, ratio=50.0)
        model, noise, dt = hand.model, hand.position_noise, hand.dt
    Y_bad, omask = val.corrupt(model, sim.Y, dt=dt, fraction=0.05, noise=noise, swaps=2,
                               swap_duration=1.0, seed=20_000 + seed)
    row: dict = dict(problem=problem, seed=seed, frames=int(sim.Y.shape[0]),
                     corrupted_samples=int(omask.sum()), corrupted_fraction=float(omask.mean()))
    gauss = plain_gaussian_config()
    for label, Y in (("clean", sim.Y), ("corrupted", Y_bad)):
        for who, cfg in (("default", None), ("gaussian", gauss)):
            r = _smooth_safely(model, Y, priors, cfg)
            key = f"{who}_{label}"
            row[f"{key}_seconds"] = r["seconds"]
            if "error" in r:
                row[f"{key}_error"] = r["error"]
                row[f"{key}_rmse"] = float("nan")
            else:
                row[f"{key}_rmse"] = _rmse(r["result"], sim)
                row[f"{key}_converged"], row[f"{key}_iterations"] = r["converged"], r["iterations"]
    row["default_corrupted_over_clean"] = row["default_corrupted_rmse"] / row["default_clean_rmse"]
    row["gaussian_corrupted_over_clean"] = row["gaussian_corrupted_rmse"] / row["gaussian_clean_rmse"]
    # the glitch: the last marker (hand: little_tip; arm: hand_marker), mid-trial
    pos = [i for i, s in enumerate(model.sensor_segments) if model.sensor[s] == mg.SensorType.POSITION]
    marker = pos[-1]
    frame = int(sim.Y.shape[0] // 2)
    for size in GLITCH_SIZES:
        Yg = val.glitch(sim.Y, frame, marker, size, model=model)
        r = _smooth_safely(model, Yg, priors)
        key = f"glitch_{size:.0e}"
        if "error" in r:
            row[f"{key}_error"] = r["error"]
            row[f"{key}_change"] = float("nan")
        else:
            rm = _rmse(r["result"], sim)
            row[f"{key}_rmse"] = rm
            row[f"{key}_change"] = abs(rm - row["default_clean_rmse"]) / row["default_clean_rmse"]
        row[f"{key}_warnings"] = len(r["warnings"])
    return row


def run_outlier_study(n_trials: int = 3, hand_frames: int = 1000, arm_frames: int = 400,
                      problems: tuple[str, ...] = ("arm", "hand"), progress: bool = False) -> dict:
    """The outlier study over seeds ``range(n_trials)``; rows and acceptance lines."""
    t0 = time.perf_counter()
    rows = []
    for problem in problems:
        for seed in range(n_trials):
            try:
                row = outlier_trial(problem, seed, arm_frames if problem == "arm" else hand_frames)
            except Exception as exc:
                row = dict(problem=problem, seed=seed, error=f"{type(exc).__name__}: {exc}",
                           traceback=traceback.format_exc())
            rows.append(row)
            if progress:
                print(format_outlier_row(row), flush=True)
    checks = []
    for problem in problems:
        rs = [r for r in rows if r["problem"] == problem]
        ok = [r for r in rs if "error" not in r]
        q = [r["default_corrupted_over_clean"] for r in ok]
        g = [r["gaussian_corrupted_over_clean"] for r in ok]
        checks.append(dict(check=f"[{problem}] default smoother RMSE on corrupted data <= 1.5x clean, every trial",
                           holds=len(ok) == len(rs) and all(v <= 1.5 for v in q),
                           measured=f"ratios {', '.join(f'{v:.3g}' for v in q)}; plain Gaussian "
                                    f"{', '.join(f'{v:.3g}' for v in g)}"))
        for size in GLITCH_SIZES:
            key = f"glitch_{size:.0e}"
            ch = [r[f"{key}_change"] for r in ok]
            errs = [r[f"{key}_error"] for r in ok if f"{key}_error" in r]
            checks.append(dict(check=f"[{problem}] a single {size:.0e} glitch changes the RMSE by < 10% and raises nothing",
                               holds=len(ok) == len(rs) and not errs and all(v < 0.1 for v in ch),
                               measured=f"changes {', '.join(f'{100 * v:.3g}%' for v in ch)}"
                                        + (f"; raised: {errs[0]}" if errs else "")))
    return dict(rows=rows, acceptance=checks, seconds=time.perf_counter() - t0)


# ============================================================================ report
def format_row(r: dict) -> str:
    if "error" in r:
        return f"{r['seed']:>4} {r['setting']:<9} FAILED: {r['error'][:200]}"
    return (f"{r['seed']:>4} {r['setting']:<9} {'yes' if r['converged'] else 'NO':>4} {r['iterations']:>5} "
            f"{str(r['stop_reason'] or '-')[:12]:<12} {r['smoother_objective']:>11.5g} {r['filter_objective']:>11.5g} "
            f"{r['filter_rms']:>7.3g} {r['smoother_rms']:>7.3g} {r['rms_ratio']:>6.3f} "
            f"{r['filter_median']:>7.3g} {r['smoother_median']:>7.3g} {r['filter_p99']:>7.3g} {r['smoother_p99']:>7.3g} "
            f"{r['p99_ratio']:>6.3f} {r.get('oracle_rms_ratio', float('nan')):>6.3f} "
            f"{r['filter_seconds']:>6.2f} {r['smoother_seconds']:>7.2f}")


HEADER = (f"{'seed':>4} {'setting':<9} {'conv':>4} {'iters':>5} {'stop':<12} {'F smoother':>11} {'F filter':>11} "
          f"{'rms f':>7} {'rms s':>7} {'ratio':>6} {'med f':>7} {'med s':>7} {'p99 f':>7} {'p99 s':>7} "
          f"{'ratio':>6} {'floor':>6} {'t f s':>6} {'t sm s':>7}")

#: what the parts of one study must share (:func:`merge_studies`)
PART_SETTINGS = ("frames", "settings", "noise", "calibrated", "withheld_fraction")


def merge_studies(paths: list[str]) -> dict:
    """One trust-study report from parts run on separate cores (``--first-seed``): the parts'
    rows joined and the acceptance lines recomputed over them. The parts must agree on every
    one of :data:`PART_SETTINGS`, hold no outlier study, and no seed may repeat; otherwise
    ``ValueError`` names the part and the setting."""
    if len(paths) < 2:
        raise ValueError(f"--merge needs at least two parts, got {len(paths)}")
    parts = [(str(pth), json.loads(Path(pth).read_text(encoding="utf-8"))) for pth in paths]
    first_path, first = parts[0]
    rows: list[dict] = []
    seen: dict[int, str] = {}
    for pth, rep in parts:
        if "trust" not in rep:
            raise ValueError(f"{pth}: no cross-validation rows ('trust'): not a trust-study part")
        if "outliers" in rep:
            raise ValueError(f"{pth}: holds an outlier study; run the parts with --no-outliers")
        for key in PART_SETTINGS:
            a, b = first["settings"].get(key), rep["settings"].get(key)
            if a != b:
                raise ValueError(f"{pth}: settings.{key} = {b!r}, but {first_path} has {a!r}: "
                                 "not parts of one study")
        for seed in sorted({r["seed"] for r in rep["trust"]["rows"]}):
            if seed in seen:
                raise ValueError(f"{pth}: seed {seed} is also in {seen[seed]}")
            seen[seed] = pth
        rows += rep["trust"]["rows"]
    rows.sort(key=lambda r: (r["seed"], r["setting"]))
    settings = tuple(first["settings"]["settings"])
    seconds = sum(rep["trust"]["seconds"] for _, rep in parts)
    trust = dict(rows=rows, acceptance=acceptance(rows, settings), seconds=seconds)
    merged_settings = dict(first["settings"], trials=len(seen), seeds=sorted(seen),
                           parts=[pth for pth, _ in parts],
                           command="merge of " + ", ".join(pth for pth, _ in parts))
    return dict(settings=merged_settings, machine=first["machine"], trust=trust,
                acceptance=trust["acceptance"], total_seconds=seconds)


def format_outlier_row(r: dict) -> str:
    if "error" in r:
        return f"{r['problem']:<5} {r['seed']:>3} FAILED: {r['error'][:200]}"
    d = np.rad2deg
    gl = " ".join(f"{100 * r[f'glitch_{s:.0e}_change']:.3g}%" if f"glitch_{s:.0e}_error" not in r
                  else "RAISED" for s in GLITCH_SIZES)
    return (f"{r['problem']:<5} {r['seed']:>3} clean {d(r['default_clean_rmse']):.3g}° / {d(r['gaussian_clean_rmse']):.3g}°  "
            f"corrupted {d(r['default_corrupted_rmse']):.3g}° / {d(r['gaussian_corrupted_rmse']):.3g}°  "
            f"(x{r['default_corrupted_over_clean']:.3g} / x{r['gaussian_corrupted_over_clean']:.3g})  glitches {gl}")


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=30)
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--settings", default="ratio50,original")
    ap.add_argument("--outlier-trials", type=int, default=3)
    ap.add_argument("--no-outliers", action="store_true")
    ap.add_argument("--outlier-problems", default="arm,hand", help="comma-separated: arm, hand")
    ap.add_argument("--outlier-frames", type=int, default=None,
                    help="frames of the hand in the outlier study (default: --frames)")
    ap.add_argument("--no-trust", action="store_true", help="only the outlier study")
    ap.add_argument("--first-seed", type=int, default=0,
                    help="the first seed (a part of a study on another core; join with --merge)")
    ap.add_argument("--noise", type=float, default=None,
                    help="the markers' noise, mm (default: the family's, 1 mm)")
    ap.add_argument("--calibrated", action="store_true",
                    help="constants held at their true values (a calibrated model), not estimated")
    ap.add_argument("--merge", nargs="+", default=None, metavar="JSON",
                    help="join the reports of parts run with --first-seed into --out; runs nothing")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "trust_study.json"))
    args = ap.parse_args(argv)
    if args.merge:
        try:
            report = merge_studies(args.merge)
        except (OSError, ValueError, KeyError) as exc:
            ap.error(f"--merge: {exc}")
        for row in report["trust"]["rows"]:
            print(format_row(row))
        return finish_report(report, report["acceptance"], args.out)
    if args.noise is not None and not (np.isfinite(args.noise) and args.noise > 0):
        ap.error(f"--noise must be a positive number of mm, got {args.noise}")
    if args.trials < 1 or args.first_seed < 0:
        ap.error(f"--trials must be >= 1 and --first-seed >= 0, got {args.trials} and {args.first_seed}")
    from run import machine  # bench/run.py: the same machine record

    t_all = time.perf_counter()
    settings = tuple(s for s in args.settings.split(",") if s)
    seeds = list(range(args.first_seed, args.first_seed + args.trials))
    report: dict = dict(settings=dict(trials=args.trials, frames=args.frames, settings=settings,
                                      seeds=seeds, noise=float(FAMILY_NOISE if args.noise is None else args.noise),
                                      calibrated=args.calibrated,
                                      withheld_fraction=WITHHELD_FRACTION,
                                      outlier_trials=0 if args.no_outliers else args.outlier_trials,
                                      command=" ".join([Path(sys.argv[0]).name] + (argv if argv is not None else sys.argv[1:]))),
                        machine=machine())
    if not args.no_trust:
        print("cross-validation study: 10% of the marker samples withheld; f = Gauss-Newton filter, "
              "s = default smoother; errors in mm, times in s")
        print(HEADER, flush=True)
        trust = run_trust_study(args.trials, args.frames, settings, seeds=seeds, progress=True,
                                partial=str(Path(args.out).with_suffix(".partial.jsonl")),
                                noise=args.noise, calibrated=args.calibrated)
        report["trust"] = trust
        print(f"({trust['seconds']:.0f} s for {args.trials} trials x {len(settings)} settings)")
    if not args.no_outliers:
        print("\noutlier study: joint-angle RMSE default / plain Gaussian smoother; glitch = change "
              "of the default smoother's RMSE", flush=True)
        out = run_outlier_study(args.outlier_trials, hand_frames=args.outlier_frames or args.frames,
                                problems=tuple(p for p in args.outlier_problems.split(",") if p),
                                progress=True)
        report["outliers"] = out
        print(f"({out['seconds']:.0f} s)")
    checks = report.get("trust", {}).get("acceptance", []) + report.get("outliers", {}).get("acceptance", [])
    report["acceptance"] = checks
    report["total_seconds"] = time.perf_counter() - t_all
    print()
    return finish_report(report, checks, args.out)


def finish_report(report: dict, checks: list[dict], out: str) -> dict:
    """Print the acceptance lines, write the report as JSON to ``out`` and return it."""
    for c in checks:
        print(f"  {'HOLDS' if c['holds'] else 'FAILS'}  {c['check']}: {c['measured']}")
    path = Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(report, indent=2, default=float), encoding="utf-8")
    print(f"\nwrote {path} ({report['total_seconds']:.0f} s)")
    return report


if __name__ == "__main__":
    main()
