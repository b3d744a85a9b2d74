"""Command line: ``python -m mocap_graph <command>`` (or the ``mocap-graph`` console script).

Commands:

- ``demo``: simulate the paper's 3-link arm (Fig. 5 setup, constants initialised with error),
  run the EKF, the Gauss-Newton filter, the incremental solver and the batch smoother, print
  their errors against the truth and the smoother's calibration, write a PNG.
- ``hand``: the same estimators on the toolbox's hand recording (needs the data folder, see
  :mod:`mocap_graph.data`), with the calibration and which constants the recording determines.
- ``check MODEL``: the original's observability test on a model: a segment matrix in a text file
  (N rows of 5 integers ``parent joint sensor axis category``), an ``.osim`` or a ``.toml``
  model file, with the unobservable directions named.
- ``fit MODEL DATA [DATA ...]``: one subject from a lab's files (:func:`mocap_graph.fit.fit`):
  marker names, units and up axis reconciled, initial pose from the markers, the batch smoother
  (or the filter) on every trial with one calibration, outputs written to ``--out``.
- ``compare MODEL DATA``: the Gauss-Newton filter and the smoother on one trial, side by side.
- ``compile-kernels``: compile the numba kernels into the user's cache now
  (:func:`mocap_graph._jit.compile_kernels`; ``pip install`` does it, an editable install does not).

Tables go to stdout, progress to stderr (a bar when stderr is a terminal and ``tqdm`` is
installed, plain lines otherwise). Exit codes: 0 success, 2 bad input or missing data (one
``error:`` line naming the file and the problem, checked before long work), 1 an internal error
(one line; the traceback only with ``MOCAP_GRAPH_DEBUG=1``).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["EstimatorRun", "error_metrics", "main"]

EXIT_OK = 0
EXIT_INTERNAL = 1
EXIT_INPUT = 2


def _progress(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


class EstimatorRun:
    """One estimator's result on a trial: ``label``, ``estimate`` (an Estimate) and ``seconds``."""

    def __init__(self, label: str, estimate: Any, seconds: float) -> None:
        self.label = label
        self.estimate = estimate
        self.seconds = seconds


def _timed(label: str, fn: Callable[[], Any]) -> tuple[Any, float]:
    _progress(f"  {label} ...")
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def error_metrics(est, X_true: np.ndarray) -> dict[str, float]:
    """Errors of an Estimate against the true states ``X_true`` (T, nX).

    ``angle_rmse_deg`` / ``position_rmse``: RMSE over all frames of the time-varying rotational
    (hinge angles, rotation-vector components; degrees) and translational entries;
    ``const_length_rmse`` / ``const_angle_rmse_deg``: RMSE of the constants at the last frame
    (where a filter has seen all the data); ``coverage``: fraction of time-varying entries x
    frames whose error is within ±1.96 standard errors (0.95 if the standard errors are right).
    NaN where the model has no such entries.
    """
    m = est.model
    E = est.X - X_true
    tv = m.state_type == 1
    rot = m.state_spatial == 2

    def rmse(a: np.ndarray) -> float:
        return float(np.sqrt(np.mean(a ** 2))) if a.size else float("nan")

    deg = 180.0 / np.pi
    with np.errstate(invalid="ignore"):
        cov = np.abs(E[:, tv]) <= 1.96 * est.Err[:, tv]
    return {
        "angle_rmse_deg": rmse(E[:, tv & rot]) * deg,
        "position_rmse": rmse(E[:, tv & ~rot]),
        "const_length_rmse": rmse(E[-1, ~tv & ~rot]),
        "const_angle_rmse_deg": rmse(E[-1, ~tv & rot]) * deg,
        "coverage": float(np.mean(cov)) if cov.size else float("nan"),
    }


def _metrics_table(runs: Sequence[EstimatorRun], X_true: np.ndarray) -> str:
    hdr = (f"{'estimator':<26} {'angles':>8} {'positions':>9} {'const len':>9} {'const ang':>9} "
           f"{'in ±1.96SE':>10} {'time':>7}")
    units = (f"{'':<26} {'RMSE deg':>8} {'RMSE':>9} {'RMSE':>9} {'RMSE deg':>9} "
             f"{'(tv)':>10} {'s':>7}")
    lines = [hdr, units, "-" * len(hdr)]
    for r in runs:
        e = error_metrics(r.estimate, X_true)
        lines.append(f"{r.label:<26} {e['angle_rmse_deg']:>8.3f} {e['position_rmse']:>9.3f} "
                     f"{e['const_length_rmse']:>9.3f} {e['const_angle_rmse_deg']:>9.3f} "
                     f"{e['coverage']:>10.3f} {r.seconds:>7.2f}")
    return "\n".join(lines)


def _calibration_table(smoothed, truth: np.ndarray | None) -> str:
    """The smoother's constants with standard errors (and the truth, the error in SE units)."""
    m = smoothed.model
    names = smoothed.constant_names
    ci = m.constant_indices
    w = max(12, max((len(n) for n in names), default=12))
    hdr = f"{'constant':<{w}} {'estimate':>10} {'stderr':>9}"
    if truth is not None:
        hdr += f" {'truth':>10} {'error/SE':>9}"
    lines = [hdr]
    for k, (n, v, s) in enumerate(zip(names, smoothed.W, smoothed.W_stderr)):
        row = f"{n:<{w}} {v:>10.4f} {s:>9.4f}"
        if truth is not None:
            tv = float(truth[ci[k]])
            row += f" {tv:>10.4f} {(v - tv) / s if s > 0 else float('nan'):>9.2f}"
        lines.append(row)
    if np.any(m.state_spatial[ci] == 2):
        lines.append("(lengths in the model's unit, angles and rotation-vector components in rad)")
    return "\n".join(lines)


def _warm_up(model, Y, priors) -> None:
    """Compile the numba kernels on a few frames so the timings below are the solvers' own
    (the compiled code is cached on disk: only the first run after installing pays)."""
    import mocap_graph as mg

    import warnings

    from ._jit import kernels_cached

    if not kernels_cached():
        _progress("first run: compiling the numba kernels (about 1.5 minutes on 2 cores, once; pip install "
                  "does it ahead, an editable install does not: mocap-graph compile-kernels) ...")
    Yw = Y[:3]
    with warnings.catch_warnings():  # three frames fit nothing well: the real runs warn
        warnings.simplefilter("ignore", mg.MocapGraphWarning)
        mg.extended_kalman_filter(model, Yw, priors)
        mg.gauss_newton_filter(model, Yw, priors)
        mg.smooth(model, Yw, priors)
        mg.estimate_incremental(model, Yw, priors)


def _run_all(model, Y, priors) -> tuple[list[EstimatorRun], Any]:
    """EKF, Gauss-Newton filter, incremental solver (online and final), batch smoother."""
    import mocap_graph as mg

    _warm_up(model, Y, priors)
    _progress(f"estimating {Y.shape[0]} frames:")
    runs = []
    ekf, t = _timed("extended Kalman filter", lambda: mg.extended_kalman_filter(model, Y, priors))
    runs.append(EstimatorRun("EKF", ekf, t))
    gn, t = _timed("Gauss-Newton filter", lambda: mg.gauss_newton_filter(model, Y, priors))
    runs.append(EstimatorRun("Gauss-Newton filter", gn, t))
    inc, t = _timed("incremental solver", lambda: mg.estimate_incremental(model, Y, priors))
    runs.append(EstimatorRun("incremental (online)", inc.filtered, t))
    runs.append(EstimatorRun("incremental (final)", inc.smoothed, t))
    sm, t = _timed("batch smoother", lambda: mg.smooth(model, Y, priors))
    runs.append(EstimatorRun("batch smoother", sm.estimate, t))
    return runs, sm


def _plot(out: str, make: Callable[[], Any]) -> bool:
    """Write a figure; on a missing matplotlib say which extra to install and carry on."""
    from .errors import MissingExtraError

    try:
        fig = make()
    except MissingExtraError as exc:
        _progress(f"plot skipped: {exc}")
        print("(no plot written: matplotlib is missing; pip install 'mocap_graph[plot]')")
        return False
    from .plotting import pyplot

    pyplot().close(fig)
    _progress(f"wrote {out}")
    print(f"plot: {Path(out).resolve()}")
    return True


# ----------------------------------------------------------------------------- commands
def _check_out(out: str) -> str:
    """Before any long work: the plot's folder must exist (OptionError naming it). Returns the
    path really written: ``.png`` is appended when ``out`` has no extension (as matplotlib
    does), so the path printed is the file's."""
    from pathlib import Path

    from .errors import OptionError

    p = Path(out).expanduser()
    if p.is_dir():
        raise OptionError(f"--out {out}: is a folder; give a file name such as {p / 'plot.png'}")
    folder = p.resolve().parent
    if not folder.is_dir():
        raise OptionError(f"--out {out}: the folder {folder} does not exist")
    return out if p.suffix else out + ".png"


def cmd_compile_kernels(args: argparse.Namespace) -> int:
    from ._jit import compile_kernels

    folder = compile_kernels(force=args.force, verbose=True)
    print(f"kernels cached in {folder}")
    return EXIT_OK


def cmd_demo(args: argparse.Namespace) -> int:
    import mocap_graph as mg

    args.out = _check_out(args.out)
    if args.frames < 10:
        _progress(f"error: --frames must be at least 10, got {args.frames}")
        return EXIT_INPUT
    _progress(f"simulating the 3-link arm: {args.frames} frames, seed {args.seed}, "
              "constants initialised with error")
    arm, sim, priors = mg.simulate_three_link(args.frames, args.seed)
    model = arm.model
    runs, sm = _run_all(model, sim.Y, priors)
    print(f"3-link arm (Todorov 2007, Fig. 5 setup): {args.frames} frames at {1 / arm.dt:g} Hz, "
          f"noise {arm.datV:g} (positions) / {arm.datV / arm.ratio:g} (quaternions), seed {args.seed}")
    print(f"{model.nP} time-varying entries, {model.nW} constants; errors against the simulated truth:")
    print()
    print(_metrics_table(runs, sim.X_true))
    print()
    print("filters: each frame given the data up to it (constants at the last frame);")
    print("smoother and incremental (final): each frame given all the data.")
    if error_metrics(runs[0].estimate, sim.X_true)["coverage"] < 0.5:
        print("The EKF diverged: one linearisation per frame, from constants initialised with "
              "error;\nthe original toolbox's EKF does the same on 2 of the 3 reference runs of "
              "its example 2.")
    print()
    print(f"calibration from the batch smoother ({len(sm.history)} Gauss-Newton iterations, "
          f"{'converged' if sm.converged else 'NOT converged'}):")
    print(_calibration_table(sm, arm.x_true_base))
    print()
    from .plotting import plot_filter_vs_smoother

    gn = runs[1].estimate
    _plot(args.out, lambda: plot_filter_vs_smoother(
        gn, sm.estimate, sim, dt=arm.dt, names=["base.offset.x", "upper_arm.angle", "forearm.angle"],
        labels=("Gauss-Newton filter", "batch smoother"),
        title=f"3-link arm, {args.frames} frames: filter vs smoother (bands: ±1.96 SE)",
        path=args.out))
    return EXIT_OK


def _load_hand(file: str | None):
    """(model, Y (T, 42)) of the hand recording; DataNotFoundError when a file is absent."""
    import scipy.io

    import mocap_graph as mg

    from .data import data_path, load_mat
    from .errors import DataNotFoundError

    seg = load_mat("reference/ref_hand.mat")["segment"]
    model = mg.KinematicModel.from_segment_matrix(seg)
    if file is None:
        path = data_path("seed/hand_data.mat")
    else:
        path = Path(file)
        if not path.exists():
            raise DataNotFoundError(f"hand recording {str(path)!r} does not exist")
    d = scipy.io.loadmat(str(path))
    if "data" not in d:
        raise DataNotFoundError(f"{path} has no variable 'data' (expected 42 x T)")
    return model, np.asarray(d["data"], float).T


def cmd_hand(args: argparse.Namespace) -> int:
    import mocap_graph as mg

    from .errors import DataNotFoundError

    args.out = _check_out(args.out)
    if args.frames < 0:
        _progress(f"error: --frames must be a positive number of frames (or 0 for all), got {args.frames}")
        return EXIT_INPUT

    try:
        model, Y = _load_hand(args.file)
    except DataNotFoundError as exc:
        _progress(f"error: the hand recording is not available: {exc}")
        _progress("  (it is not shipped with the package; set MOCAP_GRAPH_DATA to the folder "
                  "holding seed/hand_data.mat and reference/ref_hand.mat)")
        return EXIT_INPUT
    if args.frames:
        Y = Y[:args.frames]
    # the toolbox's hand example: dt=1/66, datS=[10,50], datR=[0,50], datV=1, ratio=1, x0=0
    priors = mg.compressed_priors(model, 1 / 66, [10, 50], [0, 50], 1.0, 1.0)
    _progress(f"hand recording: {Y.shape[0]} frames, {model.n_sensors} markers, "
              f"{np.mean(np.isnan(Y)):.1%} missing")
    _warm_up(model, Y, priors)
    runs = []
    gn, t = _timed("Gauss-Newton filter", lambda: mg.gauss_newton_filter(model, Y, priors))
    runs.append(EstimatorRun("Gauss-Newton filter", gn, t))
    sm, t = _timed("batch smoother", lambda: mg.smooth(model, Y, priors))
    runs.append(EstimatorRun("batch smoother", sm.estimate, t))
    print(f"hand (Todorov 2007 toolbox example 3): {Y.shape[0]} frames at 66 Hz, "
          f"{model.n_sensors} position markers, {model.nP} time-varying entries, {model.nW} constants")
    print()
    print(f"{'estimator':<22} {'marker RMS res.':>15} {'median SE hinges':>16} {'time':>7}")
    print(f"{'':<22} {'(length)':>15} {'(deg)':>16} {'s':>7}")
    hinge = np.array([model.x_start[k] for k in range(model.n_segments)
                      if model.joint[k] == 3 and model.category[k] == 1], dtype=int)
    for r in runs:
        e = r.estimate
        res = float(np.sqrt(np.nanmean(e.residual ** 2)))
        se = float(np.median(e.Err[:, hinge])) * 180 / np.pi if hinge.size else float("nan")
        print(f"{r.label:<22} {res:>15.3f} {se:>16.2f} {r.seconds:>7.2f}")
    se_sm = np.median(sm.estimate.Err[:, hinge], axis=0) * 180 / np.pi
    vague = [model.state_names[i] for i, s in zip(hinge, se_sm) if s > 90]
    if vague:
        print(f"hinge angles these data do not determine (smoother SE > 90 deg): {', '.join(vague)}")
    print()
    print("calibration from the batch smoother:")
    print(_calibration_table(sm, None))
    print()
    rep = mg.identifiability(model, priors, posterior_covariance=sm.W_covariance, method="smoother")
    print(f"constants this recording leaves undetermined (posterior std > 0.9 prior std): "
          f"{', '.join(rep.unidentified_names) or 'none'}")
    for k, d in enumerate(rep.weakest[:2]):
        print(f"  weakest direction {k + 1}: {d}")
    print()
    from .plotting import plot_filter_vs_smoother

    _plot(args.out, lambda: plot_filter_vs_smoother(
        gn, sm.estimate, None, dt=1 / 66,
        names=[n for n in ("seg3.rotvec.x", "seg5.angle") if n in model.state_names] + vague[:1],
        labels=("Gauss-Newton filter", "batch smoother"),
        title=f"hand recording, {Y.shape[0]} frames: filter vs smoother (bands: ±1.96 SE)",
        path=args.out))
    return EXIT_OK


def _read_segment_file(path: str) -> np.ndarray:
    """N x 5 integers from a text file (:func:`mocap_graph.fit.read_segment_file`)."""
    from .fit import read_segment_file

    return read_segment_file(path)


def cmd_check(args: argparse.Namespace) -> int:
    from . import compat
    from .errors import MocapGraphError
    from .model import KinematicModel
    from .observability import observability

    from .fit import load_model

    try:
        if Path(args.segment_file).suffix.lower() in (".osim", ".toml"):
            model = load_model(args.segment_file).model
        else:
            seg = _read_segment_file(args.segment_file)
            model = KinematicModel.from_segment_matrix(seg)
    except MocapGraphError as exc:
        _progress(f"error: {exc}")
        return EXIT_INPUT
    print(f"{model!r}")
    _progress("running the three observability tests ...")
    compat.check(model, seed=args.seed)
    rep = observability(model, seed=args.seed)
    failed = [t for t in rep.tests if not t.passed]
    if failed:
        print()
        print("unobservable directions, named:")
        for t in failed:
            print(f"{t.verdict}:")
            print("\n".join(str(t).splitlines()[1:]))
    return EXIT_OK


# ----------------------------------------------------------------------------- fit / compare
class _Progress:
    """Progress on stderr: a ``tqdm`` bar (one step per message) when stderr is a terminal and
    ``tqdm`` is installed (extra ``progress``), otherwise one plain line per message."""

    def __init__(self) -> None:
        self.bar: Any = None
        if sys.stderr.isatty():
            try:
                from tqdm import tqdm  # type: ignore[import-untyped]

                self.bar = tqdm(total=None, file=sys.stderr, unit="step", leave=False)
            except ImportError:
                self.bar = None

    def __call__(self, msg: str) -> None:
        if self.bar is not None:
            self.bar.set_description_str(msg[:70])
            self.bar.update(1)
        else:
            _progress(msg)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _check_inputs(args: argparse.Namespace) -> None:
    """Before any long work: every input file exists and has a known extension, the output
    folder can be made (errors name the file)."""
    from .errors import DataNotFoundError, OptionError

    files = [("model", args.model)] + [("data", d) for d in args.data] + \
        [("static", s) for s in (getattr(args, "static", None) or [])]
    if getattr(args, "map", None):
        files.append(("mapping", args.map))
    for what, f in files:
        p = Path(f)
        if not p.exists():
            raise DataNotFoundError(f"{what} file {f} does not exist")
        if p.is_dir():
            raise OptionError(f"{what} file {f}: is a folder, not a file")
    known = (".c3d", ".csv", ".trc", ".tsv")
    for what, f in files:
        if what in ("data", "static") and Path(f).suffix.lower() not in known:
            raise OptionError(f"{what} file {f}: unknown marker file extension {Path(f).suffix or '(none)'!r} "
                              f"(known: {', '.join(known)})")
        if what == "mapping" and Path(f).suffix.lower() not in (".csv", ".yaml", ".yml"):
            raise OptionError(f"mapping file {f}: expected .csv or .yaml")
    scale = getattr(args, "scale", None)
    if isinstance(scale, str):
        if not Path(scale).is_file():
            raise DataNotFoundError(f"--scale setup file {scale} does not exist")
    if (scale is not None or getattr(args, "export_osim", None)) and Path(args.model).suffix.lower() != ".osim":
        raise OptionError(f"--scale and --export-osim need an OpenSim model (.osim), got {args.model}")
    exp = getattr(args, "export_osim", None)
    if exp is not None:
        e = Path(exp).expanduser()
        if e.suffix.lower() != ".osim":
            raise OptionError(f"--export-osim {exp}: the file name must end in .osim")
        if not e.resolve().parent.is_dir():
            raise OptionError(f"--export-osim {exp}: its folder {e.resolve().parent} does not exist")
    out = getattr(args, "out", None)
    if out is not None:
        o = Path(out).expanduser()
        if o.exists() and not o.is_dir():
            raise OptionError(f"--out {out}: exists and is not a folder")
        if not o.exists() and not o.resolve().parent.is_dir():
            raise OptionError(f"--out {out}: its parent folder {o.resolve().parent} does not exist")


def _write_fit_plots(res: Any, out: Path) -> list[Path]:
    """One figure per trial of the smoothed coordinates with ±1.96 SE bands and one of the
    residuals, each saved atomically (temporary file in the folder, then ``os.replace``)."""
    import os
    import tempfile

    from .plotting import plot_residuals, plot_states, pyplot

    plt = pyplot()
    paths = []
    for k, t in enumerate(res.trials):
        stem = Path(t.name).stem
        est = t.estimate
        tv = [est.model.state_names[i] for i in est.model.time_varying_indices][:12]
        for kind, make in (("coordinates", lambda: plot_states({res.method: est}, names=tv, dt=t.data.dt)),
                           ("residuals", lambda: plot_residuals(est, dt=t.data.dt))):
            fig = make()
            target = out / f"{stem}_{kind}.png"
            fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".png", dir=out)
            os.close(fd)
            try:
                fig.savefig(tmp, dpi=100)
                os.replace(tmp, target)
            finally:
                if os.path.exists(tmp):
                    os.unlink(tmp)
                plt.close(fig)
            paths.append(target)
    return paths


def cmd_fit(args: argparse.Namespace) -> int:
    from .fit import fit

    _check_inputs(args)
    bar = _Progress()
    try:
        if args.scale is not None and args.estimate_noise:
            from .errors import OptionError

            raise OptionError("--estimate-noise is not available with --scale (the scaling sets its own priors)")
        if args.noise_starts is not None and not args.estimate_noise:
            from .errors import OptionError

            raise OptionError(f"--noise-starts {args.noise_starts} needs --estimate-noise")
        if args.scale is not None:
            from .fit import load_model
            from .scaling import export_scaled_osim, fit_scaled, scale_model, setup_groups

            lm = load_model(args.model)
            bodies: Any = None
            if isinstance(args.scale, str):
                bodies = {g: tuple(b for b in bs if b in lm.osim.body_segments)
                          for g, bs in setup_groups(args.scale).items()}
            sf = fit_scaled(scale_model(lm.osim, bodies=bodies), args.data, static=args.static, mapping=args.map,
                            method=args.method, up_axis=args.up_axis, progress=bar)
            res = sf.result
        else:
            res = fit(args.model, args.data, static=args.static, mapping=args.map, method=args.method,
                      up_axis=args.up_axis, estimate=args.estimate, progress=bar,
                      noise="estimate" if args.estimate_noise else "given",
                      noise_options=None if args.noise_starts is None else {"starts": args.noise_starts})
    finally:
        bar.close()
    print(res.summary())
    if args.scale is not None:
        print("scale factors (estimate ± standard error):")
        for g, v in sf.factors.items():
            print(f"  {g:<12} {float(np.ravel(v)[0]) if np.size(v) == 1 else np.round(v, 4)} "
                  f"± {np.round(sf.factors_stderr[g], 4)}")
    out = Path(args.out)
    paths = res.write(out)
    if args.export_osim:
        if args.scale is not None:
            paths.append(export_scaled_osim(sf, args.export_osim))
        else:
            ex = res.export_osim(args.export_osim)
            paths.append(ex.path)
            print(f"calibrated model: {len(ex.markers_moved)} markers and {len(ex.frames_moved)} joint frames moved")
    if args.plots:
        from .errors import MissingExtraError

        try:
            paths += _write_fit_plots(res, out)
        except MissingExtraError as exc:
            _progress(f"plots skipped: {exc}")
    print(f"wrote {len(paths)} files to {out.resolve()}:")
    for p in paths:
        print(f"  {p.name}")
    return EXIT_OK


def cmd_compare(args: argparse.Namespace) -> int:
    from .fit import compare

    args.static, args.out, args.data = None, None, [args.data]
    _check_inputs(args)
    bar = _Progress()
    try:
        res = compare(args.model, args.data[0], mapping=args.map, up_axis=args.up_axis, estimate=args.estimate,
                      progress=bar)
    finally:
        bar.close()
    print(res.comparison)
    return EXIT_OK


def cmd_batch(args: argparse.Namespace) -> int:
    from .study import read_manifest, run_study

    man = read_manifest(args.manifest)  # every key and input file checked before any work
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        from .errors import OptionError

        raise OptionError(f"--out {out}: exists and is not a folder")
    client: Any = "serial" if args.serial else args.scheduler
    res = run_study(man, out, client=client, retries=args.retries, progress=_progress)
    ok = sum(r["status"] == "ok" for r in res.rows)
    print(f"{man.name}: {len(man.subjects)} subjects, {len(res.rows)} trials: {ok} ok, "
          f"{len(res.rows) - ok} failed; ran {len(res.ran)}, skipped {len(res.skipped)} (unchanged); "
          f"{res.seconds:.1f} s")
    for r in res.rows:
        if r["status"] != "ok":
            print(f"  failed: {r['subject']}/{r['trial']}: {r['error']}")
    for f in res.files:
        print(f"wrote {f}")
    return EXIT_OK if not res.failed else EXIT_INPUT


_BATCH_EPILOG = """examples:
  mocap-graph batch study.toml --out results
      every subject on a local Dask cluster (one single-threaded worker per core)
  mocap-graph batch study.toml --out results --scheduler tcp://10.0.0.5:8786
      on an existing Dask cluster (the workers must see the files)
  mocap-graph batch study.toml --out results --serial
      in this process, no Dask

The manifest format is in docs/study.md. A rerun skips subjects whose inputs, options and package
version are unchanged. exit codes: 0 all ok, 2 bad manifest or some subjects failed (listed),
1 internal error."""


_FIT_EPILOG = """examples:
  mocap-graph fit subject01_simbody.osim subject01_walk1.trc --static subject01_static.trc
      OpenSim's gait tutorial: marker offsets calibrated on both trials, results in ./fit_out
  mocap-graph fit wu.osim markers_analogs.c3d --out arm
      a Vicon C3D (subject prefixes matched, labels without a model marker listed and ignored)
  mocap-graph fit model.osim trial.c3d --map names.csv --up-axis z --estimate none
      lab labels mapped by a CSV 'model_name,data_label', z-up data, the model's constants kept
  mocap-graph fit model.osim trial.trc --estimate-noise
      the marker noise and the joints' drift rates estimated from the trial (noise.json)

outputs (in --out): <trial>.mot (coordinates: degrees for rotations, metres for translations),
<trial>_stderr.sto/.csv (their standard errors), <trial>_markers.trc (model-predicted markers,
gaps filled), calibration.csv/.json (constants with standard errors, least-identified
directions), fit.npz (everything); with --estimate-noise, noise.json (each marker's noise std
and each coordinate's drift, with standard errors); with --plots, PNG figures.
exit codes: 0 ok, 2 bad input (one 'error:' line), 1 internal error."""


def _add_fit_options(f: argparse.ArgumentParser, *, full: bool) -> None:
    f.add_argument("model", help="model: .osim, .toml model file, or a segment-matrix text file")
    if full:
        f.add_argument("data", nargs="+", help="marker trials (.trc, .c3d, .tsv, .csv)")
        f.add_argument("--static", nargs="+", default=None, metavar="STATIC",
                       help="static (calibration) trials, fitted with the others (one calibration)")
    else:
        f.add_argument("data", help="one marker trial (.trc, .c3d, .tsv, .csv)")
    f.add_argument("--map", default=None, metavar="MAP",
                   help="marker mapping file: CSV 'model_name,data_label' or flat YAML 'model_name: data_label'")
    f.add_argument("--up-axis", default=None, choices=["x", "y", "z", "-x", "-y", "-z"],
                   help="the data's vertical axis (default: detected and rotated onto the model's)")
    f.add_argument("--estimate", default="markers", choices=["markers", "all", "none"],
                   help="constants estimated: marker offsets only (default), all, or none")


# ----------------------------------------------------------------------------- entry point
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="mocap-graph",
        description="Motion capture estimation after Todorov (2007): filters and a factor-graph "
                    "smoother with calibrated uncertainty.")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    d = sub.add_parser("demo", help="simulate the paper's 3-link arm and compare the estimators",
                       description="Simulate the paper's 3-link arm (Fig. 5 setup), run the EKF, "
                                   "the Gauss-Newton filter, the incremental solver and the batch "
                                   "smoother, print their errors and write a PNG plot.")
    d.add_argument("--frames", type=int, default=400, help="number of frames (default 400)")
    d.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    d.add_argument("--out", default="mocap_graph_demo.png", help="PNG path (default %(default)s)")
    d.set_defaults(func=cmd_demo)
    h = sub.add_parser("hand", help="the toolbox's hand recording (needs the data folder)",
                       description="Filter and smoother on the hand recording "
                                   "(seed/hand_data.mat in $MOCAP_GRAPH_DATA or ../shared/data).")
    h.add_argument("--file", default=None, help="a .mat file with 'data' (42 x T) instead of "
                                                "the shared seed/hand_data.mat")
    h.add_argument("--frames", type=int, default=0, help="use only the first N frames")
    h.add_argument("--out", default="mocap_graph_hand.png", help="PNG path (default %(default)s)")
    h.set_defaults(func=cmd_hand)
    c = sub.add_parser("check", help="observability test of a model (segment file, .osim, .toml)",
                       description="The original toolbox's check(): can the time-varying "
                                   "entries and the constants be estimated from the sensors?",
                       epilog="examples:\n  mocap-graph check arm.txt\n  mocap-graph check subject01_simbody.osim",
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    c.add_argument("segment_file", metavar="MODEL",
                   help="text file (one row per segment, 'parent joint sensor axis category'), "
                        ".osim or .toml model")
    c.add_argument("--seed", type=int, default=0, help="random seed of the configurations")
    c.set_defaults(func=cmd_check)
    f = sub.add_parser("fit", help="fit a model to marker trials (one subject), write the results",
                       description="Fit MODEL to the marker trials DATA (and --static trials): names, "
                                   "units and up axis reconciled, initial pose from the markers, one "
                                   "calibration shared by all trials, outputs written to --out.",
                       epilog=_FIT_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    _add_fit_options(f, full=True)
    f.add_argument("--out", default="fit_out", metavar="DIR", help="output folder (default %(default)s)")
    f.add_argument("--method", default="smoother", choices=["filter", "smoother", "both"],
                   help="batch smoother (default), Gauss-Newton filter, or both (compared)")
    f.add_argument("--estimate-noise", action="store_true",
                   help="estimate the marker noise and the joints' drift rates from the trials (EM on the "
                        "smoother, docs/noise.md; writes noise.json)")
    f.add_argument("--noise-starts", type=int, default=None, metavar="N",
                   help="EM's starts with --estimate-noise (default 4: the given noise, Sobol points and the "
                        "loose corner; raise it when EM warns that a higher maximum may exist)")
    f.add_argument("--plots", action="store_true", help="also write PNG figures (extra 'plot')")
    f.add_argument("--scale", nargs="?", const=True, default=None, metavar="SETUP",
                   help="estimate per-body scale factors (an .osim model; optionally OpenSim's Scale setup "
                        "XML for the body groups; docs/scaling.md)")
    f.add_argument("--export-osim", default=None, metavar="PATH",
                   help="also write the calibrated (or scaled) model as an .osim (OpenSim loads it)")
    f.set_defaults(func=cmd_fit)
    cp = sub.add_parser("compare", help="Gauss-Newton filter vs batch smoother on one trial",
                        description="Run the Gauss-Newton filter and the batch smoother on one trial "
                                    "and print, per coordinate, their RMS difference and standard errors.",
                        epilog="example:\n  mocap-graph compare subject01_simbody.osim subject01_walk1.trc",
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    _add_fit_options(cp, full=False)
    cp.set_defaults(func=cmd_compare)
    b = sub.add_parser("batch", help="a whole study (manifest) on Dask or serially, resumable",
                       description="Run every subject of the study MANIFEST (TOML): one calibration per "
                                   "subject, a study table (CSV, Parquet) and a summary page in --out.",
                       epilog=_BATCH_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    b.add_argument("manifest", help="study manifest (.toml, docs/study.md)")
    b.add_argument("--out", default="study_out", metavar="DIR", help="output folder (default %(default)s)")
    b.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="address of an existing Dask scheduler (default: start a local cluster)")
    b.add_argument("--serial", action="store_true", help="run in this process, without Dask")
    b.add_argument("--retries", type=int, default=1, help="re-runs of a task that crashed or lost its worker")
    b.set_defaults(func=cmd_batch)
    k = sub.add_parser("compile-kernels", help="compile the numba kernels now (pip install does it)",
                       description="Compile every numba kernel the estimators use into the user's "
                                   "kernel cache, so that later runs only load them. pip install runs "
                                   "this in its build step; use it after an editable install, or on a "
                                   "cluster's login node before a batch.")
    k.add_argument("--force", action="store_true", help="compile again even if the cache is marked complete")
    k.set_defaults(func=cmd_compile_kernels)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return EXIT_INPUT
    import warnings

    from .errors import MocapGraphWarning

    def one_line(message, category, filename, lineno, file=None, line=None) -> None:
        if issubclass(category, MocapGraphWarning):
            print(f"warning: {message}", file=sys.stderr)
        else:
            previous(message, category, filename, lineno, file, line)

    from .errors import MocapGraphError

    previous = warnings.showwarning
    warnings.showwarning = one_line  # a doubt is one readable line on stderr, not a source line
    try:
        return int(args.func(args))
    except MocapGraphError as exc:  # bad input: one line naming the file / option, exit 2
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except OSError as exc:  # unreadable, a directory, a missing folder to write into
        where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
        print(f"error: {where}{exc.strerror or exc}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # a bug: one line, the traceback only when asked for
        import os

        if os.environ.get("MOCAP_GRAPH_DEBUG") == "1":
            raise
        print(f"error: internal error ({type(exc).__name__}: {str(exc)[:300]}); please report it "
              "(set MOCAP_GRAPH_DEBUG=1 for the traceback)", file=sys.stderr)
        return EXIT_INTERNAL
    finally:
        warnings.showwarning = previous


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
