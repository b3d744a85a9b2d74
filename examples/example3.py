"""Example 3: the toolbox's hand recording (14 position markers at 66 Hz, 1000 frames).

    world
      └─ hand (wrist)  translation + rotation, time-varying (6)
          ├─ thumb, index, middle, ... : hinge joints, time-varying (8 angles), and
          │   constant segment lengths (slides, 5) between them
          └─ 14 markers: each a constant 3D offset (translation) from the segment it is
             attached to [position sensor]
    30 segments, 61 state entries: 14 time-varying, 47 constant (the model's segment matrix
    is the `segment` variable of reference/ref_hand.mat)

Settings of the original example: dt = 1/66, datS = [10, 50], datR = [0, 50], datV = 1,
ratio = 1, x0 = 0, mode 3 (joint angles, segment lengths and marker offsets all estimated).

Filter vs smoother, the calibration with standard errors, and which constants this recording
determines. The recording is not shipped with the package: it is looked up in
$MOCAP_GRAPH_DATA or in a shared/data folder beside the repository (mocap_graph.data; README,
"Data"), from any folder; exit code 2 with a message when absent.

    python examples/example3.py [--frames 1000] [--out example3.png]
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

import mocap_graph as mg
from mocap_graph.data import data_path, load_mat

DEG = 180 / np.pi


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=0, help="use only the first N frames")
    ap.add_argument("--out", default="example3.png")
    args = ap.parse_args(argv)

    # 1. The data: the recording (42 x T, toolbox layout) and the hand model's segment matrix.
    try:
        Y = load_mat("seed/hand_data.mat")["data"].T          # (T, 42)
        segment = load_mat("reference/ref_hand.mat")["segment"]
    except mg.DataNotFoundError as exc:
        print(f"example 3 needs the hand recording, which is not available: {exc}\n"
              "Set MOCAP_GRAPH_DATA to the folder holding seed/hand_data.mat and "
              "reference/ref_hand.mat.", file=sys.stderr)
        sys.exit(2)
    if args.frames:
        Y = Y[:args.frames]
    model = mg.KinematicModel.from_segment_matrix(segment)
    priors = mg.compressed_priors(model, 1 / 66, [10, 50], [0, 50], 1.0, 1.0)   # x0 = 0
    print(f"{model!r}; {Y.shape[0]} frames from {data_path('seed/hand_data.mat')}, "
          f"{np.mean(np.isnan(Y)):.1%} of the values missing")

    # 2. The original's Gauss-Newton filter and the batch smoother.
    t0 = time.perf_counter()
    gn = mg.gauss_newton_filter(model, Y, priors, mode=3)
    t_gn = time.perf_counter() - t0
    t0 = time.perf_counter()
    sm = mg.smooth(model, Y, priors, mode=3)
    t_sm = time.perf_counter() - t0

    # 3. How well each fits, and how sure each is about the joint angles.
    hinge = np.array([model.x_start[k] for k in range(model.n_segments)      # 1-based 7 8 10 12 ...
                      if model.joint[k] == mg.JointType.HINGE
                      and model.category[k] == mg.Category.TIME_VARYING])
    print(f"\n{'estimator':<22} {'marker RMS residual':>19} {'objective':>10} {'time s':>7}")
    results = {}
    for key, est, t in (("filter", gn, t_gn), ("smoother", sm.estimate, t_sm)):
        rms = float(np.sqrt(np.nanmean(est.residual ** 2)))
        # the whole-trial objective of the trajectory (with its last-frame constants)
        X = est.X
        F = sm.problem.objective([X[:, sm.problem.p_idx]], X[-1, sm.problem.w_idx])
        results[key] = {"rms_residual": rms, "objective": float(F),
                        "hinge_se_deg": np.median(est.Err[:, hinge], axis=0) * DEG}
        print(f"{est.method:<22} {rms:>19.3f} {F:>10.1f} {t:>7.2f}")
    print("(objective: the whole-recording cost of the trajectory with its last-frame constants;\n"
          " the filter's early frames were fitted with constants that had not converged yet)")
    print("\nhinge angles, median standard error (deg): filter vs smoother")
    for j, i in enumerate(hinge):
        f, s = results["filter"]["hinge_se_deg"][j], results["smoother"]["hinge_se_deg"][j]
        flag = "   <- not determined by these data" if s > 90 else ""
        print(f"  {model.state_names[i]:<14} {f:>8.1f} {s:>8.1f}{flag}")

    # 4. Which constants the recording determines (prior vs posterior from the smoother).
    rep = mg.recording_identifiability(model, Y, priors, smoothed=sm)
    results["unidentified"] = rep.unidentified_names
    print(f"\ncalibration from the smoother ({len(sm.history)} iterations), "
          "with the posterior/prior std ratio of each constant:")
    print(f"  {'constant':<16} {'filter':>9} {'smoother':>9} {'± SE':>7} {'post/prior':>10}")
    for name, (v, se) in sm.calibration().items():
        i = model.state_index(name)
        r = rep.row(name)
        mark = "  UNIDENTIFIED" if r["unidentified"] else ""
        print(f"  {name:<16} {gn.X[-1, i]:>9.3f} {v:>9.3f} {se:>7.3f} {r['ratio']:>10.3f}{mark}")
    print("\nweakest directions of the data's information:")
    for k, d in enumerate(rep.weakest[:2]):
        print(f"  {k + 1}. {d}")
    print("(each distal phalanx carries one marker: its offset about the distal hinge trades off\n"
          " against that hinge's zero, so those offsets and angles are not determined;\n"
          " docs/method.md, 'Differences from the original')")

    # 5. Plots: filter vs smoother, and the residuals of the smoother.
    try:
        from mocap_graph.plotting import plot_filter_vs_smoother, plot_residuals

        well = [n for n in ("seg3.rotvec.x", "seg5.angle") if n in model.state_names]
        badly = [model.state_names[i] for j, i in enumerate(hinge)
                 if results["smoother"]["hinge_se_deg"][j] > 90][:1]
        plot_filter_vs_smoother(gn, sm.estimate, dt=1 / 66, names=well + badly,
                                labels=("Gauss-Newton filter", "batch smoother"),
                                title="Example 3 (hand): filter vs smoother (bands: ±1.96 SE)",
                                path=args.out)
        res_out = args.out.rsplit(".", 1)[0] + "_residuals.png"
        plot_residuals(sm.estimate, dt=1 / 66, path=res_out)
        print(f"\nplots: {args.out}, {res_out}")
    except mg.MissingExtraError as exc:
        print(f"no plot: {exc}", file=sys.stderr)
    return results


if __name__ == "__main__":
    main()
