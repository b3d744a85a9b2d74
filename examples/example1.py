"""Example 1 of the original toolbox: one body rotating about z, a marker sliding along it,
an orientation sensor tilted by a constant angle.

    world (root)
      └─ body         hinge about z, time-varying            θ(t)
          └─ pos      slide along body x, time-varying       d(t)     [3D position sensor]
              └─ quat hinge about y, constant                φ (tilt) [quaternion sensor]

The first half is written the way a Matlab user of the toolbox would (``mocap_graph.compat``:
``prepare``, ``estimate``, ``estimate_ekf``, ``smooth``; matrices are nY x T, indices 1-based);
the second half does the same with the Pythonic API, which returns named results, and plots
filter against smoother.

    python examples/example1.py [--frames 500] [--seed 1] [--out example1.png]
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

import mocap_graph as mg
from mocap_graph import compat
from mocap_graph.simulate import simulate

DEG = 180 / np.pi


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=500)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", default="example1.png")
    args = ap.parse_args(argv)

    # 1. The seed's segment matrix: [parent, joint, sensor, axis, category], 1-based parents.
    #    joint 3 = hinge, 1 = slide; sensor 2 = position, 4 = quaternion; category 1 = time-varying.
    segment = np.array([[0, 0, 0, 0, 0],
                        [1, 3, 0, 3, 1],
                        [2, 1, 2, 1, 1],
                        [3, 3, 4, 2, 2]])

    # 2. Priors and noise from the compressed description (datS, datR: [constant, time-varying]).
    #    mode 3: estimate the time-varying entries and the constant tilt.
    mode, dt, datS, datR, datV, ratio = 3, 0.05, [3, 20], [0, 5], 1.0, 10
    map_, info, S, R, V = compat.prepare(segment, mode, dt, datS, datR, datV, ratio)
    print(f"nX = {map_.nX} (nP = {map_.nP}, nW = {map_.nW}), nY = {map_.nY}, nR = {map_.nR}")

    # 3. Simulate: θ and d move smoothly (low-passed noise, 1 Hz), the tilt is 0.3 rad;
    #    noise 1 length unit on the position, 0.1 on the quaternion components.
    model = mg.KinematicModel.from_segment_matrix(segment, names=["world", "body", "pos", "quat"])
    x_true = np.array([0.0, 2.0, 0.3])
    sim = simulate(model, args.frames, x_base=x_true, motion_std=[0.6, 6.0, 0.0], dt=dt,
                   position_noise=datV, angle_noise=datV / ratio, seed=args.seed)
    Y = sim.Y.T                      # toolbox layout: nY x T
    x0 = np.array([0.0, 0.0, 0.0])   # the tilt starts 0.3 rad (one prior std) off

    # 4. The toolbox's two filters and the factor-graph smoother, line by line as in Matlab.
    X, Err, S_T, Res, Pred, Cost = compat.estimate(Y, x0, S, segment, map_, info, R, V)  # noqa: RUF059
    X_ekf, Err_ekf, *_ = compat.estimate_ekf(Y, x0, S, segment, map_, info, R, V)
    X_sm, Err_sm, *_ = compat.smooth(Y, x0, S, segment, map_, info, R, V)

    Xt = sim.X_true.T
    rows = []
    print(f"\n{'estimator':<22} {'θ RMSE deg':>10} {'d RMSE':>8} {'tilt at T (deg)':>17} "
          f"{'θ,d in ±1.96SE':>14}")
    for label, Xe, Ee in (("EKF", X_ekf, Err_ekf), ("Gauss-Newton filter", X, Err),
                          ("batch smoother", X_sm, Err_sm)):
        e = Xe - Xt
        r = {"theta_rmse_deg": float(np.sqrt(np.mean(e[0] ** 2)) * DEG),
             "d_rmse": float(np.sqrt(np.mean(e[1] ** 2))),
             "tilt": float(Xe[2, -1]), "tilt_se": float(Ee[2, -1]),
             "coverage": float(np.mean(np.abs(e[:2]) <= 1.96 * Ee[:2]))}
        rows.append((label, r))
        print(f"{label:<22} {r['theta_rmse_deg']:>10.3f} {r['d_rmse']:>8.3f} "
              f"{r['tilt'] * DEG:>8.2f} ± {r['tilt_se'] * DEG:<6.2f} {r['coverage']:>14.3f}")
    print(f"(true tilt {x_true[2] * DEG:.2f} deg; initial guess {x0[2] * DEG:.2f} deg)")

    # 5. The same with the Pythonic API: named estimates, shared engine.
    priors = mg.compressed_priors(model, dt, datS, datR, datV, ratio, x0=x0)
    # (FilterConfig(gate=None): the original fits every sample; the Pythonic default leaves out
    # samples its innovation gate rejects, so it is not the same arithmetic)
    gn = mg.gauss_newton_filter(model, sim.Y, priors, mode=mode, config=mg.FilterConfig(gate=None))
    sm = mg.smooth(model, sim.Y, priors, mode=mode)
    assert np.allclose(gn.X.T, X) and np.allclose(sm.estimate.X.T, X_sm)
    tilt, tilt_se = sm.calibration()["quat.angle"]
    print(f"\nsmoother, by name: quat.angle = {tilt * DEG:.2f} ± {tilt_se * DEG:.2f} deg")

    # 6. Plot: filter vs smoother vs truth.
    try:
        from mocap_graph.plotting import plot_filter_vs_smoother

        plot_filter_vs_smoother(gn, sm.estimate, sim, dt=dt, path=args.out,
                                labels=("Gauss-Newton filter", "batch smoother"),
                                title="Example 1: filter vs smoother (bands: ±1.96 SE)")
        print(f"plot: {args.out}")
    except mg.MissingExtraError as exc:
        print(f"no plot: {exc}", file=sys.stderr)
    return dict(rows)


if __name__ == "__main__":
    main()
