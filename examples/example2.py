"""Example 2: the paper's 3-link arm (Todorov 2007, Fig. 5; the toolbox's example 2).

    world
      └─ base          translation, time-varying (3)
          └─ shoulder  rotation, time-varying (3)
              ├─ upper_arm      hinge about z, time-varying
              │   └─ elbow      slide along x, constant (upper-arm length, 20)
              │       └─ forearm       hinge about y, time-varying (elbow angle)
              │           └─ hand_marker  slide along x, constant (30)   [position]
              │               └─ hand_imu  rotation, constant (3)        [quaternion]
              └─ upper_marker   slide along x, constant (10)              [position]
                  └─ upper_imu  rotation, constant (3)                    [quaternion]

400 frames at 20 Hz, noise 0.2 (positions) and 0.02 (quaternion components), the 9 constants
initialised with an error drawn from their prior. Three estimates of the motion:

1. the Gauss-Newton filter, everything at once (each frame sees only the data up to it, so the
   early frames are estimated with constants that have not converged yet);
2. the paper's two-pass procedure: filter, then re-filter with the constants fixed at the
   values the first pass converged to ("conservative" motion estimate);
3. the batch smoother on the factor graph: every frame and the constants given all the data,
   in one pass, with standard errors from the marginals.

    python examples/example2.py [--frames 400] [--seed 0] [--out example2.png]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time

import numpy as np

import mocap_graph as mg

DEG = 180 / np.pi


def errors(model: mg.KinematicModel, est: mg.Estimate, X_true: np.ndarray) -> dict:
    """RMSE of the time-varying angles (deg) and positions over all frames, of the constants
    at the last frame, and the fraction of time-varying entries within ±1.96 SE."""
    tv = model.state_type == mg.Category.TIME_VARYING
    rot = model.state_spatial == 2
    E = est.X - X_true
    return {"angles_deg": float(np.sqrt(np.mean(E[:, tv & rot] ** 2)) * DEG),
            "positions": float(np.sqrt(np.mean(E[:, tv & ~rot] ** 2))),
            "const_lengths": float(np.sqrt(np.mean(E[-1, ~tv & ~rot] ** 2))),
            "const_angles_deg": float(np.sqrt(np.mean(E[-1, ~tv & rot] ** 2)) * DEG),
            "coverage": float(np.mean(np.abs(E[:, tv]) <= 1.96 * est.Err[:, tv]))}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=400)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="example2.png")
    args = ap.parse_args(argv)

    # 1. Simulate the arm; priors.x0 holds the constants with their initial error.
    arm, sim, priors = mg.simulate_three_link(args.frames, args.seed)
    model = arm.model
    c = model.constant_indices

    # 2. Filter (mode 3: time-varying entries and constants together).
    t0 = time.perf_counter()
    gn = mg.gauss_newton_filter(model, sim.Y, priors, mode=3)
    t_gn = time.perf_counter() - t0

    # 3. The paper's second pass: constants fixed (mode 1) at the first pass's last frame.
    t0 = time.perf_counter()
    x1 = priors.x0.copy()
    x1[c] = gn.X[-1, c]
    fixed = mg.gauss_newton_filter(model, sim.Y, dataclasses.replace(priors, x0=x1), mode=1)
    t_fixed = time.perf_counter() - t0 + t_gn

    # 4. The batch smoother, one pass.
    t0 = time.perf_counter()
    sm = mg.smooth(model, sim.Y, priors)
    t_sm = time.perf_counter() - t0

    results = {}
    print(f"3-link arm, {args.frames} frames, seed {args.seed}; errors against the truth\n")
    print(f"{'estimate':<34} {'angles':>8} {'positions':>9} {'const len':>9} {'const ang':>9} "
          f"{'in ±1.96SE':>10} {'time s':>7}")
    print(f"{'':<34} {'RMSE deg':>8} {'RMSE':>9} {'RMSE':>9} {'RMSE deg':>9}")
    for key, label, est, t in (("filter", "1. Gauss-Newton filter", gn, t_gn),
                               ("two_pass", "2. two-pass (constants fixed)", fixed, t_fixed),
                               ("smoother", "3. batch smoother", sm.estimate, t_sm)):
        e = errors(model, est, sim.X_true)
        results[key] = e
        print(f"{label:<34} {e['angles_deg']:>8.3f} {e['positions']:>9.3f} {e['const_lengths']:>9.3f} "
              f"{e['const_angles_deg']:>9.3f} {e['coverage']:>10.3f} {t:>7.2f}")
    print("(two-pass: its constants are the first pass's; its standard errors ignore their "
          "uncertainty)\n")

    # 5. The calibration: the smoother's constants with standard errors, against the truth.
    print(f"{'constant':<24} {'initial':>9} {'filter':>9} {'smoother':>9} {'± SE':>8} {'truth':>8}")
    for j, (name, (v, se)) in zip(c, sm.calibration().items()):
        print(f"{name:<24} {priors.x0[j]:>9.4f} {gn.X[-1, j]:>9.4f} {v:>9.4f} {se:>8.4f} "
              f"{sim.X_true[-1, j]:>8.4f}")
    z = (sm.W - sim.X_true[-1, c]) / sm.W_stderr
    results["calibration_z"] = z
    print(f"smoother's calibration errors in standard errors: RMS {np.sqrt(np.mean(z**2)):.2f} "
          "(about 1 if the standard errors are right)")

    # 6. Plot: filter vs smoother for the joint angles and the constants' convergence.
    try:
        from mocap_graph.plotting import plot_filter_vs_smoother

        plot_filter_vs_smoother(gn, sm.estimate, sim, dt=arm.dt, path=args.out,
                                names=["base.offset.x", "upper_arm.angle", "forearm.angle"],
                                constants=["elbow.length.x", "hand_marker.length.x",
                                           "hand_imu.rotvec.y"],
                                labels=("Gauss-Newton filter", "batch smoother"),
                                title="Example 2 (3-link arm): filter vs smoother (bands: ±1.96 SE)")
        print(f"plot: {args.out}")
    except mg.MissingExtraError as exc:
        print(f"no plot: {exc}", file=sys.stderr)
    return results


if __name__ == "__main__":
    main()
