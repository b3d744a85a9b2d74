"""Subject scaling against OpenSim's Scale tool (issue 11, item 4 and its acceptance).

OpenSim: its Scale tool run from Python with the example's own setup file
(``subject01_Setup_Scale.xml``: measurements from marker pairs of ``subject01_static.trc``, the
manual scales of femur and tibia, then the marker placer on the static trial), in a temporary
copy of ``opensim_gait2354/`` (the setup's paths are relative), then OpenSim IK on
``subject01_walk1.trc`` with ``subject01_Setup_IK.xml`` (its marker weights, 0.4-1.6 s) on the
scaled model.

Ours: :func:`mocap_graph.scaling.scale_model` of ``gait2354_simbody.osim`` (its scale marker
set) with the bodies grouped as the setup's measurements group them (torso, pelvis, thigh =
femurs, shank = tibias and tali, foot = calcanei and toes; patellae are not in the model),
uniform factors, prior 1 ± 0.1, markers ± 5 mm about their
scaled positions, fitted by :func:`mocap_graph.scaling.fit_scaled` (2 passes) on the static and
the walking trial together.

Marker RMS: sqrt of the mean squared 3D marker error over the walk's frames in 0.4-1.6 s and
the markers OpenSim's IK uses (weight > 0, in the model and the data), for OpenSim at its IK
coordinates on its scaled model (our importer's forward kinematics, exact on that model to
1e-6 m) and for ours at our smoother's states.

Run: ``python bench/bench_scaling.py [--static-frames A:B] [--walk-range 0.4:1.6] [--passes 2]``.
Writes ``bench/results/scaling.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from mocap_graph.data import data_path  # noqa: E402

FOLDER = "opensim_gait2354"


def setup_groups_in_model() -> dict:
    """The Scale setup's measurement groups, restricted to the model's bodies."""
    from mocap_graph.io import import_osim
    from mocap_graph.scaling import setup_groups

    folder = Path(data_path(FOLDER))
    bodies = import_osim(folder / "gait2354_simbody.osim").body_segments
    return {g: tuple(b for b in bs if b in bodies)
            for g, bs in setup_groups(folder / "subject01_Setup_Scale.xml").items()}
IK_RANGE = (0.4, 1.6)


def ik_markers(setup_ik: Path) -> list[str]:
    """Markers with a positive weight in an IK setup's task set."""
    out = []
    for t in ET.parse(setup_ik).getroot().iter("IKMarkerTask"):
        ap = t.find("apply")
        w = t.find("weight")
        if (ap is None or (ap.text or "").strip().lower() != "false") and (w is None or float(w.text or 1) > 0):
            out.append(str(t.get("name")))
    return out


def run_opensim(workdir: Path | None = None) -> dict:
    """OpenSim Scale (setup file as shipped) then IK on the walk; returns the scale factors
    per body (``factors``: applied, i.e. the measurements then the setup's manual scales of
    femur and tibia; ``measured``: the measurements alone, from a second Scale run with
    ``scaling_order = measurements`` and no marker placement), the paths of the scaled model
    and the IK motion, and the times."""
    import opensim as osim

    osim.Logger.setLevelString("error")
    src = Path(data_path(FOLDER))
    tmp = Path(workdir or tempfile.mkdtemp(prefix="mocap_graph_scale_"))
    for f in src.iterdir():
        if f.suffix in (".osim", ".trc", ".xml"):
            shutil.copy(f, tmp / f.name)
    (tmp / "subject01_simbody.osim").unlink()  # the shipped result: OpenSim must write its own
    cwd = os.getcwd()
    try:
        os.chdir(tmp)
        t0 = time.perf_counter()
        ok = osim.ScaleTool(str(tmp / "subject01_Setup_Scale.xml")).run()
        t_scale = time.perf_counter() - t0
        if not ok:
            raise RuntimeError(f"OpenSim's Scale tool failed in {tmp}")
        ik = osim.InverseKinematicsTool(str(tmp / "subject01_Setup_IK.xml"))
        ik.set_model_file(str(tmp / "subject01_simbody.osim"))
        ik.setResultsDir(str(tmp))
        ik.set_output_motion_file(str(tmp / "ik_scaled.mot"))
        t0 = time.perf_counter()
        ok = ik.run()
        t_ik = time.perf_counter() - t0
        if not ok:
            raise RuntimeError(f"OpenSim IK failed in {tmp}")
    finally:
        os.chdir(cwd)
    factors = _scale_set(tmp / "subject01_scaleSet_applied.xml")
    # the measurements alone
    tree = ET.parse(tmp / "subject01_Setup_Scale.xml")
    r = tree.getroot()
    for el in r.iter("scaling_order"):
        el.text = " measurements "
    for mp in r.iter("MarkerPlacer"):
        ap = mp.find("apply")
        if ap is not None:
            ap.text = " false "
    for ms in r.iter("ModelScaler"):
        for tag, name in (("output_model_file", "measured_only.osim"), ("output_scale_file", "measured_scales.xml")):
            e = ms.find(tag)
            if e is not None:
                e.text = name
    tree.write(tmp / "setup_measured.xml")
    try:
        os.chdir(tmp)
        osim.ScaleTool(str(tmp / "setup_measured.xml")).run()  # False without a marker placement
        if not (tmp / "measured_scales.xml").exists():
            raise RuntimeError(f"OpenSim's Scale tool (measurements only) failed in {tmp}")
    finally:
        os.chdir(cwd)
    measured = _scale_set(tmp / "measured_scales.xml")
    return dict(dir=str(tmp), model=str(tmp / "subject01_simbody.osim"), mot=str(tmp / "ik_scaled.mot"),
                factors=factors, measured=measured, seconds_scale=t_scale, seconds_ik=t_ik,
                version=osim.GetVersion())


def _scale_set(path: Path) -> dict:
    out = {}
    for sc in ET.parse(path).getroot().iter("Scale"):
        seg = (sc.findtext("segment") or "").strip()
        out[seg] = [float(v) for v in (sc.findtext("scales") or "").split()]
    return out


def _data_in(labels, d, rows) -> np.ndarray:
    """(T, M, 3) positions of ``labels`` in MarkerData ``d`` at ``rows``, in metres."""
    L = {"mm": 1e-3, "m": 1.0, "cm": 1e-2}[d.units]
    Y = np.asarray(d.Y, float).reshape(d.n_frames, -1, 3)
    idx = [list(d.labels).index(n) for n in labels]
    return Y[rows][:, idx] * L


def opensim_rms(osr: dict, markers: list[str]) -> dict:
    """Marker RMS (mm) of OpenSim's IK on its scaled model over ``IK_RANGE`` and ``markers``."""
    from mocap_graph.initial_pose import marker_segments
    from mocap_graph.io import import_osim, read_markers, read_mot
    from mocap_graph.kinematics import forward_kinematics

    imp = import_osim(osr["model"])
    mot = read_mot(osr["mot"])
    X = imp.coordinates_to_state(mot.names, mot.values, in_degrees=mot.in_degrees)
    P = np.stack([forward_kinematics(imp.model, x).p_world_segment[0][marker_segments(imp.model)] for x in X])
    d = read_markers(Path(data_path(FOLDER)) / "subject01_walk1.trc")
    rows = [int(np.argmin(np.abs(d.time - t))) for t in mot.time]
    mk = [m for m in markers if m in imp.marker_names and m in d.labels]
    D = _data_in(mk, d, rows)
    Pm = P[:, [imp.marker_names.index(m) for m in mk]]
    e2 = np.sum((Pm - D) ** 2, axis=2)
    ok = np.isfinite(e2)
    return dict(rms_mm=float(np.sqrt(e2[ok].mean()) * 1000), frames=len(rows), markers=mk,
                per_marker_mm={m: float(np.sqrt(np.nanmean(e2[:, j])) * 1000) for j, m in enumerate(mk)})


def run_ours(static_frames: tuple[int, int] | None = None, walk_range: tuple[float, float] | None = None,
             passes: int = 2, groups: dict | None = None):
    """Our scaling on the static trial (optionally frames ``static_frames``) and the walk
    (optionally the times ``walk_range``); returns (ScaleFit, walk MarkerData, seconds)."""
    from mocap_graph.io import import_osim, read_markers
    from mocap_graph.scaling import fit_scaled, scale_model

    folder = Path(data_path(FOLDER))
    imp = import_osim(folder / "gait2354_simbody.osim", marker_set=folder / "gait2354_Scale_MarkerSet.xml")
    st = read_markers(folder / "subject01_static.trc")
    wk = read_markers(folder / "subject01_walk1.trc")
    if static_frames is not None:
        a, b = static_frames
        st = dataclasses.replace(st, Y=st.Y[a:b], time=st.time[a:b])
    if walk_range is not None:
        sel = (wk.time >= walk_range[0] - 1e-9) & (wk.time <= walk_range[1] + 1e-9)
        wk = dataclasses.replace(wk, Y=wk.Y[sel], time=wk.time[sel])
    sm = scale_model(imp, bodies=groups or setup_groups_in_model())
    t0 = time.perf_counter()
    sf = fit_scaled(sm, [wk], static=[st], passes=passes)
    return sf, wk, time.perf_counter() - t0


def ours_rms(sf, wk, markers: list[str], time_range=IK_RANGE) -> dict:
    """Marker RMS (mm) of our walk fit over ``time_range`` and ``markers`` (every observed
    sample, outliers included)."""
    from mocap_graph.initial_pose import marker_columns

    tr = [t for t in sf.result.trials if not t.static][0]
    est = tr.estimate
    r = np.asarray(est.residual, float)[:, marker_columns(est.model, residual=True)]
    names = list(sf.scaled.imp.marker_names)
    mk = [m for m in markers if m in names and m in wk.labels]
    rows = np.flatnonzero((wk.time >= time_range[0] - 1e-9) & (wk.time <= time_range[1] + 1e-9))
    e2 = np.sum(r[rows][:, [names.index(m) for m in mk]] ** 2, axis=2)
    ok = np.isfinite(e2)
    L = sf.result.length_factor_mm
    return dict(rms_mm=float(np.sqrt(e2[ok].mean()) * L), frames=int(rows.size), markers=mk,
                per_marker_mm={m: float(np.sqrt(np.nanmean(e2[:, j])) * L) for j, m in enumerate(mk)})


def _rms_per_coordinate(names, q, Q, scored) -> tuple[float, dict]:
    d = np.degrees(q[:, scored] - Q[:, scored])
    per = {names[j]: float(v) for j, v in zip(scored, np.sqrt(np.mean(d ** 2, axis=0)))}
    return float(np.sqrt(np.mean(d ** 2))), dict(sorted(per.items(), key=lambda kv: -kv[1]))


def opensim_ik_on_ours(sf, osr: dict) -> dict:
    """Our scaled model written by :func:`mocap_graph.scaling.export_scaled_osim`, OpenSim IK
    on it vs our walk angles: RMS (deg) over the rotational coordinates (mtp and locked ones
    excluded), over all and per coordinate, for

    - ``used``: the acceptance's comparison: every marker weight 1 (our noise model), no
      coordinate tasks, accuracy 1e-8 (``tests/helpers.py`` ``opensim_ik``, as for the
      calibrated export), fed the walk's samples our smoother used (its outliers missing),
      every frame of the walk;
    - ``all_samples``: the same with every observed sample (our outliers included);
    - ``own_predicted_max_deg``: the largest difference when fed our own predicted markers
      (the models agree: about 1e-4 deg);
    - ``setup``: OpenSim's IK tool with ``subject01_Setup_IK.xml`` (its marker weights, the
      coordinate tasks holding subtalar and mtp at 0 with weight 1000, 0.4-1.6 s): a different
      estimator, for reference."""
    import opensim as osim

    from mocap_graph.initial_pose import marker_segments
    from mocap_graph.io import read_mot
    from mocap_graph.kinematics import forward_kinematics
    from mocap_graph.scaling import export_scaled_osim

    sys.path.insert(0, str(ROOT / "tests"))
    from helpers import opensim_ik

    tmp = Path(osr["dir"])
    out = export_scaled_osim(sf, tmp / "ours_scaled.osim")
    imp = sf.scaled.imp
    ti, names, Q = sf.coordinates()
    tr = sf.result.trials[ti]
    X = sf.scaled.model.apply_couplings(np.asarray(tr.estimate.X, float))
    scored = [j for j, n in enumerate(names) if imp.coordinate(n).rotational and "mtp" not in n]
    labels = list(tr.data.labels)
    P = tr.data.positions()
    Pu = P.copy()
    mask = np.asarray(sf.result.outliers[ti], bool)
    for k, mk in enumerate(imp.marker_names):
        Pu[mask[:, k], labels.index(mk)] = np.nan
    res: dict = {}
    t0 = time.perf_counter()
    for key, Y in (("used", Pu), ("all_samples", P)):
        q = opensim_ik(out, dataclasses.replace(tr.data, Y=Y.reshape(tr.data.n_frames, -1)), names, Q[0])
        rms, per = _rms_per_coordinate(names, q, Q, scored)
        res[key] = dict(rms_deg=rms, per_coordinate_deg=per)
    res["seconds_ik_used_and_all"] = time.perf_counter() - t0
    res["outlier_samples"] = int(mask.sum())
    L = {"m": 1.0, "cm": 100.0, "mm": 1000.0}[imp.length_unit]
    Pp = np.full_like(P, np.nan)
    Pp[:, [labels.index(mk) for mk in imp.marker_names]] = (
        forward_kinematics(sf.scaled.model, X).p_world_segment[:, marker_segments(sf.scaled.model)] / L)
    q = opensim_ik(out, dataclasses.replace(tr.data, Y=Pp.reshape(tr.data.n_frames, -1), units="m"), names, Q[0])
    res["own_predicted_max_deg"] = float(np.degrees(np.abs(q[:, scored] - Q[:, scored])).max())
    # OpenSim's IK tool with the setup file
    ik = osim.InverseKinematicsTool(str(tmp / "subject01_Setup_IK.xml"))
    ik.set_model_file(str(out))
    ik.setResultsDir(str(tmp))
    ik.set_output_motion_file(str(tmp / "ik_ours.mot"))
    cwd = os.getcwd()
    try:
        os.chdir(tmp)
        if not ik.run():
            raise RuntimeError(f"OpenSim IK on our scaled model failed in {tmp}")
    finally:
        os.chdir(cwd)
    mot = read_mot(tmp / "ik_ours.mot")
    rows = [int(np.argmin(np.abs(tr.data.time - t))) for t in mot.time]
    cols = [list(mot.names).index(n) for n in names]
    q = mot.values[:, cols]
    if mot.in_degrees:
        q = np.where([imp.coordinate(n).rotational for n in names], np.radians(q), q)
    rms, per = _rms_per_coordinate(names, q, Q[rows], scored)
    res["setup"] = dict(rms_deg=rms, per_coordinate_deg=per, frames=len(rows))
    res["frames"] = int(X.shape[0])
    return res


def table(sf, osr: dict) -> list[dict]:
    rows = []
    for g, bodies in sf.scaled.groups.items():
        s, se = sf.factors[g], sf.factors_stderr[g]
        o = [osr["factors"].get(b, [np.nan])[0] for b in bodies]
        om = [osr["measured"].get(b, [np.nan])[0] for b in bodies]
        rows.append(dict(group=g, bodies=list(bodies), ours=float(s[0]), stderr=float(se[0]),
                         opensim=[float(v) for v in o], opensim_measured=float(np.mean(om))))
    return rows


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--static-frames", default=None, help="A:B, 0-based frames of the static trial")
    ap.add_argument("--walk-range", default=None, help="T0:T1 seconds of the walk (default: all of it)")
    ap.add_argument("--passes", type=int, default=2)
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "scaling.json"))
    a = ap.parse_args(argv)
    sfr = tuple(int(v) for v in a.static_frames.split(":")) if a.static_frames else None
    wr = tuple(float(v) for v in a.walk_range.split(":")) if a.walk_range else None
    osr = run_opensim()
    markers = ik_markers(Path(osr["dir"]) / "subject01_Setup_IK.xml")
    o_rms = opensim_rms(osr, markers)
    sf, wk, secs = run_ours(sfr, wr, a.passes)  # type: ignore[arg-type]
    u_rms = ours_rms(sf, wk, markers)
    rows = table(sf, osr)
    ik_ours = opensim_ik_on_ours(sf, osr)
    print(f"OpenSim {osr['version']}: Scale {osr['seconds_scale']:.1f} s, IK {osr['seconds_ik']:.1f} s; "
          f"ours {secs:.1f} s ({a.passes} passes, {sf.result.iterations} iterations in the last)")
    print(f"{'group':<8} {'bodies':<34} {'ours':>7} {'± se':>7} {'OS measured':>11} {'OS applied':>16}")
    for r in rows:
        os_s = "/".join(f"{v:.4f}" for v in sorted(set(r['opensim']), key=r['opensim'].index))
        print(f"{r['group']:<8} {','.join(r['bodies']):<34} {r['ours']:7.4f} {r['stderr']:7.4f} "
              f"{r['opensim_measured']:11.4f} {os_s:>16}")
    print(f"marker RMS on the walk ({IK_RANGE[0]}-{IK_RANGE[1]} s, {len(u_rms['markers'])} markers): "
          f"ours {u_rms['rms_mm']:.2f} mm, OpenSim {o_rms['rms_mm']:.2f} mm")
    for key, what in (("used", "unit weights, the samples our smoother used"),
                      ("all_samples", "unit weights, every sample"),
                      ("setup", "the IK setup file: its weights and coordinate tasks")):
        r = ik_ours[key]
        worst = ", ".join(f"{n} {v:.2f}" for n, v in list(r["per_coordinate_deg"].items())[:3])
        print(f"OpenSim IK on our exported scaled model ({what}) vs our joint angles: RMS {r['rms_deg']:.3f} deg "
              f"over {len(r['per_coordinate_deg'])} rotational coordinates (worst: {worst})")
    print(f"  fed our own predicted markers: largest difference {ik_ours['own_predicted_max_deg']:.2g} deg")
    out = dict(opensim=dict(version=osr["version"], factors=osr["factors"], measured=osr["measured"], rms=o_rms,
                            seconds_scale=osr["seconds_scale"], seconds_ik=osr["seconds_ik"]),
               ours=dict(factors={g: sf.factors[g].tolist() for g in sf.factors},
                         stderr={g: sf.factors_stderr[g].tolist() for g in sf.factors}, rms=u_rms,
                         seconds=secs, passes=a.passes, iterations=sf.result.iterations,
                         converged=bool(sf.result.converged), warnings=list(sf.result.warnings)),
               opensim_ik_on_ours=ik_ours, table=rows, static_frames=sfr, walk_range=wr)
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(out, indent=1, default=float))
    print(f"wrote {a.out}")
    return out


if __name__ == "__main__":
    main()
