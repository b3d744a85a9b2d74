"""Example 2 of the original toolbox (the paper's 3-link arm), ported line by line from Matlab.

    world (row 1)
      └─ base (2)            translation, time-varying (3)
          └─ shoulder (3)    rotation, time-varying (3)
              ├─ upper_arm (4)      hinge about z, time-varying
              │   └─ elbow (5)      slide along x, constant (upper-arm length, 20)
              │       └─ forearm (6)       hinge about y, time-varying (elbow angle)
              │           └─ hand_marker (9)  slide along x, constant (30)    [position]
              │               └─ hand_imu (10) rotation, constant (0, .5, 1)  [quaternion]
              └─ upper_marker (7)   slide along x, constant (10)              [position]
                  └─ upper_imu (8)  rotation, constant (.1, .2, .3)           [quaternion]

(The state entries are named by segment row: ``seg4.angle`` is the upper arm's hinge.)
Two 6-DoF sensors (a position and an orientation each), x0 has 17 entries (8 time-varying,
9 constant). As in the original: simulate 400 frames at 20 Hz (noise 0.2 on positions, 0.02 on
quaternion components), start the constants one draw of their prior away from the truth, run the
filter (``mode = 3``), then re-run it with the constants fixed (``map1 = prepare(segment, 1)``)
at the first pass's last-frame values, with their covariance from that pass (``S1``). The EKF
(one step per frame, no line search) is run as well: on this arm it usually loses track while
the constants are still far off, as it did in two of the three runs of the original on record.

Addresses in ``map`` stay 1-based; Matlab's ``Y(map.aY(n):map.aY(n)+2, :)`` is
``Y[map.aY[n]-1 : map.aY[n]+2, :]`` and Matlab's segment row ``n`` is Python's row ``n - 1``.

    python examples/port_example2.py [--frames 400] [--seed 0] [--out port_example2.png]
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from mocap_graph.compat import estimate, estimate_ekf, prepare, residual
from mocap_graph.errors import MissingExtraError
from mocap_graph.simulate import smooth_random_motion

DEG = 180 / np.pi


def fixed_constants_start(x0, S, X, S_T, info):
    """The second pass's start: ``x1`` = ``x0`` with the constants at the first pass's last
    frame; ``S1`` = the first pass's last covariance ``S_T`` with its time-varying block reset
    to the prior ``S`` (the constants' covariance and their cross-covariance kept)::

        x1 = x0;  x1(info.type==2) = X(info.type==2, end);
        S1 = S_T; S1(info.type==1, info.type==1) = S(info.type==1, info.type==1);
    """
    w, p = info.type == 2, info.type == 1
    x1 = np.array(x0, float).ravel().copy()
    x1[w] = X[w, -1]
    S1 = np.array(S_T, float).copy()
    S1[np.ix_(p, p)] = S[np.ix_(p, p)]
    return x1, S1


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=400)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="port_example2.png", help="PNG file of the plot")
    args = ap.parse_args(argv)
    T = args.frames
    rng = np.random.default_rng(args.seed)              # Matlab: randn('state', seed)

    # 1. The segment matrix: [parent, joint, sensor, axis, category], 1-based parents.
    segment = np.array([[0, 0, 0, 0, 0],
                        [1, 2, 0, 0, 1],                # base: translation, time-varying
                        [2, 4, 0, 0, 1],                # shoulder: rotation, time-varying
                        [3, 3, 0, 3, 1],                # upper_arm: hinge about z
                        [4, 1, 0, 1, 2],                # elbow: slide along x, constant
                        [5, 3, 0, 2, 1],                # forearm: hinge about y
                        [3, 1, 2, 1, 2],                # upper_marker: slide, position sensor
                        [7, 4, 4, 0, 2],                # upper_imu: rotation, quaternion sensor
                        [6, 1, 2, 1, 2],                # hand_marker: slide, position sensor
                        [9, 4, 4, 0, 2]])               # hand_imu: rotation, quaternion sensor

    # 2. [map, info] = prepare(segment, 3);   the layout of x, y, r
    map, info = prepare(segment, 3)                     # the toolbox's name `map` (shadows map())
    tv, w = info.type == 1, info.type == 2

    # 3. The true trajectory: the constants fixed, the time-varying entries smooth noise
    #    (std 6 for positions, 0.6 rad for angles: 0.3 of their prior std).
    dt = 0.05
    x_w = np.array([20, 10, 0.1, 0.2, 0.3, 30, 0, 0.5, 1])
    xTrue = np.zeros((map.nX, T))
    xTrue[w, :] = x_w[:, None]                                            # xTrue(w,:) = x_w
    xTrue[tv, :] = smooth_random_motion(rng, T, np.where(info.spatial[tv] == 1, 6.0, 0.6),
                                        dt=dt).T

    # 4. Measurements: predictions, then noise sensor by sensor, addressed by map.aY.
    datV, ratio = 0.2, 10.0
    Y = np.zeros((map.nY, T))
    for t in range(T):                                  # for t = 1:T
        _, Y[:, t], _ = residual(np.full(map.nY, np.nan), xTrue[:, t], segment, map)
    Y0 = Y.copy()
    for n in range(segment.shape[0]):                   # for n = 1:size(segment,1)
        if segment[n, 2] == 2:                          # segment(n,3) == 2: position
            ii = slice(map.aY[n] - 1, map.aY[n] + 2)    # ii = map.aY(n):map.aY(n)+2;
            Y[ii, :] += datV * rng.standard_normal((3, T))
        elif segment[n, 2] == 4:                        # segment(n,3) == 4: quaternion
            ii = slice(map.aY[n] - 1, map.aY[n] + 3)    # ii = map.aY(n):map.aY(n)+3;
            Y[ii, :] += datV / ratio * rng.standard_normal((4, T))
            Y[ii, :] /= np.sqrt(np.sum(Y[ii, :] ** 2, axis=0))

    # 5. Priors: [map, info, S, R, V] = prepare(segment, 3, dt, datS, datR, datV, ratio);
    #    x0: time-varying entries 0, constants the truth plus a draw from their prior.
    datS, datR = [3, 20], [0, 20]                       # [constant, time-varying]
    map, info, S, R, V = prepare(segment, 3, dt, datS, datR, datV, ratio)
    x0 = np.zeros(map.nX)
    x0[w] = x_w + np.sqrt(np.diag(S))[w] * rng.standard_normal(map.nW)
    print(f"nX = {map.nX} (nP = {map.nP}, nW = {map.nW}), nY = {map.nY}, nR = {map.nR}")

    # 6. First pass, everything estimated:
    #    [X, Err, S_T, Res, Pred, Cost] = estimate(Y, x0, S, segment, map, info, R, V);
    X, Err, S_T, Res, Pred, Cost = estimate(Y, x0, S, segment, map, info, R, V)
    X_ekf, Err_ekf, *_ = estimate_ekf(Y, x0, S, segment, map, info, R, V)

    # 7. Second pass, constants fixed: map1 = prepare(segment, 1); start from the first pass.
    map1, info1 = prepare(segment, 1)
    x1, S1 = fixed_constants_start(x0, S, X, S_T, info)
    X1, Err1, *_ = estimate(Y, x1, S1, segment, map1, info1, R, V)

    # 8. Compare with the truth: per time-varying entry RMSE and ±1.96 SE coverage; constants
    #    at the last frame in standard errors.
    out = {"segment": segment, "dt": dt, "xTrue": xTrue, "Y": Y, "Y0": Y0, "x0": x0, "S": S,
           "R": R, "V": V, "X": X, "Err": Err, "S_T": S_T, "X_ekf": X_ekf, "Err_ekf": Err_ekf,
           "x1": x1, "S1": S1, "X1": X1, "Err1": Err1, "map": map, "map1": map1, "info": info}
    names = [info.names[i] for i in np.flatnonzero(tv)]
    scale = np.where(info.spatial[tv] == 2, DEG, 1.0)
    for key, Xe, Ee in (("gn", X, Err), ("ekf", X_ekf, Err_ekf), ("fixed", X1, Err1)):
        E = Xe[tv, :] - xTrue[tv, :]
        out[f"rmse_{key}"] = np.sqrt(np.mean(E ** 2, axis=1))   # sqrt(mean(E.^2, 2))
        out[f"coverage_{key}"] = np.mean(np.abs(E) <= 1.96 * Ee[tv, :], axis=1)
    print(f"\nRMSE against the truth (angles in deg)\n{'entry':<14} {'estimate':>9} "
          f"{'ekf':>9} {'2nd pass':>9}")
    for j, name in enumerate(names):
        print(f"{name:<14} " + " ".join(f"{out[f'rmse_{k}'][j] * scale[j]:>9.3f}"
                                        for k in ("gn", "ekf", "fixed")))
    print("fraction within ±1.96 SE: " + ", ".join(
        f"{k} {np.mean(out[f'coverage_{k}']):.3f}" for k in ("gn", "ekf", "fixed")))
    out["const_z"] = (X[w, -1] - x_w) / Err[w, -1]
    print(f"\n{'constant':<16} {'x0':>8} {'X(:,end)':>9} {'± Err':>8} {'truth':>7}")
    for j, i in enumerate(np.flatnonzero(w)):
        print(f"{info.names[i]:<16} {x0[i]:>8.3f} {X[i, -1]:>9.4f} {Err[i, -1]:>8.4f} "
              f"{x_w[j]:>7.3f}")
    print(f"constants' errors in standard errors: RMS {np.sqrt(np.mean(out['const_z'] ** 2)):.2f}")

    # 9. Plot: three time-varying entries, truth vs both passes; the constants' convergence.
    out["plot"] = plot(args.out, dt, out)
    return out


def plot(path: str, dt: float, r: dict) -> str | None:
    """Truth, first and second pass for base x and both hinges, and the constants' errors over
    time in their standard errors; the PNG's path, or None without matplotlib."""
    try:
        from mocap_graph.plotting import pyplot

        plt = pyplot()                                  # lazy import; Agg when headless
    except MissingExtraError as exc:
        print(f"no plot: {exc}", file=sys.stderr)
        return None
    info, X, X1, xTrue = r["info"], r["X"], r["X1"], r["xTrue"]
    t = np.arange(X.shape[1]) * dt
    rows = [info.names.index(n) for n in ("seg2.offset.x", "seg4.angle", "seg6.angle")]
    fig, axes = plt.subplots(len(rows) + 1, 1, figsize=(9, 9), sharex=True)
    for ax, i in zip(axes, rows):
        ax.plot(t, xTrue[i], "k", lw=1.2, label="truth")
        ax.plot(t, X[i], "tab:blue", lw=1, label="estimate (mode 3)")
        ax.plot(t, X1[i], "tab:green", lw=1, ls="--", label="2nd pass (constants fixed)")
        ax.set_ylabel(info.names[i])
    axes[0].legend(loc="upper right", fontsize=8)
    w = np.flatnonzero(info.type == 2)
    z = (X[w] - xTrue[w]) / r["Err"][w]
    for j, i in enumerate(w):
        axes[-1].plot(t, z[j], lw=0.8, label=info.names[i])
    axes[-1].axhspan(-1.96, 1.96, color="0.85")
    axes[-1].set_ylim(-8, 8)
    axes[-1].set_ylabel("constants: error / SE")
    axes[-1].legend(loc="upper right", fontsize=6, ncol=3)
    axes[-1].set_xlabel("time (s)")
    fig.suptitle("Example 2 (ported): 3-link arm, filter and the fixed-constants second pass")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    print(f"plot: {path}")
    return path


if __name__ == "__main__":
    main()
