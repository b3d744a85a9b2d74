"""Imported OpenSim models against OpenSim itself (its Python package): markers in ground at the
default pose and at 20 random poses within the coordinates' ranges, within 1e-6 m, for
gait2354 (with its scale marker set), subject01 and wu.osim — knee translation splines
included — and for a small model with every coupled case (splines of rotation and translation
axes, a polynomial, a second linear use of a coordinate, CoordinateCouplerConstraints with a
scale factor and a chain of them). What cannot be represented is named in one warning."""

from __future__ import annotations

import re
import warnings

import numpy as np
import pytest

from mocap_graph.errors import MocapGraphWarning
from mocap_graph.graph import SmootherConfig, smooth
from mocap_graph.io import import_osim, read_mot
from mocap_graph.kinematics import forward_kinematics
from mocap_graph.priors import Priors

osim = pytest.importorskip("opensim")

TOL = 1e-6  # metres


def _markers(imp, X):
    return forward_kinematics(imp.model, X).p_world_segment[:, imp.model.sensor_segments, :]


def _compare(imp, model, n_random=20, seed=0, dependents=None):
    """Max marker distance (m) between us and OpenSim at the default pose and ``n_random``
    uniform poses within the coordinates' ranges (locked ones at their defaults).
    ``dependents(values) -> {name: value}`` sets coupled coordinates as OpenSim's constraints
    require (``realizePosition`` does not enforce constraints)."""
    state = model.initSystem()
    cs = model.getCoordinateSet()
    ms = model.getMarkerSet()
    rng = np.random.default_rng(seed)
    worst = []
    for trial in range(n_random + 1):
        vals = {}
        for c in imp.coordinates:
            oc = cs.get(c.name)
            if trial == 0 or c.locked or c.coupled:
                vals[c.name] = c.default
            else:
                vals[c.name] = rng.uniform(oc.getRangeMin(), oc.getRangeMax())
        if dependents is not None:
            vals.update(dependents(vals))
        for n, v in vals.items():
            cs.get(n).setValue(state, float(v), False)
        model.realizePosition(state)
        ref = np.array([ms.get(n).getLocationInGround(state).to_numpy() for n in imp.marker_names])
        X = imp.coordinates_to_state(list(vals), np.array([list(vals.values())]))
        worst.append(np.linalg.norm(_markers(imp, X)[0] - ref, axis=1).max())
    return np.array(worst), vals


def _no_warning_import(*args, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("error", MocapGraphWarning)
        return import_osim(*args, **kw)


def test_gait2354_with_marker_set_equals_opensim(data_dir):
    d = data_dir / "opensim_gait2354"
    imp = _no_warning_import(d / "gait2354_simbody.osim", marker_set=d / "gait2354_Scale_MarkerSet.xml")
    m = osim.Model(str(d / "gait2354_simbody.osim"))
    m.updateMarkerSet(osim.MarkerSet(str(d / "gait2354_Scale_MarkerSet.xml")))
    err, _ = _compare(imp, m)
    assert len(imp.marker_names) == 39 and len(imp.model.couplings) == 4
    assert err.max() < TOL, err


def test_subject01_equals_opensim_knee_included(data_dir):
    d = data_dir / "opensim_gait2354"
    imp = _no_warning_import(d / "subject01_simbody.osim")
    m = osim.Model(str(d / "subject01_simbody.osim"))
    err, _ = _compare(imp, m, seed=1)
    assert err.max() < TOL, err
    # the knee is exercised: over its range (to 120 degrees of flexion) the frozen spline
    # of the former importer misses the tibia markers by centimetres
    with pytest.warns(MocapGraphWarning, match=r"joint 'knee_r' translation1 of coordinate 'knee_angle_r'"):
        frozen = import_osim(d / "subject01_simbody.osim", couplings=False)
    err_frozen, _ = _compare(frozen, m, n_random=5, seed=1)
    assert err_frozen.max() > 0.01
    # at OpenSim's own IK coordinates of the walking trial (knee to 70 degrees of flexion)
    mot = read_mot(d / "subject01_walk1_ik.mot")
    state, cs, ms = m.initSystem(), m.getCoordinateSet(), m.getMarkerSet()
    ref = []
    for row in mot.values:
        for n, v in zip(mot.names, row):
            c = cs.get(n)
            rot = mot.in_degrees and c.getMotionType() == 1  # 1: rotational
            c.setValue(state, float(np.deg2rad(v) if rot else v), False)
        m.realizePosition(state)
        ref.append([ms.get(n).getLocationInGround(state).to_numpy() for n in imp.marker_names])
    for ours, limit in ((imp, TOL), (frozen, None)):
        P = _markers(ours, ours.coordinates_to_state(mot.names, mot.values, in_degrees=mot.in_degrees))
        err = np.linalg.norm(P - np.array(ref), axis=2)
        if limit is not None:
            assert err.max() < limit, err.max()
        else:  # the frozen knee: the shank and foot markers (measured: median 0.51 mm, max 17.4 mm)
            assert err.max() > 0.01
    # our smoother on OpenSim's own markers there gives back OpenSim's coordinates (measured:
    # 0.010 deg RMS at most, the Brownian prior's smoothing); with the frozen knee the fit
    # differs by 0.40 (knee), 0.90 (ankle), 0.84 deg RMS (hip flexion)
    Y = np.array(ref).reshape(len(ref), -1)
    rms = {}
    for ours in (imp, frozen):
        mod = ours.model
        X_ik = ours.coordinates_to_state(mot.names, mot.values, in_degrees=mot.in_degrees)
        tv = mod.free_time_varying_indices
        S0 = np.zeros((mod.nX, mod.nX))
        S0[tv, tv] = 0.1**2
        R = np.zeros((mod.nX, mod.nX))
        R[tv, tv] = 0.05**2
        est = smooth(mod, Y, Priors(X_ik[0], S0, R, np.eye(mod.nY) * 1e-6), mode=1,
                     config=SmootherConfig(outliers=None))
        names, q = ours.state_to_coordinates(est.estimates[0].X, in_degrees=True)
        rms[ours is imp] = {n: float(np.sqrt(np.mean((q[:, names.index(n)] - mot.values[:, j]) ** 2)))
                            for j, n in enumerate(mot.names) if ours.coordinate(n).rotational}
    assert max(rms[True].values()) < 0.05, rms[True]
    assert rms[False]["knee_angle_r"] > 0.2 and rms[False]["ankle_angle_r"] > 0.5, rms[False]


def test_wu_equals_opensim(data_dir, tmp_path):
    """wu.osim is in the 4.0 pre-release format, whose relative connectee paths OpenSim 4.6
    no longer resolves: OpenSim loads a copy with the paths made absolute (nothing else
    changed; our import of the copy is the import of the original)."""
    src = data_dir / "upper_limb" / "wu.osim"
    text = src.read_text()
    bodies = set(re.findall(r'<Body name="([^"]+)"', text))

    def absolute(mt):
        name = mt.group(2)
        if name == "ground":
            return mt.group(1) + "/ground<"
        return mt.group(1) + f"/bodyset/{name}<" if name in bodies else mt.group(0)

    copy = tmp_path / "wu_abs.osim"
    copy.write_text(re.sub(r"(_connectee_name>)(?:\.\./)+([A-Za-z0-9_]+)<", absolute, text))
    imp = _no_warning_import(src)
    imp_copy = import_osim(copy)
    assert imp_copy.model.state_names == imp.model.state_names
    np.testing.assert_array_equal(imp_copy.x0, imp.x0)
    err, _ = _compare(imp, osim.Model(str(copy)), seed=2)
    assert len(imp.marker_names) == 34
    assert err.max() < TOL, err


# ----------------------------------------------------------------------------- every coupled case
_BODY = ('<Body name="{n}"><mass>1</mass><mass_center>0 0 0</mass_center>'
         '<inertia>0.1 0.1 0.1 0 0 0</inertia></Body>')
_FRAME = ('<PhysicalOffsetFrame name="{n}"><socket_parent>{p}</socket_parent>'
          '<translation>{t}</translation><orientation>{o}</orientation></PhysicalOffsetFrame>')
_COORD = ('<Coordinate name="{n}"><default_value>{d}</default_value><range>{lo} {hi}</range>'
          '<locked>false</locked></Coordinate>')
_AXIS = '<TransformAxis name="{n}"><coordinates>{c}</coordinates><axis>{a}</axis>{f}</TransformAxis>'
_LIN = '<LinearFunction name="function"><coefficients>{k} {b}</coefficients></LinearFunction>'
_CONST = '<Constant name="function"><value>{v}</value></Constant>'
_POLY = '<PolynomialFunction name="function"><coefficients>{c}</coefficients></PolynomialFunction>'
_SPL = '<{t} name="function"><x>{x}</x><y>{y}</y></{t}>'
_MULT = '<MultiplierFunction name="function"><function>{f}</function><scale>{s}</scale></MultiplierFunction>'
_COUPLER = ('<CoordinateCouplerConstraint name="{n}"><isEnforced>true</isEnforced>'
            '<coupled_coordinates_function>{f}</coupled_coordinates_function>'
            '<independent_coordinate_names>{i}</independent_coordinate_names>'
            '<dependent_coordinate_name>{d}</dependent_coordinate_name>'
            '<scale_factor>{s}</scale_factor></CoordinateCouplerConstraint>')


def _spline(kind, x, y, tag="function"):
    return _SPL.format(t=kind, x=" ".join(map(str, x)), y=" ".join(map(str, y))).replace(
        'name="function"', f'name="{tag}"')


def _custom(name, parent, child, coords, axes, pf=("0 0 0", "0 0 0"), cf=("0 0 0", "0 0 0")):
    return (f'<CustomJoint name="{name}"><socket_parent_frame>{name}_p</socket_parent_frame>'
            f'<socket_child_frame>{name}_c</socket_child_frame><coordinates>{coords}</coordinates><frames>'
            + _FRAME.format(n=f"{name}_p", p=parent, t=pf[0], o=pf[1])
            + _FRAME.format(n=f"{name}_c", p=child, t=cf[0], o=cf[1])
            + f"</frames><SpatialTransform>{axes}</SpatialTransform></CustomJoint>")


def _coupled_osim(path, extra_constraints="", extra_axis=None):
    sx = [-1.5, -0.9, -0.2, 0.4, 1.1, 1.6]
    a_coords = (_COORD.format(n="a", d=0.2, lo=-1.4, hi=1.4) + _COORD.format(n="t", d=0.05, lo=-0.2, hi=0.3))
    j1 = _custom("j1", "/ground", "/bodyset/b1", a_coords,
                 _AXIS.format(n="rotation1", c="a", a="0 0 1", f=_LIN.format(k=1, b=0))
                 + _AXIS.format(n="rotation2", c="a", a="1 0 0",
                                f=_spline("NaturalCubicSpline", sx, [0.1, -0.2, 0.3, 0.0, -0.4, 0.2]))
                 + _AXIS.format(n="rotation3", c="a", a="0.2 0.9 0.1", f=_POLY.format(c="0.3 -0.2 0.5 0.1"))
                 + _AXIS.format(n="translation1", c="t", a="1 0 0", f=_LIN.format(k=1, b=0))
                 + _AXIS.format(n="translation2", c="a", a="0 1 0",
                                f=_spline("SimmSpline", sx, [-0.01, 0.02, 0.0, 0.03, -0.02, 0.01]))
                 + _AXIS.format(n="translation3", c="t", a="0 0.6 0.8", f=_LIN.format(k=2, b=0.01)),
                 pf=("0.1 0.9 0", "0.1 0 0.2"), cf=("0 0.1 0", "0 -0.2 0"))
    # b1 -> b2: c is coupled to a by a SimmSpline with a scale factor
    j2 = _custom("j2", "/bodyset/b1", "/bodyset/b2", _COORD.format(n="c", d=0.0, lo=-1, hi=1),
                 _AXIS.format(n="rotation1", c="c", a="0 0 1", f=_LIN.format(k=1, b=0))
                 + _AXIS.format(n="rotation2", c="", a="0 1 0", f=_CONST.format(v=0))
                 + _AXIS.format(n="rotation3", c="", a="1 0 0", f=_CONST.format(v=0.1))
                 + _AXIS.format(n="translation1", c="", a="1 0 0", f=_CONST.format(v=0))
                 + _AXIS.format(n="translation2", c="", a="0 1 0", f=_CONST.format(v=-0.4))
                 + _AXIS.format(n="translation3", c="", a="0 0 1", f=_CONST.format(v=0)),
                 pf=("0 -0.3 0.05", "0 0 0.3"))
    # b2 -> b3: d is coupled to c (a chain of constraints) and drives a spline and a scaled
    # second linear use (an OpenSim joint's axes may only use the joint's own coordinates)
    j3_axes = (_AXIS.format(n="rotation1", c="d", a="0.3 0.9 0.1", f=_LIN.format(k=-1, b=0.05))
               + _AXIS.format(n="rotation2", c="", a="0 1 0", f=_CONST.format(v=0))
               + _AXIS.format(n="rotation3", c="", a="1 0 0", f=_CONST.format(v=0))
               + _AXIS.format(n="translation1", c="d", a="1 0 0",
                              f=_spline("SimmSpline", [-1, -0.3, 0.2, 0.8, 1.5], [0.0, 0.01, 0.03, 0.02, 0.05]))
               + _AXIS.format(n="translation2", c="d", a="0 1 0",
                              f=_MULT.format(f=_LIN.format(k=0.05, b=-0.3).replace(' name="function"', ""), s=1.5))
               + (extra_axis or _AXIS.format(n="translation3", c="", a="0 0 1", f=_CONST.format(v=0.02))))
    j3 = _custom("j3", "/bodyset/b2", "/bodyset/b3", _COORD.format(n="d", d=0.0, lo=-1, hi=1), j3_axes)
    cons = (_COUPLER.format(n="cc1", f=_spline("SimmSpline", sx, [-0.8, -0.5, 0.1, 0.3, 0.6, 0.9], tag="f"),
                            i="a", d="c", s=0.8)
            + _COUPLER.format(n="cc2", f=_POLY.format(c="0.5 -1.0 0.2").replace(' name="function"', ""),
                              i="c", d="d", s=1.0) + extra_constraints)
    markers = "".join(f'<Marker name="m{b}{i}"><socket_parent_frame>/bodyset/b{b}</socket_parent_frame>'
                      f'<location>{loc}</location></Marker>'
                      for b in (1, 2, 3) for i, loc in enumerate(("0.1 0 0.02", "0 -0.2 0.05")))
    xml = f"""<?xml version="1.0" encoding="UTF-8" ?>
<OpenSimDocument Version="40000"><Model name="coupled"><Ground name="ground"/><gravity>0 -9.8 0</gravity>
<BodySet><objects>{''.join(_BODY.format(n=f'b{i}') for i in (1, 2, 3))}</objects></BodySet>
<ConstraintSet><objects>{cons}</objects></ConstraintSet>
<JointSet><objects>{j1}{j2}{j3}</objects></JointSet>
<MarkerSet><objects>{markers}</objects></MarkerSet></Model></OpenSimDocument>"""
    path.write_text(xml)
    return path


def test_every_coupled_case_equals_opensim(tmp_path):
    path = _coupled_osim(tmp_path / "coupled.osim")
    imp = _no_warning_import(path)
    m = osim.Model(str(path))
    cset = m.getConstraintSet()
    cc1 = osim.CoordinateCouplerConstraint.safeDownCast(cset.get("cc1"))
    cc2 = osim.CoordinateCouplerConstraint.safeDownCast(cset.get("cc2"))

    def dependents(v):  # what OpenSim's constraints require, from OpenSim's own functions
        c = 0.8 * cc1.getFunction().calcValue(osim.Vector(1, float(v["a"])))
        d = cc2.getFunction().calcValue(osim.Vector(1, float(c)))
        return {"c": c, "d": d}

    assert {c.name for c in imp.coordinates if c.coupled} == {"c", "d"}
    assert [c.name for c in imp.mapped_coordinates] == ["a", "t"]
    # a (hinge), t (slide), and 7 coupled entries: 2 splines and a cubic of a, the second use
    # of t, c and d (the constraints), d's spline and d's scaled second use
    assert imp.model.free_time_varying_indices.size == 2 and len(imp.model.couplings) == 8
    err, vals = _compare(imp, m, seed=3, dependents=dependents)
    assert err.max() < TOL, err
    # the constraint coordinates move with a (so the comparison exercises them)
    assert abs(vals["c"]) > 0.05 and abs(vals["d"]) > 0.05
    # state -> coordinates gives the coupled ones from a, whatever their entries hold
    X = imp.coordinates_to_state(["a", "t"], np.array([[vals["a"], vals["t"]]]))
    X[0, imp.coordinate("c").state_index] = 99.0
    names, q = imp.state_to_coordinates(X)
    got = dict(zip(names, q[0]))
    assert got["c"] == pytest.approx(vals["c"], abs=1e-12) and got["d"] == pytest.approx(vals["d"], abs=1e-12)


def test_what_is_not_represented_is_one_warning(tmp_path):
    """A GCVSpline axis, an axis driven nonlinearly by a constraint's coordinate that has no
    entry of its own (a composition of functions), a constraint with two independent
    coordinates and a non-coupler constraint: one MocapGraphWarning names each joint/axis or
    constraint and its coordinates; the rest of the model is still coupled."""
    extra = (_COUPLER.format(n="cc3", f=_LIN.format(k=2, b=0).replace(' name="function"', ""), i="a", d="g", s=1)
             + _COUPLER.format(n="cc4", f=_LIN.format(k=1, b=0).replace(' name="function"', ""), i="a t",
                               d="h", s=1)
             + '<PointConstraint name="pc"><isEnforced>true</isEnforced></PointConstraint>')
    axis = _AXIS.format(n="translation3", c="g", a="0 0 1", f=_spline("GCVSpline", [-1, 0, 1, 2], [0, 0.1, 0.0, 0.2]))
    path = _coupled_osim(tmp_path / "partial.osim", extra_constraints=extra, extra_axis=axis)
    text = path.read_text().replace(  # g and h: coordinates of j3 driving nothing linearly
        '<range>-1 1</range><locked>false</locked></Coordinate></coordinates><frames><PhysicalOffsetFrame name="j3_p">',
        '<range>-1 1</range><locked>false</locked></Coordinate>'
        + _COORD.format(n="g", d=0, lo=-1, hi=1) + _COORD.format(n="h", d=0, lo=-1, hi=1)
        + '</coordinates><frames><PhysicalOffsetFrame name="j3_p">')
    assert text != path.read_text()
    path.write_text(text)
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        imp = import_osim(path)
    ours = [w for w in rec if issubclass(w.category, MocapGraphWarning)]
    assert len(ours) == 1
    msg = str(ours[0].message)
    assert "partial.osim" in msg
    assert "joint 'j3' translation3 of coordinate 'g'" in msg and "GCVSpline" in msg
    assert "CoordinateCouplerConstraint 'cc4'" in msg and "h = f(a, t)" in msg
    assert "PointConstraint 'pc'" in msg
    # cc3 couples g to a linearly (exact), but g drives only the GCVSpline axis: frozen at g's default
    assert "frozen at g=0" in msg and "cc3" not in msg
    # the representable part is still exact: the 8 couplings of the full model remain
    assert len(imp.model.couplings) == 8
