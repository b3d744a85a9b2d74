"""Peers side by side (issue 4, item 2): biorbd's EKF and OpenSim's IK next to our estimators.

One synthetic whole-body trial, the same for everybody:

- the tree: OpenSim's gait2354 subject 01 (``subject01_simbody.osim``) imported by
  :func:`mocap_graph.io.import_osim` (23 coordinates, 39 markers, metres). The knee translation
  splines are frozen by the importer; OpenSim gets the same frozen tree (a copy of the .osim
  with those splines replaced by their constant), biorbd gets our tree written as a .bioMod by
  :func:`mocap_graph.io.write_biomod`. Forward kinematics of the three agree to 1e-9 m
  (tests/test_io_opensim.py), so differences below are the estimators', not the models';
- the motion: every coordinate = its default + low-pass Gaussian noise (4th-order Butterworth,
  1 Hz cutoff; ``motion_std`` rad for angles, ``trans_std`` m for the pelvis translation);
- the data: the 39 markers with ``noise`` m of white Gaussian noise, no gaps, at ``rate`` Hz.

Each estimator gets the noisy markers and the true constants (segment lengths, marker offsets);
it estimates the coordinates frame by frame (ours: ``mode=1``). We report frames per second
(wall clock of the whole trial, median over ``--repeats`` runs, one warm-up run first for ours
so numba's compile time is excluded) and the RMSE of the joint angles against the truth
(degrees, over all rotational coordinates and frames) and of the pelvis translation (mm).

Run:  ``python bench/bench_peers.py [--frames 1000] [--repeats 3]``  (needs the ``compare``
extra for the peers; a peer that does not import is reported with its error and skipped).
Writes ``bench/results/peers.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from mocap_graph.data import data_path
from mocap_graph.filters import run_filter
from mocap_graph.io import import_osim, write_biomod
from mocap_graph.io.opensim import _axis_function
from mocap_graph.kinematics import forward_kinematics
from mocap_graph.priors import compressed_priors

OSIM = "opensim_gait2354/subject01_simbody.osim"


# ----------------------------------------------------------------------------- the trial
def make_trial(n_frames: int, rate: float, motion_std: float, trans_std: float, noise: float, seed: int):
    imp = import_osim(data_path(OSIM), length_unit="m")
    model = imp.model
    dt = 1.0 / rate
    std = np.zeros(model.nX)
    for c in observed_coordinates(imp):
        std[c.state_index] = motion_std if c.rotational else trans_std
    try:  # the project's simulator, when present
        from mocap_graph.simulate import simulate

        sim = simulate(model, n_frames, x_base=imp.x0, motion_std=std, dt=dt, position_noise=noise,
                       angle_noise=0.0, seed=seed)
        X_true, Y = sim.X_true, sim.Y
        source = "mocap_graph.simulate.simulate"
    except ImportError:
        from scipy.signal import butter, filtfilt

        rng = np.random.default_rng(seed)
        b, a = butter(4, 1.0 / (0.5 * rate))
        pad = int(rate)
        W = filtfilt(b, a, rng.standard_normal((n_frames + 2 * pad, model.nX)), axis=0)[pad:-pad]
        W /= W.std(axis=0)
        X_true = imp.x0 + W * std
        P = forward_kinematics(model, X_true).p_world_segment[:, model.sensor_segments]
        Y = P.reshape(n_frames, -1) + noise * rng.standard_normal((n_frames, model.nY))
        source = "bench/bench_peers.py (Butterworth-filtered noise)"
    return imp, X_true, Y, dt, source


def observed_coordinates(imp):
    """Coordinates that move at least one marker. gait2354 has no marker on the toes, so the
    mtp angles are unobservable: they are not moved in the simulation nor scored."""
    model = imp.model
    has_marker = np.zeros(model.n_segments, bool)
    for s in model.sensor_segments:
        k = int(s)
        while k >= 0:
            has_marker[k] = True
            k = int(model.parent[k])
    seg_of_entry = np.repeat(np.arange(model.n_segments), model.x_size)
    return [c for c in imp.mapped_coordinates if has_marker[seg_of_entry[c.state_index]]]


def errors(imp, X_true, X_est) -> dict:
    """Joint-angle RMSE (deg) over the observed rotational coordinates, pelvis translation RMSE (mm)."""
    obs = observed_coordinates(imp)
    rot = [c.state_index for c in obs if c.rotational]
    tr = [c.state_index for c in obs if not c.rotational]
    d = X_est - X_true
    return {"angle_rmse_deg": float(np.degrees(np.sqrt(np.mean(d[:, rot] ** 2)))),
            "angle_max_deg": float(np.degrees(np.abs(d[:, rot]).max())),
            "translation_rmse_mm": float(1000 * np.sqrt(np.mean(d[:, tr] ** 2)))}


def timed(fn, repeats: int, warmup: bool):
    if warmup:
        fn()
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return out, statistics.median(times), times


# ----------------------------------------------------------------------------- ours
def run_ours(imp, Y, dt, noise, datR, repeats) -> list[dict]:
    """Our estimators, ``mode=1``. Brownian prior ``R = dt datR²`` per time-varying entry (rad or
    m, ``ratio=1``); broad initial uncertainty (1 rad / 1 m); constants fixed (std 1e-6)."""
    model = imp.model
    priors = compressed_priors(model, dt, datS=[1e-6, 1.0], datR=[0.0, datR], datV=noise, ratio=1.0,
                               x0=imp.x0)
    rows = []
    for name, ekf in (("mocap_graph EKF (run_filter ekf=True)", True),
                      ("mocap_graph Gauss-Newton filter (run_filter)", False)):
        out, t, ts = timed(lambda: run_filter(model, Y, priors, mode=1, ekf=ekf), repeats, True)
        rows.append(dict(estimator=name, seconds=t, runs=ts, X=out.X,
                         iterations_mean=float(np.mean(out.iterations))))
    try:
        from mocap_graph.graph import smooth  # being written in parallel (issue 4)
    except ImportError as exc:
        smooth = None
        rows.append(dict(estimator="mocap_graph batch smoother (graph.smooth)", skipped=f"not available: {exc}"))
    if smooth is not None:
        # HOOK: the batch smoother, end to end (filter initialisation + solve + all marginals).
        res, t, ts = timed(lambda: smooth(model, Y, priors, mode=1), repeats, True)
        rows.append(dict(estimator="mocap_graph batch smoother (graph.smooth, + marginals)", seconds=t,
                         runs=ts, X=res.estimates[0].X))
    return rows


# ----------------------------------------------------------------------------- biorbd
def run_biorbd(imp, Y, rate, repeats, noise_factor=1e-8, error_factor=1e-5) -> dict:
    name = "biorbd KalmanReconsMarkers (EKF)"
    try:
        import biorbd
    except Exception as exc:  # ImportError, or a shared-library error
        return dict(estimator=name, skipped=f"import biorbd failed: {type(exc).__name__}: {exc}")
    model = imp.model
    tmp = Path(tempfile.mkdtemp()) / "gait.bioMod"
    ex = write_biomod(model, imp.x0, tmp)
    bm = biorbd.Model(str(tmp))
    T = Y.shape[0]
    M = Y.reshape(T, -1, 3)
    frames = [[biorbd.NodeSegment(M[t, i]) for i in range(M.shape[1])] for t in range(T)]

    def run():
        kal = biorbd.KalmanReconsMarkers(bm, biorbd.KalmanParam(rate, noise_factor, error_factor))
        Q, Qd, Qdd = (biorbd.GeneralizedCoordinates(bm), biorbd.GeneralizedVelocity(bm),
                      biorbd.GeneralizedAcceleration(bm))
        out = np.empty((T, bm.nbQ()))
        for t in range(T):
            kal.reconstructFrame(bm, frames[t], Q, Qd, Qdd)
            out[t] = Q.to_array()
        return out

    q, t, ts = timed(run, repeats, False)
    X = np.tile(imp.x0, (T, 1))
    X[:, ex.q_state_indices] = q
    return dict(estimator=name, seconds=t, runs=ts, X=X, version=getattr(biorbd, "__version__", "?"),
                settings=f"KalmanParam(frequency={rate:g}, noiseFactor={noise_factor:g}, "
                         f"errorFactor={error_factor:g}); the first frame runs biorbd's own static "
                         f"initialisation")


# ----------------------------------------------------------------------------- OpenSim
def frozen_osim(src: Path, dst: Path, imp) -> None:
    """Copy of ``src`` whose non-linear transform axes are replaced by the constants our
    importer froze them at (so OpenSim's tree equals ours)."""
    tree = ET.parse(src)
    defaults = {c.name: c.default for c in imp.coordinates}
    for ta in tree.getroot().iter("TransformAxis"):
        cn = (ta.findtext("coordinates") or "").split()
        f = _axis_function(ta, "bench", src)
        if cn and f.kind == "nonlinear":
            v = f(defaults[cn[0]])
            for child in list(ta):
                if child.tag not in ("coordinates", "axis"):
                    ta.remove(child)
            ta.find("coordinates").text = ""
            const = ET.SubElement(ta, "Constant", name="function")
            ET.SubElement(const, "value").text = repr(v)
    tree.write(dst)


def run_opensim(imp, Y, dt, repeats, accuracy=1e-5) -> dict:
    name = "OpenSim InverseKinematicsSolver"
    try:
        import opensim as osim
    except Exception as exc:
        return dict(estimator=name, skipped=f"import opensim failed: {type(exc).__name__}: {exc}")
    tmp = Path(tempfile.mkdtemp()) / "frozen.osim"
    frozen_osim(data_path(OSIM), tmp, imp)
    osim.Logger.setLevelString("error")
    T = Y.shape[0]
    labels = list(imp.marker_names)
    M = Y.reshape(T, -1, 3)
    table = osim.TimeSeriesTableVec3()
    table.setColumnLabels(labels)
    for t in range(T):
        row = osim.RowVectorVec3(len(labels))
        for i in range(len(labels)):
            row[i] = osim.Vec3(*M[t, i])
        table.appendRow(t * dt, row)
    table.addTableMetaDataString("Units", "m")
    coord_names = [c.name for c in imp.coordinates]

    def run():
        model = osim.Model(str(tmp))
        state = model.initSystem()
        mref = osim.MarkersReference(table, osim.SetMarkerWeights())
        ik = osim.InverseKinematicsSolver(model, mref, osim.SimTKArrayCoordinateReference(), float("inf"))
        ik.setAccuracy(accuracy)
        cs = model.getCoordinateSet()
        coords = [cs.get(n) for n in coord_names]
        out = np.empty((T, len(coords)))
        state.setTime(0.0)
        ik.assemble(state)
        for t in range(T):
            state.setTime(t * dt)
            ik.track(state)
            out[t] = [c.getValue(state) for c in coords]
        return out

    q, t, ts = timed(run, repeats, False)
    X = imp.coordinates_to_state(coord_names, q)
    return dict(estimator=name, seconds=t, runs=ts, X=X, version=osim.GetVersion(),
                settings=f"accuracy {accuracy}, all marker weights 1, no coordinate tasks; "
                         f"assemble at frame 1 then track")


# ----------------------------------------------------------------------------- main
def machine() -> dict:
    import numba
    import scipy

    info = dict(platform=platform.platform(), python=platform.python_version(), cpus=os.cpu_count(),
                processor=platform.processor() or platform.machine(), numpy=np.__version__,
                scipy=scipy.__version__, numba=numba.__version__)
    try:
        with open("/proc/cpuinfo") as fh:
            info["cpu_model"] = next(ln.split(":", 1)[1].strip() for ln in fh if ln.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return info


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--rate", type=float, default=100.0)
    ap.add_argument("--repeats", type=int, default=3, help="runs per estimator (median reported)")
    ap.add_argument("--peer-repeats", type=int, default=1, help="runs per peer (OpenSim is slow)")
    ap.add_argument("--noise", type=float, default=0.002, help="marker noise std (m)")
    ap.add_argument("--motion-std", type=float, default=0.25, help="joint-angle motion std (rad)")
    ap.add_argument("--trans-std", type=float, default=0.1, help="pelvis translation motion std (m)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--datR", type=float, default=None,
                    help="our Brownian std per sqrt(s); default: matched to the simulated motion "
                         "(rms per-frame increment of the true angles / sqrt(dt))")
    ap.add_argument("--biorbd-noise-factor", type=float, default=1e-8,
                    help="biorbd KalmanParam noiseFactor (its default 1e-10; 1e-8 was the best of "
                         "1e-12, 1e-10, 1e-8 on this trial)")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "peers.json"))
    args = ap.parse_args(argv)

    imp, X_true, Y, dt, source = make_trial(args.frames, args.rate, args.motion_std, args.trans_std,
                                            args.noise, args.seed)
    if args.datR is None:
        rot = [c.state_index for c in observed_coordinates(imp) if c.rotational]
        args.datR = float(np.sqrt(np.mean(np.diff(X_true[:, rot], axis=0) ** 2)) / np.sqrt(dt))
    rows = run_ours(imp, Y, dt, args.noise, args.datR, args.repeats)
    rows.append(run_biorbd(imp, Y, args.rate, args.peer_repeats, args.biorbd_noise_factor))
    rows.append(run_opensim(imp, Y, dt, args.peer_repeats))
    results = []
    for r in rows:
        r = dict(r)
        X = r.pop("X", None)
        if X is not None:
            r.update(errors(imp, X_true, X))
            r["frames_per_second"] = args.frames / r["seconds"]
            r["ms_per_frame"] = 1000 * r["seconds"] / args.frames
        results.append(r)

    print(f"\nPeers on one synthetic gait2354 trial: {args.frames} frames at {args.rate:g} Hz, "
          f"{imp.model.nP} coordinates, {imp.model.n_sensors} markers, noise {1000 * args.noise:g} mm")
    print(f"{'estimator':<58} {'frames/s':>10} {'ms/frame':>9} {'angle RMSE':>11} {'max':>7} {'pelvis mm':>10}")
    for r in results:
        if "skipped" in r:
            print(f"{r['estimator']:<58} skipped: {r['skipped']}")
            continue
        print(f"{r['estimator']:<58} {r['frames_per_second']:>10.0f} {r['ms_per_frame']:>9.3f} "
              f"{r['angle_rmse_deg']:>9.3f} ° {r['angle_max_deg']:>6.2f}° {r['translation_rmse_mm']:>10.3f}")
    report = dict(trial=dict(model=OSIM, frames=args.frames, rate=args.rate, coordinates=imp.model.nP,
                             markers=imp.model.n_sensors, noise_m=args.noise, motion_std_rad=args.motion_std,
                             trans_std_m=args.trans_std, seed=args.seed, simulator=source,
                             our_datR=args.datR, biorbd_noise_factor=args.biorbd_noise_factor,
                             scored_coordinates=[c.name for c in observed_coordinates(imp)],
                             notes=list(imp.notes)),
                  machine=machine(), results=results)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2))
    print(f"\nwrote {out}")
    return report


if __name__ == "__main__":
    main()
