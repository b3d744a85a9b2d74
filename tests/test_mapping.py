"""Marker mapping, units, up axis, the rigid fit, physical priors and the initial pose."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mocap_graph.errors import DataShapeError, FileFormatError, OptionError
from mocap_graph.io import MarkerData
from mocap_graph.mapping import (
    axis_vector,
    kabsch,
    match_markers,
    read_mapping,
    reconcile_units,
    rotate_markers,
    up_rotation,
)
from mocap_graph.model import KinematicModel, Segment
from mocap_graph.priors import constant_kinds, physical_priors


def _data(labels, T=4, units="mm", seed=0):
    rng = np.random.default_rng(seed)
    return MarkerData(tuple(labels), rng.normal(size=(T, 3 * len(labels))), 100.0, units,
                      np.arange(T) / 100.0)


# ------------------------------------------------------------------------------ mapping files
def test_read_mapping_csv_with_header_and_comments(tmp_path):
    p = tmp_path / "map.csv"
    p.write_text("model_name,data_label\n# a comment\nR.ASIS,RASI\nL.ASIS, LASI \n\n", encoding="utf-8")
    assert read_mapping(p) == {"R.ASIS": "RASI", "L.ASIS": "LASI"}


def test_read_mapping_flat_yaml(tmp_path):
    p = tmp_path / "map.yaml"
    p.write_text("---\n# lab names\nR.ASIS: RASI\n'L.ASIS': \"LASI\"  # quoted\nV.Sacral: 'S:ACR'\n",
                 encoding="utf-8")
    assert read_mapping(p) == {"R.ASIS": "RASI", "L.ASIS": "LASI", "V.Sacral": "S:ACR"}


@pytest.mark.parametrize("name,text,line", [
    ("dup.csv", "a,b\nc,d\na,e\n", 3),
    ("three.csv", "a,b\nc,d,e\n", 2),
    ("nested.yaml", "a: b\nc:\n  d: e\n", 2),
    ("indented.yaml", "a: b\n  d: e\n", 2),
    ("nocolon.yaml", "a: b\njust text\n", 2),
])
def test_read_mapping_errors_name_file_and_line(tmp_path, name, text, line):
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    with pytest.raises(FileFormatError) as e:
        read_mapping(p)
    assert e.value.line == line and name in str(e.value)


def test_read_mapping_unknown_extension(tmp_path):
    p = tmp_path / "map.txt"
    p.write_text("a,b\n")
    with pytest.raises(FileFormatError, match="csv"):
        read_mapping(p)


# ------------------------------------------------------------------------------ names
def test_match_markers_order_prefix_case_mapping_ignored_and_missing():
    d = _data(["subj:RASI", "subj:lasi", "box:corner", "SACR", "Knee"])
    rec = match_markers(["LASI", "RASI", "V.Sacral", "Ankle", "Knee"], d, {"V.Sacral": "SACR"}, source="t.c3d")
    assert rec.data.labels == ("LASI", "RASI", "V.Sacral", "Ankle", "Knee")
    Y = d.Y
    np.testing.assert_array_equal(rec.data.Y[:, 0:3], Y[:, 3:6])  # case-insensitive after the prefix
    np.testing.assert_array_equal(rec.data.Y[:, 3:6], Y[:, 0:3])  # prefix stripped
    np.testing.assert_array_equal(rec.data.Y[:, 6:9], Y[:, 9:12])  # mapping
    assert np.all(np.isnan(rec.data.Y[:, 9:12]))  # missing in the data: NaN column
    np.testing.assert_array_equal(rec.data.Y[:, 12:15], Y[:, 12:15])
    assert rec.ignored == ("box:corner",) and rec.missing == ("Ankle",)
    text = " ".join(rec.notes)
    assert "box:corner" in text and "ignored" in text and "Ankle" in text


def test_match_markers_bad_mapping_lists_both_sides():
    d = _data(["A", "B"])
    with pytest.raises(OptionError) as e:
        match_markers(["A", "C"], d, {"Z": "A", "C": "Q"})
    msg = str(e.value)
    assert "'Z'" in msg and "'Q'" in msg and "['A', 'C']" in msg and "['A', 'B']" in msg


def test_match_markers_no_common_label_is_an_error():
    with pytest.raises(OptionError, match="no model marker"):
        match_markers(["A"], _data(["B"]))


def test_match_markers_ambiguous_prefix_is_an_error():
    with pytest.raises(OptionError, match="several"):
        match_markers(["A"], _data(["s1:A", "s2:A"]))


# ------------------------------------------------------------------------------ units
def test_reconcile_units_converts_mm_to_m_with_a_note():
    d = _data(["A", "B", "C"], units="mm")
    out, notes = reconcile_units(d, "m", source="walk.trc")
    np.testing.assert_allclose(out.Y, d.Y / 1000.0)
    assert out.units == "m" and notes and "mm" in notes[0] and "walk.trc" in notes[0]
    same, notes2 = reconcile_units(out, "m")
    assert same.Y is out.Y and notes2 == []


def test_reconcile_units_unknown_unit_and_implausible_spread():
    with pytest.raises(OptionError, match="furlong"):
        reconcile_units(_data(["A"], units="furlong"), "m")
    rng = np.random.default_rng(1)
    pts = rng.normal(scale=0.3, size=(5, 3))  # a body of ~0.3 m
    wrong = MarkerData(tuple("ABCDE"), np.tile(pts.ravel() * 1000.0, (3, 1)), 100.0, "m", np.arange(3.0))
    with pytest.raises(OptionError, match="looks wrong"):
        reconcile_units(wrong, "m", model_points=pts)
    right = MarkerData(tuple("ABCDE"), np.tile(pts.ravel() * 1000.0, (3, 1)), 100.0, "mm", np.arange(3.0))
    out, _ = reconcile_units(right, "m", model_points=pts)
    np.testing.assert_allclose(out.Y[0], pts.ravel())


# ------------------------------------------------------------------------------ rigid fit, up axis
def test_kabsch_recovers_a_rigid_motion_with_gaps():
    rng = np.random.default_rng(2)
    A = rng.normal(size=(8, 3))
    R = Rotation.from_rotvec([0.3, -2.0, 0.7]).as_matrix()
    t = np.array([1.0, -2.0, 0.5])
    B = A @ R.T + t
    B[3] = np.nan
    R_est, t_est = kabsch(A, B)
    np.testing.assert_allclose(R_est, R, atol=1e-12)
    np.testing.assert_allclose(t_est, t, atol=1e-12)


def test_kabsch_returns_a_proper_rotation_for_mirrored_points():
    rng = np.random.default_rng(3)
    A = rng.normal(size=(6, 3))
    R, _ = kabsch(A, A * np.array([1.0, 1.0, -1.0]))
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_kabsch_needs_three_points():
    with pytest.raises(OptionError, match="3"):
        kabsch(np.zeros((2, 3)), np.zeros((2, 3)))


def _upright_points(seed=4):
    """A tall body: points spread 1 m along y (the model's up), 0.3 m across."""
    rng = np.random.default_rng(seed)
    return rng.normal(size=(10, 3)) * np.array([0.15, 0.5, 0.15]) + np.array([0.0, 1.0, 0.0])


@pytest.mark.parametrize("up,heading_deg", [("z", 0.0), ("z", 150.0), ("-y", 40.0), ("x", -70.0)])
def test_up_rotation_detects_the_vertical_whatever_the_heading(up, heading_deg):
    P = _upright_points()
    heading = Rotation.from_euler("y", heading_deg, degrees=True).as_matrix()
    e = axis_vector(up)
    # a proper rotation taking the model's y onto the data's `up`
    from mocap_graph.mapping import _rotation_between_axes

    to_data = _rotation_between_axes(np.array([0.0, 1.0, 0.0]), e) @ heading
    data = MarkerData(tuple("ABCDEFGHIJ"), (P @ to_data.T).reshape(1, -1), 100.0, "m", np.zeros(1))
    R, notes = up_rotation(data, P, "y", source="trial")
    back = rotate_markers(data, R).positions()[0]
    # after the rotation the data's vertical is the model's: heights agree, heading is free
    np.testing.assert_allclose(back[:, 1], P[:, 1], atol=1e-12)
    assert bool(notes) == (up != "y") and (not notes or f"up axis {up}" in notes[0])


def test_up_rotation_given_axis_and_bad_axis():
    P = _upright_points()
    data = MarkerData(tuple("ABCDEFGHIJ"), P.reshape(1, -1), 100.0, "m", np.zeros(1))
    R, notes = up_rotation(data, P, "y", up_axis="z")
    np.testing.assert_allclose(R @ np.array([0.0, 0.0, 1.0]), [0.0, 1.0, 0.0])
    assert "given" in notes[0]
    with pytest.raises(OptionError, match="up axis"):
        axis_vector("w")


# ------------------------------------------------------------------------------ physical priors
def _small_model() -> KinematicModel:
    segs = [
        Segment("root", None, "root"),
        Segment("pelvis.t", "root", "translation", category="time-varying"),
        Segment("pelvis.r", "pelvis.t", "rotation", category="time-varying"),
        Segment("thigh.loc", "pelvis.r", "translation", category="constant"),
        Segment("thigh.axis", "thigh.loc", "rotation", category="constant"),
        Segment("knee", "thigh.axis", "hinge", axis="z", category="time-varying"),
        Segment("m1", "pelvis.r", "translation", category="constant", sensor="position"),
        Segment("m2", "knee", "translation", category="constant", sensor="position"),
    ]
    return KinematicModel.from_segments(segs)


def test_constant_kinds_partition_the_constants():
    m = _small_model()
    k = constant_kinds(m)
    names = np.array(m.state_names)
    assert set(names[k["marker_offset"]]) == {f"{s}.offset.{a}" for s in ("m1", "m2") for a in "xyz"}
    assert set(names[k["segment_length"]]) == {f"thigh.loc.offset.{a}" for a in "xyz"}
    assert set(names[k["axis"]]) == {f"thigh.axis.rotvec.{a}" for a in "xyz"}
    const = m.state_type == 2
    assert np.array_equal(k["marker_offset"] | k["segment_length"] | k["axis"], const)


@pytest.mark.parametrize("units,per_mm", [("m", 1e-3), ("mm", 1.0), ("cm", 0.1)])
def test_physical_priors_values_in_model_units(units, per_mm):
    m = _small_model()
    dt = 0.01
    pr = physical_priors(m, dt, units=units, marker_noise_mm=7.0, joint_speed_deg=30.0,
                         translation_speed_mm=200.0, marker_offset_mm=15.0, segment_length_mm=25.0,
                         axis_deg=5.0, initial_angle_deg=60.0, initial_translation_mm=500.0)
    sd = dict(zip(m.state_names, np.sqrt(np.diag(pr.S0))))
    r = dict(zip(m.state_names, np.sqrt(np.diag(pr.R) / dt)))
    deg = np.pi / 180
    assert sd["m1.offset.x"] == pytest.approx(15.0 * per_mm)
    assert sd["thigh.loc.offset.y"] == pytest.approx(25.0 * per_mm)
    assert sd["thigh.axis.rotvec.z"] == pytest.approx(5.0 * deg)
    assert sd["knee.angle"] == pytest.approx(60.0 * deg)
    assert sd["pelvis.t.offset.x"] == pytest.approx(500.0 * per_mm)
    assert r["knee.angle"] == pytest.approx(30.0 * deg)
    assert r["pelvis.t.offset.z"] == pytest.approx(200.0 * per_mm)
    assert r["m1.offset.x"] == 0.0 and r["thigh.axis.rotvec.x"] == 0.0
    np.testing.assert_allclose(np.sqrt(np.diag(pr.V)), 7.0 * per_mm)
    assert np.count_nonzero(pr.S0 - np.diag(np.diag(pr.S0))) == 0


def test_physical_priors_reject_bad_options():
    m = _small_model()
    with pytest.raises(OptionError, match="units"):
        physical_priors(m, 0.01, units="in")
    with pytest.raises(OptionError, match="marker_noise_mm"):
        physical_priors(m, 0.01, marker_noise_mm=0.0)
    with pytest.raises(OptionError, match="joint_speed_deg"):
        physical_priors(m, 0.01, joint_speed_deg=float("nan"))
    with pytest.raises(OptionError, match="dt"):
        physical_priors(m, -1.0)


# ------------------------------------------------------------------------------ initial pose
@pytest.fixture(scope="module")
def gait(data_dir):
    from mocap_graph.io import import_osim

    return import_osim(data_dir / "opensim_gait2354" / "subject01_simbody.osim")


def _pose(imp, rng, heading):
    """A plausible pose: coordinates near their defaults, the pelvis turned by `heading` rad."""
    x = imp.x0.copy()
    for c in imp.mapped_coordinates:
        if c.rotational:
            x[c.state_index] = c.to_state(rng.uniform(-0.3, 0.3))
    x[imp.coordinate("pelvis_rotation").state_index] = heading
    x[imp.coordinate("pelvis_tx").state_index] = 2.0
    x[imp.coordinate("pelvis_ty").state_index] = 0.95
    return x


@pytest.mark.parametrize("heading", [0.4, 2.8, -2.0])
def test_root_rigid_fit_and_filter_recover_a_pose(gait, heading):
    from mocap_graph.initial_pose import fit_root, initial_state, marker_segments, root_body
    from mocap_graph.kinematics import forward_kinematics

    m = gait.model
    body, entries, own = root_body(m)
    assert m.names[body] == gait.body_segments["pelvis"]
    assert len(entries) == 6 and [gait.marker_names[j] for j in own] == ["R.ASIS", "L.ASIS", "V.Sacral"]
    rng = np.random.default_rng(5)
    x_true = _pose(gait, rng, heading)
    msegs = marker_segments(m)
    Y = forward_kinematics(m, x_true).p_world_segment[0][msegs].reshape(1, -1)
    rf = fit_root(m, gait.x0, Y)
    assert rf.rms < 1e-8  # three markers, six entries: the root pose is exact
    pr = physical_priors(m, 0.01, x0=gait.x0)
    x, _ = initial_state(m, pr, Y)
    P = forward_kinematics(m, x).p_world_segment[0][msegs]
    rms_mm = 1000 * np.sqrt(np.mean((P.ravel() - Y.ravel()) ** 2))
    assert rms_mm < 1.0  # every marker, joint angles included, from the filter


def test_root_fit_needs_three_root_markers(gait):
    from mocap_graph.initial_pose import fit_root

    Y = np.full((3, gait.model.nY), np.nan)
    with pytest.raises(DataShapeError, match="root"):
        fit_root(gait.model, gait.x0, Y)
