"""Batch smoothing: the MAP of all frames (and the shared constants) given all the data, with
marginal covariances of every frame and of the constants.

Solve: Gauss-Newton on the factor graph of :mod:`.factors` — linearise in bulk, eliminate with
GTSAM (frames in time order, constants last), back-substitute, then a backtracking line search on
the true objective ``F`` (halving until ``F`` is below the largest of the last few accepted
values: a nonmonotone search). Stops when the decrease the Gauss-Newton model predicts for its
full step is below ``rel_tol`` of ``F``, or after ``max_iter`` iterations. GTSAM's own nonlinear optimizers
would copy all values on every Python callback (about 30x slower here; docs/method.md, 'Factor graph').

Initialisation (``init``, :class:`SmootherConfig`): ``"auto"`` (default) evaluates the true
objective at every start of :data:`STARTS` — the Gauss-Newton filter's trajectory, the paper's
two passes (constants from the filter's last frame, then the EKF with them fixed), the same with
the first pass backwards in time, every frame at the prior mean — and descends from the lowest;
a single name restricts it to that start; ``smooth(..., X_init=...)`` gives an explicit one.
Outliers: :class:`OutlierRejection` (default: a model-free screen for spikes and label swaps,
gating after the first descent, graduated robust losses, then a check of who takes the blame).
Every doubt is recorded in
``SmootherResult.warnings`` and issued as a :class:`~mocap_graph.errors.MocapGraphWarning`.

Linear solves eliminate each trial :data:`CHUNK` frames at a time (:func:`solve_linear`);
marginals come from the kept conditionals (:func:`.marginals.chain_covariances`).
In the linear-Gaussian case the result equals a Kalman filter followed by a Rauch-Tung-Striebel
smoother (``tests/test_graph_linear.py``).
"""

from __future__ import annotations

import sys
import time
import warnings
from contextlib import closing
from dataclasses import dataclass, field, replace
from functools import partial

import gtsam
import numpy as np

from .._threads import single_threaded_blas
from ..errors import DataShapeError, MocapGraphError, MocapGraphWarning, OptionError
from ..filters import FilterConfig, kernels_ready, run_filter
from ..model import JointType, KinematicModel, SensorType
from ..priors import Priors
from ..results import Estimate
from .factors import W_KEY, GraphProblem, RobustLoss
from .marginals import (
    ChainBuilder,
    ConditionalChain,
    back_substitute,
    chain_covariances,
    upper_covariance,
)
from .overlap import Memo, in_background, prefetched
from .trust_region import frame_gains, update_damping
from .viterbi import two_state_viterbi

__all__ = [
    "IterationRecord",
    "SmootherConfig",
    "SmootherResult",
    "marginals",
    "model_decrease",
    "smooth",
    "smooth_trials",
    "solve_linear",
    "solve_problem",
]

#: Frames linearised and eliminated per GTSAM call. Memory stays bounded and the cost per frame
#: flat (one graph over 20 000 frames costs 1.8x per frame and 2.4 GB; README "Performance").
CHUNK = 1000
#: frames linearised at a time within a chunk (the unit of work of the second thread, :mod:`.overlap`)
PIECE = 250
#: a trial's Jacobians are kept from the solve for the trust region's gains up to this size
#: (bytes; 1 000 hand frames with the constants estimated: 58 MB); above it they are evaluated again
KEEP_BYTES = 2**28
#: ``SmootherConfig.constants``: the joint MAP's constants, or their marginal posterior's mode
CONSTANTS = ("map", "marginal")


@dataclass(frozen=True)
class OutlierRejection:
    """Gross-error rejection, the smoother's default (``SmootherConfig(outliers=None)``: plain
    Gaussian).

    A *sample* is one sensor in one frame (a marker's three rows, a quaternion sensor's three, a
    goniometer's one). With ``u²_{t,s} = ‖L_V⁻¹ r_{t,s}‖²`` its squared whitened residual at the
    solution and ``n_s`` its number of rows, the sample is an outlier when

        u²_{t,s} > c_s · χ²_{n_s}(1 - tail),   c_s = max(1, median_t u²_{t,s} / χ²_{n_s}(½)),

    i.e. when it is less likely than ``tail`` under the noise model, scaled up for a sensor that
    is noisier than ``V`` says (so a noisy sensor is not mistaken for a stream of outliers; the
    median ignores the outliers themselves). Procedure (:func:`solve_problem`): with
    ``prescreen`` (default) a model-free screen of the marker data first sets aside isolated
    spikes (``spike_threshold``, :func:`spike_mask`) and label swaps between neighbouring markers
    (``swap_threshold``, :func:`swapped_stretches`), see :func:`prescreen`; then samples more
    than ``screen_factor`` times over the gate at the start are set aside at once (a 1e12
    glitch never enters a linear solve); after the first (Gaussian) descent every sample is
    tested; on clean data that is all. Otherwise the descent starts again with graduated robust
    losses of scale ``huber_scale`` standard deviations — Huber (convex), then Cauchy (an
    error's cost bounded, so the solution stops bending towards it) — and then Gaussian
    descents without the samples that fail the gate (treated as missing data; set-aside ones
    may come back), at most ``max_rounds`` times, until that set stops changing. The answer is
    the Gaussian MAP of the inliers, so its standard errors are those of the Gaussian model.
    Last, who takes the blame: where an orientation sensor (any non-marker sensor) was flagged,
    other choices of outliers are tried frame by frame (:func:`reassign_blame`) and over
    stretches (``_Run._stretch_blame``), judged by the truncated-quadratic objective (inliers'
    ``F`` plus ``½ χ²_{n_s}(1 - tail)`` per sample left out). Flagged samples are reported
    (``SmootherResult.outliers``, screened ones included) and warned about.

    Measured (``tests/test_contamination.py``, ``bench/RESULTS.md``): 5% gross errors plus two
    1 s label swaps leave the joint-angle RMSE within 1.07-1.15x of the clean one on the 3-link
    arm (seeds 0-5, 400 frames) and within 1.5x on the 400-frame hand test; on a 1 000-frame
    hand (seed 0) 1.502x, where the clean RMSE itself is 2.1 rad (the smoother at its iteration
    cap). Single glitches of any size are set aside.
    """

    tail: float = 1e-6
    huber_scale: float = 3.0
    screen_factor: float = 1e4
    max_rounds: int = 4
    prescreen: bool = True
    spike_threshold: float = 4.0
    swap_threshold: float = 6.0

    def __post_init__(self) -> None:
        _check_number("OutlierRejection.tail", self.tail, low=0.0, high=1.0, open_low=True, open_high=True)
        _check_number("OutlierRejection.huber_scale", self.huber_scale, low=0.0, open_low=True)
        _check_number("OutlierRejection.screen_factor", self.screen_factor, low=1.0)
        _check_number("OutlierRejection.max_rounds", self.max_rounds, low=1, integer=True)
        _check_number("OutlierRejection.spike_threshold", self.spike_threshold, low=0.0, open_low=True)
        _check_number("OutlierRejection.swap_threshold", self.swap_threshold, low=0.0, open_low=True)
        if not isinstance(self.prescreen, bool):
            raise OptionError(f"OutlierRejection.prescreen must be True or False, got {self.prescreen!r}")


def _check_number(name: str, value, *, low=None, high=None, open_low: bool = False,
                  open_high: bool = False, integer: bool = False) -> None:
    """OptionError naming the option unless ``value`` is a finite number in the range."""
    ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
    ok = ok and bool(np.isfinite(float(value)))
    if ok and integer:
        ok = float(value) == int(value)
    if ok:
        v = float(value)
        if ok and low is not None:
            ok = v > low if open_low else v >= low
        if ok and high is not None:
            ok = v < high if open_high else v <= high
    if not ok:
        lo = "" if low is None else ("> " if open_low else ">= ") + f"{low:g}"
        hi = "" if high is None else ("< " if open_high else "<= ") + f"{high:g}"
        rng = " and ".join(s for s in (lo, hi) if s)
        kind = "an integer" if integer else "a finite number"
        raise OptionError(f"{name} must be {kind}{' ' + rng if rng else ''}, got {value!r}")


#: The starting points the default smoother (``init="auto"``) chooses among, by objective.
STARTS = ("filter", "two-pass", "reverse", "x0")


@dataclass(frozen=True)
class SmootherConfig:
    """Options of the batch smoother.

    ``max_iter`` (100, as GTSAM's optimizers): Gauss-Newton iterations at most per descent (with
    the original's ratio 1 on 30 synthetic five-finger hands with known constants, 7 of the 30
    needed more than 50 in a descent and none more than 100: docs/method.md, 'Convergence');
    ``rel_tol`` (1e-6): stop when
    the decrease the Gauss-Newton model predicts for its full step, ``½ gᵀ (JᵀJ)⁻¹ g``
    (:func:`model_decrease`), is at most ``rel_tol * max(1, |F|)`` and the full step changes
    ``F`` by no more than that (a small decrease of ``F`` in one iteration is no sign of
    convergence: docs/method.md, 'Convergence') (GTSAM's own optimizers default to 1e-5; on the
    hand recording the iterations past 1e-6 move states by ~0.01 mm, 1% of their standard
    error); ``max_halvings`` (30) line-search halvings; ``nonmonotone`` (5): a step is accepted
    when ``F`` is at most the largest of the last ``nonmonotone`` accepted objectives (1: the
    plain monotone line search); the answer is the lowest iterate; when ``2 * nonmonotone``
    accepted iterations in a row lower the lowest ``F`` by less than a tenth of their model
    decrease, the iterations go back to the lowest iterate and search monotonically from there
    (a watchdog: the nonmonotone search can cycle, as on a 580-frame upper-limb C3D trial, 100
    iterations without converging; ``IterationRecord.restored``). ``frame_damping`` (True): a
    Levenberg-Marquardt trust region per frame, for the frames whose share of ``F`` the
    Gauss-Newton model mispredicts (:mod:`.trust_region`; at ratio 1 on the five-finger hand,
    where a few frames cut every step, convergence within the cap instead of after hundreds of
    iterations); False: plain Gauss-Newton with the line search. ``overlap`` (True): a second thread
    makes the reverse-time start while this one makes the others, and each solve linearises the
    next block of frames in it while GTSAM eliminates the current one (:mod:`.overlap`; the same
    numbers either way, one thread with False; 6 000 calibrated hand frames: 6.4-7.0 s against
    7.3-7.6 s on two cores).

    ``init`` (``"auto"``): where the iterations start. ``"auto"`` evaluates the true objective
    ``F`` at every start of :data:`STARTS` — the Gauss-Newton filter's own trajectory
    (``"filter"``), the paper's two passes (constants from the filter's last frame, then the EKF
    with them fixed: ``"two-pass"``), the same with the first pass run backwards in time
    (``"reverse"``) and every frame at the prior mean (``"x0"``) — and solves from the lowest;
    Gauss-Newton with a line search never increases ``F``, so the answer is never worse than the
    best start. When the answer fits the data far worse than the noise model (measurement ``χ²``
    per observed row above ``divergence_chi2``: residuals twice the assumed noise) and
    ``restart`` is set, the other starts are solved too and the lowest final ``F`` wins (the
    paper's filter diverged on 8% of its 3-link runs). A single name restricts the choice to that
    start. ``SmootherResult.start`` says which start won.

    ``outliers``: :class:`OutlierRejection` (the default) or None for the plain Gaussian model;
    ``robust``: a :class:`RobustLoss` on every sensor for the whole solve instead (or as well);
    ``marginals`` (True): compute standard errors; ``warn`` (True): issue a
    :class:`~mocap_graph.errors.MocapGraphWarning` for every doubt recorded in
    ``SmootherResult.warnings``; ``verbose``: one line per iteration on stderr;
    ``callback(IterationRecord)`` after each iteration; ``rotations``: ``"manifold"`` (rotation
    joints on SO(3), ``docs/rotations.md``) or ``"additive"`` (the seed's rotation vector);
    ``acceleration`` (False): add the geodesic acceleration to each Gauss-Newton step
    (:func:`geodesic_acceleration`; one more linear solve per iteration — on the synthetic
    five-finger hand it did not reduce the iterations, so it is off by default).

    ``constants`` (``"map"``): the constants of the joint MAP, or ``"marginal"``: after the
    MAP, move them to the mode of their marginal posterior (Laplace over the frames, frames
    following: :mod:`.marginal_mode`), which removes the joint MAP's bias along weakly and
    nonlinearly determined directions (on 60 seeded 300-frame 3-link-arm trials the 95% intervals
    of the time-varying entries covered 0.82 of the truth at the MAP and 0.89 at the marginal
    mode, median 0.90 and 0.95; at 1 000 frames 0.93 and 0.94: docs/noise.md); it gives up and
    keeps the MAP where it would move a constant over 5 standard errors (gait2354 with its
    constants, the five-finger hand); ``SmootherResult.info["constants"]`` reports its
    iterations and each constant's move in standard errors. It costs one Gauss-Newton solve and
    ``2 min(nP, nW)`` Jacobian evaluations per iteration, and the objective ends a little above
    the MAP's.

    ``prior_conflict_z`` (4.0): a constant whose answer lies more than this many prior standard
    deviations from its prior mean, ``|W_i ⊖ μ_i| / sqrt((S0 + R)_ii)``, is named in a warning
    (``info["constants_prior_z"]`` holds every constant's value, ``info["prior_conflict"]`` the
    names beyond it). With a prior that describes the calibration's real uncertainty, a constant
    passes 4 with probability 6e-5. Beyond it the data and the prior disagree (a prior mean of 0
    for a length, as in the original's hand example, or a prior narrower than the calibration's
    real uncertainty), or the marker set does not determine the constant and the answer went to
    another configuration: on the
    synthetic five-finger hand (one marker per phalanx) the joint MAP moves tip-marker offsets
    from 13 to 40-70 mm and folds distal phalanges, with joint angles 30-65° from the truth
    (docs/method.md, 'Convergence'). ``inf`` turns the check off.
    """

    max_iter: int = 100
    rel_tol: float = 1e-6
    max_halvings: int = 30
    init: str = "auto"
    marginals: bool = True
    robust: RobustLoss | None = None
    outliers: OutlierRejection | None = field(default_factory=OutlierRejection)
    restart: bool = True
    divergence_chi2: float = 4.0
    warn: bool = True
    verbose: bool = False
    callback: object = None
    rotations: str = "manifold"
    acceleration: bool = False
    nonmonotone: int = 5
    frame_damping: bool = True
    overlap: bool = True
    constants: str = "map"
    prior_conflict_z: float = 4.0

    def __post_init__(self) -> None:
        from ..kinematics import check_rotations

        check_rotations(self.rotations)
        if self.constants not in CONSTANTS:
            raise OptionError(f"constants must be one of {', '.join(map(repr, CONSTANTS))}, got {self.constants!r}")
        if self.init not in ("auto",) + STARTS:
            raise OptionError(f"init must be 'auto' or one of {', '.join(map(repr, STARTS))}, got {self.init!r}")
        _check_number("SmootherConfig.max_iter", self.max_iter, low=0, integer=True)
        _check_number("SmootherConfig.rel_tol", self.rel_tol, low=0.0)
        _check_number("SmootherConfig.max_halvings", self.max_halvings, low=0, integer=True)
        _check_number("SmootherConfig.nonmonotone", self.nonmonotone, low=1, integer=True)
        _check_number("SmootherConfig.divergence_chi2", self.divergence_chi2, low=0.0, open_low=True)
        if self.prior_conflict_z != float("inf"):  # inf: the check off
            _check_number("SmootherConfig.prior_conflict_z", self.prior_conflict_z, low=0.0, open_low=True)
        if self.outliers is not None and not isinstance(self.outliers, OutlierRejection):
            raise OptionError(f"outliers must be an OutlierRejection or None, got {self.outliers!r}")
        if self.robust is not None and not isinstance(self.robust, RobustLoss):
            raise OptionError(f"robust must be a RobustLoss or None, got {self.robust!r}")
        if self.callback is not None and not callable(self.callback):
            raise OptionError(f"callback must be callable, got {self.callback!r}")


@dataclass(frozen=True)
class IterationRecord:
    """One Gauss-Newton iteration: objective after it, accepted step scale, largest state
    change, wall-clock seconds since the solve started, how many frames had a trust region
    (:mod:`.trust_region`), and ``restored``: this step was the ``2 * nonmonotone``-th accepted
    step in a row that did not lower the lowest ``F`` by a tenth of its model decrease, so the
    next iteration starts again from the lowest iterate with a monotone search (the
    nonmonotone search's watchdog)."""

    iteration: int
    objective: float
    step_scale: float
    max_change: float
    seconds: float
    damped_frames: int = 0
    restored: bool = False


@dataclass(frozen=True, eq=False)
class SmootherResult:
    """Smoothed trajectories and the calibration they share.

    ``estimates``: one :class:`~mocap_graph.results.Estimate` per trial (``X``, ``Err`` (T, nX),
    residuals, predictions, per-frame share of the objective, ``S_last``);
    ``W`` (nW,) the constants (all of the model's constant entries, in state order; fixed ones at
    ``x0``) and ``W_covariance`` (nW, nW) their marginal covariance (prior covariance for fixed
    ones); ``objective`` the final ``F``; ``history`` the iterations; ``converged``;
    ``timings`` seconds for ``init``, ``solve``, ``marginals``.
    """

    model: KinematicModel
    priors: Priors
    estimates: list[Estimate]
    W: np.ndarray
    W_covariance: np.ndarray
    objective: float
    history: list[IterationRecord]
    converged: bool
    timings: dict[str, float]
    problem: GraphProblem = field(repr=False)
    info: dict = field(default_factory=dict)

    @property
    def estimate(self) -> Estimate:
        """The first (or only) trial's estimate."""
        return self.estimates[0]

    @property
    def iterations(self) -> int:
        """Gauss-Newton iterations over every round and restart."""
        return len(self.history)

    @property
    def start(self) -> str:
        """The starting point the answer came from (:data:`STARTS`, or ``"given"``)."""
        return str(self.info.get("start", ""))

    @property
    def stop_reason(self) -> str:
        """Why the last descent stopped: :data:`STOP_REL_TOL`, :data:`STOP_NO_DESCENT`,
        :data:`STOP_MAX_ITER` or :data:`STOP_UNWRAPPED` (the last two: not converged)."""
        return str(self.info.get("stop_reason", ""))

    @property
    def gradient_norm(self) -> float:
        """‖∇F‖ at the answer (state units)."""
        return float(self.info.get("gradient_norm", np.nan))

    @property
    def measurement_chi2(self) -> float:
        """Measurement χ² per observed row at the answer (about 1 when the noise model fits)."""
        return float(self.info.get("measurement_chi2", np.nan))

    @property
    def outliers(self) -> list[np.ndarray]:
        """Per trial a (T, n_sensors) mask of the samples treated as outliers and left out."""
        return list(self.info.get("outliers", []))

    @property
    def warnings(self) -> list[str]:
        """Every doubt about this answer, in words (also issued as ``MocapGraphWarning``)."""
        return list(self.info.get("warnings", []))

    @property
    def constant_names(self) -> tuple[str, ...]:
        return tuple(self.model.state_names[i] for i in self.model.constant_indices)

    @property
    def W_stderr(self) -> np.ndarray:
        return np.sqrt(np.maximum(np.diag(self.W_covariance), 0.0))

    def calibration(self) -> dict[str, tuple[float, float]]:
        """``{constant name: (value, standard error)}``."""
        return {n: (float(v), float(s)) for n, v, s in zip(self.constant_names, self.W, self.W_stderr)}

    def summary(self) -> str:
        lines = [f"batch smoother: {len(self.estimates)} trial(s), "
                 f"{sum(e.n_frames for e in self.estimates)} frames, objective {self.objective:.6g}, "
                 f"{len(self.history)} iterations, {'converged' if self.converged else 'NOT converged'}, "
                 f"{sum(self.timings.values()):.2f} s"]
        if self.info:
            n_out = int(self.info.get("n_outliers", 0))
            lines.append(f"  start {self.start!r}, stopped on {self.stop_reason}, ‖∇F‖ {self.gradient_norm:.3g}, "
                         f"χ² per observed row {self.measurement_chi2:.3g}, {n_out} outlier samples left out")
            lines += [f"  warning: {w}" for w in self.warnings]
        if self.W.size:
            lines.append(f"  {'constant':<28} {'value':>11} {'stderr':>10}")
            for n, (v, s) in self.calibration().items():
                lines.append(f"  {n:<28} {v:>11.5g} {s:>10.3g}")
        return "\n".join(lines)


def _filter_config(problem: GraphProblem) -> FilterConfig:
    return FilterConfig(rotations=problem.rotations)


@dataclass(eq=False)
class _Start:
    """A starting point: its name, per-trial active time-varying states and the constants."""

    name: str
    Xp: list[np.ndarray]
    w: np.ndarray


def _finite_start(name: str, Xp: list[np.ndarray], w: np.ndarray) -> _Start:
    bad = [i for i, x in enumerate(Xp) if not np.all(np.isfinite(x))]
    if bad or not np.all(np.isfinite(w)):
        raise FloatingPointError(f"the {name} start has non-finite states"
                                 + (f" in trial {bad[0]}" if bad else " in the constants"))
    return _Start(name, Xp, w)


def _candidate_starts(problem: GraphProblem, names, concurrent: bool = True) -> tuple[list[_Start], dict[str, str]]:
    """The requested starts of :data:`STARTS` (see :class:`SmootherConfig`), and for each one
    that could not be made (a filter that failed or produced non-finite states) the reason.

    ``"filter"``: every trial's Gauss-Newton filter trajectory, the constants from the first
    trial's last frame (where they have converged). ``"two-pass"``: those constants, then each
    trial's motion from the EKF with the constants fixed. ``"reverse"``: the same with the first
    pass run backwards in time (a different path through the early, poorly-determined frames).
    ``"x0"``: every frame at the prior mean.

    ``concurrent``: the reverse start is made in a worker thread while this thread makes the
    others (:func:`.overlap.in_background`; passes two starts share are computed once,
    :class:`.overlap.Memo`), once the filters' kernel is loaded in the process
    (:func:`~mocap_graph.filters.kernels_ready`). The same starts either way."""
    m, pr = problem.model, problem.priors
    fc = _filter_config(problem)
    memo = Memo()  # ("first", reverse) -> the first pass's full states; ("ekf", constants) -> the EKF pass

    def first_pass(reverse: bool) -> np.ndarray:
        def run() -> np.ndarray:
            Y0 = problem.Ys[0][::-1] if reverse else problem.Ys[0]
            return run_filter(m, np.ascontiguousarray(Y0), pr, mode=problem.mode, config=fc).X
        return memo.get(("first", reverse), run)

    def constants_of(X: np.ndarray) -> np.ndarray:
        return X[-1, problem.w_idx].copy()

    def ekf_pass(w: np.ndarray) -> list[np.ndarray]:
        def run() -> list[np.ndarray]:
            x0 = pr.x0.copy()
            x0[problem.w_idx] = w
            pr1 = Priors(x0, pr.S0, pr.R, pr.V)
            return [np.ascontiguousarray(run_filter(m, Y, pr1, mode=1, ekf=True, config=fc).X[:, problem.p_idx])
                    for Y in problem.Ys]
        # same constants, same pass (no constants estimated: "two-pass" and "reverse" agree)
        return [x.copy() for x in memo.get(("ekf", w.tobytes()), run)]

    def make(name: str) -> _Start:
        if name == "x0":
            Xp, w = problem.initial_values()
        elif name == "filter":
            X1 = first_pass(False)
            Xp = [np.ascontiguousarray(X1[:, problem.p_idx])]
            for Y in problem.Ys[1:]:
                Xp.append(np.ascontiguousarray(run_filter(m, Y, pr, mode=problem.mode, config=fc).X[:, problem.p_idx]))
            w = constants_of(X1)
        else:  # two passes, forwards or backwards
            w = constants_of(first_pass(name == "reverse")) if problem.nWa else pr.x0[problem.w_idx].copy()
            Xp = [np.zeros((Y.shape[0], 0)) for Y in problem.Ys] if problem.nPa == 0 else ekf_pass(w)
        return _finite_start(name, Xp, w)

    starts: list[_Start] = []
    failed: dict[str, str] = {}
    background = concurrent and "reverse" in names and len(names) > 1 and kernels_ready()
    # one BLAS thread for both threads throughout: the limit is process-wide, and a thread's
    # NumPy work outside its filter's own limit would otherwise get one or all of BLAS's threads
    # (and a different rounding) depending on where the other thread is
    with single_threaded_blas(), in_background(partial(make, "reverse"), enabled=background) as reverse:
        for name in names:
            try:
                starts.append(reverse.result() if name == "reverse" else make(name))
            except (MocapGraphError, np.linalg.LinAlgError, FloatingPointError, ValueError) as exc:
                failed[name] = f"{type(exc).__name__}: {exc}"
    return starts, failed


def _unmasked(problem: GraphProblem, i: int, Xp: np.ndarray, w: np.ndarray):
    """Trial i's whitened measurement residuals without robust weights."""
    return problem.evaluate_block(problem.Ys[i], problem._whiten[i], Xp, w, False, robust=False)


def measurement_chi2(problem: GraphProblem, Xp: list[np.ndarray], w: np.ndarray) -> float:
    """``Σ ‖e‖² / n_observed`` of the measurement factors (without robust weights): about 1 when
    the residuals match the noise model ``V``, much larger when the solution is wrong (diverged)
    or ``V`` too small."""
    tot, n = 0.0, 0
    for i, x in enumerate(Xp):
        lin = _unmasked(problem, i, x, w)
        tot += float(np.sum(lin.e_meas**2))
        n += int(np.count_nonzero(~np.isnan(lin.residual)))
    return tot / max(n, 1)


# ------------------------------------------------------------------ outliers
def _sample_chi2(problem: GraphProblem, i: int, Xp: np.ndarray, w: np.ndarray):
    """(u² (T, nS), observed (T, nS), rows (nS,)): each sensor sample's squared whitened residual,
    whether it was observed, and each sensor's number of residual rows."""
    m = problem.model
    lin = _unmasked(problem, i, Xp, w)
    u2 = np.add.reduceat(lin.e_meas**2, m.r_start, axis=1)
    observed = ~np.isnan(lin.residual[:, m.r_start])
    rows = np.diff(np.append(m.r_start, m.nR))
    return u2, observed, rows


def detect_outliers(problem: GraphProblem, Xp_list: list[np.ndarray], w: np.ndarray,
                    rule: OutlierRejection, factor: float = 1.0) -> list[np.ndarray]:
    """Per trial a (T, nS) mask of the samples that fail the gate of :class:`OutlierRejection`
    (times ``factor``) at (Xp, w). ``problem`` holds all the data (nothing set aside); the robust
    noise level ``c_s`` of each sensor is pooled over the trials."""
    from scipy.stats import chi2 as _chi2

    m = problem.model
    if m.n_sensors == 0:
        return [np.zeros((x.shape[0], 0), dtype=bool) for x in Xp_list]
    per = [_sample_chi2(problem, i, x, w) for i, x in enumerate(Xp_list)]
    rows = per[0][2]
    gate = _chi2.isf(rule.tail, rows)
    med = _chi2.ppf(0.5, rows)
    u2_all = np.concatenate([u2 for u2, _, _ in per])
    obs_all = np.concatenate([o for _, o, _ in per])
    c = np.ones(m.n_sensors)
    for s in range(m.n_sensors):
        v = u2_all[obs_all[:, s], s]
        if v.size:
            c[s] = max(1.0, float(np.median(v)) / med[s])
    thr = factor * c * gate
    return [(u2 > thr[None, :]) & obs for u2, obs, _ in per]


# ------------------------------------------------------------------ model-free pre-screen
def _position_sensor_indices(model: KinematicModel) -> list[int]:
    return [i for i, s in enumerate(model.sensor_segments) if model.sensor[s] == SensorType.POSITION]


def spike_mask(P: np.ndarray, threshold: float = 4.0, rounds: int = 4, steps: bool = True) -> np.ndarray:
    """(T,) bool: the samples of one marker's trajectory ``P`` (T, 3) (NaN where missing) that
    are isolated spikes, without any model.

    Each sample is compared with the cubic through its two neighbours on either side,
    ``r_t = y_t - (-y_{t-2} + 4 y_{t-1} + 4 y_{t+1} - y_{t+2}) / 6`` (exact for any cubic motion;
    noise σ gives ``r`` a standard deviation of 1.37σ per coordinate). With ``s_j`` the robust
    scale (1.4826 · MAD) of coordinate j of ``r`` over the trial, a sample is a spike when
    ``z_t = ‖r_t / s‖ > threshold · √3`` and ``z_t`` is the largest within ±2 frames (a spike of
    size e leaves ``-2e/3`` on its neighbours). Flagged samples are removed and the test repeated
    (``rounds`` times at most), so neighbouring spikes are found one after the other. A step
    (a label swap's onset) flags the two frames around it (with ``steps=False`` two neighbouring
    frames flagged together are left alone)."""
    T = P.shape[0]
    missing = ~np.all(np.isfinite(P), axis=1)
    out = np.zeros(T, dtype=bool)
    if T < 5:
        return out
    for _ in range(rounds):
        Q = np.where((missing | out)[:, None], np.nan, P)
        r = np.full((T, 3), np.nan)
        r[2:-2] = Q[2:-2] - (-Q[:-4] + 4.0 * Q[1:-3] + 4.0 * Q[3:-1] - Q[4:]) / 6.0
        ok = np.all(np.isfinite(r), axis=1)
        if ok.sum() < 10:
            break
        scale = 1.4826 * np.median(np.abs(r[ok] - np.median(r[ok], axis=0)), axis=0)
        if not np.all(scale > 0):
            break
        z = np.zeros(T)
        z[ok] = np.sqrt(np.sum((r[ok] / scale) ** 2, axis=1))
        zp = np.pad(z, 2)
        local_max = np.max(np.stack([zp[i:i + T] for i in range(5)]), axis=0)
        new = (z > threshold * np.sqrt(3.0)) & (z >= local_max)
        if not steps:
            pair = new[1:] & new[:-1]
            new[1:] &= ~pair
            new[:-1] &= ~pair
        if not new.any():
            break
        out |= new
    return out


def _predict(V: np.ndarray, gaps: np.ndarray, order: int) -> np.ndarray:
    """Prediction of each row of ``V`` (n, 3) from the rows before it: the previous one
    (``order`` 1) or the line through the previous two, gap-aware (``order`` 2)."""
    p = np.full_like(V, np.nan)
    if len(V) > 1:
        p[1:] = V[:-1]
    if order == 2 and len(V) > 2:
        p[2:] = V[1:-1] + (V[1:-1] - V[:-2]) * (gaps[2:] / gaps[1:-1])[:, None]
    return p


def swapped_stretches(Pa: np.ndarray, Pb: np.ndarray, threshold: float = 6.0,
                      switch_cost: float = 0.25, stay_cost: float = 0.005) -> np.ndarray:
    """(T,) bool: the frames in which two markers' labels are exchanged, relative to the
    labelling of the majority of frames, without any model.

    ``Pa``, ``Pb`` (T, 3), NaN where missing. A swap flips the sign of ``d = y_a - y_b`` while
    the markers themselves move on continuously. Over the frames where both are seen, a
    two-state Viterbi path σ_t ∈ {kept, exchanged} minimises

        Σ_t min(‖σ_t d_t - p_t‖², c_t²) / c_t²  +  switch_cost · #switches  +  stay_cost · #exchanged,

    ``p_t`` the prediction of σ_t d_t from the frames before (the previous frame, or the line
    through the previous two, whichever predicts these two markers better: its median error
    times ``threshold`` is ``c``, grown with the gap to the last frame seen). A switch is
    allowed only where the exchange is unambiguous: each marker lands within ``c/2`` of the
    other's prediction, and the markers are further than ``c`` apart. Capped costs make a
    single spike unable to pay for a switch; the small cost of staying exchanged ends false
    stretches."""
    T = Pa.shape[0]
    out = np.zeros(T, dtype=bool)
    d = Pa - Pb
    valid = np.flatnonzero(np.all(np.isfinite(d), axis=1))
    if valid.size < 10:
        return out
    a, b, v = Pa[valid], Pb[valid], d[valid]
    gaps = np.r_[1.0, np.diff(valid).astype(float)]
    best: tuple[float, int, np.ndarray, np.ndarray] | None = None
    for order in (1, 2):
        pa, pb = _predict(a, gaps, order), _predict(b, gaps, order)
        err = np.concatenate([np.linalg.norm(x - px, axis=1)[2:] / gaps[2:] ** order
                              for x, px in ((a, pa), (b, pb))])
        c1 = threshold * float(np.median(err))
        if best is None or c1 < best[0]:
            best = (c1, order, pa, pb)
    assert best is not None
    c1, order, pa, pb = best
    if not c1 > 0:
        return out
    pv = pa - pb
    c2 = (c1 * gaps**order) ** 2
    keep = np.minimum(np.sum((v - pv) ** 2, axis=1), c2) / c2
    flip = np.minimum(np.sum((v + pv) ** 2, axis=1), c2) / c2
    with np.errstate(invalid="ignore"):
        allow = ((np.sum((a - pb) ** 2, axis=1) < c2 / 4) & (np.sum((b - pa) ** 2, axis=1) < c2 / 4)
                 & (np.minimum(np.linalg.norm(v, axis=1), np.linalg.norm(pv, axis=1)) > c1))
    keep[:order] = 0.0
    flip[:order] = 1.0
    allow[:order] = False
    switch = np.where(allow, switch_cost, np.inf)
    n = len(v)
    state = two_state_viterbi(keep, flip, switch, float(stay_cost))
    if state.sum() > n / 2:
        state = 1 - state
    # a frame where one of the two is missing takes the state of the last frame both were seen
    last = np.maximum.accumulate(np.where(np.isin(np.arange(T), valid), np.arange(T), -1))
    pos_in_valid = np.searchsorted(valid, np.maximum(last, 0))
    out[:] = (last >= 0) & state.astype(bool)[np.minimum(pos_in_valid, n - 1)]
    out[valid[-1] + 1:] = False
    return out


def prescreen(model: KinematicModel, Y: np.ndarray, rule: OutlierRejection | None = None,
              neighbours: int = 3) -> tuple[np.ndarray, list[tuple[int, int, int]]]:
    """Model-free screen of one trial's marker data ``Y`` (T, nY): ``(mask (T, n_sensors), swaps)``.

    First every marker's isolated spikes (:func:`spike_mask`); then, on the data without them,
    label swaps between each marker and its ``neighbours`` nearest markers (median positions;
    :func:`swapped_stretches`): both markers of a swapped stretch are masked; last, spikes
    again on what is left. ``swaps`` lists ``(sensor a, sensor b, frames exchanged)``. Only
    position sensors are screened (orientation sensors and goniometers are left to the model
    gate)."""
    rule = rule or OutlierRejection()
    T = Y.shape[0]
    mask = np.zeros((T, model.n_sensors), dtype=bool)
    pos = _position_sensor_indices(model)
    if not pos or T < 10:
        return mask, []
    P = {i: Y[:, model.sensor_y_rows(i)] for i in pos}
    spikes = {i: spike_mask(P[i], rule.spike_threshold, steps=False) for i in pos}
    clean = {i: np.where(spikes[i][:, None], np.nan, P[i]) for i in pos}
    swaps: list[tuple[int, int, int]] = []
    if len(pos) >= 2:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # a marker never seen: NaN median
            centre = np.array([np.nanmedian(P[i], axis=0) for i in pos])
        dist = np.linalg.norm(centre[:, None, :] - centre[None, :, :], axis=2)
        dist[np.isnan(dist)] = np.inf
        np.fill_diagonal(dist, np.inf)
        pairs = sorted({(min(x, y), max(x, y)) for x in range(len(pos))
                        for y in np.argsort(dist[x])[:neighbours] if np.isfinite(dist[x, y])})
        for x, y in pairs:
            ia, ib = pos[x], pos[int(y)]
            # on the data without spikes (a spike can hide a switch) and as measured (removing
            # the spikes can leave a gap across which the switch is not clear); without spikes
            # in either marker the two are the same data
            st = swapped_stretches(P[ia], P[ib], rule.swap_threshold)
            if spikes[ia].any() or spikes[ib].any():
                st |= swapped_stretches(clean[ia], clean[ib], rule.swap_threshold)
            if st.any():
                mask[st, ia] = True
                mask[st, ib] = True
                swaps.append((ia, ib, int(st.sum())))
    for i in pos:
        rest = np.where(mask[:, i][:, None], np.nan, P[i])
        mask[:, i] |= spikes[i] | spike_mask(rest, rule.spike_threshold)
        mask[:, i] &= np.all(np.isfinite(P[i]), axis=1)
    return mask, swaps


# ------------------------------------------------------------------ who takes the blame
#: Hypotheses tried per frame at most by :func:`reassign_blame`.
MAX_HYPOTHESES = 64


def _frame_data(problem: GraphProblem, Y: np.ndarray, drops: list[tuple[int, ...]]):
    """Frames ``Y`` (n, nY) (one row per candidate) with row r's sensors ``drops[r]`` set to
    missing, and their measurement whitening, for :func:`_frame_cost` (the same for every
    state tried)."""
    m = problem.model
    Y = Y.copy()
    for r, S in enumerate(drops):
        for s in S:
            Y[r, m.sensor_y_rows(s)] = np.nan
    return Y, problem.whitening(Y)


def _whitening_rows(whitening, rows: np.ndarray):
    """The rows ``rows`` of a whitening from :meth:`GraphProblem.whitening`."""
    scale, M = whitening
    return (None if scale is None else scale[rows], None if M is None else M[rows])


@dataclass(eq=False)
class _FrameLinks:
    """What holds a candidate's frame in place besides its measurements, one row per candidate:
    the neighbouring frames' states ``prev`` / ``nxt`` (n, nPa) (any finite state where
    ``has_prev`` / ``has_next`` (n,) is False) and ``first`` (n,): the frame is its trial's first
    (its prior applies)."""

    prev: np.ndarray
    has_prev: np.ndarray
    nxt: np.ndarray
    has_next: np.ndarray
    first: np.ndarray

    def __getitem__(self, rows: np.ndarray) -> _FrameLinks:
        return _FrameLinks(self.prev[rows], self.has_prev[rows], self.nxt[rows], self.has_next[rows],
                           self.first[rows])


def _brownian_pairs(problem: GraphProblem, a: np.ndarray, b: np.ndarray, jacobian: bool):
    """Whitened Brownian residuals ``L_Q⁻¹ (b_r ⊖ a_r)`` (n, nPa) of stacked pairs of states
    ``a``, ``b`` (n, nPa) (:meth:`GraphProblem.brownian` on the interleaved sequence
    a_0, b_0, a_1, b_1, …, every other link), and with ``jacobian`` the blocks on δa and δb
    (n, nPa, nPa)."""
    seq = np.empty((2 * a.shape[0], a.shape[1]))
    seq[0::2], seq[1::2] = a, b
    out = problem.brownian(seq, jacobian)
    if not jacobian:
        return out[0::2]
    return out[0][0::2], out[1][0::2], out[2][0::2]


def _frame_cost(problem: GraphProblem, x: np.ndarray, w: np.ndarray, data, links: _FrameLinks,
                jacobian: bool):
    """Whitened residuals e (n, nR + 3 nPa) (and Jacobians on δx (n, nR + 3 nPa, nPa)) of n
    candidates, each one frame alone at its state x[r] (n, nPa): its measurements ``data``
    (:func:`_frame_data`: the frame without the samples left out), the Brownian links to the
    neighbouring frames (held at ``links``) and, on a trial's first frame, the prior. A term a
    candidate does not have (no previous frame, no next frame, not the first frame) is zero rows,
    so ``½‖e_r‖²`` is that frame's cost."""
    Y, whitening = data
    lin = problem.evaluate_block(Y, whitening, x, w, jacobian, robust=False)
    es = [lin.e_meas]
    As = [lin.A_meas] if jacobian else []
    n, npa = x.shape
    if npa:
        # the link from the previous frame, on δx as the second of the pair; to the next frame,
        # on δx as the first
        for other, has, x_is_b in ((links.prev, links.has_prev, True), (links.nxt, links.has_next, False)):
            a, b = (other, x) if x_is_b else (x, other)
            out = _brownian_pairs(problem, a, b, jacobian)
            e = out[0] if jacobian else out
            es.append(np.where(has[:, None], e, 0.0))
            if jacobian:
                As.append(np.where(has[:, None, None], out[2] if x_is_b else out[1], 0.0))
        e_c = np.zeros((n, npa))
        A_c = np.zeros((n, npa, npa))
        for r in np.flatnonzero(links.first):  # one per trial's first frame: few
            e_c[r] = problem.prior_terms(x[r], w)[1]
            if jacobian:
                A_c[r] = problem.prior_jacobians(x[r], w)[1]
        es.append(e_c)
        if jacobian:
            As.append(A_c)
    e = np.concatenate(es, axis=1)
    return (e, np.concatenate(As, axis=1)) if jacobian else (e, None)


def _lstsq_rows(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per row the minimum-norm least-squares solution of ``A_r x = b_r``: A (n, m, k), b (n, m)
    -> (n, k), by SVD with ``np.linalg.lstsq``'s cut-off (singular values up to
    ``eps · max(m, k) · σ_max`` are zero)."""
    U, sv, Vt = np.linalg.svd(A, full_matrices=False)
    cut = np.finfo(float).eps * max(A.shape[1], A.shape[2]) * sv[:, :1]
    inv = np.divide(1.0, sv, out=np.zeros_like(sv), where=sv > cut)
    c = np.einsum("nmk,nm->nk", U, b) * inv
    return np.einsum("nkj,nk->nj", Vt, c)


def _half_norm2(e: np.ndarray) -> np.ndarray:
    """½‖e_r‖² per row of e (n, m)."""
    return 0.5 * np.einsum("nm,nm->n", e, e)


def _solve_frame(problem: GraphProblem, w: np.ndarray, data, links: _FrameLinks, X_start: np.ndarray,
                 iterations: int = 15) -> tuple[np.ndarray, np.ndarray]:
    """Each candidate's frame state minimising its :func:`_frame_cost` from its start
    ``X_start`` (n, nPa), and that cost ½‖e‖² (n,): Gauss-Newton, vectorised over candidates.

    Per candidate and iteration: the step ``dx = argmin ‖A dx + e‖`` (:func:`_lstsq_rows`), then
    backtracking ``x ⊕ s·dx``, ``s = 1, ½, …`` (at most 20 trials) to the first ``F_new ≤ F``
    (finite); a candidate stops when no trial is accepted, when the accepted decrease is at most
    ``1e-9 · max(1, F)``, or after ``iterations``; a stopped candidate is not evaluated again."""
    x = np.array(X_start, dtype=float, copy=True)
    with np.errstate(all="ignore"):
        F = _half_norm2(_frame_cost(problem, x, w, data, links, False)[0])
        if not problem.nPa:
            return x, F  # nothing to move: the step is empty
        active = np.ones(x.shape[0], dtype=bool)
        for _ in range(iterations):
            a = np.flatnonzero(active)
            if not a.size:
                break
            data_a = (data[0][a], _whitening_rows(data[1], a))
            links_a = links[a]
            e, A = _frame_cost(problem, x[a], w, data_a, links_a, True)
            finite = np.isfinite(e).all(axis=1) & np.isfinite(A).all(axis=(1, 2))
            dx = np.zeros((a.size, problem.nPa))
            if finite.any():
                dx[finite] = _lstsq_rows(A[finite], -e[finite])
            x_new, F_new = x[a].copy(), np.full(a.size, np.inf)
            moved = np.zeros(a.size, dtype=bool)
            s = np.ones(a.size)
            pend = np.flatnonzero(finite)  # a non-finite Jacobian: no step (the candidate stops)
            for _ in range(20):
                if not pend.size:
                    break
                xt = problem.retract_frame(x[a[pend]], s[pend, None] * dx[pend])
                sub = a[pend]
                Ft = _half_norm2(_frame_cost(problem, xt, w, (data[0][sub], _whitening_rows(data[1], sub)),
                                             links[sub], False)[0])
                ok = np.isfinite(Ft) & (Ft <= F[sub])
                x_new[pend[ok]], F_new[pend[ok]], moved[pend[ok]] = xt[ok], Ft[ok], True
                s[pend[~ok]] *= 0.5
                pend = pend[~ok]
            mv = np.flatnonzero(moved)
            done = F[a[mv]] - F_new[mv] <= 1e-9 * np.maximum(1.0, F[a[mv]])
            x[a[mv]], F[a[mv]] = x_new[mv], F_new[mv]
            active[a[~moved]] = False
            active[a[mv[done]]] = False
    return x, F


#: Candidates (frame, set, start) solved per call of :func:`_solve_frame` at most: memory stays
#: bounded (the Jacobians are (n, nR + 3 nPa, nPa)).
BLAME_BATCH = 4096


@dataclass(eq=False)
class _BlameSets:
    """The sets of samples tried in one wave, one row per (trial, frame, set): ``trial``,
    ``frame`` (n,), ``drops`` (the sets) and ``penalty`` (n,) ``½ Σ_{s∈S} χ²_{n_s}(1 - tail)``."""

    trial: np.ndarray
    frame: np.ndarray
    drops: list[tuple[int, ...]]
    penalty: np.ndarray


def _solve_sets(problem: GraphProblem, Xp_list: list[np.ndarray], w: np.ndarray,
                sets: _BlameSets) -> tuple[np.ndarray, np.ndarray]:
    """Per set its frame's state (n, nPa) and cost F (n,) with the set left out: the lowest over
    the starts (the frame's current state, then the previous and the next frame's; the first
    lowest wins; ``F = inf`` and the current state if none is finite). All candidates are solved
    together by :func:`_solve_frame`, :data:`BLAME_BATCH` at a time."""
    n, npa = sets.frame.size, problem.nPa
    T = np.array([Xp_list[i].shape[0] for i in sets.trial], dtype=np.int64)
    cur = np.stack([Xp_list[i][t] for i, t in zip(sets.trial, sets.frame)]) if n else np.zeros((0, npa))
    has_prev, has_next = sets.frame > 0, sets.frame < T - 1
    prev = np.stack([Xp_list[i][t - 1] if t > 0 else Xp_list[i][t] for i, t in zip(sets.trial, sets.frame)]) if n else cur
    nxt = np.stack([Xp_list[i][t + 1] if t < T_i - 1 else Xp_list[i][t]
                    for i, t, T_i in zip(sets.trial, sets.frame, T)]) if n else cur
    Y = np.stack([problem.Ys[i][t] for i, t in zip(sets.trial, sets.frame)]) if n else np.zeros((0, problem.model.nY))
    # candidates: every set from its current state, then from each neighbour's
    owner = np.concatenate([np.arange(n), np.flatnonzero(has_prev), np.flatnonzero(has_next)])
    X_start = np.concatenate([cur, prev[has_prev], nxt[has_next]])
    order = np.argsort(owner, kind="stable")  # a set's candidates together, in start order
    owner, X_start = owner[order], X_start[order]
    links_all = _FrameLinks(prev, has_prev, nxt, has_next, sets.frame == 0)
    drops = sets.drops
    X_end = np.empty_like(X_start)
    F_end = np.empty(owner.size)
    for lo in range(0, owner.size, BLAME_BATCH):
        c = owner[lo:lo + BLAME_BATCH]
        data = _frame_data(problem, Y[c], [drops[r] for r in c])
        X_end[lo:lo + BLAME_BATCH], F_end[lo:lo + BLAME_BATCH] = _solve_frame(problem, w, data, links_all[c],
                                                                              X_start[lo:lo + BLAME_BATCH])
    best_x, best_F = cur.copy(), np.full(n, np.inf)
    for k in range(owner.size):  # in start order: strictly lower replaces (the first lowest wins)
        r = owner[k]
        if F_end[k] < best_F[r]:
            best_x[r], best_F[r] = X_end[k], F_end[k]
    return best_x, best_F


def _blame_frames(problem: GraphProblem, masks: list[np.ndarray]) -> list[np.ndarray]:
    """Per trial the frames :func:`reassign_blame` re-solves: where a sensor other than a marker
    was flagged."""
    m = problem.model
    is_pos = np.array([m.sensor[s] == SensorType.POSITION for s in m.sensor_segments], dtype=bool)
    return [np.flatnonzero((mk & ~is_pos[None, :]).any(axis=1)) for mk in masks]


def _reassign(problem: GraphProblem, Xp_list: list[np.ndarray], w: np.ndarray, masks: list[np.ndarray],
              frames: list[np.ndarray], rule: OutlierRejection, prune: bool = True) -> tuple[list[np.ndarray], int]:
    """:func:`reassign_blame` on the given frames (per trial, (k,) frame indices).

    Each frame's sets are in the order of the one-at-a-time search (size, then
    ``itertools.combinations`` order); wave ``j`` solves every frame's ``j``-th set at once
    (:func:`_solve_sets`) and then judges them, so each frame sees its sets in that order and the
    winner is the first lowest score among those whose kept samples pass the gate. With
    ``prune``, a set whose penalty reaches its frame's best score so far is not solved (its
    score ``F + penalty``, ``F ≥ 0``, cannot be lower): the sets solved are those of the
    one-at-a-time search, and the answer is that of ``prune=False``."""
    from itertools import combinations

    from scipy.stats import chi2 as _chi2

    m = problem.model
    rows = np.diff(np.append(m.r_start, m.nR))
    gate = _chi2.isf(rule.tail, rows)
    out = [mk.copy() for mk in masks]
    # the frames to judge: (trial, frame, current set, observed samples, the sets to try)
    todo = []
    for i, (Xp, mk) in enumerate(zip(Xp_list, masks)):
        if not len(frames[i]):
            continue
        observed = _sample_chi2(problem, i, Xp, w)[1]
        for t in (int(f) for f in frames[i]):
            cur = tuple(int(s) for s in np.flatnonzero(mk[t]))
            obs = [int(s) for s in np.flatnonzero(observed[t])]
            hyps = [S for k in range(1, len(cur) + 1) for S in combinations(obs, k)]
            if len(hyps) > MAX_HYPOTHESES or not hyps:
                continue
            todo.append((i, t, cur, obs, hyps))
    best: list[tuple[int, ...] | None] = [None] * len(todo)
    best_score = np.full(len(todo), np.inf)
    for k in range(max((len(f[4]) for f in todo), default=0)):
        owner, drops, penalties = [], [], []
        for j, (i, t, cur, obs, hyps) in enumerate(todo):
            if k >= len(hyps):
                continue
            S = hyps[k]
            penalty = 0.5 * float(np.sum(gate[list(S)]))
            if prune and penalty >= best_score[j]:
                continue  # its score F + penalty (F >= 0) cannot be lower
            owner.append(j)
            drops.append(S)
            penalties.append(penalty)
        if not owner:
            continue
        own = np.array(owner, dtype=np.int64)
        sets = _BlameSets(np.array([todo[j][0] for j in owner], dtype=np.int64),
                          np.array([todo[j][1] for j in owner], dtype=np.int64), drops,
                          np.array(penalties))
        x, F = _solve_sets(problem, Xp_list, w, sets)
        # the gate on the kept samples, at the state found, with the frame's full data
        Y = np.stack([problem.Ys[todo[j][0]][todo[j][1]] for j in owner])
        lin = problem.evaluate_block(Y, problem.whitening(Y), x, w, False, robust=False)
        u2 = np.add.reduceat(lin.e_meas**2, m.r_start, axis=1)
        for r, j in enumerate(own):
            S = drops[r]
            kept = [s for s in todo[j][3] if s not in S]
            if kept and np.any(u2[r, kept] > gate[kept]):
                continue
            score = F[r] + sets.penalty[r]
            if score < best_score[j]:
                best[j], best_score[j] = S, score
    changed = 0
    for j, (i, t, cur, _, _) in enumerate(todo):
        S_best = best[j]
        if S_best is not None and set(S_best) != set(cur):
            out[i][t] = False
            out[i][t, list(S_best)] = True
            changed += 1
    return out, changed


def reassign_blame(problem: GraphProblem, Xp_list: list[np.ndarray], w: np.ndarray,
                   masks: list[np.ndarray], rule: OutlierRejection,
                   prune: bool = True) -> tuple[list[np.ndarray], int]:
    """Frame by frame, whether another choice of outliers explains the frame better.

    A frame's samples can conflict in more than one way: with a loose motion prior a pose can
    follow a bad marker, and then the orientation sensors, not the marker, fail the gate. In
    each frame where a sensor other than a marker was flagged, every set ``S`` of at most as
    many of that frame's observed samples is tried: the frame's state alone is solved with
    ``S`` left out (:func:`_solve_frame`: its measurements, the Brownian links to its
    neighbours held fixed, the prior on the first frame; from the current state and from each
    neighbour's) and scored by that cost plus ``½ χ²_{n_s}(1 - tail)`` per sample left out (a
    sample left out costs what an inlier at the gate would). The lowest score wins if the
    samples it keeps pass the gate; with ``prune`` a set whose penalty alone reaches the best
    score so far is not solved (its score cannot be lower, so the answer is that of trying every
    set, ``prune=False``). All (frame, set, start) candidates of a wave are solved in one
    vectorised Gauss-Newton (:func:`_reassign`); the answer is that of solving them one at a
    time (``tests/test_contamination.py``). ``problem`` is the data with nothing flagged.
    Returns the new masks and the number of frames changed."""
    return _reassign(problem, Xp_list, w, masks, _blame_frames(problem, masks), rule, prune)


def _without(problem: GraphProblem, masks: list[np.ndarray], robust: RobustLoss | None) -> GraphProblem:
    """The problem with the masked samples treated as missing data and the given robust loss."""
    m = problem.model
    Ys = []
    for Y, mk in zip(problem.Ys, masks):
        Y = Y.copy()
        for s in np.flatnonzero(mk.any(axis=0)):
            Y[np.ix_(mk[:, s], np.arange(m.sensor_y_rows(int(s)).start, m.sensor_y_rows(int(s)).stop))] = np.nan
        Ys.append(Y)
    out = replace(problem, Ys=Ys, robust=robust)
    out._whiten = [out._measurement_whitening(Y) for Y in Ys]
    return out


def periodic_hinges(model: KinematicModel) -> np.ndarray:
    """(nX,) bool: the hinge angles whose segment carries no goniometer. The measurements depend
    on them only through rotations, which repeat every 2π (the smoother unwraps them;
    :func:`mocap_graph.validation.state_errors` scores them modulo 2π)."""
    seg_of = np.repeat(np.arange(model.n_segments), model.x_size)
    return (model.joint[seg_of] == JointType.HINGE) & (model.sensor[seg_of] != SensorType.GONIOMETER)


def _hinge_columns(problem: GraphProblem) -> np.ndarray:
    """Columns of Xp holding :func:`periodic_hinges`."""
    return np.flatnonzero(periodic_hinges(problem.model)[problem.p_idx])


def _unwrap(problem: GraphProblem, Xp_list: list[np.ndarray]) -> tuple[list[np.ndarray], bool]:
    """Remove 2π jumps between consecutive frames of hinge angles (first frame kept).

    The measurements are 2π-periodic in such an angle, and every jump |Δ| > π replaced by
    Δ - 2πk lowers the Brownian term: the objective can only decrease. A weak motion prior lets a
    solver wander onto such jumps, from which no local step returns."""
    cols = _hinge_columns(problem)
    if cols.size == 0:
        return Xp_list, False
    out, changed = [], False
    for X in Xp_list:
        if X.shape[0] < 2:
            out.append(X)
            continue
        U = X.copy()
        U[:, cols] = np.unwrap(X[:, cols], axis=0)
        if not np.array_equal(U, X):
            changed = True
        out.append(U)
    return out, changed


# ------------------------------------------------------------------ the solve
STOP_REL_TOL = "Gauss-Newton model decrease below rel_tol"
STOP_NO_DESCENT = "no descent along the Gauss-Newton direction (a local minimum)"
STOP_MAX_ITER = "iteration cap"
STOP_UNWRAPPED = "hinge angles unwrapped after the last descent"
#: descents at most per solve between which hinge angles are unwrapped (:meth:`_Run._descend`)
UNWRAP_ROUNDS = 8


def _check_X_init(problem: GraphProblem, X_init) -> None:
    m = problem.model
    if len(X_init) != problem.n_trials:
        raise DataShapeError(f"X_init has {len(X_init)} trajectories, there are {problem.n_trials} trials")
    for i, (X, Y) in enumerate(zip(X_init, problem.Ys)):
        X = np.asarray(X)
        if X.shape != (Y.shape[0], m.nX):
            raise DataShapeError(f"X_init[{i}] has shape {X.shape}, expected {(Y.shape[0], m.nX)} "
                                 f"(frames, nX) for trial {i}")
        bad = np.argwhere(~np.isfinite(X))
        if bad.size:
            t, j = (int(v) for v in bad[0])
            raise DataShapeError(f"X_init[{i}] is not finite at frame {t}, entry {m.state_names[j]!r} "
                                 f"({X[t, j]!r}): a starting point must be a real state")


def solve_problem(problem: GraphProblem, config: SmootherConfig | None = None,
                  X_init: list[np.ndarray] | None = None, w_init=None) -> SmootherResult:
    """Solve ``problem`` (see :class:`SmootherConfig` for the starts and :class:`OutlierRejection`
    for the rounds), then marginals; every doubt goes to ``SmootherResult.warnings`` and, with
    ``config.warn``, to a :class:`~mocap_graph.errors.MocapGraphWarning`."""
    cfg = config or SmootherConfig()
    notes: list[str] = []
    failed: dict[str, str] = {}
    full = problem
    with single_threaded_blas():
        t0 = time.perf_counter()
        screened = [np.zeros((Y.shape[0], problem.model.n_sensors), dtype=bool) for Y in problem.Ys]
        swaps: list[list[tuple[int, int, int]]] = [[] for _ in problem.Ys]
        if cfg.outliers is not None and cfg.outliers.prescreen:
            for i, Y in enumerate(problem.Ys):
                screened[i], swaps[i] = prescreen(problem.model, Y, cfg.outliers)
            if any(mk.any() for mk in screened):
                problem = _without(full, screened, full.robust)  # the screened samples are missing data
        if X_init is not None:
            _check_X_init(problem, X_init)
            Xp, w = problem.initial_values(X_init, w_init)
            if w_init is None and problem.nWa:
                w = np.asarray(X_init[0])[-1, problem.w_idx].copy()
            starts = [_Start("given", Xp, w)]
        else:
            starts, failed = _candidate_starts(problem, STARTS if cfg.init == "auto" else (cfg.init,), cfg.overlap)
            for name, why in failed.items():
                notes.append(f"the {name!r} start could not be made ({why}); it was left out")
        if not starts:
            raise OptionError("no starting point could be made: " + "; ".join(failed.values()))
        masks = [np.zeros((Y.shape[0], problem.model.n_sensors), dtype=bool) for Y in problem.Ys]
        work = problem if cfg.robust is problem.robust else replace(problem, robust=cfg.robust)
        if cfg.outliers is not None:
            # set aside gross errors before any solve, at the start that fits best (objective
            # without robust loss on everything: a 1e12 glitch would dominate any other measure)
            first = min(starts, key=lambda s: _safe_objective(problem, s))
            masks = detect_outliers(problem, first.Xp, first.w, cfg.outliers, cfg.outliers.screen_factor)
            if any(mk.any() for mk in masks):
                work = _without(problem, masks, cfg.robust)
        scored = sorted(((_safe_objective(work, s), s) for s in starts), key=lambda fs: fs[0])
        if not np.isfinite(scored[0][0]):
            raise OptionError("the objective is not finite at any starting point ("
                              + ", ".join(s.name for _, s in scored) + "): check the priors and the data")
        start_objectives = {s.name: float(F) for F, s in scored}
        t_init = time.perf_counter() - t0
        t1 = time.perf_counter()
        best = scored[0][1]
        run = _Run(problem, cfg, work, masks)
        run.solve(best.Xp, best.w)
        winner = best.name
        chi2 = measurement_chi2(run.work, run.Xp, run.w)
        restarts: list[dict] = []
        if X_init is None and cfg.restart and chi2 > cfg.divergence_chi2:
            first_F, first_chi2 = run.F, chi2
            tried = {s.name for _, s in scored}
            more, more_failed = _candidate_starts(problem, [n for n in STARTS if n not in tried], cfg.overlap)
            failed.update(more_failed)
            others = scored[1:] + sorted(((_safe_objective(run.work, s), s) for s in more), key=lambda fs: fs[0])
            for _, other in others:
                alt = _Run(problem, cfg, run.work, run.masks)
                alt.solve(other.Xp, other.w, outlier_rounds=False)
                chi2_o = measurement_chi2(alt.work, alt.Xp, alt.w)
                restarts.append({"init": other.name, "objective": alt.F, "chi2": chi2_o,
                                 "first_objective": first_F, "first_chi2": first_chi2})
                if cfg.verbose:
                    print(f"  smoother: chi2 per row {first_chi2:.3g} > {cfg.divergence_chi2:g}: tried the "
                          f"{other.name!r} start, objective {first_F:.6g} -> {alt.F:.6g}", file=sys.stderr)
                if alt.F < run.F:
                    alt.history = run.history + alt.history
                    run, winner, chi2 = alt, other.name, chi2_o
            if winner != best.name:
                notes.append(f"the solution from the {best.name!r} start fitted far worse than the noise "
                             f"model (χ² per observed row {first_chi2:.3g} > {cfg.divergence_chi2:g}): "
                             f"solved from the other starts, the {winner!r} start won (χ² {chi2:.3g})")
        gradient_norm = _gradient_norm(run.work, run.Xp, run.w)
        constants_info = {"method": "map"}
        if cfg.constants == "marginal" and run.work.nPa and run.work.nWa:
            constants_info = _to_marginal_mode(run, notes)
        prior_z = constants_prior_z(run.work, run.w)
        conflict = [n for n, z in prior_z.items() if abs(z) > cfg.prior_conflict_z]
        if conflict:
            farthest = sorted(conflict, key=lambda n: -abs(prior_z[n]))
            notes.append(f"{len(conflict)} constant(s) ended more than {cfg.prior_conflict_z:g} prior standard "
                         "deviations from their prior mean (most: " + ", ".join(f"{n} {prior_z[n]:+.1f}" for n in farthest[:4])
                         + "): the data and the prior disagree (a prior mean far from this subject, such as "
                         "0 for a length, or a prior narrower than the calibration's real uncertainty), or the "
                         "sensors do not determine these constants and the answer went to another configuration "
                         "(with one marker on a segment: a folded or mirrored limb; check the joint angles); see "
                         "info['constants_prior_z'] and SmootherConfig.prior_conflict_z")
        t_solve = time.perf_counter() - t1
        t2 = time.perf_counter()
        result = _finish(run.work, run.Xp, run.w, run.F, cfg, run.history, run.converged)
        result.timings.update({"init": t_init, "solve": t_solve, "marginals": time.perf_counter() - t2})
        n_samples = sum(int(np.count_nonzero(_sample_chi2(full, i, x, run.w)[1])) for i, x in enumerate(run.Xp)) \
            if problem.model.n_sensors else 0
        all_masks = [mk | sc for mk, sc in zip(run.masks, screened)]
        n_out = sum(int(mk.sum()) for mk in all_masks)
        result.info.update({
            "restarts": restarts, "measurement_chi2": chi2, "start": winner,
            "start_objectives": start_objectives, "failed_starts": failed,
            "stop_reason": run.stop, "gradient_norm": gradient_norm, "constants": constants_info,
            "outliers": all_masks, "outlier_rounds": run.rounds, "n_outliers": n_out,
            "constants_prior_z": prior_z, "prior_conflict": conflict,
            "prescreened": screened, "swaps": swaps, "blame_changes": run.blame_changes,
        })
        if not run.converged and run.stop == STOP_UNWRAPPED:
            notes.insert(0, f"the smoother did not converge: hinge angles still jumped by 2π after "
                            f"{UNWRAP_ROUNDS} descents (unwrapped, the answer was not descended from "
                            "again); check the hinges' motion prior (R) against the data")
        elif not run.converged:
            notes.insert(0, f"the smoother did not converge: it stopped at the {run.stop} "
                            f"({cfg.max_iter} iterations) with the objective still falling by more than "
                            f"rel_tol={cfg.rel_tol:g} of itself; raise max_iter, or check the model and priors")
        if chi2 > cfg.divergence_chi2:
            notes.append(f"the fit is far worse than the noise model: measurement χ² per observed row "
                         f"{chi2:.3g} > {cfg.divergence_chi2:g} (residuals about {np.sqrt(chi2):.2g}x the "
                         "assumed noise): the model (tree, axes), the noise levels V or the data are wrong, "
                         "or every start led to a poor local minimum")
        if n_out:
            per_sensor = np.sum([mk.sum(axis=0) for mk in all_masks], axis=0)
            worst = np.argsort(-per_sensor)[:3]
            snames = problem.model.sensor_names()
            names = ", ".join(f"{snames[s]} ({int(per_sensor[s])})" for s in worst if per_sensor[s])
            notes.append(f"{n_out} of {n_samples} sensor samples ({100 * n_out / max(n_samples, 1):.2g}%) "
                         f"were treated as outliers and left out (most: {names}); see "
                         "SmootherResult.outliers; SmootherConfig(outliers=None) keeps every sample")
        if run.outliers_unsettled:
            notes.append(f"the outlier set was still changing after {run.rounds} rounds "
                         f"(OutlierRejection.max_rounds={cfg.outliers.max_rounds if cfg.outliers else 0})")
        result.info["warnings"] = notes
        if cfg.warn:
            for msg in notes:
                warnings.warn(msg, MocapGraphWarning, stacklevel=3)
        return result


def _to_marginal_mode(run: _Run, notes: list[str]) -> dict:
    """Move ``run``'s answer from the joint MAP to the constants' marginal mode
    (:func:`.marginal_mode.marginal_mode`); on failure keep the MAP and say so."""
    from .marginal_mode import marginal_mode

    F_map = run.F
    try:
        with np.errstate(all="ignore"):
            mm = marginal_mode(run.work, run.Xp, run.w, overlap=run.cfg.overlap)
            F = run.work.objective(mm.Xp, mm.w)
    except (np.linalg.LinAlgError, MocapGraphError) as exc:
        notes.append(f"the constants' marginal mode could not be computed ({exc}); the joint MAP is returned")
        return {"method": "map", "failed": str(exc)}
    names = [run.work.model.state_names[i] for i in run.work.w_idx]
    info = {"method": "marginal", "iterations": mm.iterations, "converged": mm.converged, "steps": mm.steps,
            "shift_se": {n: float(v) for n, v in zip(names, mm.shift_se)},
            "objective_map": F_map, "objective": float(F)}
    if not (mm.converged and np.isfinite(F) and np.all(np.isfinite(mm.w))):
        far = float(np.max(np.abs(mm.shift_se))) if mm.shift_se.size else 0.0
        worst = names[int(np.argmax(np.abs(mm.shift_se)))] if mm.shift_se.size else "-"
        notes.append(f"the constants' marginal mode did not converge ({mm.iterations} iterations, last step "
                     f"{mm.steps[-1] if mm.steps else float('nan'):.3g} standard errors, largest move {far:.3g} "
                     f"standard errors, {worst}); the joint MAP is returned")
        info["method"] = "map"
        return info
    run.Xp, run.w, run.F = mm.Xp, mm.w, float(F)
    return info


def constants_prior_z(problem: GraphProblem, w: np.ndarray) -> dict[str, float]:
    """Each constant's distance from its prior mean in prior standard deviations,
    ``(W ⊖ μ)_i / sqrt(C_ii)`` (``C = S0 + R`` on the constants, conditioned on the inactive
    entries, as the prior factor has it), by state name."""
    if not problem.nWa:
        return {}
    L = np.linalg.inv(problem.Lw_inv)  # C_ww = L Lᵀ
    sd = np.sqrt(np.sum(L * L, axis=1))
    z = problem.minus_w(np.asarray(w, float), problem.x0[problem.w_idx]) / sd
    names = problem.model.state_names
    return {names[i]: float(v) for i, v in zip(problem.w_idx, z)}


def _safe_objective(problem: GraphProblem, s: _Start) -> float:
    try:
        with np.errstate(all="ignore"):
            F = problem.objective(s.Xp, s.w)
    except (FloatingPointError, ValueError, np.linalg.LinAlgError):
        return float("inf")
    return F if np.isfinite(F) else float("inf")


class _Run:
    """One descent with its outlier rounds: the data ``base`` (nothing set aside), the current
    problem ``work`` (flagged samples missing, maybe a Huber loss), the masks, the solution."""

    def __init__(self, base: GraphProblem, cfg: SmootherConfig, work: GraphProblem, masks):
        self.base, self.cfg, self.work, self.masks = base, cfg, work, masks
        self.history: list[IterationRecord] = []
        self.Xp: list[np.ndarray] = []
        self.w = np.zeros(0)
        self.F = float("inf")
        self.converged = False
        self.stop = ""
        self.rounds = 0
        self.blame_changes = 0
        self.outliers_unsettled = False

    def _descend(self, Xp, w) -> None:
        """Gauss-Newton on ``work``, unwrapping 2π jumps of hinge angles before and after; an
        unwrapped answer is descended from again (at most :data:`UNWRAP_ROUNDS` descents: an
        answer the last unwrapping still moved is not converged, :data:`STOP_UNWRAPPED`)."""
        Xp, _ = _unwrap(self.work, Xp)
        for _ in range(UNWRAP_ROUNDS):
            Xp, w, F, hist, stop = _gauss_newton(self.work, self.cfg, Xp, w)
            self.history += hist
            Xp, changed = _unwrap(self.work, Xp)
            if not changed:
                break
            F = self.work.objective(Xp, w)
        else:
            stop = STOP_UNWRAPPED
        self.Xp, self.w, self.F, self.stop = Xp, w, F, stop
        self.converged = stop not in (STOP_MAX_ITER, STOP_UNWRAPPED)

    def solve(self, Xp, w, outlier_rounds: bool = True) -> None:
        """Descend from (Xp, w). With outlier rejection (:class:`OutlierRejection`), if any
        sample fails the gate at that solution (or was set aside at the start), start again from
        (Xp, w) with graduated robust losses — a Huber descent (convex), then a Cauchy descent
        (an error's cost bounded, so the solution stops bending towards it) — and then Gaussian
        descents without the samples that fail the gate, until that set stops changing. Clean
        data cost one descent and one test."""
        cfg = self.cfg
        rule = cfg.outliers
        self._descend(Xp, w)
        if rule is None or not outlier_rounds:
            return
        new = detect_outliers(self.base, self.Xp, self.w, rule)
        self.rounds = 1
        if not any(mk.any() for mk in new) and not any(mk.any() for mk in self.masks):
            self.masks = new
            return
        if cfg.robust is not None:
            self.work = _without(self.base, self.masks, cfg.robust)
            self._descend(Xp, w)
        else:
            self.work = _without(self.base, self.masks, RobustLoss("huber", rule.huber_scale))
            self._descend(Xp, w)
            self.work = _without(self.base, self.masks, RobustLoss("cauchy", rule.huber_scale))
            self._descend(self.Xp, self.w)
        settled = self._gaussian_rounds()
        for _ in range(2):  # who takes the blame: a marker rather than the sensors it pulled off
            masks, changed = reassign_blame(self.base, self.Xp, self.w, self.masks, rule)
            self.blame_changes += changed
            if not changed:
                break
            self.masks = masks
            self.work = _without(self.base, masks, cfg.robust)
            self._descend(self.Xp, self.w)
            settled = self._gaussian_rounds()
        settled = self._stretch_blame(settled)
        self.outliers_unsettled = not settled

    def _score(self) -> float:
        """The truncated-quadratic objective of the current answer: ``F`` of the inliers plus
        ``½ χ²_{n_s}(1 - tail)`` per sample left out (what an inlier at the gate costs)."""
        from scipy.stats import chi2 as _chi2

        m = self.base.model
        rule = self.cfg.outliers
        assert rule is not None
        gate = _chi2.isf(rule.tail, np.diff(np.append(m.r_start, m.nR)))
        return self.F + 0.5 * float(sum(np.sum(mk * gate[None, :]) for mk in self.masks))

    def _stretch_blame(self, settled: bool) -> bool:
        """Stretches of frames whose orientation sensors were flagged (a pose that followed a
        label swap for a while): the alternative — those sensors kept, the frames' markers left
        out — is solved too and kept if its truncated-quadratic objective (:meth:`_score`) is
        lower. Frame-by-frame reassignment (:func:`reassign_blame`) cannot do this: inside such
        a stretch every frame's neighbours follow the swap too."""
        m = self.base.model
        is_pos = np.array([m.sensor[s] == SensorType.POSITION for s in m.sensor_segments], dtype=bool)
        if is_pos.all() or not is_pos.any():
            return settled
        alt, any_run = [], False
        for mk in self.masks:
            hit = (mk & ~is_pos[None, :]).any(axis=1)
            # runs of at least 2 frames, a frame's gap of one bridged
            run = hit.copy()
            run[1:-1] |= hit[:-2] & hit[2:]
            keep_run = run & (np.r_[False, run[:-1]] | np.r_[run[1:], False])
            a = mk.copy()
            if keep_run.any():
                any_run = True
                a[keep_run] = is_pos[None, :]
            alt.append(a)
        if not any_run:
            return settled
        saved = (self.work, self.masks, self.Xp, self.w, self.F, self.stop, self.converged, list(self.history))
        score = self._score()
        self.masks = alt
        self.work = _without(self.base, alt, self.cfg.robust)
        self._descend(self.Xp, self.w)
        settled_alt = self._gaussian_rounds()
        if self._score() < score:
            self.blame_changes += 1
            return settled_alt
        self.work, self.masks, self.Xp, self.w, self.F, self.stop, self.converged, _ = saved
        return settled

    def _gaussian_rounds(self) -> bool:
        """Gaussian descents without the samples failing the gate until that set stops
        changing (at most ``max_rounds``); True when it settled."""
        cfg, rule = self.cfg, self.cfg.outliers
        assert rule is not None
        for _ in range(rule.max_rounds):
            new = detect_outliers(self.base, self.Xp, self.w, rule)
            self.rounds += 1
            if self.work.robust is cfg.robust and _same(new, self.masks):
                return True
            self.masks = new
            self.work = _without(self.base, new, cfg.robust)
            self._descend(self.Xp, self.w)
        return _same(detect_outliers(self.base, self.Xp, self.w, rule), self.masks)


def _same(a: list[np.ndarray], b: list[np.ndarray]) -> bool:
    return all(np.array_equal(x, y) for x, y in zip(a, b))


def model_decrease(chains: list[ConditionalChain | None], Rw: np.ndarray, dw: np.ndarray) -> float:
    """The decrease of ``F`` that the Gauss-Newton model predicts for its full step,
    ``½ gᵀ (JᵀJ)⁻¹ g = ½ (Σ_k ‖d_k‖² + ‖R_w δW‖²)``, from the conditionals of :func:`solve_linear`
    (elimination is an orthogonal transformation of the whitened system: the right-hand sides
    ``d`` of the conditionals carry exactly the part of the residual the step can remove).
    Zero at a stationary point; free, since the conditionals exist anyway."""
    d2 = sum(float(np.sum(ch.d**2)) for ch in chains if ch is not None)
    if dw.size:
        d2 += float(np.sum((Rw @ dw) ** 2))
    return 0.5 * d2


#: the nonmonotone search's watchdog (Chamberlain, Powell, Lemarechal and Pedersen 1982): when
#: ``WATCHDOG_WINDOWS * nonmonotone`` accepted iterations in a row have not lowered the lowest
#: ``F`` by at least ``WATCHDOG_PROGRESS`` times the model decrease of the step, the iterations
#: go back to the lowest iterate and the search there is monotone (docs/method.md,
#: 'Nonmonotone line search')
WATCHDOG_WINDOWS = 2
WATCHDOG_PROGRESS = 0.1


def _gauss_newton(problem: GraphProblem, cfg: SmootherConfig, Xp, w):
    """Gauss-Newton with a trust region per frame and a (non)monotone backtracking line search on
    ``F``; returns (Xp, w, F, history, stop reason) of the lowest iterate.

    Each iteration solves the Gauss-Newton system with every frame's Levenberg-Marquardt damping
    ``λ_t`` (:mod:`.trust_region`; ``cfg.frame_damping``): no frame is damped until the full
    step mispredicts its share of ``F``. A step ``s δ`` (s = 1, ½, ¼, …) is accepted when ``F``
    is at most the largest of the last ``cfg.nonmonotone`` accepted objectives (1: the plain
    monotone search; Grippo, Lampariello and Lucidi 1986) — while frames are damped, at most the
    current ``F`` (the gain ratios compare with it). The watchdog: with ``best`` the lowest ``F``
    so far and ``pred`` the model decrease of the step, a step makes progress when
    ``F_new < best - WATCHDOG_PROGRESS · pred``; after ``WATCHDOG_WINDOWS · nonmonotone``
    accepted steps in a row without progress the iterate goes back to the lowest one and the
    window restarts there (so the next step is monotone). Converged when the model decrease of the
    full step (:func:`model_decrease`) is at most ``rel_tol · max(1, |F|)`` and the full step
    changes ``F`` by no more than that; with frames damped, also no step along the undamped
    Gauss-Newton direction may lower ``F`` by more than that (such a step is taken and the
    iterations go on) (docs/method.md, 'Convergence')."""
    t1 = time.perf_counter()
    F = problem.objective(Xp, w)
    best_F, best_X, best_w = F, Xp, w
    recent = [F]
    since_best = 0  # accepted steps in a row without progress on the lowest F (the watchdog)
    history: list[IterationRecord] = []
    lam = [np.zeros(X.shape[0]) for X in Xp] if cfg.frame_damping and problem.nPa else None
    stop = STOP_REL_TOL if cfg.max_iter == 0 else STOP_MAX_ITER
    it = 0
    while it < cfg.max_iter:
        it += 1
        damped = lam is not None and any(L.any() for L in lam)
        kept: list | None = [] if damped else None  # the gains' Jacobians (needed when damped)
        dX, dw, chains, Rw = solve_linear(problem, Xp, w, damping=lam if damped else None, overlap=cfg.overlap,
                                          keep=kept)
        pred = model_decrease(chains, Rw, dw)
        acc = geodesic_acceleration(problem, Xp, w, dX, dw) if cfg.acceleration and not damped else None
        if acc is not None:
            aX, aw = acc
            size_d = np.sqrt(sum(float(np.sum(d**2)) for d in dX) + float(dw @ dw))
            size_a = np.sqrt(sum(float(np.sum(a**2)) for a in aX) + float(aw @ aw))
            if not 2.0 * size_a <= ACCEL_ALPHA * size_d:
                acc = None
        ref = F if damped else max(recent[-int(cfg.nonmonotone):])
        s, accepted, F_full, Xn, wn, Fn = _line_search(problem, cfg, Xp, w, dX, dw, acc, ref)
        if lam is not None and (damped or not F_full < F):
            before = [L.copy() for L in lam]
            update_damping(lam, frame_gains(problem, Xp, w, dX, dw, blocks=kept), F_full < F, max(1.0, abs(F)))
            regrown = any((b > a).any() for a, b in zip(before, lam))
        else:
            regrown = False
        tol = cfg.rel_tol * max(1.0, abs(best_F))
        if not accepted:
            if regrown:
                continue  # try again with the mispredicted frames damped
            stop_here = STOP_REL_TOL if pred <= tol else STOP_NO_DESCENT
            if not damped or it >= cfg.max_iter:
                stop = stop_here
                break
        else:
            change = max([float(np.abs(d).max()) if d.size else 0.0 for d in dX] + [float(np.abs(dw).max()) if dw.size else 0.0]) * s
            F_old = F
            Xp, w, F = Xn, wn, Fn
            recent.append(F)
            since_best = 0 if F < best_F - WATCHDOG_PROGRESS * pred else since_best + 1
            if F < best_F:
                best_F, best_X, best_w = F, Xp, w
            n_damped = int(sum(np.count_nonzero(L) for L in lam)) if damped and lam is not None else 0
            rec = IterationRecord(it, F, s, change, time.perf_counter() - t1, n_damped,
                                  restored=cfg.nonmonotone > 1 and since_best >= WATCHDOG_WINDOWS * cfg.nonmonotone)
            history.append(rec)
            if cfg.verbose:
                print(f"  smoother iteration {it:3d}: objective {F:.10g}  step {s:.3g}  model decrease {pred:.3g}  "
                      f"max change {change:.3g}  damped frames {n_damped}  {rec.seconds:.2f} s"
                      + ("  (back to the lowest iterate)" if rec.restored else ""), file=sys.stderr)
            if callable(cfg.callback):
                cfg.callback(rec)
            if rec.restored:
                # the watchdog: the steps that raised F have not led far enough below the lowest
                # iterate for two windows of the search: a cycle, not a curved valley; go back
                # there and search monotonically
                Xp, w, F = best_X, best_w, best_F
                recent, since_best = [F], 0
                continue
            # converged only when the model's full step gains nothing and does not hurt either:
            # a small decrease of F after a cut step, or in a stretch where the iterations slow
            # down, says nothing about the distance to the optimum (docs/method.md, 'Convergence')
            if not (pred <= tol and abs(F_full - F_old) <= tol):
                continue
            if not damped:
                stop = STOP_REL_TOL
                break
            if it >= cfg.max_iter:
                break
            stop_here = STOP_REL_TOL
        # frames are damped and the damped step has nothing left to give: neither may the
        # undamped direction (its solve and step count as an iteration)
        it += 1
        found, s, Xn, wn, Fn = _undamped_descent(problem, cfg, Xp, w, F - tol)
        if not found:
            stop = stop_here
            break
        Xp, w, F = Xn, wn, Fn
        recent.append(F)
        since_best = 0 if F < best_F - WATCHDOG_PROGRESS * pred else since_best + 1
        if F < best_F:
            best_F, best_X, best_w = F, Xp, w
        history.append(IterationRecord(it, F, s, 0.0, time.perf_counter() - t1, 0))
    return best_X, best_w, best_F, history, stop


def _undamped_descent(problem: GraphProblem, cfg: SmootherConfig, Xp, w, ref: float):
    """The undamped Gauss-Newton direction with the line search to ``F ≤ ref``: ``(found, s,
    Xn, wn, Fn)``."""
    dX, dw, _, _ = solve_linear(problem, Xp, w, overlap=cfg.overlap)
    s, found, _, Xn, wn, Fn = _line_search(problem, cfg, Xp, w, dX, dw, None, ref)
    return found, s, Xn, wn, Fn


def _line_search(problem: GraphProblem, cfg: SmootherConfig, Xp, w, dX, dw, acc, ref: float):
    """Backtracking along ``s δ`` (or the parabola ``s δ + ½ s² a`` with the geodesic
    acceleration ``acc``), s = 1, ½, …, ``cfg.max_halvings`` times at most, until ``F ≤ ref``.
    Returns ``(s, accepted, F of the full step (inf when not finite), Xn, wn, Fn)``."""
    s = 1.0
    F_full = float("inf")
    Xn, wn, Fn = Xp, w, float("inf")
    for _ in range(cfg.max_halvings + 1):
        if acc is None:
            Xn, wn = problem.retract(Xp, w, dX, dw, s)
        else:
            aX, aw = acc
            Xn, wn = problem.retract(Xp, w, [s * d + 0.5 * s * s * a for d, a in zip(dX, aX)],
                                     s * dw + 0.5 * s * s * aw, 1.0)
        with np.errstate(all="ignore"):
            Fn = problem.objective(Xn, wn)
        if s == 1.0 and np.isfinite(Fn):
            F_full = Fn
        if Fn <= ref:
            return s, True, F_full, Xn, wn, Fn
        s *= 0.5
    return s, False, F_full, Xn, wn, Fn


def _gradient_norm(problem: GraphProblem, Xp_list: list[np.ndarray], w: np.ndarray, chunk: int = CHUNK) -> float:
    """‖∇F‖ at (Xp, w), in the units of the states (chunk by chunk, as the solve linearises)."""
    with single_threaded_blas():
        grads: dict[int, np.ndarray] = {}

        def add(g: gtsam.GaussianFactorGraph, keys) -> None:
            vv = g.gradientAtZero()
            for k in keys:
                if vv.exists(k):
                    grads[k] = grads.get(k, 0.0) + np.asarray(vv.at(k))

        pw = problem.prior_factor_w(w)
        if pw is not None:
            g = gtsam.GaussianFactorGraph()
            g.add(pw)
            add(g, [W_KEY])
        for i, X in enumerate(Xp_list):
            T = X.shape[0]
            keys = problem.frame_keys(i)
            for a in range(0, T, chunk):
                b = min(a + chunk, T)
                g = gtsam.GaussianFactorGraph()
                for f in problem.frame_factors(i, X, w, a, b):
                    g.add(f)
                add(g, [int(k) for k in keys[max(a - 1, 0):b]] + ([W_KEY] if problem.nWa else []))
        return float(np.sqrt(sum(float(v @ v) for v in grads.values())))


def _summary_on_w(g: gtsam.GaussianFactorGraph) -> gtsam.GaussianFactorGraph:
    """Factors on the constants only, squashed into one ``‖R_w δW - d_w‖²`` (square-root form)."""
    o = gtsam.Ordering()
    o.push_back(W_KEY)
    bn = g.eliminateSequential(o)
    c = bn.at(0)
    R, d = np.array(c.R(), copy=True), np.array(c.d(), copy=True)  # views into bn's storage
    out = gtsam.GaussianFactorGraph()
    out.add(gtsam.JacobianFactor(W_KEY, R, d, gtsam.noiseModel.Unit.Create(R.shape[0])))
    return out


def _trial_rhs(rhs: dict | None, i: int) -> dict | None:
    return None if rhs is None else {k: rhs[k][i] for k in ("meas", "brown", "prior_c")}


def whitened_residuals(problem: GraphProblem, Xp_list: list[np.ndarray], w: np.ndarray) -> dict:
    """Every whitened residual of the objective at (Xp, w), robust-weighted as the solver sees
    them: ``{"meas": [(T_i, nR)], "brown": [(T_i - 1, nPa)], "prior_c": [(nPa,)], "prior_w":
    (nWa,)}``; ``F = ½ Σ ‖e‖²`` without a robust loss."""
    out: dict = {"meas": [], "brown": [], "prior_c": []}
    out["prior_w"] = problem.prior_terms(np.zeros(problem.nPa), w)[0]
    for i, X in enumerate(Xp_list):
        out["meas"].append(problem.evaluate(i, X, w, jacobian=False).e_meas)
        if problem.nPa:
            out["brown"].append(problem.brownian(X) if X.shape[0] > 1 else np.zeros((0, problem.nPa)))
            out["prior_c"].append(problem.prior_terms(X[0], w)[1])
        else:
            out["brown"].append(np.zeros((max(X.shape[0] - 1, 0), 0)))
            out["prior_c"].append(np.zeros(0))
    return out


def _combine(a: dict, b: dict, c: dict, f) -> dict:
    out: dict = {k: [f(x, y, z) for x, y, z in zip(a[k], b[k], c[k])] for k in ("meas", "brown", "prior_c")}
    out["prior_w"] = f(a["prior_w"], b["prior_w"], c["prior_w"])
    return out


#: Finite-difference step (in units of the Gauss-Newton step) of the geodesic acceleration.
ACCEL_H = 0.1
#: The acceleration is used only while ``2‖a‖ ≤ ACCEL_ALPHA ‖δ‖`` (Transtrum & Sethna 2012).
ACCEL_ALPHA = 0.75


def geodesic_acceleration(problem: GraphProblem, Xp, w, dX, dw):
    """The second-order correction of a Gauss-Newton step δ (Transtrum & Sethna 2012,
    "Improvements to the Levenberg-Marquardt algorithm for nonlinear least-squares").

    Along the path ``x(t) = x ⊕ (t δ + ½ t² a)``, the residuals' second directional derivative
    ``e'' = ∂²e/∂t²`` is ``(e(x ⊕ hδ) - 2 e(x) + e(x ⊕ -hδ)) / h²`` (central differences,
    h = :data:`ACCEL_H`), and the acceleration solves the same linear least squares with ``e''``
    as the right-hand side: ``a = -(JᵀJ)⁻¹ Jᵀ e''``. It follows the curvature of narrow curved
    valleys — the prior-determined directions of unidentifiable constants, where a
    marker turns about a hinge axis against that hinge's zero — which plain Gauss-Newton only
    zigzags along. Returns ``(aX, aw)``, or None when a residual is not finite."""
    h = ACCEL_H
    Xa, wa = problem.retract(Xp, w, dX, dw, h)
    Xb, wb = problem.retract(Xp, w, dX, dw, -h)
    with np.errstate(all="ignore"):
        e0 = whitened_residuals(problem, Xp, w)
        ea = whitened_residuals(problem, Xa, wa)
        eb = whitened_residuals(problem, Xb, wb)
        e2 = _combine(ea, e0, eb, lambda x, y, z: (x - 2.0 * y + z) / h**2)
    flat = np.concatenate([np.ravel(v) for k in ("meas", "brown", "prior_c") for v in e2[k]] + [e2["prior_w"]])
    if not np.all(np.isfinite(flat)):
        return None
    aX, aw, _, _ = solve_linear(problem, Xp, w, rhs=e2)
    return aX, aw



def _singular(where: str, exc: RuntimeError) -> Exception:
    """GTSAM's "Indeterminate linear system" as a :class:`~mocap_graph.errors.DataShapeError`
    naming where and what to check (other RuntimeErrors pass through unchanged)."""
    if "Indeterminate" not in str(exc):
        return exc
    return DataShapeError(
        f"the smoother's linear system is singular at {where} (GTSAM: {str(exc).strip()}): an estimated "
        "entry is determined by nothing, or the prior and noise scales (S0, R, V) are too far apart "
        "for double precision; check them (docs/priors.md)")

def solve_linear(problem: GraphProblem, Xp: list[np.ndarray], w: np.ndarray, chunk: int = CHUNK,
                 rhs: dict | None = None, damping: list[np.ndarray] | None = None, overlap: bool = True,
                 keep: list | None = None):
    """One Gauss-Newton linear solve at (Xp, w), eliminating chunk by chunk.

    Per trial, frames are linearised ``chunk`` at a time and eliminated in time order with
    GTSAM (``eliminatePartialSequential``); what is left — a factor on the next frame and the
    constants — is carried into the next chunk. The factors left on the constants by every trial
    and the constants' prior are eliminated last. Back-substitution runs over the kept
    conditionals (:mod:`.marginals`).

    ``damping``: per trial, the frames' Levenberg-Marquardt damping ``λ`` (T_i,) or None
    (:mod:`.trust_region`; the chains then factorise the damped system). ``overlap``: linearise
    the next chunk in a second thread while GTSAM eliminates this one (:mod:`.overlap`; the same
    numbers either way). ``keep``: a list to which, per trial, the chunks' linearisations
    (:class:`~.factors.FrameBlock`) are appended, or None for a trial whose Jacobians would take
    more than :data:`KEEP_BYTES` (the trust region's gains reuse them, :func:`.frame_gains`).

    Returns ``(dX list of (T_i, nPa), dW (nWa,), chains (one ConditionalChain per trial, None
    without frame variables), R_w (nWa, nWa))``.
    """
    npa, nwa = problem.nPa, problem.nWa
    w_graph = gtsam.GaussianFactorGraph()
    pw = problem.prior_factor_w(w, None if rhs is None else rhs["prior_w"])
    if pw is not None:
        w_graph.add(pw)
    chains: list[ConditionalChain | None] = []
    for i, X in enumerate(Xp):
        T = X.shape[0]
        keys = problem.frame_keys(i)
        if npa == 0:  # constants only: fold each chunk's factors into the constants' summary
            for a in range(0, T, chunk):
                g = gtsam.GaussianFactorGraph()
                g.push_back(w_graph)
                for f in problem.frame_factors(i, X, w, a, min(a + chunk, T), _trial_rhs(rhs, i)):
                    g.add(f)
                w_graph = _summary_on_w(g)
            chains.append(None)
            continue
        builder = ChainBuilder(keys, npa, W_KEY if nwa else None, nwa)
        boundary = None
        spans = [(a, min(a + chunk, T)) for a in range(0, T, chunk)]
        # frame a's factor was consumed with X_{a-1} in the previous chunk; frame b's factor
        # is needed here because it holds the Brownian link from X_{b-1}. Each chunk's frames
        # are linearised in pieces of PIECE frames, the next piece in a second thread while
        # this one's factors are built and the chunk is eliminated (:mod:`.overlap`); the
        # chunk's graph holds the same factors in the same order as one linearisation would
        pieces = []
        for j, (a, b) in enumerate(spans):
            lo, hi = 0 if a == 0 else a + 1, min(b + 1, T)
            pieces += [(j, s, min(s + PIECE, hi)) for s in range(lo, hi, PIECE)] or [(j, lo, hi)]
        calls = [partial(problem.linearize_frames, i, X, w, s, e) for _, s, e in pieces]
        kept: list | None = [] if keep is not None and T * problem.model.nR * (npa + nwa) * 8 <= KEEP_BYTES else None
        trial_rhs, trial_damping = _trial_rhs(rhs, i), None if damping is None else damping[i]
        with single_threaded_blas(), closing(prefetched(calls, overlap)) as blocks:  # both threads: one BLAS thread
            graph: gtsam.GaussianFactorGraph | None = None
            chunk_blocks: list = []
            for k, ((j, _, _), fb) in enumerate(zip(pieces, blocks)):
                if kept is not None:
                    kept.append(fb)
                if graph is None:
                    graph = gtsam.GaussianFactorGraph()
                    if boundary is not None:
                        graph.push_back(boundary)
                for f in problem.factors_of(fb, X, w, trial_rhs):
                    graph.add(f)
                chunk_blocks.append(fb)
                if k + 1 < len(pieces) and pieces[k + 1][0] == j:
                    continue  # more pieces of this chunk to come
                if trial_damping is not None:
                    for cb in chunk_blocks:
                        for f in problem.damping_factors(cb, T, trial_damping):
                            graph.add(f)
                a, b = spans[j]
                o = gtsam.Ordering()
                for t in range(a, b):
                    o.push_back(int(keys[t]))
                try:
                    bn, boundary = graph.eliminatePartialSequential(o)
                except RuntimeError as exc:
                    raise _singular(f"trial {i + 1}, frames {a + 1}-{b}", exc) from None
                builder.add_bayes_net(bn)
                graph, chunk_blocks = None, []
        if nwa and boundary is not None and boundary.size():
            w_graph.push_back(boundary)  # what the trial says about the constants
        chains.append(builder.chain())
        if keep is not None:
            keep.append(kept)
    if nwa:
        o = gtsam.Ordering()
        o.push_back(W_KEY)
        try:
            bn = w_graph.eliminateSequential(o)
        except RuntimeError as exc:
            raise _singular("the constants", exc) from None
        c = bn.at(0)
        Rw = np.array(c.R(), copy=True)  # views into bn's storage: copy before it goes
        dw = np.linalg.solve(Rw, np.array(c.d(), copy=True))
    else:
        Rw, dw = np.zeros((0, 0)), np.zeros(0)
    dX = [back_substitute(ch, dw) if ch is not None else np.zeros((X.shape[0], 0))
          for ch, X in zip(chains, Xp)]
    return dX, dw, chains, Rw


def marginals(problem: GraphProblem, Xp: list[np.ndarray], w: np.ndarray, overlap: bool = True):
    """Marginal covariances at (Xp, w): ``(covs, cross, Sigma_W)`` with, per trial, ``covs[i]``
    (T_i, nPa, nPa) and ``cross[i]`` (T_i, nPa, nWa) = Cov(X_k, W); ``Sigma_W`` (nWa, nWa).
    ``overlap``: as in :func:`solve_linear`."""
    _, _, chains, Rw = solve_linear(problem, Xp, w, overlap=overlap)
    Sig_W = upper_covariance(Rw)
    covs, cross = [], []
    for ch, X in zip(chains, Xp):
        if ch is None:
            covs.append(np.zeros((X.shape[0], 0, 0)))
            cross.append(np.zeros((X.shape[0], 0, problem.nWa)))
        else:
            c, cw = chain_covariances(ch, Sig_W)
            covs.append(c)
            cross.append(cw)
    return covs, cross, Sig_W


def _inactive_variance(problem: GraphProblem, T: int) -> np.ndarray:
    """(T, nX) variances of entries that are not estimated: the prior's, grown by R per frame as
    in the filter (they receive no data)."""
    pr = problem.priors
    k = np.arange(1, T + 1)[:, None]
    return np.diag(pr.S0)[None, :] + k * np.diag(pr.R)[None, :]


def _finish(problem: GraphProblem, Xp, w, F, cfg: SmootherConfig, history, converged) -> SmootherResult:
    m = problem.model
    p, c = problem.p_idx, problem.w_idx
    if cfg.marginals:
        covs, cross, Sig_W = marginals(problem, Xp, w, cfg.overlap)
    estimates = []
    for i in range(problem.n_trials):
        T = problem.Ys[i].shape[0]
        X = problem.full_states(Xp[i], w)
        var = _inactive_variance(problem, T)
        S_last = np.diag(var[-1])
        if cfg.marginals:
            if p.size:
                var[:, p] = np.einsum("tii->ti", covs[i])
            if c.size:
                var[:, c] = np.diag(Sig_W)[None, :]
            S_last = np.diag(var[-1]).copy()
            if p.size:
                S_last[np.ix_(p, p)] = covs[i][-1]
            if c.size:
                S_last[np.ix_(c, c)] = Sig_W
                if p.size:
                    S_last[np.ix_(p, c)] = cross[i][-1]
                    S_last[np.ix_(c, p)] = cross[i][-1].T
        else:
            var[:] = np.nan
        lin = problem.evaluate(i, Xp[i], w, jacobian=False)
        est = Estimate(model=m, method="batch smoother", X=X, Err=np.sqrt(np.maximum(var, 0.0)),
                       residual=lin.residual, prediction=lin.prediction,
                       cost=problem.per_frame_cost(i, Xp[i], w), S_last=S_last,
                       iterations=None, info={"mode": problem.mode, "trial": i,
                                              "rotations": problem.rotations})
        estimates.append(est)
    ci = m.constant_indices
    W_full = problem.x0[ci].copy()
    Wcov = (problem.priors.S0 + problem.priors.R)[np.ix_(ci, ci)].copy()
    pos = {int(j): n for n, j in enumerate(ci)}
    sel = np.array([pos[int(j)] for j in c], dtype=int)
    if sel.size:
        W_full[sel] = w
        if cfg.marginals:
            Wcov[np.ix_(sel, sel)] = Sig_W
            others = np.setdiff1d(np.arange(ci.size), sel)
            Wcov[np.ix_(sel, others)] = 0.0
            Wcov[np.ix_(others, sel)] = 0.0
        else:
            Wcov[np.ix_(sel, sel)] = np.nan
    return SmootherResult(model=m, priors=problem.priors, estimates=estimates, W=W_full,
                          W_covariance=Wcov, objective=F, history=history, converged=converged,
                          timings={}, problem=problem)


def smooth(model: KinematicModel, Y, priors: Priors, *, mode: int = 3,
           config: SmootherConfig | None = None, X_init=None, noise: str | None = None) -> SmootherResult:
    """Batch-smooth one trial ``Y`` (T, nY): MAP of all frames and the constants, with standard
    errors from the marginal covariances. ``X_init`` (T, nX) optionally replaces the filter
    initialisation. ``noise="estimate"``: estimate ``V`` and ``R`` from the data first
    (:func:`mocap_graph.noise.estimate_noise`, EM from ``priors``; docs/noise.md) and return the
    smoother at the estimated noise, with the ``NoiseEstimate`` in ``result.info["noise"]``."""
    cfg = config or SmootherConfig()
    if noise is not None:
        if noise != "estimate" or X_init is not None:
            raise OptionError(f"noise must be None or 'estimate' (without X_init), got {noise!r}")
        from ..noise import estimate_noise

        est = estimate_noise(model, [Y], priors, mode=mode, config=cfg)
        est.result.info["noise"] = est
        return est.result
    problem = GraphProblem.create(model, [Y], priors, mode=mode, robust=cfg.robust,
                                  rotations=cfg.rotations)
    return solve_problem(problem, cfg, None if X_init is None else [np.asarray(X_init, float)])


def smooth_trials(model: KinematicModel, Ys, priors: Priors, *, mode: int = 3,
                  config: SmootherConfig | None = None) -> SmootherResult:
    """Several trials of one subject (e.g. a static calibration trial and movement trials) in one
    graph sharing the constants. ``Ys``: list of (T_i, nY). Each trial's first frame gets the
    prior of ``priors`` on the time-varying entries; the constants' prior counts once."""
    cfg = config or SmootherConfig()
    problem = GraphProblem.create(model, list(Ys), priors, mode=mode, robust=cfg.robust,
                                  rotations=cfg.rotations)
    return solve_problem(problem, cfg)
