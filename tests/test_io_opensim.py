"""OpenSim importer: against OpenSim itself (if the ``opensim`` package is installed), against
OpenSim's IK of the gait tutorial (always, with the data), against an independent composition of
transforms on a small model with oblique axes, and the bioMod writer against biorbd."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mocap_graph.errors import ModelError
from mocap_graph.io import OsimFormatError, import_osim, read_mot, read_trc, write_biomod
from mocap_graph.kinematics import forward_kinematics
from mocap_graph.model import Category


def _markers(imp, X):
    P = forward_kinematics(imp.model, X).p_world_segment
    return P[:, imp.model.sensor_segments, :]


# ----------------------------------------------------------------------------- a small model
_BODY = """<Body name="{n}"><mass>1</mass><mass_center>0 0 0</mass_center>
<inertia>0.1 0.1 0.1 0 0 0</inertia></Body>"""
_FRAME = """<PhysicalOffsetFrame name="{n}"><socket_parent>{p}</socket_parent>
<translation>{t}</translation><orientation>{o}</orientation></PhysicalOffsetFrame>"""
_COORD = """<Coordinate name="{n}"><default_value>{d}</default_value><locked>{l}</locked></Coordinate>"""
_AXIS = """<TransformAxis name="{n}"><coordinates>{c}</coordinates><axis>{a}</axis>{f}</TransformAxis>"""
_LIN = '<LinearFunction name="function"><coefficients>{k} {b}</coefficients></LinearFunction>'
_CONST = '<Constant name="function"><value>{v}</value></Constant>'

SMALL = dict(
    # joint "j1": ground -> b1, translation + oblique rotation axes, a coefficient-2 coordinate
    pf1=("0.1 0.2 0.3", "0.3 -0.2 0.5"), cf1=("0.01 -0.02 0.03", "0.1 0.2 -0.3"),
    rot_axes=("0.6 0.8 0", "0 0 1", "1 1 1"), rot_k=(1.0, 2.0, -1.0),
    # joint "j2": b1 -> b2, a PinJoint with oblique frames, and a locked one (j3)
    pf2=("0 -0.4 0.05", "0.2 0.1 -0.4"), cf2=("0 0.02 0", "-0.1 0 0.3"),
)


def _small_osim(path):
    s = SMALL
    ax = s["rot_axes"]
    rot = "".join(_AXIS.format(n=f"rotation{i + 1}", c=f"r{i + 1}", a=ax[i], f=_LIN.format(k=s["rot_k"][i], b=0.1 * i))
                  for i in range(3))
    trans = (_AXIS.format(n="translation1", c="tx", a="1 0 0", f=_LIN.format(k=1, b=0))
             + _AXIS.format(n="translation2", c="", a="0 1 0", f=_CONST.format(v=0.05))
             + _AXIS.format(n="translation3", c="tz", a="0 0.6 0.8", f=_LIN.format(k=1, b=0)))
    coords1 = "".join(_COORD.format(n=n, d=d, l="false") for n, d in
                      (("r1", 0.1), ("r2", -0.2), ("r3", 0.3), ("tx", 0.5), ("tz", -0.1)))
    xml = f"""<?xml version="1.0" encoding="UTF-8" ?>
<OpenSimDocument Version="40000"><Model name="small">
<Ground name="ground"/><gravity>0 -9.8066 0</gravity>
<BodySet><objects>{_BODY.format(n='b1')}{_BODY.format(n='b2')}{_BODY.format(n='b3')}</objects></BodySet>
<JointSet><objects>
<CustomJoint name="j1"><socket_parent_frame>g_off</socket_parent_frame><socket_child_frame>b1_off</socket_child_frame>
<coordinates>{coords1}</coordinates><frames>
{_FRAME.format(n='g_off', p='/ground', t=s['pf1'][0], o=s['pf1'][1])}
{_FRAME.format(n='b1_off', p='/bodyset/b1', t=s['cf1'][0], o=s['cf1'][1])}</frames>
<SpatialTransform>{rot}{trans}</SpatialTransform></CustomJoint>
<PinJoint name="j2"><socket_parent_frame>b1_off2</socket_parent_frame><socket_child_frame>b2_off</socket_child_frame>
<coordinates>{_COORD.format(n='pin', d=0.4, l='false')}</coordinates><frames>
{_FRAME.format(n='b1_off2', p='/bodyset/b1', t=s['pf2'][0], o=s['pf2'][1])}
{_FRAME.format(n='b2_off', p='/bodyset/b2', t=s['cf2'][0], o=s['cf2'][1])}</frames></PinJoint>
<PinJoint name="j3"><socket_parent_frame>/bodyset/b2</socket_parent_frame><socket_child_frame>/bodyset/b3</socket_child_frame>
<coordinates>{_COORD.format(n='locked_pin', d=0.7, l='true')}</coordinates></PinJoint>
</objects></JointSet>
<MarkerSet><objects>
<Marker name="m1"><socket_parent_frame>/bodyset/b1</socket_parent_frame><location>0.1 0 0.02</location></Marker>
<Marker name="m2"><socket_parent_frame>/bodyset/b2</socket_parent_frame><location>0 -0.3 0.01</location></Marker>
<Marker name="m3"><socket_parent_frame>/bodyset/b3</socket_parent_frame><location>0.05 0.05 0.2</location></Marker>
</objects></MarkerSet></Model></OpenSimDocument>"""
    path.write_text(xml)
    return path


def _T(R=np.eye(3), t=np.zeros(3)):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def _euler(o):
    return Rotation.from_euler("XYZ", [float(v) for v in o.split()]).as_matrix()


def _vec(s):
    return np.array([float(v) for v in s.split()])


def _reference_markers(q):
    """OpenSim's semantics composed directly with 4x4 matrices (independent of the importer)."""
    s = SMALL
    rot = lambda th, a: Rotation.from_rotvec(th * a / np.linalg.norm(a)).as_matrix()
    P1 = _T(_euler(s["pf1"][1]), _vec(s["pf1"][0]))
    C1 = _T(_euler(s["cf1"][1]), _vec(s["cf1"][0]))
    tr = q["tx"] * np.array([1, 0, 0]) + 0.05 * np.array([0, 1, 0]) + q["tz"] * np.array([0, 0.6, 0.8])
    R = np.eye(3)
    for i, c in enumerate(("r1", "r2", "r3")):
        R = R @ rot(s["rot_k"][i] * q[c] + 0.1 * i, _vec(s["rot_axes"][i]))
    B1 = P1 @ _T(R, tr) @ np.linalg.inv(C1)
    P2 = _T(_euler(s["pf2"][1]), _vec(s["pf2"][0]))
    C2 = _T(_euler(s["cf2"][1]), _vec(s["cf2"][0]))
    B2 = B1 @ P2 @ _T(rot(q["pin"], np.array([0, 0, 1.0]))) @ np.linalg.inv(C2)
    B3 = B2 @ _T(rot(0.7, np.array([0, 0, 1.0])))
    out = []
    for B, loc in ((B1, [0.1, 0, 0.02]), (B2, [0, -0.3, 0.01]), (B3, [0.05, 0.05, 0.2])):
        out.append((B @ np.r_[loc, 1.0])[:3])
    return np.array(out)


def test_small_model_matches_composed_transforms(tmp_path):
    imp = import_osim(_small_osim(tmp_path / "small.osim"), length_unit="mm")
    names = [c.name for c in imp.coordinates]
    assert names == ["r1", "r2", "r3", "tx", "tz", "pin", "locked_pin"]
    # the locked coordinate is a constant state entry, the others time-varying
    lk = imp.coordinate("locked_pin")
    assert lk.locked and imp.model.state_type[lk.state_index] == Category.CONSTANT
    assert all(imp.model.state_type[c.state_index] == Category.TIME_VARYING for c in imp.mapped_coordinates)
    # the coefficient-2 rotation maps with |scale| 2, translations carry the length unit
    assert abs(imp.coordinate("r2").scale) == 2.0
    assert abs(imp.coordinate("tx").scale) == 1000.0
    rng = np.random.default_rng(5)
    for trial in range(5):
        q = {n: rng.uniform(-1.5, 1.5) for n in names[:-1]}
        q["locked_pin"] = 0.7
        X = imp.coordinates_to_state(list(q), np.array([list(q.values())]))
        ours = _markers(imp, X)[0]
        np.testing.assert_allclose(ours, 1000.0 * _reference_markers(q), atol=1e-9)
        # the mapping inverts
        n2, v2 = imp.state_to_coordinates(X)
        np.testing.assert_allclose([v2[0, n2.index(n)] for n in q], list(q.values()), atol=1e-12)
    # x0 is the default pose
    q0 = {"r1": 0.1, "r2": -0.2, "r3": 0.3, "tx": 0.5, "tz": -0.1, "pin": 0.4, "locked_pin": 0.7}
    np.testing.assert_allclose(_markers(imp, imp.x0)[0], 1000.0 * _reference_markers(q0), atol=1e-9)


def test_small_model_against_opensim(tmp_path):
    osim = pytest.importorskip("opensim")
    path = _small_osim(tmp_path / "small.osim")
    imp = import_osim(path)
    m = osim.Model(str(path))
    s = m.initSystem()
    cs = m.getCoordinateSet()
    rng = np.random.default_rng(2)
    for _ in range(3):
        vals = {c.name: (rng.uniform(-1, 1) if not c.locked else c.default) for c in imp.coordinates}
        for n, v in vals.items():
            cs.get(n).setValue(s, v, False)
        m.realizePosition(s)
        ref = np.array([m.getMarkerSet().get(n).getLocationInGround(s).to_numpy() for n in imp.marker_names])
        X = imp.coordinates_to_state(list(vals), np.array([list(vals.values())]))
        np.testing.assert_allclose(_markers(imp, X)[0], ref, atol=1e-10)


# ----------------------------------------------------------------------------- gait2354
def _gait(data_dir, **kw):
    return import_osim(data_dir / "opensim_gait2354" / "subject01_simbody.osim", **kw)


def test_gait_structure_and_names(data_dir):
    imp = _gait(data_dir, length_unit="mm")
    assert len(imp.coordinates) == 23 and len(imp.marker_names) == 39
    # 23 estimated coordinates; the knees' 4 spline translations are coupled, time-varying entries
    assert imp.model.free_time_varying_indices.size == 23 and imp.model.n_sensors == 39
    assert imp.model.nP == 27 and len(imp.model.couplings) == 4
    c = imp.coordinate("hip_flexion_r")
    assert c.state_name == "femur_r.hip_flexion_r.angle" and c.rotational
    assert imp.model.state_names[c.state_index] == c.state_name
    assert imp.coordinate("pelvis_ty").scale == 1000.0 and not imp.coordinate("pelvis_ty").rotational
    # the knee translation splines are coupled entries, functions of the knee angle
    knee = imp.coordinate("knee_angle_r").state_index
    assert sorted(imp.model.state_names[c.dependent] for c in imp.model.couplings
                  if c.independent == knee) == ["tibia_r.knee_r.translation1.length.x",
                                                "tibia_r.knee_r.translation2.length.y"]
    assert not any("frozen" in n for n in imp.notes)
    # default pelvis height 1.015 m -> x0 in mm
    assert imp.x0[imp.coordinate("pelvis_ty").state_index] == pytest.approx(1015.0)
    with pytest.raises(ModelError, match="NoSuchMarker"):
        _gait(data_dir, markers=["R.ASIS", "NoSuchMarker"])


def test_gait_generic_model_with_separate_marker_set(data_dir):
    d = data_dir / "opensim_gait2354"
    imp = import_osim(d / "gait2354_simbody.osim", marker_set=d / "gait2354_Scale_MarkerSet.xml")
    assert len(imp.marker_names) == 39 and imp.model.free_time_varying_indices.size == 23
    # the scaled subject is a scaled version of the generic model: same tree, other constants
    sub = _gait(data_dir)
    assert imp.model.state_names == sub.model.state_names
    assert not np.allclose(imp.x0, sub.x0)


def test_gait_against_opensim_forward_kinematics(data_dir):
    osim = pytest.importorskip("opensim")
    path = data_dir / "opensim_gait2354" / "subject01_simbody.osim"
    imp = import_osim(path)
    m = osim.Model(str(path))
    s = m.initSystem()
    cs = m.getCoordinateSet()
    rng = np.random.default_rng(0)
    worst_knee = 0.0
    for trial in range(6):
        knee_fixed = trial < 3
        vals = {}
        for c in imp.coordinates:
            if "knee" in c.name:
                vals[c.name] = 0.0 if knee_fixed else rng.uniform(-1.2, 0.0)
            elif c.rotational:
                vals[c.name] = rng.uniform(-0.6, 0.6)
            else:
                vals[c.name] = c.default + rng.uniform(-0.2, 0.2)
            cs.get(c.name).setValue(s, vals[c.name], False)
        m.realizePosition(s)
        ref = np.array([m.getMarkerSet().get(n).getLocationInGround(s).to_numpy() for n in imp.marker_names])
        ours = _markers(imp, imp.coordinates_to_state(list(vals), np.array([list(vals.values())])))[0]
        err = np.linalg.norm(ours - ref, axis=1)
        if knee_fixed:
            assert err.max() < 1e-9
        else:
            worst_knee = max(worst_knee, err.max())
    # the knee translation splines are coupled entries: exact with the knee flexed too
    assert worst_knee < 1e-9


def test_gait_end_to_end_against_opensim_ik(data_dir):
    """Our forward kinematics at OpenSim's IK coordinates reproduce the recorded markers."""
    d = data_dir / "opensim_gait2354"
    trc = read_trc(d / "subject01_walk1.trc")
    mot = read_mot(d / "subject01_walk1_ik.mot")
    labels = [n for n in _gait(data_dir).marker_names if n in trc.labels]
    assert len(labels) >= 30
    imp = _gait(data_dir, length_unit=trc.units, markers=labels)
    frames = np.rint(mot.time * trc.rate).astype(int)
    assert np.abs(trc.time[frames] - mot.time).max() < 1e-3
    X = imp.coordinates_to_state(mot.names, mot.values, in_degrees=mot.in_degrees)
    pred = _markers(imp, X)
    meas = trc.select(labels).positions()[frames]
    err = np.linalg.norm(pred - meas, axis=2)  # mm
    assert np.nanmedian(err) < 15.0
    per_marker = np.nanmedian(err, axis=0)
    # the acromion markers sit on the arms, which gait2354 does not model (IK weight 0.5)
    body = [i for i, n in enumerate(labels) if "Acromium" not in n]
    assert per_marker[body].max() < 30.0
    # and the test has teeth: mis-reading degrees as radians breaks it by far
    Xbad = imp.coordinates_to_state(mot.names, mot.values, in_degrees=False)
    assert np.nanmedian(np.linalg.norm(_markers(imp, Xbad) - meas, axis=2)) > 100.0


def test_upper_limb_model_imports(data_dir):
    """wu.osim is in the 4.0 pre-release format (``socket_*_connectee_name``, relative paths)."""
    imp = import_osim(data_dir / "upper_limb" / "wu.osim")
    assert len(imp.coordinates) == 19 and len(imp.marker_names) == 34
    locked = [c for c in imp.coordinates if c.locked]
    assert locked and all(imp.model.state_type[c.state_index] == Category.CONSTANT for c in locked)
    assert imp.model.nP == sum(1 for c in imp.coordinates if not c.locked)


def test_unsupported_joint_is_named(tmp_path):
    p = _small_osim(tmp_path / "s.osim")
    p.write_text(p.read_text().replace("<PinJoint name=\"j2\"", "<EllipsoidJoint name=\"j2\"")
                 .replace("</PinJoint>\n<PinJoint name=\"j3\"", "</EllipsoidJoint>\n<PinJoint name=\"j3\""))
    with pytest.raises(OsimFormatError, match=r"joint 'j2'.*EllipsoidJoint"):
        import_osim(p)


# ----------------------------------------------------------------------------- bioMod
def test_biomod_matches_biorbd(data_dir, tmp_path):
    biorbd = pytest.importorskip("biorbd")
    imp = _gait(data_dir)
    ex = write_biomod(imp.model, imp.x0, tmp_path / "gait.bioMod")
    bm = biorbd.Model(str(tmp_path / "gait.bioMod"))
    assert bm.nbQ() == imp.model.nP and bm.nbMarkers() == imp.model.n_sensors
    assert sorted(ex.q_state_indices) == sorted(imp.model.time_varying_indices)
    rng = np.random.default_rng(4)
    for _ in range(3):
        X = imp.x0.copy()
        X[imp.model.time_varying_indices] += rng.normal(0, 0.5, imp.model.nP)
        X = imp.model.apply_couplings(X)  # bioMod has no couplings: the coupled entries are q's
        mk = np.array([m.to_array() for m in bm.markers(X[ex.q_state_indices])])
        np.testing.assert_allclose(mk, _markers(imp, X)[0], atol=1e-12)


# ----------------------------------------------------------------------------- hostile .osim cases
from mocap_graph.errors import DataNotFoundError, FileFormatError  # noqa: E402


def _line_of(text, needle):
    return text[:text.index(needle)].count("\n") + 1


@pytest.mark.parametrize("version, expect", [("4.0", None), ("40000", None), ("30000", None), ("4.0.1", None)])
def test_osim_version_attribute_forms(tmp_path, version, expect):
    p = _small_osim(tmp_path / "s.osim")
    p.write_text(p.read_text().replace('Version="40000"', f'Version="{version}"'))
    imp = import_osim(p)
    assert imp.marker_names == ("m1", "m2", "m3")


def test_osim_version_garbage_names_element_and_line(tmp_path):
    p = _small_osim(tmp_path / "s.osim")
    p.write_text(p.read_text().replace('Version="40000"', 'Version="four"'))
    with pytest.raises(OsimFormatError, match=r"s.osim, line 2: <OpenSimDocument Version='four'>"):
        import_osim(p)


def test_osim_non_numeric_default_value_names_coordinate_and_line(tmp_path):
    p = _small_osim(tmp_path / "s.osim")
    text = p.read_text().replace("<default_value>0.4</default_value>", "<default_value>zero</default_value>")
    p.write_text(text)
    line = _line_of(text, "<default_value>zero")
    with pytest.raises(OsimFormatError, match=rf"s.osim, line {line}: coordinate 'pin' <default_value>: 'zero' is not a number"):
        import_osim(p)


def test_osim_marker_set_missing_or_malformed_names_path(tmp_path):
    p = _small_osim(tmp_path / "s.osim")
    with pytest.raises(DataNotFoundError, match=r"marker set .*nope.xml does not exist"):
        import_osim(p, marker_set=tmp_path / "nope.xml")
    ms = tmp_path / "ms.xml"
    ms.write_text('<?xml version="1.0"?>\n<OpenSimDocument><MarkerSet><objects>\n'
                  '<Marker name="m1"><socket_parent_frame>/bodyset/b1</socket_parent_frame>\n'
                  '<location>0 0 0</location></Marker>\n</objects></MarkerSet>\n')  # not closed
    with pytest.raises(OsimFormatError, match=r"ms.xml, line 6: not valid XML"):
        import_osim(p, marker_set=ms)
    with pytest.raises(FileFormatError, match="is a directory"):
        import_osim(p, marker_set=tmp_path)


@pytest.mark.parametrize("loc", ["nan 0 0", "0 inf 0", "0 0 -1e400"])
def test_osim_non_finite_marker_location_is_error(tmp_path, loc):
    p = _small_osim(tmp_path / "s.osim")
    text = p.read_text().replace("<location>0 -0.3 0.01</location>", f"<location>{loc}</location>")
    p.write_text(text)
    line = _line_of(text, f"<location>{loc}")
    with pytest.raises(OsimFormatError, match=rf"line {line}: marker 'm2' location: .* is not a finite number"):
        import_osim(p)


def test_osim_duplicate_marker_names_both_lines(tmp_path):
    p = _small_osim(tmp_path / "s.osim")
    text = p.read_text().replace('<Marker name="m3">', '<Marker name="m1">')
    p.write_text(text)
    first, second = _line_of(text, '<Marker name="m1">'), _line_of(text, '<Marker name="m1"><socket_parent_frame>/bodyset/b3')
    with pytest.raises(OsimFormatError, match=rf"line {second}: marker 'm1' is defined twice \(lines {first} and {second}\)"):
        import_osim(p)


def test_osim_xml_errors_name_line(tmp_path):
    p = _small_osim(tmp_path / "s.osim")
    text = p.read_text()
    p.write_text(text.replace("</Model>", ""))
    with pytest.raises(OsimFormatError, match=r"s.osim, line \d+: not valid XML \(mismatched tag"):
        import_osim(p)
    with pytest.raises(DataNotFoundError, match="nope.osim"):
        import_osim(tmp_path / "nope.osim")
