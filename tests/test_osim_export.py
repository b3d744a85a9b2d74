"""export_osim: the calibrated model written back as an .osim, checked with OpenSim itself.

- a small model with every case of the writer (translations, a hinge about an oblique axis, a
  PinJoint on a nested offset frame, a WeldJoint, a locked coordinate, a marker on the ground):
  perturbed constants, OpenSim's markers on the written file equal ours at random poses;
- gait2354 (subject01, and the generic model whose markers come from a separate marker-set
  file): the same with every constant perturbed, and the round trip import(export(W)) == W;
- a real fit (subject01, a static trial and a stretch of the walk): OpenSim's markers on the
  exported model at our estimated coordinates are ours, and OpenSim IK on the exported model
  reproduces our joint angles;
- errors: a template that is not the model, a result without an .osim model, a constant inside
  a joint's spatial transform, wrong sizes, non-finite values; the destination is untouched.

Where our importer is not exact (gait2354's knee translation splines, frozen at the default
knee angle while the importer cannot represent them), the marker checks cover the markers and
poses where the importer is exact on the template itself (measured in each test), and the IK
check runs on the exported model with the same splines frozen; both become the full check by
themselves once the importer represents the splines (no marker or pose is then excluded).
"""

from __future__ import annotations

import dataclasses
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from helpers import opensim_ik
from mocap_graph.errors import ModelError, OptionError
from mocap_graph.io import import_osim
from mocap_graph.io.osim_export import export_model_file, export_osim
from mocap_graph.kinematics import forward_kinematics

osim = pytest.importorskip("opensim")
osim.Logger.setLevelString("error")

TOL = 1e-6  # m: "where ours are"


# ----------------------------------------------------------------------------- helpers
def _ours(imp, X):
    """Our markers (T, M, 3) in metres at states X (T, nX)."""
    L = {"m": 1.0, "cm": 100.0, "mm": 1000.0}[imp.length_unit]
    return forward_kinematics(imp.model, X).p_world_segment[:, imp.model.sensor_segments] / L


def _theirs(path, imp, X):
    """OpenSim's markers (T, M, 3) on the model file ``path`` at the coordinates of our states X
    (T, nX): every coordinate with a state entry, coupled ones included, locked ones left at the
    file's default."""
    names, Q = imp.state_to_coordinates(X)
    free = [j for j, n in enumerate(names) if not imp.coordinate(n).locked]
    m = osim.Model(str(path))
    s = m.initSystem()
    cs = m.getCoordinateSet()
    ms = m.getMarkerSet()
    out = np.empty((Q.shape[0], len(imp.marker_names), 3))
    for t in range(Q.shape[0]):
        for j in free:
            cs.get(names[j]).setValue(s, float(Q[t, j]), False)
        m.realizePosition(s)
        out[t] = [ms.get(n).getLocationInGround(s).to_numpy() for n in imp.marker_names]
    return out


def _random_coordinates(imp, rng, n, knee=None):
    """n random poses of the free coordinates (names, (n, C)); ``knee``: fixed knee angle or None."""
    cs = [c for c in imp.coordinates if not c.locked and c.state_index is not None and not c.coupled]
    Q = np.empty((n, len(cs)))
    for j, c in enumerate(cs):
        if "knee" in c.name and knee is not None:
            Q[:, j] = knee
        elif "knee" in c.name:
            Q[:, j] = rng.uniform(-1.2, 0.0, n)
        elif c.rotational:
            Q[:, j] = c.default + rng.uniform(-0.6, 0.6, n)
        else:
            Q[:, j] = c.default + rng.uniform(-0.2, 0.2, n)
    return [c.name for c in cs], Q


def _perturbed(imp, rng, scale_m=0.02, scale_rad=0.1, skip=()):
    """The model's constants, each moved by a random amount (metres scaled to the model's unit)."""
    m = imp.model
    L = {"m": 1.0, "cm": 100.0, "mm": 1000.0}[imp.length_unit]
    ci = m.constant_indices
    W = imp.x0[ci].copy()
    for j, i in enumerate(ci):
        if m.state_names[i] in skip:
            continue
        W[j] += rng.normal(0.0, scale_rad if m.state_spatial[i] == 2 else scale_m * L)
    return W


def _state(imp, W):
    x = imp.x0.copy()
    x[imp.model.constant_indices] = W
    return x


def _exact_markers(template, imp, X):
    """(M,) bool: markers our import of ``template`` places where OpenSim does at the
    coordinates of every state in X (T, nX), at the template's constants."""
    ci = imp.model.constant_indices
    Xt = np.array(X, float, copy=True)
    Xt[:, ci] = imp.x0[ci]
    err = np.linalg.norm(_ours(imp, Xt) - _theirs(template, imp, Xt), axis=2)
    return err.max(axis=0) < 1e-9


# ----------------------------------------------------------------------------- a small model
_FRAME = ('<PhysicalOffsetFrame name="{n}"><socket_parent>{p}</socket_parent><translation>{t}</translation>'
          '<orientation>{o}</orientation></PhysicalOffsetFrame>')
_AXIS = '<TransformAxis name="{n}"><coordinates>{c}</coordinates><axis>{a}</axis>{f}</TransformAxis>'
_LIN = '<LinearFunction name="function"><coefficients>{k} 0</coefficients></LinearFunction>'
_ZERO = '<Constant name="function"><value>0</value></Constant>'
_BODY = ('<Body name="{n}"><mass>1</mass><mass_center>0 0 0</mass_center>'
         '<inertia>0.1 0.1 0.1 0 0 0</inertia></Body>')


def _coord(n, d, locked=False):
    return f'<Coordinate name="{n}"><default_value>{d}</default_value><locked>{str(locked).lower()}</locked></Coordinate>'


def _small(path: Path, direct: bool = False) -> Path:
    """ground -(CustomJoint: x, y, z, then z and an oblique axis)- b1 -(PinJoint on a nested
    offset frame)- b2 -(WeldJoint)- b3 -(locked PinJoint)- b4; a marker on each body and one
    on the ground. ``direct``: the PinJoint j4 connects the bodies b3 and b4 themselves (no
    offset frames)."""
    j4 = (f"""<PinJoint name="j4"><socket_parent_frame>/bodyset/b3</socket_parent_frame>
<socket_child_frame>/bodyset/b4</socket_child_frame><coordinates>{_coord('locked_pin', 0.7, locked=True)}</coordinates>
</PinJoint>""" if direct else f"""<PinJoint name="j4"><socket_parent_frame>b3_p</socket_parent_frame><socket_child_frame>b4_c</socket_child_frame>
<coordinates>{_coord('locked_pin', 0.7, locked=True)}</coordinates><frames>
{_FRAME.format(n='b3_p', p='/bodyset/b3', t='0 -0.3 0', o='0.1 0 0')}
{_FRAME.format(n='b4_c', p='/bodyset/b4', t='0 0.1 0', o='0 0 -0.2')}</frames></PinJoint>""")
    rot = (_AXIS.format(n="rotation1", c="rz", a="0 0 1", f=_LIN.format(k=1))
           + _AXIS.format(n="rotation2", c="robl", a="0.6 0.8 0", f=_LIN.format(k=-1))
           + _AXIS.format(n="rotation3", c="", a="1 0 0", f=_ZERO))
    trans = "".join(_AXIS.format(n=f"translation{i + 1}", c=c, a=a, f=_LIN.format(k=1))
                    for i, (c, a) in enumerate((("tx", "1 0 0"), ("ty", "0 1 0"), ("tz", "0 0 1"))))
    coords = "".join(_coord(n, d) for n, d in (("rz", 0.1), ("robl", -0.2), ("tx", 0.3), ("ty", 0.9), ("tz", -0.1)))
    xml = f"""<?xml version="1.0" encoding="UTF-8" ?>
<OpenSimDocument Version="40000"><Model name="small">
<!-- a comment the writer keeps -->
<Ground name="ground"/><gravity>0 -9.8066 0</gravity>
<BodySet><objects>{''.join(_BODY.format(n=f'b{i}') for i in range(1, 5))}</objects></BodySet>
<JointSet><objects>
<CustomJoint name="j1"><socket_parent_frame>g_off</socket_parent_frame><socket_child_frame>b1_off</socket_child_frame>
<coordinates>{coords}</coordinates><frames>
{_FRAME.format(n='g_off', p='/ground', t='0.1 0.2 0.3', o='0.3 -0.2 0.5')}
{_FRAME.format(n='b1_off', p='/bodyset/b1', t='0.01 -0.02 0.03', o='0.1 0.2 -0.3')}</frames>
<SpatialTransform>{rot}{trans}</SpatialTransform></CustomJoint>
<PinJoint name="j2"><socket_parent_frame>b1_inner</socket_parent_frame><socket_child_frame>b2_off</socket_child_frame>
<coordinates>{_coord('pin', 0.4)}</coordinates><frames>
{_FRAME.format(n='b1_outer', p='/bodyset/b1', t='0 -0.4 0.05', o='0.2 0.1 -0.4')}
{_FRAME.format(n='b1_inner', p='../b1_outer', t='0.02 0 0.01', o='0 0.3 0')}
{_FRAME.format(n='b2_off', p='/bodyset/b2', t='0 0.02 0', o='-0.1 0 0.3')}</frames></PinJoint>
<WeldJoint name="j3"><socket_parent_frame>b2_w</socket_parent_frame><socket_child_frame>b3_w</socket_child_frame>
<frames>{_FRAME.format(n='b2_w', p='/bodyset/b2', t='0.1 -0.2 0', o='0 0 0.4')}
{_FRAME.format(n='b3_w', p='/bodyset/b3', t='0 0.05 0', o='0.2 0 0')}</frames></WeldJoint>
{j4}
</objects></JointSet>
<MarkerSet><objects>
<Marker name="mg"><socket_parent_frame>/ground</socket_parent_frame><location>0.5 0 0.1</location></Marker>
<Marker name="m1"><socket_parent_frame>/bodyset/b1</socket_parent_frame><location>0.1 0 0.02</location></Marker>
<Marker name="m2"><socket_parent_frame>/bodyset/b2</socket_parent_frame><location>0 -0.3 0.01</location></Marker>
<Marker name="m3"><socket_parent_frame>/bodyset/b3</socket_parent_frame><location>0.05 0.05 0.2</location></Marker>
<Marker name="m4"><socket_parent_frame>/bodyset/b4</socket_parent_frame><location>0.02 -0.1 0.03</location></Marker>
</objects></MarkerSet></Model></OpenSimDocument>"""
    path.write_text(xml)
    return path


def test_small_model_every_case_against_opensim(tmp_path):
    tpl = _small(tmp_path / "small.osim")
    imp = import_osim(tpl)
    rng = np.random.default_rng(0)
    # the constant between the two hinges of j1 (the alignment of the oblique axis) lies inside
    # the spatial transform: changing it is refused, naming it
    W_all = _perturbed(imp, rng)
    with pytest.raises(ModelError, match=r"j1.*align"):
        export_osim(imp, tpl, tmp_path / "bad.osim", constants=W_all)
    assert not (tmp_path / "bad.osim").exists()
    mid = [n for n in imp.model.state_names if "align" in n]
    assert mid  # the test has a constant there
    W = _perturbed(imp, rng, skip=mid)
    out = export_osim(imp, tpl, tmp_path / "cal.osim", constants=W)
    assert set(out.markers_moved) == set(imp.marker_names)
    assert set(out.frames_moved) == {"j1/g_off", "j1/b1_off", "j2/b1_inner", "j2/b2_off", "j3/b2_w", "j4/b3_p",
                                     "j4/b4_c"}
    assert out.coordinates_changed == ("locked_pin",)
    text = (tmp_path / "cal.osim").read_text()
    assert "a comment the writer keeps" in text
    names, Q = _random_coordinates(imp, rng, 20)
    X = imp.coordinates_to_state(names, Q, base=_state(imp, W))
    ours, theirs = _ours(imp, X), _theirs(tmp_path / "cal.osim", imp, X)
    err = np.abs(ours - theirs).max()
    assert err < 1e-9
    # and the constants did move OpenSim's markers (the template is far from the result)
    assert np.abs(_theirs(tpl, imp, X) - ours).max() > 1e-2
    back = import_osim(tmp_path / "cal.osim")
    assert back.model.state_names == imp.model.state_names
    np.testing.assert_allclose(back.x0[imp.model.constant_indices], W, rtol=0, atol=1e-12)


def test_new_offset_frames_where_a_joint_connects_bodies(tmp_path):
    """Calibrated identity constants (imported with keep_identity_constants=True) of a joint
    that connects two bodies directly: the writer adds a PhysicalOffsetFrame on each."""
    tpl = _small(tmp_path / "direct.osim", direct=True)
    imp = import_osim(tpl, keep_identity_constants=True)
    j4 = [n for n in imp.model.state_names if ".j4." in n]
    assert j4  # the identity constants of j4 are in the model
    rng = np.random.default_rng(2)
    W = _perturbed(imp, rng, skip=[n for n in imp.model.state_names if n not in j4])
    out = export_osim(imp, tpl, tmp_path / "cal.osim", constants=W)
    assert set(out.frames_moved) == {"j4/b3_offset", "j4/b4_offset"}
    names, Q = _random_coordinates(imp, rng, 10)
    X = imp.coordinates_to_state(names, Q, base=_state(imp, W))
    ours = _ours(imp, X)
    assert np.abs(ours - _theirs(tmp_path / "cal.osim", imp, X)).max() < 1e-9
    assert np.abs(ours - _theirs(tpl, imp, X))[:, imp.marker_names.index("m4")].max() > 1e-2
    back = import_osim(tmp_path / "cal.osim", keep_identity_constants=True)
    assert back.model.state_names == imp.model.state_names
    np.testing.assert_allclose(back.x0[imp.model.constant_indices], W, rtol=0, atol=1e-12)


def _absolute_paths(src: Path, dst: Path) -> Path:
    """A copy of a 4.0 pre-release model with its relative connectee paths to bodies made
    absolute: OpenSim 4.6 no longer resolves the relative ones (nothing else changes)."""
    import re

    text = src.read_text()
    bodies = set(re.findall(r'<Body name="([^"]+)"', text))

    def absolute(mt):
        name = mt.group(2)
        if name == "ground":
            return mt.group(1) + "/ground<"
        return mt.group(1) + f"/bodyset/{name}<" if name in bodies else mt.group(0)

    dst.write_text(re.sub(r"(_connectee_name>)(?:\.\./)+([A-Za-z0-9_]+)<", absolute, text))
    return dst


def test_upper_limb_prerelease_format(data_dir, tmp_path):
    """wu.osim (the 4.0 pre-release format: ``_connectee_name`` sockets, relative paths, joints
    onto bodies themselves, coupled coordinates): every constant a PhysicalOffsetFrame or a
    marker can hold perturbed; importing the written file gives them back, and OpenSim (on a
    copy with absolute paths, which it needs for this format) puts the markers where we do."""
    tpl = data_dir / "upper_limb" / "wu.osim"
    imp = import_osim(tpl)
    rng = np.random.default_rng(3)
    mid = [n for n in imp.model.state_names if ".align" in n or ".fixed" in n]
    with pytest.raises(ModelError, match="SCJ.*inside its SpatialTransform"):
        export_osim(imp, tpl, tmp_path / "bad.osim", constants=_perturbed(imp, rng, 0.005, 0.05))
    W = _perturbed(imp, rng, 0.005, 0.05, skip=mid)
    out = export_osim(imp, tpl, tmp_path / "cal.osim", constants=W)
    assert len(out.markers_moved) == len(imp.marker_names) and out.frames_moved
    # SCJ connects to the clavicle body itself: its child frame is new
    scj = ET.parse(tpl).getroot().find(".//CustomJoint[@name='SCJ']")
    assert "clavicle_offset" not in [f.get("name") for f in scj.iter("PhysicalOffsetFrame")]
    assert "SCJ/clavicle_offset" in out.frames_moved
    back = import_osim(tmp_path / "cal.osim")
    assert back.model.state_names == imp.model.state_names and back.marker_names == imp.marker_names
    d = back.x0[imp.model.constant_indices] - W
    assert np.abs(d).max() < 1e-12
    assert np.abs(W - imp.x0[imp.model.constant_indices]).max() > 1e-3
    # against OpenSim, at random poses (coupled coordinates following their independents)
    names, Q = _random_coordinates(imp, rng, 6)
    X = imp.coordinates_to_state(names, Q, base=_state(imp, W))
    exact = _exact_markers(_absolute_paths(tpl, tmp_path / "tpl_abs.osim"), imp, X)
    assert exact.all()
    err = np.linalg.norm(_ours(imp, X) - _theirs(_absolute_paths(tmp_path / "cal.osim", tmp_path / "cal_abs.osim"),
                                                  imp, X), axis=2)
    assert err.max() < TOL, err.max()


def test_unchanged_constants_write_the_template_back(tmp_path):
    tpl = _small(tmp_path / "small.osim")
    imp = import_osim(tpl)
    out = export_osim(imp, tpl, tmp_path / "same.osim")
    assert out.markers_moved == () and out.frames_moved == () and out.coordinates_changed == ()
    a = ET.tostring(ET.parse(tpl).getroot())
    b = ET.tostring(ET.parse(tmp_path / "same.osim").getroot())
    assert a == b


# ----------------------------------------------------------------------------- gait2354
def _gait_files(data_dir):
    d = data_dir / "opensim_gait2354"
    return d / "subject01_simbody.osim", d / "gait2354_simbody.osim", d / "gait2354_Scale_MarkerSet.xml"


@pytest.mark.parametrize("which", ["subject01", "generic_mm"])
def test_gait_perturbed_constants_against_opensim(data_dir, tmp_path, which):
    sub, gen, ms = _gait_files(data_dir)
    if which == "subject01":
        tpl, imp = sub, import_osim(sub)
    else:  # the generic model has no markers of its own: the marker set beside it is copied in
        tpl, imp = gen, import_osim(gen, marker_set=ms, length_unit="mm")
    rng = np.random.default_rng(1)
    W = _perturbed(imp, rng)
    out = export_osim(imp, tpl, tmp_path / "cal.osim", constants=W)
    assert len(out.markers_moved) == 39
    if which == "generic_mm":
        assert out.marker_set == ms
        assert osim.Model(str(tmp_path / "cal.osim")).getMarkerSet().getSize() == 39
    # at the default knee angle the importer is exact: every marker, every pose
    names, Q = _random_coordinates(imp, rng, 8, knee=0.0)
    X = imp.coordinates_to_state(names, Q, base=_state(imp, W))
    err = np.linalg.norm(_ours(imp, X) - _theirs(tmp_path / "cal.osim", imp, X), axis=2)
    assert err.max() < TOL
    assert np.linalg.norm(_ours(imp, imp.coordinates_to_state(names, Q)) - _ours(imp, X), axis=2).min() > 1e-3
    # at random knee angles: every marker where the importer is exact on the template
    names, Q = _random_coordinates(imp, rng, 8)
    # (the generic template has no markers of its own: measured on its unperturbed export)
    ref = tpl if which == "subject01" else export_osim(imp, tpl, tmp_path / "tpl.osim").path
    exact = _exact_markers(ref, imp, imp.coordinates_to_state(names, Q))
    above_knee = [i for i, n in enumerate(imp.marker_names)
                  if not any(s in n for s in ("Shank", "Ankle", "Heel", "Midfoot", "Toe"))]
    assert exact[above_knee].all()
    X = imp.coordinates_to_state(names, Q, base=_state(imp, W))
    err = np.linalg.norm(_ours(imp, X) - _theirs(tmp_path / "cal.osim", imp, X), axis=2)
    assert err[:, exact].max() < TOL
    # round trip: importing the written file gives back the constants
    back = import_osim(tmp_path / "cal.osim", length_unit=imp.length_unit)
    assert back.model.state_names == imp.model.state_names and back.marker_names == imp.marker_names
    L = 1000.0 if imp.length_unit == "mm" else 1.0
    d = back.x0[imp.model.constant_indices] - W
    lin = imp.model.state_spatial[imp.model.constant_indices] != 2
    assert np.abs(d[lin]).max() < 1e-12 * L and np.abs(d[~lin]).max() < 1e-12


# ----------------------------------------------------------------------------- a real fit
@pytest.fixture(scope="module")
def gait_fits(data_dir):
    """fit(estimate) of subject01 to 5 static frames and the first 50 walk frames, cached."""
    from mocap_graph.fit import fit
    from mocap_graph.io import read_trc

    d = data_dir / "opensim_gait2354"

    def cut(m, a, b):
        return dataclasses.replace(m, Y=m.Y[a:b].copy(), time=m.time[a:b].copy())

    static = cut(read_trc(d / "subject01_static.trc"), 0, 5)
    walk = cut(read_trc(d / "subject01_walk1.trc"), 0, 50)
    cache: dict = {}

    def get(estimate):
        if estimate not in cache:
            cache[estimate] = fit(d / "subject01_simbody.osim", [walk], static=[static], estimate=estimate)
        return cache[estimate]

    return get


_opensim_ik = opensim_ik  # tests/helpers.py: unit marker weights, no coordinate tasks, accuracy 1e-8


def _freeze_inexact_axes(src, dst, imp, exact_everywhere):
    """A copy of ``src`` whose transform axes that our importer freezes (non-linear functions
    of a coordinate, while it cannot represent them) are constants at the frozen value."""
    from mocap_graph.io.opensim import _axis_function

    tree = ET.parse(src)
    if not exact_everywhere:
        defaults = {c.name: c.default for c in imp.coordinates}
        for ta in tree.getroot().iter("TransformAxis"):
            cn = (ta.findtext("coordinates") or "").split()
            f = _axis_function(ta, "test", src)
            if cn and f.kind not in ("linear", "constant"):
                v = f(defaults[cn[0]])
                for child in list(ta):
                    if child.tag not in ("coordinates", "axis"):
                        ta.remove(child)
                ta.find("coordinates").text = ""
                ET.SubElement(ET.SubElement(ta, "Constant", name="function"), "value").text = repr(v)
    tree.write(dst)
    return dst


@pytest.mark.parametrize("estimate", ["markers", "all"])
def test_fit_export_markers_and_opensim_ik(gait_fits, data_dir, tmp_path, estimate):
    r = gait_fits(estimate)
    sub = _gait_files(data_dir)[0]
    imp = r.model.osim
    out = export_osim(r, None, tmp_path / "fit.osim")  # the template: the .osim the fit loaded
    # the fit moved exactly the markers whose offsets it estimated (estimate="markers" keeps the
    # root's and the end segments' markers known: docs/fit.md)
    est = {n.split(".offset.")[0] for n, e in zip(r.constants, r.estimated) if e and ".offset." in n}
    assert len(out.markers_moved) >= 15 and set(out.markers_moved) <= est
    # estimate="markers" keeps the joints; "all" moves joint frames too
    assert (len(out.frames_moved) > 5) == (estimate == "all")
    walk = r.trials[-1]
    X = walk.estimate.X
    names, Q = imp.state_to_coordinates(X)
    free = [j for j, n in enumerate(names) if not imp.coordinate(n).locked]
    names, Q = [names[j] for j in free], Q[:, free]
    # OpenSim's markers on the exported model at our estimated coordinates are ours, wherever
    # our importer is exact on the template at these poses (all markers once the knee is)
    exact = _exact_markers(sub, imp, X)
    above_knee = [i for i, n in enumerate(imp.marker_names)
                  if not any(s in n for s in ("Shank", "Ankle", "Heel", "Midfoot", "Toe"))]
    assert exact[above_knee].all()
    err = np.linalg.norm(_ours(imp, X) - _theirs(tmp_path / "fit.osim", imp, X), axis=2)
    assert err[:, exact].max() < TOL
    # ... and the template's markers are not (the calibration moved them by millimetres)
    moved = [imp.marker_names.index(n) for n in out.markers_moved]
    err_t = np.linalg.norm(_ours(imp, X) - _theirs(sub, imp, X), axis=2)
    assert np.median(err_t[:, moved]) > 1e-3
    # OpenSim IK on the exported model (knee splines frozen as our importer freezes them, while
    # it does) reproduces our joint angles on the walk stretch
    model_ik = _freeze_inexact_axes(tmp_path / "fit.osim", tmp_path / "fit_ik.osim", imp, bool(exact.all()))
    q_ik = _opensim_ik(model_ik, walk.data, names, Q[0])
    scored = [j for j, n in enumerate(names) if imp.coordinate(n).rotational and "mtp" not in n]
    d = np.degrees(q_ik[:, scored] - Q[:, scored])
    rms = float(np.sqrt(np.mean(d ** 2)))
    assert rms < 0.5, rms
    # fed with our own predicted markers, OpenSim IK returns our coordinates (the models agree)
    pred = dataclasses.replace(walk.data, Y=_ours(imp, X).reshape(X.shape[0], -1), units="m")
    q_own = _opensim_ik(model_ik, pred, names, Q[0])
    assert np.degrees(np.abs(q_own[:, scored] - Q[:, scored])).max() < 1e-3


def test_fit_export_model_file(gait_fits, tmp_path):
    from mocap_graph.modelfile import load_model_file

    r = gait_fits("markers")
    p = export_model_file(r, tmp_path / "calibrated.toml")
    mf = load_model_file(p)
    imp = r.model.osim
    assert mf.model.state_names == imp.model.state_names
    ci = imp.model.constant_indices
    np.testing.assert_array_equal(np.asarray(mf.x0)[ci], r.W)
    assert np.abs(r.W - imp.x0[ci]).max() > 1e-3  # the calibrated constants, not the template's


# ----------------------------------------------------------------------------- errors
def test_template_that_is_not_the_model(data_dir, tmp_path):
    sub = _gait_files(data_dir)[0]
    imp = import_osim(sub)
    dst = tmp_path / "out.osim"
    dst.write_text("old")
    with pytest.raises(ModelError, match=r"wu\.osim is not the imported model.*segments"):
        export_osim(imp, data_dir / "upper_limb" / "wu.osim", dst)
    renamed = tmp_path / "renamed.osim"
    renamed.write_text(sub.read_text().replace("knee_angle_r", "knee_flexion_r"))
    with pytest.raises(ModelError, match=r"knee_angle_r.*knee_flexion_r|knee_flexion_r.*knee_angle_r"):
        export_osim(imp, renamed, dst)
    no_marker = tmp_path / "no_marker.osim"
    no_marker.write_text(sub.read_text().replace('<Marker name="Sternum">', '<Marker name="Sternum2">'))
    with pytest.raises(ModelError, match="Sternum"):
        export_osim(imp, no_marker, dst)
    # the generic gait2354 has subject01's tree (same names) but other constants and knee functions
    _, gen, ms = _gait_files(data_dir)
    with pytest.raises(ModelError, match=r"gait2354_simbody\.osim is not the imported model.*same tree.*differ"):
        export_osim(imp, gen, dst, marker_set=ms)
    assert dst.read_text() == "old"


def test_bad_inputs(data_dir, tmp_path):
    from mocap_graph.fit import FitResult, LoadedModel
    from mocap_graph.model import KinematicModel, Segment

    tpl = _small(tmp_path / "small.osim")
    imp = import_osim(tpl)
    n = imp.model.constant_indices.size
    with pytest.raises(ModelError, match=f"constants has 3 entries; expected {n}"):
        export_osim(imp, tpl, tmp_path / "a.osim", constants=np.zeros(3))
    W = imp.x0[imp.model.constant_indices].copy()
    W[0] = np.nan
    with pytest.raises(ModelError, match="not finite"):
        export_osim(imp, tpl, tmp_path / "a.osim", constants=W)
    with pytest.raises(OptionError, match="FitResult.*OsimImport.*str"):
        export_osim(str(tpl), tpl, tmp_path / "a.osim")
    km = KinematicModel.from_segments([Segment("ground", None), Segment("s", "ground", "hinge", axis="z"),
                                       Segment("m", "s", "translation", category="constant", sensor="position")])
    lm = LoadedModel(km, np.zeros(km.nX), ("m",), source="seg.txt")
    res = FitResult(model=lm, trials=[], method="smoother", estimate="all", constants=("m.offset.x",) * 3,
                    W=np.zeros(3), W_stderr=np.zeros(3), estimated=np.ones(3, bool), priors=None,
                    iterations=0, converged=True, outliers=[], weakest=[], notes=())
    with pytest.raises(OptionError, match="seg.txt.*not an OpenSim"):
        export_osim(res, tpl, tmp_path / "a.osim")
    assert not (tmp_path / "a.osim").exists()
