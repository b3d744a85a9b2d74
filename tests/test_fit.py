"""``mocap_graph.fit``: one subject from a lab's files, on short pieces of OpenSim's gait trials
(units, up axis, names, what is estimated, outputs read back by OpenSim)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mocap_graph.errors import DataShapeError, OptionError
from mocap_graph.fit import fit, load_model
from mocap_graph.io import MarkerData, read_mot, read_trc
from mocap_graph.io.writers import write_trc
from mocap_graph.priors import constant_kinds

WALK_FRAMES = 45
STATIC_FRAMES = 20


@pytest.fixture(scope="module")
def gait(data_dir):
    d = data_dir / "opensim_gait2354"
    lm = load_model(d / "subject01_simbody.osim")
    walk = read_trc(d / "subject01_walk1.trc")
    static = read_trc(d / "subject01_static.trc")

    def cut(m: MarkerData, n: int) -> MarkerData:
        return MarkerData(m.labels, m.Y[:n].copy(), m.rate, m.units, m.time[:n].copy())

    return lm, cut(walk, WALK_FRAMES), cut(static, STATIC_FRAMES)


@pytest.fixture(scope="module")
def default_fit(gait):
    lm, walk, static = gait
    return fit(lm, [walk], static=[static])


def _coords(res, k=-1):
    names, vals, se, rot = res.coordinates(k)
    return dict(zip(names, vals.T)), dict(zip(names, se.T))


# ------------------------------------------------------------------------------ what is estimated
def test_default_estimates_marker_offsets_only_on_both_trials(gait, default_fit):
    lm, walk, static = gait
    r = default_fit
    m = lm.model
    ci = m.constant_indices
    kinds = constant_kinds(m)
    # kept: the root body's (pelvis) markers and those of the end bodies (torso, feet)
    kept = {"R.ASIS", "L.ASIS", "V.Sacral", "Sternum", "R.Acromium", "L.Acromium", "Top.Head"} | {
        f"{side}.{name}" for side in "RL" for name in ("Heel", "Midfoot.Sup", "Midfoot.Lat", "Toe.Lat",
                                                      "Toe.Med", "Toe.Tip")}
    expect = np.array([bool(kinds["marker_offset"][i]) and m.state_names[i].split(".offset")[0] not in kept
                       for i in ci])
    np.testing.assert_array_equal(r.estimated, expect)
    assert expect.sum() == 3 * (len(lm.marker_names) - len(kept)) == 60
    # known constants are exactly the model's; estimated ones moved, with a standard error
    # between 0 and the prior's 20 mm
    np.testing.assert_array_equal(r.W[~r.estimated], lm.x0[ci][~r.estimated])
    assert np.all(r.W_stderr[~r.estimated] == 0)
    moved = np.abs(r.W[r.estimated] - lm.x0[ci][r.estimated])
    assert np.median(moved) > 1e-5
    se = r.W_stderr[r.estimated]
    assert np.all(se > 0) and np.all(se < 0.020)
    # one calibration for both trials: static first, both estimates carry the same constants
    assert [t.static for t in r.trials] == [True, False]
    assert [t.data.n_frames for t in r.trials] == [STATIC_FRAMES, WALK_FRAMES]
    for t in r.trials:
        np.testing.assert_allclose(t.estimate.X[:, ci], np.tile(r.W, (t.data.n_frames, 1)), atol=1e-12)


def test_default_fit_residuals_and_notes(default_fit):
    r = default_fit
    rms = r.rms_per_marker_mm()
    fin = np.array([v for v in rms.values() if np.isfinite(v)])
    assert np.median(fin) < 10.0  # mm: the markers are fitted to within the noise model
    notes = " ".join(r.notes)
    assert "units converted from mm to the model's m" in notes
    assert "R.Knee.Lat" in notes and "not in the data" in notes  # absent from the walk trial
    assert "R.Bicep" in notes and "ignored" in notes  # labels without a model marker
    s = r.summary()
    for word in ("frames", "missing", "iterations", "residual RMS (mm)", "least-identified", "outliers"):
        assert word in s


def test_estimate_none_keeps_every_constant(gait):
    lm, walk, _ = gait
    r = fit(lm, walk, estimate="none")
    ci = lm.model.constant_indices
    assert not r.estimated.any()
    np.testing.assert_array_equal(r.W, lm.x0[ci])
    np.testing.assert_array_equal(r.trials[0].estimate.X[:, ci], np.tile(lm.x0[ci], (WALK_FRAMES, 1)))


def test_estimate_all_calibrates_every_constant(gait):
    lm, walk, static = gait
    r = fit(lm, [walk], static=[static], estimate="all")
    assert r.estimated.all()
    m = lm.model
    ci = m.constant_indices
    kinds = constant_kinds(m)
    seg = np.array([bool(kinds["segment_length"][i]) for i in ci])
    assert np.all(r.W_stderr[seg] > 0) and np.max(np.abs(r.W[seg] - lm.x0[ci][seg])) > 1e-4
    assert r.converged


def test_bad_options_are_refused_before_any_work(gait):
    lm, walk, _ = gait
    with pytest.raises(OptionError, match="estimate"):
        fit(lm, walk, estimate="bones")
    with pytest.raises(OptionError, match="method"):
        fit(lm, walk, method="magic")
    with pytest.raises(OptionError, match="up axis"):
        fit(lm, walk, up_axis="q")


# ------------------------------------------------------------------------------ units and axes
def _transformed(m: MarkerData, R=np.eye(3), scale=1.0, units=None) -> MarkerData:
    P = m.positions() @ np.asarray(R).T * scale
    return MarkerData(m.labels, P.reshape(m.n_frames, -1), m.rate, units or m.units, m.time)


@pytest.fixture(scope="module")
def walk_fit(gait):
    lm, walk, _ = gait
    return fit(lm, walk)


def test_z_up_trial_fits_without_options(gait, walk_fit, tmp_path):
    lm, walk, _ = gait
    to_z_up = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # y (up) -> z, z -> -y
    p = write_trc(tmp_path / "walk_zup.trc", _transformed(walk, to_z_up))
    r = fit(lm, p)
    assert any("up axis z" in n and "rotated onto the model's y" in n for n in r.notes), r.notes
    a, _ = _coords(r)
    b, _ = _coords(walk_fit)
    for n in ("hip_flexion_r", "knee_angle_l", "ankle_angle_r", "pelvis_tx"):
        np.testing.assert_allclose(a[n], b[n], atol=1e-6)


def test_metre_trial_needs_no_conversion_and_gives_the_same_answer(gait, walk_fit, tmp_path):
    lm, walk, _ = gait
    p = write_trc(tmp_path / "walk_m.trc", _transformed(walk, scale=1e-3, units="m"))
    r = fit(lm, p)
    assert not any("units converted" in n for n in r.notes)
    a, _ = _coords(r)
    b, _ = _coords(walk_fit)
    for n in ("hip_flexion_l", "knee_angle_r"):
        np.testing.assert_allclose(a[n], b[n], atol=1e-6)


def test_a_trial_whose_header_states_the_wrong_unit_is_refused(gait, tmp_path):
    lm, walk, _ = gait
    p = write_trc(tmp_path / "walk_says_m.trc", _transformed(walk, units="m"))  # mm values, "m" header
    with pytest.raises(OptionError, match="looks wrong"):
        fit(lm, p)


# ------------------------------------------------------------------------------ names
def test_mapping_file_renames_lab_labels(gait, walk_fit, tmp_path):
    lm, walk, _ = gait
    lab = MarkerData(tuple(f"LAB{i:02d}" for i in range(walk.n_markers)), walk.Y, walk.rate, walk.units, walk.time)
    mp = tmp_path / "names.csv"
    mp.write_text("model_name,data_label\n" + "".join(
        f"{name},LAB{i:02d}\n" for i, name in enumerate(walk.labels) if name in lm.marker_names), encoding="utf-8")
    r = fit(lm, lab, mapping=mp)
    a, _ = _coords(r)
    b, _ = _coords(walk_fit)
    np.testing.assert_allclose(a["knee_angle_r"], b["knee_angle_r"], atol=1e-6)
    assert any("ignored" in n and "LAB" in n for n in r.notes)  # the unmapped arm markers


def test_a_segment_without_any_seen_marker_is_an_error(gait):
    lm, walk, _ = gait
    foot = [lab for lab in walk.labels if lab.startswith("R.") and any(k in lab for k in ("Heel", "Midfoot", "Toe"))]
    keep = [lab for lab in walk.labels if lab not in foot]
    with pytest.raises(DataShapeError) as e:
        fit(lm, walk.select(keep))
    assert "calcn_r" in str(e.value) and "R.Heel" in str(e.value)


# ------------------------------------------------------------------------------ methods
def test_filter_and_both(gait, walk_fit):
    lm, walk, _ = gait
    rf = fit(lm, walk, method="filter")
    assert rf.smoother is None and len(rf.filter_estimates) == 1
    a, _ = _coords(rf)
    b, _ = _coords(walk_fit)
    # the filter sees only the past, the smoother everything: close, not equal
    d = np.abs(a["knee_angle_r"] - b["knee_angle_r"])
    assert 0 < np.median(d) < 5.0
    rb = fit(lm, walk, method="both")
    assert rb.comparison is not None and "knee_angle_r" in rb.comparison and "SE filter" in rb.comparison


# ------------------------------------------------------------------------------ outputs
def test_write_outputs_read_back_by_us_and_by_opensim(default_fit, tmp_path):
    osim = pytest.importorskip("opensim")
    r = default_fit
    paths = r.write(tmp_path / "out")
    names = {p.name for p in paths}
    assert [t.name for t in r.trials] == ["static1", "trial1"]
    for stem in ("static1", "trial1"):
        assert {f"{stem}.mot", f"{stem}_stderr.sto", f"{stem}_stderr.csv", f"{stem}_markers.trc"} <= names
    assert {"calibration.csv", "calibration.json", "fit.npz"} <= names
    coords, se = _coords(r)
    out = tmp_path / "out"
    # joint angles: OpenSim reads them, with the model's coordinate names and our values (deg)
    table = osim.TimeSeriesTable(str(out / "trial1.mot"))
    labels = list(table.getColumnLabels())
    assert labels == list(coords)
    assert table.getNumRows() == WALK_FRAMES
    col = table.getDependentColumn("knee_angle_r").to_numpy()
    np.testing.assert_allclose(col, coords["knee_angle_r"], rtol=0, atol=1e-9)
    mot = read_mot(out / "trial1.mot")
    assert mot.in_degrees
    np.testing.assert_allclose(mot.column("pelvis_ty"), coords["pelvis_ty"], atol=1e-12)  # metres
    sto = read_mot(out / "trial1_stderr.sto")
    np.testing.assert_allclose(sto.column("hip_flexion_r"), se["hip_flexion_r"], atol=1e-12)
    assert np.all(se["hip_flexion_r"] > 0)
    # gap-filled markers: every model marker in every frame, also those the trial lacks
    trc = read_trc(out / "trial1_markers.trc")
    assert trc.labels == r.model.marker_names and not np.isnan(trc.Y).any()
    np.testing.assert_allclose(trc.Y, r.trials[1].estimate.prediction, atol=1e-12)
    # calibration: all constants, the estimated ones with their standard errors
    cal = json.loads((out / "calibration.json").read_text(encoding="utf-8"))
    assert len(cal["constants"]) == len(r.constants)
    row = next(c for c in cal["constants"] if c["name"] == "R.Thigh.Upper.offset.x")
    k = r.constants.index("R.Thigh.Upper.offset.x")
    assert row["estimated"] and row["value"] == pytest.approx(r.W[k]) and row["stderr"] == pytest.approx(r.W_stderr[k])
    assert cal["least_identified"] and cal["least_identified"][0]["direction"]
    npz = np.load(out / "fit.npz")
    np.testing.assert_array_equal(npz["trial1_X"], r.trials[1].estimate.X)
    np.testing.assert_array_equal(npz["constants_value"], r.W)


# ------------------------------------------------------------------------------ a model built in Python
def _pelvis_knee(T: int, noise_m: float = 0.0, seed: int = 0):
    """A model that is not an .osim: a free pelvis, a knee hinge, five markers interleaved with
    an orientation sensor; its true states (T frames at 100 Hz: the pelvis drifting, the knee
    swinging) and the markers as MarkerData in metres (in an order other than the model's),
    with ``noise_m`` Gaussian noise."""
    from mocap_graph.kinematics import forward_kinematics
    from mocap_graph.model import KinematicModel, Segment

    segs = [Segment("ground", None, "root"),
            Segment("pelvis.t", "ground", "translation", category="time-varying"),
            Segment("pelvis.r", "pelvis.t", "rotation", category="time-varying"),
            Segment("m1", "pelvis.r", "translation", category="constant", sensor="position"),
            Segment("imu", "pelvis.r", "translation", category="constant", sensor="quaternion"),
            Segment("m2", "pelvis.r", "translation", category="constant", sensor="position"),
            Segment("m3", "pelvis.r", "translation", category="constant", sensor="position"),
            Segment("knee", "pelvis.r", "hinge", axis="z", category="time-varying"),
            Segment("m4", "knee", "translation", category="constant", sensor="position"),
            Segment("m5", "knee", "translation", category="constant", sensor="position")]
    m = KinematicModel.from_segments(segs)
    x0 = np.zeros(m.nX)
    offsets = {"m1": [0.1, 0, 0], "m2": [0, 0.1, 0], "m3": [0, 0, 0.12], "m4": [0.3, -0.05, 0.02],
               "m5": [0.25, 0.04, -0.03], "imu": [0, 0, 0]}
    for name, v in offsets.items():
        k = m.segment_index(name)
        x0[m.x_start[k]:m.x_start[k] + 3] = v
    t = np.arange(T) / 100.0
    X = np.tile(x0, (T, 1))
    X[:, m.state_index("pelvis.t.offset.x")] = 0.5 + 0.3 * t
    X[:, m.state_index("pelvis.r.rotvec.z")] = 0.2
    X[:, m.state_index("knee.angle")] = 0.6 * np.sin(2 * np.pi * t)
    k_m = [m.segment_index(n) for n in ("m1", "m2", "m3", "m4", "m5")]
    P = forward_kinematics(m, X).p_world_segment[:, k_m]
    P = P + noise_m * np.random.default_rng(seed).standard_normal(P.shape)
    data = MarkerData(("m5", "m1", "m2", "m3", "m4"), np.concatenate([P[:, 4:5], P[:, :4]], axis=1).reshape(T, -1),
                      100.0, "m", t)
    return m, x0, X, data


def test_fit_a_kinematic_model_with_an_orientation_sensor(tmp_path):
    """A model that is not an .osim: markers interleaved with an orientation sensor (no data in a
    marker file: missing), known constants from the priors' x0, the hinge recovered, the .mot in
    state names and degrees."""
    from mocap_graph.priors import physical_priors

    m, x0, X, data = _pelvis_knee(40)
    pr = physical_priors(m, 0.01, x0=x0)
    r = fit(m, data, priors=pr, estimate="none")
    assert any("non-marker sensors" in n for n in r.notes)
    est = r.trials[0].estimate
    err = est["knee.angle"] - X[:, m.state_index("knee.angle")]
    se = est.stderr("knee.angle")
    # noise-free data under a 10 mm noise model: the error is the prior's smoothing, within the
    # standard errors the smoother reports (about 2 deg for markers 0.3 m from the joint)
    assert np.all(np.abs(err) <= 3 * se) and np.max(np.abs(err)) < np.radians(3)
    paths = r.write(tmp_path)
    mot = read_mot(tmp_path / "trial1.mot")
    np.testing.assert_allclose(mot.column("knee.angle"), np.degrees(est["knee.angle"]), atol=1e-9)
    assert "pelvis.t.offset.x" in mot.names and len(paths) >= 7
    assert r.noise is None and not (tmp_path / "noise.json").exists()


def test_fit_estimates_the_noise_from_the_trial(tmp_path):
    """``noise="estimate"``: markers with 2 mm noise under the default 10 mm noise model; EM
    finds each marker's noise within 15% (300 frames x 3 axes per marker), the priors returned
    hold it, the summary names it, noise.json has it in mm, and the filter of method='both' runs
    at the estimated noise. EM from the given noise alone (``noise_options``: the estimate, not
    the starts, which are tests/test_noise_starts.py's)."""
    from mocap_graph.priors import physical_priors

    m, x0, X, data = _pelvis_knee(300, noise_m=0.002, seed=1)
    pr = physical_priors(m, 0.01, x0=x0)
    r = fit(m, data, priors=pr, estimate="none", noise="estimate", method="both", noise_options={"starts": 1})
    assert r.noise is not None and len(r.noise.info["starts"]) == 1
    for n in ("m1", "m2", "m3", "m4", "m5"):
        assert r.noise.sensor_std[n] == pytest.approx(0.002, rel=0.15), (n, r.noise.sensor_std[n])
    rows = m.sensor_r_rows(m.sensor_names().index("m4"))
    assert np.sqrt(r.priors.V[rows.start, rows.start]) == pytest.approx(r.noise.sensor_std["m4"], rel=1e-12)
    assert r.smoother is r.noise.result
    assert any("noise estimated by EM" in n for n in r.notes) and "noise estimated by EM" in r.summary()
    # the filter of 'both' ran at the estimated noise, not at the given one
    given = fit(m, data, priors=pr, estimate="none", method="filter")
    assert np.max(np.abs(r.filter_estimates[0].X - given.filter_estimates[0].X)) > 1e-6
    assert np.max(np.abs(r.filter_estimates[0].Err - given.filter_estimates[0].Err)) > 1e-6
    r.write(tmp_path)
    doc = json.loads((tmp_path / "noise.json").read_text())
    m4 = next(s for s in doc["sensors"] if s["name"] == "m4")
    assert m4["kind"] == "position" and m4["std_mm"] == pytest.approx(1000 * r.noise.sensor_std["m4"], rel=1e-9)
    assert {d["name"] for d in doc["drift"]} >= {"knee.angle"}
    assert np.all(np.diff(doc["log_likelihood"]) >= 0)
    with pytest.raises(OptionError, match="needs the smoother"):
        fit(m, data, priors=pr, estimate="none", noise="estimate", method="filter")
    with pytest.raises(OptionError, match="noise must be one of"):
        fit(m, data, priors=pr, noise="guess")
    with pytest.raises(OptionError, match="unknown option.*'per'.*expected some of starts"):
        fit(m, data, priors=pr, noise="estimate", noise_options={"per": "axis"})
    with pytest.raises(OptionError, match="need noise='estimate', got noise='given'"):
        fit(m, data, priors=pr, noise_options={"starts": 2})
    for bad, msg in (({"tol": -1.0}, "tol must be"), ({"accelerate": "yes"}, "accelerate must be True or False"),
                     ({"max_halvings": -1}, "max_halvings must be an integer >= 0")):
        with pytest.raises(OptionError, match=msg):
            fit(m, data, priors=pr, noise="estimate", noise_options=bad)


def test_load_model_reads_the_shipped_model_files():
    """.toml model files (mocap_graph.modelfile): model, x0, prior_std, units and known entries."""
    from pathlib import Path

    from mocap_graph.modelfile import load_model_file

    files = sorted((Path(__file__).resolve().parents[1] / "mocap_graph" / "models").glob("*.toml"))
    assert files
    for f in files:
        lm = load_model(f)
        mf = load_model_file(f)
        assert lm.model.nX == mf.model.nX and lm.units == mf.units
        np.testing.assert_array_equal(lm.x0, mf.x0)
        np.testing.assert_array_equal(np.isnan(lm.prior_std), np.isnan(mf.prior_std))
        n_pos = sum(1 for s in lm.model.sensor_segments if lm.model.sensor[s] == 2)
        assert len(lm.marker_names) == n_pos


def test_load_model_errors(tmp_path):
    from mocap_graph.errors import DataNotFoundError, ModelError

    with pytest.raises(DataNotFoundError, match="nope.osim"):
        load_model(tmp_path / "nope.osim")
    bad = tmp_path / "seg.txt"
    bad.write_text("0 0 0 0 0\n1 3 2\n", encoding="utf-8")
    with pytest.raises(ModelError, match="line 2"):
        load_model(bad)
    with pytest.raises(OptionError, match="model must be"):
        load_model(42)


def test_z_up_c3d_fits_without_options(gait, walk_fit, tmp_path):
    """The issue's case: a z-up C3D (written with ezc3d, in mm) and a y-up OpenSim model."""
    ezc3d = pytest.importorskip("ezc3d")
    lm, walk, _ = gait
    P = walk.positions() @ np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]]).T  # y up -> z up
    from helpers import write_c3d

    pts = np.ones((4, walk.n_markers, walk.n_frames))
    pts[:3] = np.nan_to_num(P, nan=0.0).transpose(2, 1, 0)  # 0 0 0: a gap, as C3D exporters write it
    path = tmp_path / "walk_zup.c3d"
    write_c3d(path, pts, walk.rate, walk.labels, units="mm")
    r = fit(lm, path)
    notes = " ".join(r.notes)
    assert "up axis z" in notes and "units converted from mm" in notes
    a, _ = _coords(r)
    b, _ = _coords(walk_fit)
    for n in ("hip_flexion_r", "knee_angle_r", "ankle_angle_l"):
        np.testing.assert_allclose(a[n], b[n], atol=1e-3)  # degrees; the C3D holds float32
