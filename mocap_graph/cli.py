"""Command line: ``python -m mocap_graph <command>`` (or the ``mocap-graph`` console script).

Commands:

- ``demo``: simulate the paper's 3-link arm (Fig. 5 setup, constants initialised with error),
  run the EKF, the Gauss-Newton filter, the incremental solver and the batch smoother, print
  their errors against the truth and the smoother's calibration, write a PNG.
- ``hand``: the same estimators on the toolbox's hand recording (needs the data folder, see
  :mod:`mocap_graph.data`), with the calibration and which constants the recording determines.
- ``check FILE``: the original's observability test on a segment matrix in a text file (N rows of
  5 integers ``parent joint sensor axis category``), with the unobservable directions named.

Tables go to stdout, progress to stderr. Exit codes: 0 success, 2 bad input or missing data.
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

    _progress("compiling kernels (cached after the first run) ...")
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
def _check_out(out: str) -> None:
    """Before any long work: the plot's folder must exist (OptionError naming it)."""
    from pathlib import Path

    from .errors import OptionError

    folder = Path(out).expanduser().resolve().parent
    if not folder.is_dir():
        raise OptionError(f"--out {out}: the folder {folder} does not exist")


def cmd_demo(args: argparse.Namespace) -> int:
    import mocap_graph as mg

    _check_out(args.out)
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

    _check_out(args.out)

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
    """N x 5 integers from a text file (whitespace or commas; '#' and '%' start comments)."""
    from .errors import DataNotFoundError, ModelError

    p = Path(path)
    if not p.is_file():
        raise DataNotFoundError(f"segment file {path!r} does not exist")
    rows: list[list[float]] = []
    try:
        content = p.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ModelError(f"{path}: not a text file (byte {exc.start + 1} is not UTF-8); a segment "
                         "file holds N rows of 5 integers") from None
    for lineno, line in enumerate(content.splitlines(), start=1):
        text = line.split("#")[0].split("%")[0].replace(",", " ").strip()
        if not text:
            continue
        try:
            vals = [float(v) for v in text.split()]
        except ValueError:
            raise ModelError(f"{path}, line {lineno} (segment row {len(rows) + 1}): "
                             f"not numbers: {line.strip()!r}") from None
        if len(vals) != 5:
            raise ModelError(f"{path}, line {lineno} (segment row {len(rows) + 1}): expected 5 "
                             f"values [parent joint sensor axis category], got {len(vals)}")
        rows.append(vals)
    if not rows:
        raise ModelError(f"{path}: no segment rows found")
    return np.array(rows)


def cmd_check(args: argparse.Namespace) -> int:
    from . import compat
    from .errors import MocapGraphError
    from .model import KinematicModel
    from .observability import observability

    try:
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
    c = sub.add_parser("check", help="observability test of a segment matrix (text file, N x 5)",
                       description="The original toolbox's check(): can the time-varying "
                                   "entries and the constants be estimated from the sensors?")
    c.add_argument("segment_file", help="text file: one row per segment, "
                                        "'parent joint sensor axis category'")
    c.add_argument("--seed", type=int, default=0, help="random seed of the configurations")
    c.set_defaults(func=cmd_check)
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
    finally:
        warnings.showwarning = previous


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
