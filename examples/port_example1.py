"""Example 1 of the original toolbox, ported line by line from Matlab (``mocap_graph.compat``).

    world (root)
      └─ body         hinge about z, time-varying            θ(t)
          └─ pos      slide along body x, time-varying       d(t)     [3D position sensor]
              └─ quat hinge about y, constant                φ (tilt) [quaternion sensor]

Each line is what the Matlab script does, in the toolbox's names and shapes (``Y`` nY x T,
``X`` nX x T). Addresses in ``map`` stay 1-based, as Matlab uses them; only the indexing moves
to 0-based: Matlab's ``Y(map.aY(n):map.aY(n)+2, :)`` is ``Y[map.aY[n]-1 : map.aY[n]+2, :]``, and
Matlab's segment row ``n`` is Python's row ``n - 1``.

Settings as in the original's run of this example (500 frames at 20 Hz, ``mode = 1``: the tilt
is known, 10 rad, and only θ and d are estimated, ``x0`` = the true first frame; noise 1 length
unit on the position, 0.1 on the quaternion components). ``--mode 3`` estimates the tilt too,
starting one prior standard deviation (0.3 rad) off.

    python examples/port_example1.py [--frames 500] [--seed 1] [--mode 1] [--out port_example1.png]
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from mocap_graph.compat import estimate, estimate_ekf, prepare, residual
from mocap_graph.errors import MissingExtraError
from mocap_graph.simulate import smooth_random_motion

DEG = 180 / np.pi


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=500)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--mode", type=int, default=1, choices=(1, 3))
    ap.add_argument("--out", default="port_example1.png", help="PNG file of the plot")
    args = ap.parse_args(argv)
    T, mode = args.frames, args.mode
    rng = np.random.default_rng(args.seed)              # Matlab: randn('state', seed)

    # 1. The segment matrix: [parent, joint, sensor, axis, category] per row, 1-based parents.
    segment = np.array([[0, 0, 0, 0, 0],
                        [1, 3, 0, 3, 1],                # body: hinge about z, time-varying
                        [2, 1, 2, 1, 1],                # pos: slide along x, position sensor
                        [3, 3, 4, 2, 2]])               # quat: hinge about y, constant, quaternion

    # 2. [map, info] = prepare(segment, 3);   the layout of x, y, r
    map, info = prepare(segment, 3)                     # the toolbox's name `map` (shadows map())

    # 3. The true trajectory: xTrue = zeros(map.nX, T); constants fixed, the rest smooth noise.
    dt, tilt = 0.05, 10.0
    xTrue = np.zeros((map.nX, T))
    xTrue[info.type == 2, :] = tilt                                       # xTrue(info.type==2,:)
    xTrue[info.type == 1, :] = (np.array([[0.0], [2.0]])                  # mean θ, d
                                + smooth_random_motion(rng, T, [0.6, 6.0], dt=dt).T)

    # 4. Measurements: noise-free predictions, then noise sensor by sensor, addressed by map.aY.
    #    Matlab: [~, Y(:,t)] = residual(nan(map.nY,1), xTrue(:,t), segment, map);
    datV, ratio = 1.0, 10.0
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

    # 5. Priors and noise:
    #    [map, info, S, R, V] = prepare(segment, mode, dt, datS, datR, datV, ratio);
    datS, datR = [3, 20], [0, 5]                        # [constant, time-varying]
    map, info, S, R, V = prepare(segment, mode, dt, datS, datR, datV, ratio)
    x0 = xTrue[:, 0].copy()                             # x0 = xTrue(:,1);
    if mode == 3:                                       # the tilt, estimated, starts 1 SD off
        x0[info.type == 2] += np.sqrt(np.diag(S))[info.type == 2]
    print(f"nX = {map.nX} (nP = {map.nP}, nW = {map.nW}), nY = {map.nY}, nR = {map.nR}, "
          f"mode {mode}: {map.nJ} estimated")

    # 6. The two filters:
    #    [X, Err, S_T, Res, Pred, Cost] = estimate(Y, x0, S, segment, map, info, R, V);
    X, Err, S_T, Res, Pred, Cost = estimate(Y, x0, S, segment, map, info, R, V)
    X_ekf, Err_ekf, *_ = estimate_ekf(Y, x0, S, segment, map, info, R, V)

    # 7. Compare with the truth: RMSE and ±1.96 SE coverage of each time-varying entry.
    tv = info.type == 1                                 # tv = info.type == 1;
    names = [info.names[i] for i in np.flatnonzero(tv)]
    out = {"segment": segment, "mode": mode, "dt": dt, "xTrue": xTrue, "Y": Y, "Y0": Y0, "x0": x0,
           "S": S, "R": R, "V": V, "X": X, "Err": Err, "X_ekf": X_ekf, "Err_ekf": Err_ekf,
           "map": map, "info": info}
    print(f"\n{'entry':<14} {'GN RMSE':>9} {'EKF RMSE':>9} {'GN in ±1.96SE':>14}  (angles in deg)")
    for key, Xe, Ee in (("gn", X, Err), ("ekf", X_ekf, Err_ekf)):
        E = Xe[tv, :] - xTrue[tv, :]
        out[f"rmse_{key}"] = np.sqrt(np.mean(E ** 2, axis=1))   # sqrt(mean(E.^2, 2))
        out[f"coverage_{key}"] = np.mean(np.abs(E) <= 1.96 * Ee[tv, :], axis=1)
    scale = np.where(info.spatial[tv] == 2, DEG, 1.0)
    for j, name in enumerate(names):
        print(f"{name:<14} {out['rmse_gn'][j] * scale[j]:>9.3f} "
              f"{out['rmse_ekf'][j] * scale[j]:>9.3f} {out['coverage_gn'][j]:>14.3f}")
    if mode == 3:
        w = np.flatnonzero(info.type == 2)
        print(f"tilt at T: {X[w[0], -1]:.4f} ± {Err[w[0], -1]:.4f} rad (true {tilt})")

    # 8. Plot: each time-varying entry, truth against the filter with its ±1.96 SE band.
    out["plot"] = plot(args.out, dt, xTrue[tv], X[tv], Err[tv], X_ekf[tv], names)
    return out


def plot(path: str, dt: float, x_true, X, Err, X_ekf, names) -> str | None:
    """Truth, Gauss-Newton filter (with band) and EKF per row; the PNG's path, or None."""
    try:
        from mocap_graph.plotting import pyplot

        plt = pyplot()                                  # lazy import; Agg when headless
    except MissingExtraError as exc:
        print(f"no plot: {exc}", file=sys.stderr)
        return None
    t = np.arange(X.shape[1]) * dt
    fig, axes = plt.subplots(len(names), 1, figsize=(9, 2.6 * len(names)), sharex=True)
    for ax, xt, x, e, xe, name in zip(np.atleast_1d(axes), x_true, X, Err, X_ekf, names):
        ax.fill_between(t, x - 1.96 * e, x + 1.96 * e, color="tab:blue", alpha=0.25, lw=0)
        ax.plot(t, xt, "k", lw=1.2, label="truth")
        ax.plot(t, x, "tab:blue", lw=1, label="estimate (±1.96 SE)")
        ax.plot(t, xe, "tab:orange", lw=0.8, ls="--", label="estimate_ekf")
        ax.set_ylabel(name)
    np.atleast_1d(axes)[0].legend(loc="upper right", fontsize=8)
    np.atleast_1d(axes)[-1].set_xlabel("time (s)")
    fig.suptitle("Example 1 (ported): Gauss-Newton filter and EKF against the truth")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    print(f"plot: {path}")
    return path


if __name__ == "__main__":
    main()
