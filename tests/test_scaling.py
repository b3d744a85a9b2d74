"""Subject scaling (mocap_graph/scaling.py; docs/scaling.md): the scaled model against
OpenSim's Scale tool, exact Jacobians, the prior, recovery of known factors, and the walk's
marker RMS against OpenSim's Scale + IK."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from helpers import assert_jacobian_matches_fd
from mocap_graph.errors import ModelError
from mocap_graph.initial_pose import marker_segments
from mocap_graph.kinematics import forward_kinematics
from mocap_graph.residuals import evaluate_residuals

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "bench"))

FOLDER = "opensim_gait2354"


@pytest.fixture(scope="module")
def gait(data_dir):
    from mocap_graph.io import import_osim

    f = data_dir / FOLDER
    return import_osim(f / "gait2354_simbody.osim", marker_set=f / "gait2354_Scale_MarkerSet.xml")


@pytest.fixture(scope="module")
def groups(data_dir, gait):
    from mocap_graph.scaling import setup_groups

    g = setup_groups(data_dir / FOLDER / "subject01_Setup_Scale.xml")
    return {k: tuple(b for b in bs if b in gait.body_segments) for k, bs in g.items()}


@pytest.fixture(scope="module")
def opensim_run(data_dir, tmp_path_factory):
    pytest.importorskip("opensim")
    import bench_scaling

    return bench_scaling.run_opensim(tmp_path_factory.mktemp("osim_scale"))


def _random_pose(imp, rng, x=None):
    x = (imp.x0 if x is None else x).copy()
    for c in imp.mapped_coordinates:
        x[c.state_index] = c.to_state(c.default + rng.uniform(-0.4, 0.4))
    return x


def test_scaled_bodies_match_opensims_scaled_model(gait, opensim_run):
    """With OpenSim's applied factors (each body alone, knee functions scaled by the femur's
    factor), every body's frame is where it is in OpenSim's scaled-only model (imported, exact
    to 1e-6 m against OpenSim) at random poses: locations and the knee scaled as OpenSim does.
    The tolerance, 1e-5 m, is what the factors' 6 significant digits in OpenSim's scale-set
    file allow over the ~1 m chains (the knee's variable part unscaled would be off by ~0.5 mm
    at these poses, the factors at 1 by > 2 cm)."""
    from mocap_graph.io import import_osim
    from mocap_graph.scaling import scale_model

    fac = {b: v[0] for b, v in opensim_run["factors"].items() if b in gait.body_segments and b != "ground"}
    assert len(set(np.round(list(fac.values()), 5))) >= 5  # really different factors
    sm = scale_model(gait, bodies=list(fac), coupled_scale=fac)
    x = sm.x0.copy()
    for b, s in fac.items():
        x[list(sm.scale_index[b])] = s
    ref = import_osim(Path(opensim_run["dir"]) / "subject01_scaledOnly.osim")
    rng = np.random.default_rng(3)
    worst = 0.0
    for _ in range(8):
        xr = _random_pose(ref, rng)
        xs = x.copy()
        for c in ref.mapped_coordinates:
            xs[sm.imp.coordinate(c.name).state_index] = xr[c.state_index]
        p_ref = forward_kinematics(ref.model, xr).p_world_segment[0]
        p_our = forward_kinematics(sm.model, xs).p_world_segment[0]
        for b, seg in ref.body_segments.items():
            d = np.linalg.norm(p_ref[ref.model.segment_index(seg)] - p_our[sm.model.segment_index(sm.imp.body_segments[b])])
            worst = max(worst, float(d))
    assert worst < 1e-5, worst
    # and unscaled (factors 1, no coupled scale) it is not: the check has teeth
    p1 = forward_kinematics(sm.model, np.where(np.isin(np.arange(sm.model.nX), [i for v in sm.scale_index.values() for i in v]), 1.0, xs)).p_world_segment[0]
    assert np.linalg.norm(p1[sm.model.segment_index(sm.imp.body_segments["toes_r"])]
                          - p_ref[ref.model.segment_index(ref.body_segments["toes_r"])]) > 0.02


@pytest.mark.parametrize("per_axis", [False, True])
def test_scaled_model_jacobian_matches_central_differences(gait, groups, per_axis):
    """Residual Jacobians of the scaled model (factor columns through the couplings of joint
    offsets and the knee's split translation) against central differences."""
    from mocap_graph.scaling import scale_model

    if per_axis:
        # per-axis factors need offsets in their body's axes: gait2354's child frames are at
        # the body origin, so all of them are
        sm = scale_model(gait, bodies=groups, per_axis=True, coupled_scale={"thigh": [1.05, 0.93, 1.1]})
    else:
        sm = scale_model(gait, bodies=groups, coupled_scale={"thigh": 1.07})
    m = sm.model
    rng = np.random.default_rng(11 + per_axis)
    x = _random_pose(sm.imp, rng)
    for idx in sm.scale_index.values():
        x[list(idx)] = rng.uniform(0.85, 1.15, len(idx))
    y = rng.normal(size=m.nY)
    ev = evaluate_residuals(m, y, x)
    J = ev.jacobian[0]
    sc = [i for v in sm.scale_index.values() for i in v]
    assert np.abs(J[:, sc]).max() > 0.1  # the factors move markers (through the joint offsets)
    assert_jacobian_matches_fd(lambda v: evaluate_residuals(m, y, v, jacobian=False).residual[0], J, x, rtol=1e-6)


def test_prior_is_the_covariance_of_scaled_markers(gait, groups):
    """``S0`` on (factors, markers) is the covariance of (s, s ⊙ m0 + δ) with s ~ N(1, σs²),
    δ ~ N(0, σδ²): checked by a seeded simulation of that model."""
    from mocap_graph.scaling import scale_model

    sm = scale_model(gait, bodies=groups, prior_std=0.1, marker_std=0.004)
    m = sm.model
    rng = np.random.default_rng(5)
    n = 40000
    sidx = [v[0] for v in sm.scale_index.values()]
    S = 1.0 + 0.1 * rng.normal(size=(n, len(sidx)))
    cols = {g: j for j, g in enumerate(sm.scale_index)}
    tm = sm.template.model
    samples = [S]
    idx = list(sidx)
    for mk in list(sm.template.marker_names)[::4]:
        i = tm.state_index(f"{mk}.offset.x")
        m0 = sm.template.x0[i:i + 3]
        g = sm.marker_body[mk]
        s = S[:, [cols[g]]] if g is not None else 1.0
        samples.append(s * m0 + 0.004 * rng.normal(size=(n, 3)))
        idx += list(sm.template_index[i:i + 3])
    Z = np.hstack(samples)
    C_mc = np.cov(Z.T)
    C = sm.S0[np.ix_(idx, idx)]
    se = np.sqrt(np.outer(np.diag(C), np.diag(C)) + C ** 2) / np.sqrt(n)  # std of a sample covariance
    assert np.all(np.abs(C_mc - C) < 5 * se + 1e-12)
    assert np.all(np.linalg.eigvalsh(sm.S0[np.ix_(m.free_constant_indices, m.free_constant_indices)]) > 0)
    # the scaled markers are correlated with their factor (what makes the factor identifiable
    # from marker positions as well as from joint offsets)
    assert np.abs(C[:len(sidx), len(sidx):]).max() > 1e-4


def test_scale_model_errors(gait):
    from mocap_graph.scaling import scale_model

    with pytest.raises(ModelError, match="'femur_x' is not a body"):
        scale_model(gait, bodies=["femur_x"])
    with pytest.raises(ModelError, match="in groups 'a' and 'b'"):
        scale_model(gait, bodies={"a": ["femur_r"], "b": ["femur_r", "femur_l"]})


def test_known_factors_are_recovered_within_their_standard_errors(data_dir, gait, groups):
    """A synthetic walk (OpenSim's IK coordinates of subject 01) on the model scaled by known
    factors, markers displaced by δ ~ N(0, 3 mm) and 2 mm noise (seeded): every estimated
    factor is within 3 standard errors of the truth, and the errors are small (< 0.03)."""
    from mocap_graph.io import MarkerData, read_mot
    from mocap_graph.scaling import fit_scaled, scale_model

    truth = {"torso": 1.06, "pelvis": 0.95, "thigh": 1.12, "shank": 1.08, "foot": 0.97}
    assert set(truth) == set(groups)
    sm_true = scale_model(gait, bodies=groups, coupled_scale=truth)
    m = sm_true.model
    rng = np.random.default_rng(2024)
    x = sm_true.x0.copy()
    for g, s in truth.items():
        x[list(sm_true.scale_index[g])] = s
    tm = gait.model
    for mk in gait.marker_names:  # true markers: s ⊙ m0 + δ
        i = tm.state_index(f"{mk}.offset.x")
        g = sm_true.marker_body[mk]
        j = sm_true.template_index[i]
        x[j:j + 3] = (truth[g] if g else 1.0) * gait.x0[i:i + 3] + 0.003 * rng.normal(size=3)
    mot = read_mot(data_dir / FOLDER / "subject01_walk1_ik.mot")
    X = sm_true.imp.coordinates_to_state(mot.names, mot.values[::2], in_degrees=mot.in_degrees, base=x)
    P = forward_kinematics(m, X).p_world_segment[:, marker_segments(m)]
    P = P + 0.002 * rng.normal(size=P.shape)
    rate = float(mot.rate) / 2
    d = MarkerData(tuple(gait.marker_names), P.reshape(P.shape[0], -1), rate, "m", np.arange(P.shape[0]) / rate)
    sm = scale_model(gait, bodies=groups)
    sf = fit_scaled(sm, [d], passes=2)
    for g, s in truth.items():
        est, se = float(sf.factors[g][0]), float(sf.factors_stderr[g][0])
        assert 0 < se < 0.03, (g, se)
        assert abs(est - s) < 3 * se, (g, est, s, se)
    delta = sf.marker_offsets()
    assert np.sqrt(np.mean([np.sum(v ** 2) for v in delta.values()])) < 0.02


@pytest.fixture(scope="module")
def real_fit(opensim_run):
    """Our scaling of gait2354 from the static trial (1-2 s, the setup's scaling window) plus
    the walk (0.4-1.6 s, the IK setup's window), setup groups, 2 passes."""
    import bench_scaling as bs

    return bs.run_ours(static_frames=(60, 120), walk_range=bs.IK_RANGE, passes=2)


def test_walk_marker_rms_at_most_opensims(opensim_run, real_fit):
    """Marker RMS on the walk (IK markers, every observed sample) at most OpenSim's (Scale tool
    with its setup, then IK with its setup), with standard errors; every factor within two
    prior standard deviations (0.2) of OpenSim's measurement for its group, all but the pelvis
    within one (docs/scaling.md: the pelvis factor is what the hip and lumbar joint locations
    need, OpenSim's is the ASIS distance)."""
    import bench_scaling as bs

    sf, wk, _ = real_fit
    markers = bs.ik_markers(Path(opensim_run["dir"]) / "subject01_Setup_IK.xml")
    o = bs.opensim_rms(opensim_run, markers)
    u = bs.ours_rms(sf, wk, markers)
    assert u["markers"] == o["markers"] and len(u["markers"]) >= 25
    assert u["frames"] == o["frames"]
    assert u["rms_mm"] <= o["rms_mm"], (u["rms_mm"], o["rms_mm"])
    for r in bs.table(sf, opensim_run):
        assert abs(r["ours"] - r["opensim_measured"]) < (0.2 if r["group"] == "pelvis" else 0.1), r
        assert 0 < r["stderr"] < 0.05, r


def test_exported_scaled_model_is_ours(opensim_run, real_fit, tmp_path):
    """The written .osim (scaled frames, knee splines times the femur's factor, estimated
    markers) loads in OpenSim, and imported back its markers are ours at the walk's estimated
    states within 1e-9 m, below the knee too: the file's knee functions are the ones our last
    pass fitted (its variable part times the previous pass's femur factor, docs/scaling.md),
    not OpenSim's ``s f(q)``, which differs from ours by up to 1.7e-5 m on the shank."""
    import opensim as osim

    from mocap_graph.io import import_osim
    from mocap_graph.scaling import export_scaled_osim

    sf, _, _ = real_fit
    out = export_scaled_osim(sf, tmp_path / "scaled.osim")
    text = out.read_text()
    assert text.count("<MultiplierFunction") == 4  # knee_r/l translation1/2
    model = osim.Model(str(out))
    model.initSystem()
    assert model.getMarkerSet().getSize() == len(sf.scaled.imp.marker_names)
    back = import_osim(out)
    est = [t for t in sf.result.trials if not t.static][0].estimate
    X = sf.scaled.model.apply_couplings(np.asarray(est.X, float)[::10])
    names, q = sf.scaled.imp.state_to_coordinates(X)
    Xb = back.coordinates_to_state(names, q)
    ms = marker_segments(sf.scaled.model)
    mb = marker_segments(back.model)
    P = forward_kinematics(sf.scaled.model, X).p_world_segment[:, ms]
    Pb = forward_kinematics(back.model, Xb).p_world_segment[:, mb]
    order = [list(back.marker_names).index(mk) for mk in sf.scaled.imp.marker_names]
    err = np.abs(P - Pb[:, order]).max(axis=(0, 2))
    below = np.array([sf.scaled.marker_body[mk] in ("shank", "foot") for mk in sf.scaled.imp.marker_names])
    assert below.sum() >= 10
    assert err.max() < 1e-9, (err[~below].max(), err[below].max())
    # the multipliers matter: export_osim alone (frames and markers, knee splines unscaled)
    # puts the shank's markers centimetres off
    from mocap_graph.io import export_osim

    export_osim(sf.scaled.template, sf.scaled.template.source, tmp_path / "plain.osim",
                constants=sf.scaled.template_state(sf.state()))
    plain = import_osim(tmp_path / "plain.osim")
    Pp = forward_kinematics(plain.model, plain.coordinates_to_state(names, q)).p_world_segment[:, marker_segments(plain.model)]
    err_p = np.abs(P - Pp[:, [list(plain.marker_names).index(mk) for mk in sf.scaled.imp.marker_names]]).max(axis=(0, 2))
    assert err_p[below].max() > 0.01



def _opensim_manual_scale(template: Path, factors: dict, out: Path) -> Path:
    """OpenSim's Scale tool on ``template`` with manual factors ``factors`` (body -> (3,)):
    a ``ScaleSet`` of applied ``Scale``s, ``scaling_order`` manualScale, the model scaler only
    (no marker placer), ``preserve_mass_distribution`` false, no subject mass (-1)."""
    import opensim as osim

    osim.Logger.setLevelString("error")
    scales = "".join(f"<Scale><scales>{' '.join(repr(float(v)) for v in s)}</scales><segment>{b}</segment>"
                     "<apply>true</apply></Scale>" for b, s in factors.items())
    setup = out.with_suffix(".setup.xml")
    setup.write_text(
        '<?xml version="1.0" encoding="UTF-8"?><OpenSimDocument Version="40000"><ScaleTool name="manual">'
        f"<mass>-1</mass><GenericModelMaker><model_file>{template}</model_file>"
        "<marker_set_file>Unassigned</marker_set_file></GenericModelMaker>"
        "<ModelScaler><apply>true</apply><scaling_order> manualScale </scaling_order>"
        f"<MeasurementSet><objects/></MeasurementSet><ScaleSet><objects>{scales}</objects></ScaleSet>"
        "<marker_file>Unassigned</marker_file><time_range> -1 -1 </time_range>"
        "<preserve_mass_distribution>false</preserve_mass_distribution>"
        f"<output_model_file>{out}</output_model_file></ModelScaler>"
        "<MarkerPlacer><apply>false</apply></MarkerPlacer></ScaleTool></OpenSimDocument>")
    osim.ScaleTool(str(setup)).run()  # False without a marker placement; the model is written
    assert out.exists(), f"OpenSim's Scale tool wrote no {out}"
    return out


def _bodies(path: Path) -> dict:
    """body -> {mass, mass_center, inertia, geometry: {name: scale_factors}, frame} of an .osim."""
    import xml.etree.ElementTree as ET

    def v(el, tag):
        return np.array((el.findtext(tag) or "").split(), float)

    out = {}
    for b in ET.parse(path).getroot().iter("Body"):
        geoms = b.find("attached_geometry")
        out[b.get("name")] = dict(
            mass=v(b, "mass"), mass_center=v(b, "mass_center"), inertia=v(b, "inertia"),
            geometry={g.get("name"): v(g, "scale_factors") for g in (geoms if geoms is not None else [])},
            frame=v(b, "FrameGeometry"))
    return out


def test_exported_scaled_bodies_are_opensims(data_dir, gait, real_fit, tmp_path):
    """Every scaled body of the written .osim is what OpenSim's Scale tool makes of the template
    with our factors as manual scales (``preserve_mass_distribution`` false, no subject mass):
    mass (times s_x s_y s_z), mass centre, the 6 inertia entries and every attached geometry's
    ``scale_factors`` within 1e-9 relative; the bodies' FrameGeometry and every unscaled body
    are the template's. On the real fit (uniform factors, all 13 bodies scaled) and on
    per-axis factors on 6 bodies (pelvis, right leg: OpenSim's cylinder rule for the inertia
    with the cylinder along x, y, z and on ties; left leg and torso unscaled)."""
    import types

    import opensim as osim

    from mocap_graph.scaling import ScaleFit, export_scaled_osim, scale_model

    template = data_dir / FOLDER / "gait2354_simbody.osim"
    tb = _bodies(template)
    sf, _, _ = real_fit
    per_axis = {"pelvis": [1.12, 0.93, 1.21], "femur_r": [1.04, 1.15, 0.91], "tibia_r": [0.95, 1.08, 1.17],
                "talus_r": [1.1, 0.9, 1.2], "calcn_r": [0.92, 1.18, 1.06], "toes_r": [1.07, 0.94, 1.13]}
    sm = scale_model(gait, bodies=list(per_axis), per_axis=True, coupled_scale=per_axis)
    x = sm.x0.copy()
    for b, s in per_axis.items():
        x[list(sm.scale_index[b])] = s
    by_hand = ScaleFit(sm, types.SimpleNamespace(W=x[sm.model.constant_indices]), per_axis, {}, 1)
    for case, fitted in (("real fit", sf), ("per-axis", by_hand)):
        factors = {b: np.resize(np.asarray(v, float), 3) for g, v in fitted.factors.items()
                   for b in fitted.scaled.groups[g]}
        ours_path = export_scaled_osim(fitted, tmp_path / f"{case}.osim".replace(" ", "_"))
        ours = _bodies(ours_path)
        theirs = _bodies(_opensim_manual_scale(template, factors, tmp_path / f"opensim_{case}.osim".replace(" ", "_")))
        assert set(ours) == set(theirs) == set(tb)
        for b, t in tb.items():
            o, r = ours[b], theirs[b]
            for key in ("mass", "mass_center", "inertia"):
                assert o[key].shape == r[key].shape == t[key].shape, (case, b, key)
                assert np.allclose(o[key], r[key], rtol=1e-9, atol=0.0), (case, b, key, o[key], r[key])
            assert set(o["geometry"]) == set(r["geometry"]) == set(t["geometry"]) and o["geometry"], (case, b)
            for g in t["geometry"]:
                assert np.allclose(o["geometry"][g], r["geometry"][g], rtol=1e-9, atol=0.0), (case, b, g)
            assert np.array_equal(o["frame"], t["frame"]) and np.array_equal(r["frame"], t["frame"])
            if b in factors:  # OpenSim did scale it: the agreement is not the template's twice
                assert abs(r["mass"][0] / t["mass"][0] - np.prod(factors[b])) < 1e-12, (case, b)
                assert all(np.allclose(r["geometry"][g], factors[b]) for g in t["geometry"]), (case, b)
            else:  # unscaled: the template's, exactly
                for key in ("mass", "mass_center", "inertia"):
                    assert np.array_equal(o[key], t[key]), (case, b, key)
                assert all(np.array_equal(o["geometry"][g], t["geometry"][g]) for g in t["geometry"])
        if case == "per-axis":
            assert {b for b in tb if b not in factors} == {"femur_l", "tibia_l", "talus_l", "calcn_l", "toes_l", "torso"}
            # the cylinder rule is not the uniform one on these factors
            s = factors["tibia_r"]
            assert not np.allclose(theirs["tibia_r"]["inertia"], np.prod(s) * s[0] ** 2 * tb["tibia_r"]["inertia"],
                                   rtol=1e-3)
        else:
            assert set(factors) == set(tb)
        # the file loads, with OpenSim's total mass
        model = osim.Model(str(ours_path))
        state = model.initSystem()
        total = sum(float(r["mass"][0]) for r in theirs.values())
        assert abs(model.getTotalMass(state) - total) < 1e-9 * total, (case, model.getTotalMass(state), total)


@pytest.mark.parametrize("xml", [
    '<Constant name="function"><value>0.3</value></Constant>',
    '<LinearFunction name="function"><coefficients>-0.2 0.05</coefficients></LinearFunction>',
    '<PolynomialFunction name="function"><coefficients>0.01 -0.02 0.3 -0.4</coefficients></PolynomialFunction>',
    '<SimmSpline name="function"><x>-2 -1 -0.5 0 0.2</x><y>-0.42 -0.40 -0.397 -0.396 -0.395</y></SimmSpline>',
    '<PiecewiseLinearFunction name="function"><x>-1 0 1</x><y>0.1 -0.2 0.4</y></PiecewiseLinearFunction>',
    '<MultiplierFunction name="function"><function><SimmSpline><x>-1 0 0.5 1</x><y>0.1 0 0.02 0.3</y>'
    '</SimmSpline></function><scale>1.3</scale></MultiplierFunction>',
])
def test_affine_rewrite_of_every_function_kind(tmp_path, xml):
    """``_affine_function`` (how the export writes the fitted knee, ``r f + b``) on every
    function kind the importer reads: the importer's reading of the rewritten element is
    ``r f(q) + b`` of the original at points inside and beyond its table."""
    import xml.etree.ElementTree as ET

    from mocap_graph.io.opensim import _parse_function, _Src
    from mocap_graph.scaling import _affine_function

    src = _Src(tmp_path / "f.osim", {})
    el = ET.fromstring(xml)
    f = _parse_function(el, "test", src)
    r, b = 0.9985, 2e-3
    _affine_function(el, r, b, "test")
    g = _parse_function(el, "test", src)
    q = np.linspace(-2.5, 1.5, 41)
    err = max(abs(g(v) - (r * f(v) + b)) for v in q)
    assert err < 1e-14, err
    assert max(abs(g(v) - f(v)) for v in q) > 1e-4  # it did change


def test_affine_rewrite_refuses_unknown_functions():
    import xml.etree.ElementTree as ET

    from mocap_graph.scaling import _affine_function

    with pytest.raises(ModelError, match="knee_r.*Sine"):
        _affine_function(ET.fromstring('<Sine name="function"/>'), 0.99, 0.001, "joint 'knee_r'")


def test_opensim_ik_on_exported_scaled_model_reproduces_our_angles(opensim_run, real_fit, tmp_path):
    """Issue 11's acceptance for the scaled model: OpenSim IK on the exported .osim reproduces
    our walk angles within 0.5 deg RMS over the rotational coordinates (mtp and locked ones
    excluded). The IK is the calibrated export's (tests/helpers.py ``opensim_ik``: every marker
    weight 1 as in our noise model, no coordinate tasks, accuracy 1e-8), fed the walk's marker
    samples our smoother used (the ones it set aside as outliers are missing). Measured 0.31 deg
    (worst subtalar_angle_r 0.74, ankle_angle_r 0.67): what is left is our motion prior, which
    a per-frame fit does not have (docs/scaling.md). Fed our own predicted markers, OpenSim IK
    returns our coordinates within 1e-3 deg (measured 4e-5): the models agree (with OpenSim's
    ``s f(q)`` knee instead of the fitted one it is 2.5e-3)."""
    import dataclasses

    from helpers import opensim_ik
    from mocap_graph.scaling import export_scaled_osim

    sf, _, _ = real_fit
    imp = sf.scaled.imp
    out = export_scaled_osim(sf, tmp_path / "scaled.osim")
    ti, names, Q = sf.coordinates()
    tr = sf.result.trials[ti]
    X = sf.scaled.model.apply_couplings(np.asarray(tr.estimate.X, float))
    scored = [j for j, n in enumerate(names) if imp.coordinate(n).rotational and "mtp" not in n]
    assert len(scored) >= 18
    # the samples our smoother used: its outliers missing
    out_mask = np.asarray(sf.result.outliers[ti], bool)
    assert out_mask.any()  # (the comparison would be the same without this step otherwise)
    labels = list(tr.data.labels)
    P = tr.data.positions().copy()
    for k, mk in enumerate(imp.marker_names):
        P[out_mask[:, k], labels.index(mk)] = np.nan
    used = dataclasses.replace(tr.data, Y=P.reshape(tr.data.n_frames, -1))
    q_ik = opensim_ik(out, used, names, Q[0])
    d = np.degrees(q_ik[:, scored] - Q[:, scored])
    rms = float(np.sqrt(np.mean(d ** 2)))
    assert rms < 0.5, (rms, dict(zip([names[j] for j in scored], np.sqrt(np.mean(d ** 2, axis=0)).round(2))))
    # our own predicted markers (every second frame): OpenSim IK returns our coordinates
    L = {"m": 1.0, "cm": 100.0, "mm": 1000.0}[imp.length_unit]
    rows = np.arange(0, X.shape[0], 2)
    ms = marker_segments(sf.scaled.model)
    Pp = np.full((rows.size, tr.data.n_markers, 3), np.nan)
    cols = [labels.index(mk) for mk in imp.marker_names]
    Pp[:, cols] = forward_kinematics(sf.scaled.model, X[rows]).p_world_segment[:, ms] / L
    pred = dataclasses.replace(tr.data, Y=Pp.reshape(rows.size, -1), time=tr.data.time[rows], units="m")
    q_own = opensim_ik(out, pred, names, Q[0])
    assert np.degrees(np.abs(q_own[:, scored] - Q[rows][:, scored])).max() < 1e-3


def test_fit_scale_option_is_fit_scaled(data_dir, real_fit):
    """``fit(model.osim, ..., scale=setup.xml)``: the setup's groups, the scaling's priors and
    passes; its constants ``scale.<group>.length.x`` are fit_scaled's factors."""
    import dataclasses

    from mocap_graph.fit import fit
    from mocap_graph.io import read_markers

    sf, wk, _ = real_fit
    f = data_dir / FOLDER
    st = read_markers(f / "subject01_static.trc")
    st = dataclasses.replace(st, Y=st.Y[60:120], time=st.time[60:120])
    res = fit(f / "gait2354_simbody.osim", [wk], static=[st], scale=f / "subject01_Setup_Scale.xml")
    for g, v in sf.factors.items():
        i = res.constants.index(f"scale.{g}.length.x")
        assert abs(res.W[i] - v[0]) < 1e-9, (g, res.W[i], v[0])
        assert abs(res.W_stderr[i] - sf.factors_stderr[g][0]) < 1e-9
    with pytest.raises(Exception, match="priors"):
        fit(f / "gait2354_simbody.osim", [wk], static=[st], scale=True, priors=res.priors)
