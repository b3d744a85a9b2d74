"""How far below the filter can any smoother predict withheld samples? The linear-Gaussian answer.

    python bench/withheld_bound.py [--frames 20000] [--seeds 3] [--out bench/results/withheld_bound.json]

The trust study (``bench/trust_study.py``) compares the smoother's and the filter's RMS errors
on 10% withheld marker samples. How low can that ratio go when the filter is already the best
causal estimator? On a model where both are exact — one marker on a free translation, a 3-D
random walk ``x_t = x_{t-1} + w_t``, ``w_t ~ N(0, q I)`` per frame, ``y_t = x_t + c + v_t``,
``v_t ~ N(0, r I)``, ``c`` known — the Gauss-Newton filter is the Kalman filter and the smoother
the Rauch-Tung-Striebel smoother (``tests/test_graph_linear.py``), and the expected squared error
of a withheld sample at frame t is ``3 (r + P_t)``: the noise of the sample itself plus the
estimate's variance there (per axis, the scalar Riccati recursion over the frames the mask
leaves observed):

    filter:    P⁻_t = P⁺_{t-1} + q,   P⁺_t = P⁻_t r / (P⁻_t + r) if y_t is used, else P⁻_t
    smoother:  P^s_t = P⁺_t + G_t² (P^s_{t+1} - P⁻_{t+1}),   G_t = P⁺_t / P⁻_{t+1}

(:func:`exact_errors`), so the expected RMS ratio is ``sqrt(Σ (r + P^s_t) / Σ (r + P⁺_t))`` over
the withheld frames. For an isolated withheld sample in the steady state the smoother combines
two independent predictions of equal variance ``P⁻`` (the past and the future are independent
given ``x_t``), ``P^s = P⁻ / 2``, and

    ratio² = (r + P⁻/2) / (r + P⁻)  >  1/2,     P⁻ = (q + sqrt(q² + 4 q r)) / 2,

which tends to ``1/sqrt(2) = 0.707`` only as ``q / r → ∞``. Only runs of consecutive withheld
samples (at the end of a gap the future is closer than the past) take the ratio a little lower.
The study's criterion "median ratio at most 0.7" therefore needs a filter that is not the best
causal estimator of its own model — mis-specified, lagging or diverged — not a better smoother.

Per ``q / r``: the exact expected ratio for the mask drawn (:func:`exact_errors`), the isolated
sample's steady-state value, and the ratio measured with ``mocap_graph.gauss_newton_filter`` and
``mocap_graph.smooth`` (``outliers=None``: the plain Gaussian model, which the recursions describe)
on seeded trials simulated from the model. Prints a table and writes JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import mocap_graph as mg  # noqa: E402
from mocap_graph import validation as val  # noqa: E402
from mocap_graph.model import KinematicModel, Segment  # noqa: E402
from mocap_graph.priors import Priors  # noqa: E402

#: the marker's offset from the translating body (known)
OFFSET = (10.0, -5.0, 3.0)
WITHHELD_FRACTION = 0.1


def one_marker_model() -> KinematicModel:
    """A free translation (time-varying) carrying one position marker at a constant offset."""
    return KinematicModel.from_segments([
        Segment("world", None),
        Segment("body", "world", "translation", category="time-varying"),
        Segment("marker", "body", "translation", category="constant", sensor="position"),
    ])


def trial(q: float, r: float, n_frames: int, seed: int):
    """(model, Y, priors, Y_train, mask): a random walk of per-frame variance ``q`` per axis
    from the prior mean, measured with noise variance ``r`` per axis, 10% of the samples
    withheld (:func:`mocap_graph.validation.withhold`)."""
    m = one_marker_model()
    rng = np.random.default_rng(seed)
    tv = m.state_type == 1
    x0 = np.zeros(m.nX)
    x0[~tv] = OFFSET
    S0 = np.diag(np.where(tv, q, 1e-12))  # the first frame: one step of the walk from x0
    R = np.diag(np.where(tv, q, 0.0))
    pr = Priors(x0, S0, R, r * np.eye(m.nR))
    walk = np.cumsum(np.sqrt(q) * rng.standard_normal((n_frames, 3)), axis=0)
    Y = walk + np.asarray(OFFSET) + np.sqrt(r) * rng.standard_normal((n_frames, 3))
    Y_train, mask = val.withhold(m, Y, WITHHELD_FRACTION, seed=seed + 1)
    return m, Y, pr, Y_train, mask


def exact_errors(q: float, r: float, used: np.ndarray, p_first: float) -> tuple[np.ndarray, np.ndarray]:
    """Per frame, the filter's and the smoother's variance ``(P⁺, P^s)`` (T,) of one axis
    (module docstring); ``used`` (T,) bool: the frames whose sample the estimators see;
    ``p_first``: the prior variance of the first frame."""
    T = used.size
    Pm, Pp = np.empty(T), np.empty(T)
    for t in range(T):
        Pm[t] = p_first if t == 0 else Pp[t - 1] + q
        Pp[t] = Pm[t] * r / (Pm[t] + r) if used[t] else Pm[t]
    Ps = Pp.copy()
    for t in range(T - 2, -1, -1):
        G = Pp[t] / Pm[t + 1]
        Ps[t] = Pp[t] + G * G * (Ps[t + 1] - Pm[t + 1])
    return Pp, Ps


def isolated_ratio(q: float, r: float) -> float:
    """The steady-state ratio for an isolated withheld sample, ``sqrt((r + P⁻/2) / (r + P⁻))``."""
    Pm = 0.5 * (q + np.sqrt(q * q + 4.0 * q * r))
    return float(np.sqrt((r + 0.5 * Pm) / (r + Pm)))


def run_case(q: float, r: float, n_frames: int, seed: int) -> dict:
    m, Y, pr, Y_train, mask = trial(q, r, n_frames, seed)
    t0 = time.perf_counter()
    f = mg.gauss_newton_filter(m, Y_train, pr)
    s = mg.smooth(m, Y_train, pr, config=mg.SmootherConfig(outliers=None, warn=False))
    seconds = time.perf_counter() - t0
    ef, es = (val.prediction_errors(e, Y, mask) for e in (f, s.estimate))
    w = mask[:, 0]
    Pp, Ps = exact_errors(q, r, ~w, q)
    mse_f, mse_s = 3.0 * float(np.mean(r + Pp[w])), 3.0 * float(np.mean(r + Ps[w]))
    return dict(q_over_r=q / r, q=q, r=r, seed=seed, frames=n_frames, withheld=int(w.sum()),
                measured_ratio=es.rms / ef.rms, exact_ratio=float(np.sqrt(mse_s / mse_f)),
                isolated_ratio=isolated_ratio(q, r),
                filter_mse=ef.rms**2, filter_mse_exact=mse_f, smoother_mse=es.rms**2, smoother_mse_exact=mse_s,
                smoother_converged=bool(s.converged), seconds=seconds)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=20000)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--ratios", default="0.01,0.1,1,10,100,10000", help="comma-separated q/r (r = 1)")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "withheld_bound.json"))
    args = ap.parse_args(argv)
    rows = []
    print("q/r        seed  withheld  measured  exact   isolated  MSE filter (exact)   MSE smoother (exact)")
    for qr in (float(x) for x in args.ratios.split(",")):
        for seed in range(args.seeds):
            row = run_case(qr, 1.0, args.frames, seed)
            rows.append(row)
            print(f"{qr:<10g} {seed:4d}  {row['withheld']:8d}  {row['measured_ratio']:8.4f}  {row['exact_ratio']:.4f}  "
                  f"{row['isolated_ratio']:8.4f}  {row['filter_mse']:8.4g} ({row['filter_mse_exact']:8.4g})  "
                  f"{row['smoother_mse']:8.4g} ({row['smoother_mse_exact']:8.4g})", flush=True)
    report = dict(settings=vars(args), rows=rows,
                  lowest_exact_ratio=min(r["exact_ratio"] for r in rows))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(report, indent=1))
    print(f"lowest exact ratio over the cases: {report['lowest_exact_ratio']:.4f}; wrote {args.out}")
    return report


if __name__ == "__main__":
    main()
