"""EM noise estimation (issue 14): wall time per EM iteration against one smoother solve, and
the withheld-marker error before and after, in one run.

    python bench/bench_noise.py [--hand-frames 1000] [--synthetic-frames 10000]
                                [--synthetic-model arm|hand] [--out bench/results/noise.json]

**Hand recording** (``seed/hand_data.mat``, 21 markers, 66 Hz as in the toolbox's example): 10%
of the marker samples withheld at random (:func:`mocap_graph.validation.withhold`, seed 0); on
the rest, the default smoother at the original's settings (dt 1/66, datS [10, 50], datR [0, 50],
datV 1, ratio 1) — timed: that is "one smoother solve" — and :func:`mocap_graph.estimate_noise`
from the same settings (timed, per EM iteration: ``info["seconds"]``, each a warm-started
smoother solve plus the E-step; the timed solve is EM's own first solve, passed as ``initial``
so it is not repeated: "EM s" excludes it). Reported: the estimated per-marker std and per-entry drift, the
withheld-marker RMS / median before (original settings), after (estimated noise) and at ratio 50
(the setting the issue found by hand).

**Synthetic trial** (``--synthetic-frames``, default 10 000): the 3-link arm (or the five-finger
hand) driven by the model's own random walk (:func:`mocap_graph.noise.simulate_noise_model`)
with known noise; same timings, and the estimated / true std ratios.

``--synthetic-max-iterations`` / ``--hand-max-iterations`` bound EM (column "cap" of the table;
a bounded run measures the time per iteration, not the converged estimate: "conv" says False).

**Recovery study** (``--study N``, with ``--study-model`` and ``--study-frames``): N seeds of the
synthetic family; per seed the estimated / true std of every marker and drift entry, the
95%-interval coverage of the time-varying entries, whether ``log p(Y)`` ever fell within an
outlier round; the medians over seeds against the acceptance (markers within 10%, drift within
25%, coverage 0.93-0.97). A long study runs in parts on separate cores (``--study 10
--study-first-seed 10 --out part2.json``, ...) joined by ``--study-merge part1.json part2.json
--out study.json`` (the parts must share every study setting; a seed may not repeat).

Prints a table and writes JSON (settings, machine, rows, total_seconds).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import mocap_graph as mg  # noqa: E402
from mocap_graph.errors import MocapGraphWarning  # noqa: E402
from mocap_graph.noise import estimate_noise, simulate_noise_model  # noqa: E402
from mocap_graph.validation import prediction_errors, withhold  # noqa: E402


def _timed(f):
    t = time.perf_counter()
    out = f()
    return out, time.perf_counter() - t


def _em_row(name: str, est, t_em: float, t_solve: float) -> dict:
    per_it = est.info["seconds"][1:]  # [0] is the first E-step at the starting noise
    return {"problem": name, "em_seconds": t_em, "em_iterations": est.iterations,
            "em_seconds_per_iteration": float(np.mean(per_it)) if per_it else float("nan"),
            "smoother_seconds": t_solve, "e_steps": est.info["e_steps"],
            "em_seconds_per_e_step": est.info["em_seconds"] / max(est.info["e_steps"], 1),
            "iteration_over_solve": (float(np.mean(per_it)) / t_solve) if per_it else float("nan"),
            "converged": bool(est.converged), "log_likelihood": est.log_likelihood,
            "halvings": est.info["halvings"], "steps": est.info["steps"]}


#: the hand-tuned grid of the withheld-marker comparison: ratio x datV (datS, datR the original's)
HAND_GRID = {"ratio": (1.0, 10.0, 50.0, 250.0), "datV": (0.25, 1.0, 4.0)}


def hand_grid(m, Y, Y_train, mask) -> list[dict]:
    """The default smoother's withheld-marker error over :data:`HAND_GRID` (one solve each)."""
    out = []
    for ratio in HAND_GRID["ratio"]:
        for datV in HAND_GRID["datV"]:
            r, t = _timed(lambda: mg.smooth(m, Y_train, mg.compressed_priors(m, 1 / 66, [10, 50], [0, 50], datV, ratio)))
            out.append({"ratio": ratio, "datV": datV, **prediction_errors(r.estimate, Y, mask).summary(),
                        "converged": bool(r.converged), "seconds": t})
            print(f"  grid ratio {ratio:g} datV {datV:g}: RMS {out[-1]['rms']:.3f}", flush=True)
    return out


def bench_hand_grid_only(frames: int, withhold_seed: int = 0) -> dict:
    from mocap_graph.data import load_mat

    m = mg.KinematicModel.from_segment_matrix(load_mat("reference/ref_hand.mat")["segment"])
    Y = load_mat("seed/hand_data.mat")["data"].T[:frames]
    Y_train, mask = withhold(m, Y, 0.10, seed=withhold_seed)
    grid = hand_grid(m, Y, Y_train, mask)
    return {"problem": f"hand_grid_{Y.shape[0]}", "withhold_seed": withhold_seed, "grid": grid,
            "grid_best_rms": min(g["rms"] for g in grid)}


def bench_hand(frames: int, uncertainty: str = "curvature", start: str = "original", grid: bool = False,
               max_iterations: int = 100, withhold_seed: int = 0) -> dict:
    """``start``: EM from the original's settings (datR [0, 50], datV 1, ratio 1) or from
    settings 10x too loose (datR [0, 500], datV 10, ratio 1); ``grid``: also the withheld-marker
    error of the default smoother over :data:`HAND_GRID`; ``max_iterations``: EM's cap (a
    bounded run measures the time per iteration, not the converged noise). From the original's
    settings the timed solve is EM's own first solve (``initial=``): EM's seconds exclude it.
    ``withhold_seed``: the seed of the 10% of marker samples withheld (the same mask for EM, the
    fixed settings and the grid)."""
    from mocap_graph.data import load_mat

    seg = load_mat("reference/ref_hand.mat")["segment"]
    m = mg.KinematicModel.from_segment_matrix(seg)
    Y = load_mat("seed/hand_data.mat")["data"].T[:frames]
    Y_train, mask = withhold(m, Y, 0.10, seed=withhold_seed)
    original = mg.compressed_priors(m, 1 / 66, [10, 50], [0, 50], 1.0, 1.0)
    ratio50 = mg.compressed_priors(m, 1 / 66, [10, 50], [0, 50], 1.0, 50.0)
    em_start = original if start == "original" else mg.compressed_priors(m, 1 / 66, [10, 50], [0, 500], 10.0, 1.0)
    mg.smooth(m, Y_train[:50], original)  # compile
    before, t_solve = _timed(lambda: mg.smooth(m, Y_train, original))
    at50 = mg.smooth(m, Y_train, ratio50)
    first = before if start == "original" else None
    est, t_em = _timed(lambda: estimate_noise(m, Y_train, em_start, uncertainty=uncertainty,
                                              max_iterations=max_iterations, initial=first))
    row = _em_row(f"hand_recording_{Y.shape[0]}_from_{start}", est, t_em, t_solve)
    row["max_iterations"] = max_iterations
    row["withhold_seed"] = withhold_seed
    row["first_solve_reused"] = first is not None
    errs = {k: prediction_errors(r.estimate, Y, mask).summary()
            for k, r in (("original", before), ("ratio50", at50), ("estimated", est.result))}
    pe = prediction_errors(est.result.estimate, Y, mask)
    row["estimated_rms_per_marker"] = {n: float(np.sqrt(np.mean(pe.errors[pe.sensor == s] ** 2)))
                                       for s, n in enumerate(m.sensor_names())}
    pb = prediction_errors(before.estimate, Y, mask)
    row["original_rms_per_marker"] = {n: float(np.sqrt(np.mean(pb.errors[pb.sensor == s] ** 2)))
                                      for s, n in enumerate(m.sensor_names())}
    row["n_outliers"] = {"original": before.info.get("n_outliers"), "estimated": est.result.info.get("n_outliers")}
    if grid:
        row["grid"] = hand_grid(m, Y, Y_train, mask)
        best = min(g["rms"] for g in row["grid"])
        row["grid_best_rms"] = best
        row["estimated_over_best"] = errs["estimated"]["rms"] / best
    row.update({"withheld": errs, "sensor_std": est.sensor_std, "sensor_std_se": est.sensor_std_se,
                "drift_std": est.drift_std, "drift_std_se": est.drift_std_se,
                "standardized": est.standardized, "warnings": est.warnings})
    return row


#: gait2354 family: per-frame drift std (dt 0.01 s) by coordinate, the joints 10x apart
#: (hips and knees 0.02 rad against lumbar and subtalar 0.002 rad).
GAIT_DRIFT = {"pelvis.ground_pelvis": 2e-3, "pelvis.pelvis": 5e-3, "femur": 0.02, "torso.lumbar": 2e-3,
              "tibia": 0.02, "talus": 0.01, "calcn": 2e-3, "toes": 5e-3}
GAIT_FOLDER = "opensim_gait2354"


def gait_model():
    """gait2354 imported with its scale marker set (39 markers, 23 estimated coordinates)."""
    from mocap_graph.data import data_path
    from mocap_graph.io import import_osim

    f = data_path(GAIT_FOLDER)
    return import_osim(f / "gait2354_simbody.osim", marker_set=f / "gait2354_Scale_MarkerSet.xml")


def _gait_family(rng: np.random.Generator, imp=None, known_constants: bool = False):
    """(model, per-frame drift std (nX,), first frame, starting priors): Brownian motion from the
    model's default pose; the priors are physical_priors at 100 Hz (markers 10 mm: loose) with
    the constants' mean off by 0.3 of their prior std. The toes carry no marker of the set, so
    the mtp angles are made known (their drift is not in the data). ``known_constants``: every
    constant known at its true value too (a calibrated model; a smaller problem)."""
    from mocap_graph.priors import physical_priors

    imp = gait_model() if imp is None else imp
    m = imp.model
    known = [int(i) for i in np.flatnonzero(m.known)] + [m.state_index(f"toes_{s}.mtp_angle_{s}.angle") for s in "rl"]
    if known_constants:
        known += [int(i) for i in m.constant_indices]
    m = m.with_known(known)
    drift = np.zeros(m.nX)
    for i, n in enumerate(m.state_names):
        if m.state_type[i] == 1 and not m.known[i]:  # coupled knee translations follow the angle
            drift[i] = next(v for k, v in GAIT_DRIFT.items() if n.startswith(k))
    x_first = imp.x0.copy()
    base = physical_priors(m, 0.01, x0=x_first)
    c = m.constant_indices
    x0 = x_first.copy()
    if not known_constants:
        x0[c] += 0.3 * np.sqrt(np.diag(base.S0))[c] * rng.standard_normal(c.size)
    return m, drift, x_first, physical_priors(m, 0.01, x0=x0)


FAMILIES = ("arm", "hand", "hand_calibrated", "gait", "gait_calibrated")

#: five-finger family: per-frame drift std (dt 0.01 s), the hand base 0.5 mm and 0.005 rad; the
#: joints 10x apart: 0.002 rad on each finger's abduction and first flexion hinge (they move all
#: three of its markers), 0.02 rad on the others. (The first design put the slow drift on the
#: distal hinges: 0.026 mm per frame at a tip marker against 0.5-5 mm noise, not identified by
#: the data — docs/noise.md, 'Five-finger hand'.)
HAND_SLOW, HAND_FAST = 0.002, 0.02


def hand_drift(m) -> np.ndarray:
    """(nX,) per-frame drift std of the five-finger family (:data:`HAND_SLOW`, :data:`HAND_FAST`)."""
    drift = np.zeros(m.nX)
    for i, n in enumerate(m.state_names):
        if m.state_type[i] != 1:
            continue
        first_flexion = n.startswith("thumb_cmc.flexion") or (n.endswith("_mcp.flexion.angle")
                                                              and not n.startswith("thumb"))
        drift[i] = (0.5 if n.startswith("hand_position") else 0.005 if n.startswith("hand.")
                    else HAND_SLOW if (".abduction" in n or first_flexion) else HAND_FAST)
    return drift


def synthetic(model_name: str, frames: int, seed: int = 0, imp=None, noise_scale: float = 1.0):
    """(model, simulation, drift std (nX,), sensor std (n_sensors,), starting priors) of a
    family: "arm", "hand" (five-finger, constants estimated), "hand_calibrated" (constants known),
    "gait" (gait2354, constants estimated) or "gait_calibrated" (constants known); ``imp``: the
    imported gait model, to reuse;
    ``noise_scale``: every sensor's noise std times this (the same draws otherwise)."""
    rng = np.random.default_rng(seed)
    if model_name == "arm":
        arm = mg.three_link_arm()
        m = arm.model
        rates = {"base": 0.3, "shoulder": 0.02, "upper_arm": 0.1, "forearm": 0.01}
        drift = np.array([rates[n.split(".")[0]] if m.state_type[i] == 1 else 0.0 for i, n in enumerate(m.state_names)])
        std = {"upper_marker": 2.0, "hand_marker": 0.5, "upper_imu": 0.01, "hand_imu": 0.02}
        ss = np.array([std[n] for n in m.sensor_names()])
        x_first = arm.x_true_base
        x0 = x_first.copy()
        c = m.constant_indices
        x0[c] += 0.3 * np.sqrt(np.diag(arm.priors().S0))[c] * rng.standard_normal(c.size)
        pr = arm.priors(x0=x0)
    elif model_name in ("gait", "gait_calibrated"):
        m, drift, x_first, pr = _gait_family(rng, imp, known_constants=model_name == "gait_calibrated")
        ss = np.exp(rng.uniform(np.log(0.5e-3), np.log(5e-3), m.n_sensors))  # 0.5-5 mm, in m
    else:  # "hand" or "hand_calibrated"
        hand = mg.five_finger_hand()
        m = hand.model
        drift = hand_drift(m)
        ss = np.exp(rng.uniform(np.log(0.5), np.log(5.0), m.n_sensors))
        x_first = hand.x_base
        c = m.constant_indices
        x0 = np.zeros(m.nX)
        x0[c] = hand.x_base[c]
        if model_name == "hand_calibrated":
            m = m.with_known([int(i) for i in np.flatnonzero(m.known)] + [int(i) for i in c])
        else:
            x0[c] += np.where(m.state_spatial[c] == 2, np.deg2rad(3.0), 3.0) * rng.standard_normal(c.size)
        pr = hand.priors(1.0, x0=x0)
    ss = ss * noise_scale
    sim = simulate_noise_model(m, frames, x_first=x_first, drift_std=drift, sensor_std=ss, seed=rng)
    return m, sim, drift, ss, pr


def coverage_z(result, X_true) -> np.ndarray:
    """(T, nPa) standardised errors of the time-varying entries (``validation.state_errors``:
    rotation joints by the rotation between estimate and truth, in the axes their standard
    errors are in; hinge angles, whose measurements repeat every 2π, wrapped to (-π, π])."""
    from mocap_graph.validation import state_errors

    e = result.estimate
    p = result.problem.p_idx
    return state_errors(e, X_true)[:, p] / e.Err[:, p]


def bench_synthetic(model_name: str, frames: int, max_iterations: int = 100) -> dict:
    m, sim, drift, ss, pr = synthetic(model_name, frames)
    mg.smooth(m, sim.Y[:50], pr)  # compile
    before, t_solve = _timed(lambda: mg.smooth(m, sim.Y, pr))
    # the timed solve is EM's first solve (same data, priors, options): reused, not repeated
    est, t_em = _timed(lambda: estimate_noise(m, sim.Y, pr, uncertainty="none", max_iterations=max_iterations,
                                              initial=before))
    row = _em_row(f"{model_name}_synthetic_{frames}", est, t_em, t_solve)
    row["max_iterations"] = max_iterations
    row["first_solve_reused"] = True
    row["smoother_iterations"] = before.iterations
    row["smoother_converged"] = bool(before.converged)
    row["n_outliers_start"] = int(before.info.get("n_outliers", 0))
    p = est.result.problem.p_idx
    row["sensor_ratio"] = {n: est.sensor_std[n] / s for n, s in zip(m.sensor_names(), ss)}
    row["drift_ratio"] = {m.state_names[i]: est.drift_std[m.state_names[i]] / drift[i] for i in p}
    z = coverage_z(est.result, sim.X_true)
    row["coverage95"] = float(np.mean(np.abs(z) < 1.959964))
    return row


def study(model_name: str, frames: int, n_seeds: int, noise_scale: float = 1.0, constants: str = "map",
          starts: int | None = None, uncertainty: str = "none", on_seed=None, first_seed: int = 0) -> dict:
    """The recovery study over seeds ``first_seed .. first_seed + n_seeds - 1`` of a family;
    ``on_seed(row)`` is called with each seed's row as soon as it is measured (a long study keeps
    what it has measured). Parts of one study run on separate cores (``first_seed``) are joined
    by :func:`merge_studies`."""
    from mocap_graph.graph.smoother import SmootherConfig

    per_seed = []
    for seed in range(first_seed, first_seed + n_seeds):
        m, sim, drift, ss, pr = synthetic(model_name, frames, seed, noise_scale=noise_scale)
        t = time.perf_counter()
        kw = {} if starts is None else {"starts": starts}
        est = estimate_noise(m, sim.Y, pr, uncertainty=uncertainty, config=SmootherConfig(constants=constants), **kw)
        kept = next(r["start"] for r in est.info["starts"] if r["kept"]) if est.info["starts"] else 0
        p = est.result.problem.p_idx
        z = coverage_z(est.result, sim.X_true)
        plugin = est.result.info.get("plugin_stderr")  # with uncertainty="curvature": before the noise term
        z_plugin = z if plugin is None else z * est.result.estimate.Err[:, p] / plugin[0][:, p]
        L, rnd = np.array(est.log_likelihood), np.array(est.info["round"])
        falls = any(np.any(np.diff(L[rnd == r]) < 0) for r in np.unique(rnd))
        per_seed.append({"seed": seed, "seconds": time.perf_counter() - t, "iterations": est.iterations,
                         "sensor_ratio": [est.sensor_std[n] / s for n, s in zip(m.sensor_names(), ss)],
                         "drift_ratio": [est.drift_std[m.state_names[i]] / drift[i] for i in p],
                         "coverage95": float(np.mean(np.abs(z) < 1.959964)),
                         "coverage95_plugin": float(np.mean(np.abs(z_plugin) < 1.959964)), "likelihood_fell": bool(falls),
                         "start_kept": int(kept), "start_log_likelihoods": [r["log_likelihood"] for r in est.info["starts"]]})
        if on_seed is not None:
            on_seed(per_seed[-1])
        print(f"  seed {seed}: {per_seed[-1]['seconds']:.1f} s, {est.iterations} iterations, coverage "
              f"{per_seed[-1]['coverage95']:.3f} (plug-in {per_seed[-1]['coverage95_plugin']:.3f}), start {kept + 1} kept",
              flush=True)
    return summarize_study(study_name(model_name, frames, noise_scale, constants, starts, uncertainty), per_seed)


#: the settings (``--study-*`` options) that define a study; its parts must share them
STUDY_SETTINGS = ("study_model", "study_frames", "study_noise_scale", "study_constants", "study_starts",
                  "study_uncertainty")


def study_name(model_name: str, frames: int, noise_scale: float = 1.0, constants: str = "map",
               starts: int | None = None, uncertainty: str = "none") -> str:
    """The study's row name, ``{n}`` standing for its number of seeds (the arguments of
    :data:`STUDY_SETTINGS`, in order)."""
    scale = (("" if noise_scale == 1.0 else f"_noise{noise_scale:g}") + ("" if constants == "map" else f"_{constants}")
             + ("" if starts is None else f"_starts{starts}") + ("" if uncertainty == "none" else f"_{uncertainty}"))
    return f"study_{model_name}_{frames}x{{n}}{scale}"


def summarize_study(problem: str, per_seed: list[dict]) -> dict:
    """The study's row from its seeds' rows: medians over seeds of the estimated / true std of
    every marker and drift entry, the mean 95% coverage, and the acceptance (markers within 10%,
    drift within 25%, coverage 0.93-0.97, ``log p(Y)`` never fell). ``{n}`` in ``problem``
    becomes the number of seeds."""
    v = np.median([r["sensor_ratio"] for r in per_seed], axis=0)
    d = np.median([r["drift_ratio"] for r in per_seed], axis=0)
    cov = float(np.mean([r["coverage95"] for r in per_seed]))
    cov_plugin = float(np.mean([r["coverage95_plugin"] for r in per_seed]))
    return {"problem": problem.replace("{n}", str(len(per_seed))), "per_seed": per_seed,
            "median_sensor_ratio": v.tolist(), "median_drift_ratio": d.tolist(), "coverage95": cov,
            "coverage95_plugin": cov_plugin,
            "acceptance": {"markers_within_10pct": bool(np.all(np.abs(v - 1) < 0.10)),
                           "drift_within_25pct": bool(np.all(np.abs(d - 1) < 0.25)),
                           "coverage_in_0.93_0.97": bool(0.93 <= cov <= 0.97),
                           "likelihood_never_fell": not any(r["likelihood_fell"] for r in per_seed)}}


def merge_studies(paths: list[str]) -> tuple[dict, dict]:
    """(the study's row, its settings) from the JSON reports of its parts
    (``--study-first-seed``): the parts must share every one of :data:`STUDY_SETTINGS` and no
    seed may repeat."""
    reports = [json.loads(Path(f).read_text()) for f in paths]
    first = {k: reports[0]["settings"][k] for k in STUDY_SETTINGS}
    for f, r in zip(paths, reports):
        got = {k: r["settings"][k] for k in STUDY_SETTINGS}
        if got != first:
            raise ValueError(f"{f}: study settings {got} differ from {paths[0]}'s {first}")
    rows = [r for rep in reports for r in rep["rows"] if r["problem"].startswith("study_")]
    if len(rows) != len(paths):
        raise ValueError(f"expected one study row per file ({len(paths)}), found {len(rows)}")
    per_seed = sorted((s for r in rows for s in r["per_seed"]), key=lambda s: s["seed"])
    seeds = [s["seed"] for s in per_seed]
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"a seed appears in more than one part: seeds {seeds}")
    return summarize_study(study_name(*first.values()), per_seed), first


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hand-frames", type=int, default=1000)
    ap.add_argument("--synthetic-frames", type=int, default=10000)
    ap.add_argument("--synthetic-model", choices=FAMILIES, default="arm")
    ap.add_argument("--synthetic-max-iterations", type=int, default=100,
                    help="EM iterations at most on the synthetic trial (a few suffice for the time per iteration)")
    ap.add_argument("--skip-hand", action="store_true")
    ap.add_argument("--hand-uncertainty", choices=("curvature", "none"), default="curvature",
                    help="standard errors of the hand's estimated noise (curvature: one E-step per parameter)")
    ap.add_argument("--hand-start", choices=("original", "loose"), default="original",
                    help="EM from the original's settings or from settings 10x too loose")
    ap.add_argument("--hand-max-iterations", type=int, default=100,
                    help="EM iterations at most on the hand (bounded: the time per iteration only)")
    ap.add_argument("--hand-grid", action="store_true", help="also the hand-tuned grid of ratio x datV")
    ap.add_argument("--hand-grid-only", action="store_true", help="only the hand-tuned grid (no EM)")
    ap.add_argument("--hand-withhold-seed", type=int, default=0,
                    help="seed of the hand's 10%% withheld marker samples (one mask for EM, the fixed settings and the grid)")
    ap.add_argument("--study", type=int, default=0, help="seeds of the recovery study (0: none)")
    ap.add_argument("--study-first-seed", type=int, default=0,
                    help="the study's first seed (parts of one study on separate cores; join with --study-merge)")
    ap.add_argument("--study-merge", nargs="+", default=None, metavar="JSON",
                    help="only join the study rows of these reports (parts with the same settings) into --out")
    ap.add_argument("--study-model", choices=FAMILIES, default="arm")
    ap.add_argument("--study-frames", type=int, default=1000)
    ap.add_argument("--study-noise-scale", type=float, default=1.0,
                    help="every sensor's noise std times this (the rest of the family unchanged)")
    ap.add_argument("--study-constants", choices=("map", "marginal"), default="map",
                    help="SmootherConfig.constants of the study's final smoother result")
    ap.add_argument("--study-starts", type=int, default=None,
                    help="estimate_noise's starts (default: its own default)")
    ap.add_argument("--study-uncertainty", choices=("none", "curvature"), default="none",
                    help="estimate_noise's uncertainty (curvature: the states' standard errors include the "
                         "noise estimate's own; coverage95_plugin is without that term)")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" / "noise.json"))
    args = ap.parse_args(argv)
    from run import machine

    warnings.simplefilter("ignore", MocapGraphWarning)
    t0 = time.perf_counter()
    rows = []
    partial = Path(args.out).with_suffix(".partial.jsonl")
    partial.parent.mkdir(parents=True, exist_ok=True)

    def keep(row: dict) -> None:  # each row as soon as it is measured
        with partial.open("a") as fh:
            fh.write(json.dumps(row, default=float) + "\n")
        print(f"measured {row['problem']}", flush=True)

    studies = []
    if args.study_merge:  # only the join: the report's settings are the parts'
        merged, settings = merge_studies(args.study_merge)
        studies.append(merged)
        args.skip_hand, args.synthetic_frames, args.study = True, 0, 0
        vars(args).update(settings)
    if args.hand_grid_only:
        rows.append(bench_hand_grid_only(args.hand_frames, args.hand_withhold_seed))
        keep(rows[-1])
    elif not args.skip_hand:
        rows.append(bench_hand(args.hand_frames, args.hand_uncertainty, args.hand_start, args.hand_grid,
                               args.hand_max_iterations, args.hand_withhold_seed))
        keep(rows[-1])
    if args.synthetic_frames:
        rows.append(bench_synthetic(args.synthetic_model, args.synthetic_frames, args.synthetic_max_iterations))
        keep(rows[-1])
    if args.study:
        studies.append(study(args.study_model, args.study_frames, args.study, args.study_noise_scale,
                             args.study_constants, args.study_starts, args.study_uncertainty,
                             on_seed=lambda r: keep({"problem": f"study seed {r['seed']}", **r}),
                             first_seed=args.study_first_seed))
    print(f"{'problem':<26} {'solve s':>8} {'EM s':>8} {'iters':>6} {'E-steps':>7} {'s/iter':>7} {'s/E-step':>8} "
          f"{'iter/solve':>10} {'cap':>4} conv")
    for r in [r for r in rows if "em_seconds" in r]:
        print(f"{r['problem']:<26} {r['smoother_seconds']:>8.2f} {r['em_seconds']:>8.1f} {r['em_iterations']:>6d} "
              f"{r['e_steps']:>7d} {r['em_seconds_per_iteration']:>7.2f} {r['em_seconds_per_e_step']:>8.2f} "
              f"{r['iteration_over_solve']:>10.2f} {r.get('max_iterations', 100):>4d} {r['converged']}")
        if "withheld" in r:
            for k, s in r["withheld"].items():
                print(f"  withheld markers, {k:<10}: RMS {s['rms']:.3f} mm, median {s['median']:.3f} mm (n={int(s['n'])})")
            print("  estimated marker std (mm): " + ", ".join(f"{n} {v:.2f}±{r['sensor_std_se'][n]:.2f}"
                                                           for n, v in r["sensor_std"].items()))
        if "sensor_ratio" in r:
            print("  estimated / true std: markers " + ", ".join(f"{v:.3f}" for v in r["sensor_ratio"].values())
                  + "; drift " + ", ".join(f"{v:.2f}" for v in r["drift_ratio"].values())
                  + f"; 95% coverage {r['coverage95']:.3f}")
    for r in studies:
        print(f"{r['problem']}: median estimated / true std, markers "
              + ", ".join(f"{v:.3f}" for v in r["median_sensor_ratio"]) + "; drift "
              + ", ".join(f"{v:.2f}" for v in r["median_drift_ratio"]) + f"; coverage {r['coverage95']:.3f}")
        print("  acceptance: " + ", ".join(f"{k} {'yes' if v else 'NO'}" for k, v in r["acceptance"].items()))
    report = {"settings": vars(args), "machine": machine(), "rows": rows + studies,
              "total_seconds": time.perf_counter() - t0}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(report, indent=1, default=float))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
