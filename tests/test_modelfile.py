"""Model files (mocap_graph/modelfile.py): the shipped examples give the original's layouts,
model -> file -> model keeps segment matrix, names, values and known entries, the builder
equals the file, joint kinds expand as documented (arbitrary axes exactly), and every error
names the file, the line and the entry."""

from __future__ import annotations

import re
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation
from test_observability_oracle import segment_matrices

from mocap_graph import models
from mocap_graph.errors import FileFormatError, ModelError
from mocap_graph.kinematics import forward_kinematics
from mocap_graph.io.opensim import _piecewise_linear, _simm_spline
from mocap_graph.model import Coupling, KinematicModel, PiecewisePolynomial
from mocap_graph.modelfile import ModelBuilder, ModelFile, load_model_file, model_file_text, write_model_file
from mocap_graph.simulate import three_link_arm

DOCS = Path(__file__).resolve().parents[1] / "docs" / "model-format.md"


def _write(tmp_path: Path, text: str, name: str = "model.toml") -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


def _rot(q_wxyz: np.ndarray) -> Rotation:
    return Rotation.from_quat(np.r_[q_wxyz[1:], q_wxyz[0]])


# --------------------------------------------------------------------------- shipped examples
@pytest.mark.parametrize("name, ref", [("example1", "ref_example1"), ("three_link_arm", "ref_example2_rep1"),
                                       ("hand", "ref_hand")])
def test_shipped_examples_give_the_originals_layouts(name, ref, load_ref):
    mf = models.load(name)
    seed = KinematicModel.from_segment_matrix(load_ref(ref)["segment"])
    np.testing.assert_array_equal(mf.model.to_segment_matrix(), seed.to_segment_matrix())
    for attr in ("state_type", "state_spatial", "x_start", "x_size", "y_start", "r_start", "residual_spatial"):
        np.testing.assert_array_equal(getattr(mf.model, attr), getattr(seed, attr), err_msg=attr)
    assert (mf.model.nX, mf.model.nY, mf.model.nR) == (seed.nX, seed.nY, seed.nR)
    assert mf.units == "mm" and not mf.model.known.any()
    assert mf.source == str(models.path(name))


def test_shipped_hand_hinges_and_arm_names():
    hand = models.load("hand").model
    hinges = [int(hand.x_start[k]) + 1 for k in range(hand.n_segments) if hand.joint[k] == 3]
    assert hand.nX == 61 and hinges == [7, 8, 10, 12, 14, 15, 17, 19]
    assert hand.state_names[6:8] == ("index_proximal.z.angle", "index_proximal.angle")
    arm, mf = three_link_arm(), models.load("three_link_arm")
    assert mf.model.names == arm.model.names and mf.model.state_names == arm.model.state_names
    np.testing.assert_array_equal(mf.x0, arm.x_true_base)


def test_shipped_files_are_package_data():
    for name in models.EXAMPLES:
        assert models.path(name).is_file()
    text = (Path(__file__).resolve().parents[1] / "pyproject.toml").read_text(encoding="utf-8")
    assert '"mocap_graph.models" = ["*.toml"]' in text
    with pytest.raises(KeyError, match="shipped"):
        models.path("nope")


# --------------------------------------------------------------------------- round trip
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(segment_matrices(max_segments=9), st.integers(0, 2**31 - 1), st.booleans())
def test_round_trip_of_random_segment_matrices(segment, seed, with_values):
    m = KinematicModel.from_segment_matrix(segment)
    rng = np.random.default_rng(seed)
    x0 = rng.normal(0, 3, m.nX) if with_values else None
    std = np.where(rng.random(m.nX) < 0.5, rng.gamma(2.0, 1.0, m.nX), np.nan) if with_values else None
    with tempfile.TemporaryDirectory() as d:
        p = write_model_file(m, Path(d) / "m.toml", x0=x0, prior_std=std, units="mm")
        back = load_model_file(p)
    np.testing.assert_array_equal(back.model.to_segment_matrix(), segment)
    assert back.model.names == m.names and back.model.state_names == m.state_names
    assert back.model.measurement_names == m.measurement_names
    assert not back.model.known.any() and back.units == "mm"
    np.testing.assert_array_equal(back.x0, np.zeros(m.nX) if x0 is None else x0)  # repr: exact
    np.testing.assert_array_equal(back.prior_std, np.full(m.nX, np.nan) if std is None else std)


@settings(max_examples=30, deadline=None)
@given(segment_matrices(max_segments=7), st.integers(0, 2**31 - 1))
def test_round_trip_keeps_known_entries(segment, seed):
    m0 = KinematicModel.from_segment_matrix(segment)
    rng = np.random.default_rng(seed)
    m = m0.with_known(np.flatnonzero(rng.random(m0.nX) < 0.4).tolist())
    with tempfile.TemporaryDirectory() as d:
        back = load_model_file(write_model_file(m, Path(d) / "m.toml", x0=rng.normal(size=m.nX)))
    np.testing.assert_array_equal(back.model.known, m.known)
    np.testing.assert_array_equal(back.model.to_segment_matrix(), segment)


def test_write_is_atomic_and_checks_before_writing(tmp_path):
    m = models.load("example1").model
    p = write_model_file(m, tmp_path / "a.toml")
    before = p.read_bytes()
    with pytest.raises(ModelError, match="x0 has 2 entries, the model has nX = 3"):
        write_model_file(m, p, x0=[1.0, 2.0])
    with pytest.raises(ModelError, match="units"):
        write_model_file(m, p, units="inch")
    assert p.read_bytes() == before
    assert sorted(x.name for x in tmp_path.iterdir()) == ["a.toml"]  # no temporary left behind


# --------------------------------------------------------------------------- builder and kinds
BUILDER_FILE = """
units = "m"
root = "ground"
up_axis = "y"

[[body]]
name = "pelvis"
joint = "free"
initial = [0.0, 0.9, 0.0, 0.0, 0.0, 0.0]

[[body]]
name = "thigh"
parent = "pelvis"
joint = "hinge"
axis = "z"

[[body]]
name = "knee"
parent = "thigh"
joint = "slide"
axis = "y"
category = "constant"
initial = -0.4
prior_std = 0.03

[[body]]
name = "shank"
parent = "knee"
joint = "hinge"
axis = [0.0, 0.1, 1.0]

[[marker]]
name = "knee_lat"
body = "thigh"
initial = [0.0, -0.4, 0.05]
prior_std = 0.01
known = [true, false, false]

[[orientation_sensor]]
name = "shank_imu"
body = "shank"

[[goniometer]]
body = "shank"
"""


def _builder_model():
    return (ModelBuilder(units="m", root="ground", up_axis="y")
            .free("pelvis", initial=[0.0, 0.9, 0.0, 0.0, 0.0, 0.0])
            .hinge("thigh", "pelvis", axis="z")
            .slide("knee", "thigh", axis="y", category="constant", initial=-0.4, prior_std=0.03)
            .hinge("shank", "knee", axis=[0.0, 0.1, 1.0])
            .marker("knee_lat", "thigh", initial=[0.0, -0.4, 0.05], prior_std=0.01, known=[True, False, False])
            .orientation_sensor("shank_imu", "shank")
            .goniometer("shank")
            .build())


def test_builder_equals_the_file(tmp_path):
    a = load_model_file(_write(tmp_path, BUILDER_FILE))
    b = _builder_model()
    np.testing.assert_array_equal(a.model.to_segment_matrix(), b.model.to_segment_matrix())
    assert a.model.names == b.model.names and a.model.state_names == b.model.state_names
    np.testing.assert_array_equal(a.x0, b.x0)
    np.testing.assert_array_equal(a.prior_std, b.prior_std)
    np.testing.assert_array_equal(a.model.known, b.model.known)
    assert (a.units, a.up_axis, b.source) == ("m", "y", "<builder>")
    assert a.model.names == ("ground", "pelvis.translation", "pelvis", "thigh", "knee", "shank.align",
                             "shank.hinge", "shank", "knee_lat", "shank_imu")
    assert set(a.model.known_names) == {"knee_lat.offset.x", "shank.align.rotvec.x", "shank.align.rotvec.y",
                                        "shank.align.rotvec.z", "shank.rotvec.x", "shank.rotvec.y",
                                        "shank.rotvec.z"}
    m = a.model
    assert m.sensor[m.segment_index("shank.hinge")] == 3  # the goniometer sits on the hinge
    assert a.prior_std[m.state_index("knee.length.y")] == 0.03 and a.x0[m.state_index("knee.length.y")] == -0.4
    assert np.isnan(a.prior_std[m.state_index("thigh.angle")])


@pytest.mark.parametrize("kind", ["hinge", "slide"])
@pytest.mark.parametrize("axis", [[0.0, 0.1, 1.0], [0.3, -0.8, 0.5], [-1.0, 0.0, 0.0], [0.0, -2.0, 0.0]])
def test_arbitrary_axis_is_exact(kind, axis):
    """The body's pose relative to its parent is R(θ, a) (hinge) or a translation d·a (slide),
    with a = axis / |axis|, to rounding, for several angles and lengths."""
    mf = ModelBuilder().hinge("base", axis="x").body("b", kind, "base", axis=axis).marker("m", "b", initial=[0.1, 0.2, 0.3]).build()
    m = mf.model
    a = np.asarray(axis) / np.linalg.norm(axis)
    entry = m.state_index(f"b.{kind}.angle" if kind == "hinge" else f"b.{kind}.length.{'xyz'[int(np.argmax(np.abs(a)))]}")
    ib, ip = m.segment_index("b"), m.segment_index("base")
    for v in (0.0, 0.7, -2.5, 3.0):
        x = mf.x0.copy()
        x[m.state_index("base.angle")] = 0.4
        x[entry] = v
        pose = forward_kinematics(m, x)
        R_pb = _rot(pose.q_world_segment[0, ip]).inv() * _rot(pose.q_world_segment[0, ib])
        t_pb = _rot(pose.q_world_segment[0, ip]).inv().apply(pose.p_world_segment[0, ib] - pose.p_world_segment[0, ip])
        if kind == "hinge":
            np.testing.assert_allclose(R_pb.as_matrix(), Rotation.from_rotvec(v * a).as_matrix(), atol=1e-12)
            np.testing.assert_allclose(t_pb, 0.0, atol=1e-12)
        else:
            np.testing.assert_allclose(R_pb.as_matrix(), np.eye(3), atol=1e-12)
            np.testing.assert_allclose(t_pb, v * a, atol=1e-12)


def test_kinds_expand_as_documented():
    mf = (ModelBuilder().universal("u", axes=("y", "x")).ball("b", "u").weld("w", "b").offset("o", "w")
          .body("t", "translation", "o").body("r", "rotation", "t", category="constant")
          .hinge("h", "r", axis=[0, 0, 1]).build())
    m = mf.model
    rows = {n: (m.names[int(m.parent[k])] if k else None, int(m.joint[k]), int(m.axis[k]), int(m.category[k]))
            for k, n in enumerate(m.names)}
    assert rows["u.y"] == ("ground", 3, 1, 1) and rows["u"] == ("u.y", 3, 0, 1)
    assert rows["b"] == ("u", 4, -1, 1)
    assert rows["w.offset"] == ("b", 2, -1, 2) and rows["w"] == ("w.offset", 4, -1, 2)
    assert rows["o"] == ("w", 2, -1, 2) and rows["t"] == ("o", 2, -1, 1) and rows["r"] == ("t", 4, -1, 2)
    assert rows["h"] == ("r", 3, 2, 1)  # [0, 0, 1] is the named axis z: no dummies
    assert not m.known.any()


# --------------------------------------------------------------------------- errors
def _error(tmp_path, text) -> FileFormatError:
    p = _write(tmp_path, text)
    with pytest.raises(FileFormatError) as info:
        load_model_file(p)
    err = info.value
    assert str(p) in str(err)
    return err


def _line_of(text: str, needle: str, nth: int = 1) -> int:
    lines = [i + 1 for i, ln in enumerate(text.splitlines()) if needle in ln]
    return lines[nth - 1]


HEAD = 'units = "m"\n\n[[body]]\nname = "a"\njoint = "hinge"\naxis = "x"\n\n'


@pytest.mark.parametrize("body, needle, nth, expect", [
    ('[[body]]\nname = "b"\nparent = "nobody"\njoint = "ball"\n', 'parent = "nobody"', 1,
     r"\[\[body\]\] #2 'b': unknown body 'nobody'"),
    ('[[body]]\nname = "a"\njoint = "ball"\n', 'name = "a"', 2, r"duplicate name 'a': already used by \[\[body\]\] #1 'a'"),
    ('[[body]]\nname = "b"\nparent = "a"\njoint = "ball"\ncolour = "red"\n', "colour", 1, r"unknown key 'colour'"),
    ('[[body]]\nname = "b"\nparent = "a"\njoint = "hings"\n', 'joint = "hings"', 1, r"unknown joint kind 'hings' \(did you mean 'hinge'\?\)"),
    ('[[marker]]\nname = "m"\nbody = "ground"\n', 'body = "ground"', 1, r"\[\[marker\]\] #1 'm': a marker cannot be on the ground"),
    ('[[orientation_sensor]]\nname = "s"\nbody = "ground"\n', 'body = "ground"', 1, r"orientation sensor cannot be on the ground"),
    ('[[body]]\nname = "b"\nparent = "a"\njoint = "ball"\n[[goniometer]]\nbody = "b"\n', 'body = "b"', 1,
     r"\[\[goniometer\]\] #1 'b': a goniometer measures a hinge's angle; body 'b' has a ball joint"),
    ('[[goniometer]]\nbody = "ground"\n', 'body = "ground"', 1, r"goniometer cannot be on the ground"),
    ('[[body]]\nname = "b"\nparent = "a"\njoint = "slide"\naxis = "x"\nsensor = "goniometer"\n', 'sensor = "goniometer"', 1,
     r"a goniometer measures a hinge's angle, not a slide"),
    ('[[marker]]\nname = "m"\nbody = "a"\ninitial = [1.0, 2.0]\n', "initial = [1.0, 2.0]", 1, r"'initial' needs 3 value\(s\)"),
    ('[[body]]\nname = "b"\nparent = "a"\njoint = "weld"\ncategory = "time-varying"\n', 'category = "time-varying"', 1,
     r"a weld joint is constant"),
    ('[[body]]\nname = "b"\nparent = "a"\njoint = "ball"\naxis = "x"\n', 'axis = "x"', 2, r"'axis' applies to hinge and slide"),
    ('[[body]]\nname = "b"\nparent = "a"\njoint = "hinge"\naxis = [0, 0, 0]\n', "axis = [0, 0, 0]", 1, r"finite nonzero vector"),
    ('[[body]]\nname = "b"\nparent = "a"\njoint = "hinge"\naxis = "x"\nprior_std = -1.0\n', "prior_std", 1, r"'prior_std' must be >= 0"),
])
def test_errors_name_file_line_and_entry(tmp_path, body, needle, nth, expect):
    text = HEAD + body
    err = _error(tmp_path, text)
    assert re.search(expect, str(err)), str(err)
    assert err.line == _line_of(text, needle, nth), str(err)


def test_generated_name_collision_is_reported(tmp_path):
    text = HEAD + '[[body]]\nname = "c"\nparent = "a"\njoint = "hinge"\naxis = [0.0, 1.0, 1.0]\n' \
                  '[[marker]]\nname = "c.hinge"\nbody = "c"\n'
    err = _error(tmp_path, text)
    assert "segment name 'c.hinge'" in str(err) and "rename one" in str(err)


def test_cycle_is_reported_with_its_bodies(tmp_path):
    text = ('units = "mm"\n[[body]]\nname = "a"\nparent = "c"\njoint = "ball"\n'
            '[[body]]\nname = "b"\nparent = "a"\njoint = "ball"\n'
            '[[body]]\nname = "c"\nparent = "b"\njoint = "ball"\n')
    err = _error(tmp_path, text)
    assert "the bodies form a cycle: a -> c -> b -> a" in str(err)
    assert err.line == _line_of(text, 'parent = "c"')


def test_units_are_required_and_checked(tmp_path):
    err = _error(tmp_path, '[[body]]\nname = "a"\njoint = "ball"\n')
    assert "'units' is missing" in str(err)
    text = 'name = "x"\nunits = "inch"\n[[body]]\nname = "a"\njoint = "ball"\n'
    err = _error(tmp_path, text)
    assert "units must be one of 'm', 'mm', got 'inch'" in str(err) and err.line == 2


def test_syntax_and_structure_errors(tmp_path):
    err = _error(tmp_path, 'units = "m"\n[[body]]\nname = "a"\njoint = \n')
    assert "not valid TOML" in str(err) and err.line == 4
    err = _error(tmp_path, 'units = "m"\n\n[body]\nname = "a"\njoint = "ball"\n')
    assert "array of tables" in str(err) and err.line == 3
    err = _error(tmp_path, 'units = "m"\nbodies = 3\n')
    assert "unknown key 'bodies' (did you mean 'body'?)" in str(err) and err.line == 2
    err = _error(tmp_path, 'format_version = 2\nunits = "m"\n')
    assert "format_version 2 is not supported" in str(err) and err.line == 1
    p = tmp_path / "bin.toml"
    p.write_bytes(b'units = "m"\n\xff\xfe\n')
    with pytest.raises(FileFormatError, match="line 2: a model file is UTF-8"):
        load_model_file(p)


def test_builder_errors_are_model_errors_naming_the_entry():
    with pytest.raises(ModelError, match=r"\[\[marker\]\] #1 'm', 'body': unknown body 'hnd' \(did you mean 'hand'\?\)"):
        ModelBuilder().ball("hand").marker("m", "hnd").build()
    with pytest.raises(ModelError, match="goniometer measures a hinge"):
        ModelBuilder().ball("hand").goniometer("hand").build()


# --------------------------------------------------------------------------- priors and docs
def test_priors_use_the_files_prior_std():
    mf = _builder_model()
    pr = mf.priors(0.01)
    given = np.flatnonzero(np.isfinite(mf.prior_std))
    np.testing.assert_array_equal(np.diag(pr.S0)[given], mf.prior_std[given] ** 2)
    np.testing.assert_array_equal(pr.x0, mf.x0)
    other = np.setdiff1d(np.arange(mf.model.nX), given)
    assert np.all(np.diag(pr.S0)[other] > 0)


def test_the_documented_example_file_loads(tmp_path):
    text = DOCS.read_text(encoding="utf-8")
    m = re.search(r"<!-- example model file -->\n```toml\n(.*?)```", text, re.S)
    assert m, "docs/model-format.md must hold the complete example between the markers"
    mf = load_model_file(_write(tmp_path, m.group(1)))
    assert mf.model.n_sensors >= 3 and mf.model.n_known >= 1 and np.isfinite(mf.prior_std).any()
    # and it writes back and reads again to the same layout
    back = load_model_file(write_model_file(mf.model, tmp_path / "again.toml", x0=mf.x0,
                                            prior_std=mf.prior_std, units=mf.units))
    np.testing.assert_array_equal(back.model.to_segment_matrix(), mf.model.to_segment_matrix())
    np.testing.assert_array_equal(back.model.known, mf.model.known)
    np.testing.assert_array_equal(back.x0, mf.x0)
    assert model_file_text(mf.model, units="m").count("[[body]]") == mf.model.n_segments - 1


def test_known_entries_of_a_file_stay_fixed_in_an_estimator(tmp_path):
    """End to end: a file stating `known = true` on the upper-arm length gives a model whose
    filter keeps that length at the file's value with zero standard error."""
    import mocap_graph as mg

    arm, sim, pr = mg.simulate_three_link(80, seed=2)
    p = write_model_file(arm.model.with_known(["elbow"]), tmp_path / "arm.toml", x0=pr.x0)
    text = p.read_text(encoding="utf-8")
    block = text[text.index('name = "elbow"'):].split("[[body]]")[0]
    assert "known = true" in block
    mf = load_model_file(p)
    k = mf.model.state_index("elbow.length.x")
    assert mf.model.known_names == ("elbow.length.x",)
    est = mg.gauss_newton_filter(mf.model, sim.Y, mg.Priors(mf.x0, pr.S0, pr.R, pr.V),
                                 config=mg.FilterConfig(warn=False))
    assert np.all(est.X[:, k] == pr.x0[k]) and np.all(est.Err[:, k] == 0.0)


@st.composite
def builder_models(draw):
    """Random builder descriptions using every joint kind (named and arbitrary axes), markers,
    orientation sensors, goniometers and per-parameter values, known flags and prior stds."""
    b = ModelBuilder(units=draw(st.sampled_from(("m", "mm"))))
    bodies: list[tuple[str, str]] = []  # (name, kind)
    n = draw(st.integers(1, 5))
    vec = st.lists(st.floats(-1, 1, allow_nan=False), min_size=3, max_size=3).filter(
        lambda v: np.linalg.norm(v) > 0.1)
    for i in range(n):
        kind = draw(st.sampled_from(("hinge", "slide", "universal", "ball", "translation", "free", "offset", "weld")))
        parent = draw(st.sampled_from([None] + [nm for nm, _ in bodies]))
        npar = {"hinge": 1, "slide": 1, "universal": 2, "ball": 3, "translation": 3, "free": 6, "offset": 3, "weld": 6}[kind]
        kw: dict = {}
        if kind in ("hinge", "slide"):
            kw["axis"] = draw(st.one_of(st.sampled_from(("x", "y", "z")), vec))
        if kind == "universal":
            kw["axes"] = draw(st.lists(st.sampled_from(("x", "y", "z")), min_size=2, max_size=2))
        if draw(st.booleans()):
            kw["initial"] = draw(st.lists(st.floats(-5, 5, allow_nan=False), min_size=npar, max_size=npar))
        if draw(st.booleans()):
            kw["known"] = draw(st.lists(st.booleans(), min_size=npar, max_size=npar))
        if draw(st.booleans()):
            kw["prior_std"] = draw(st.floats(0.01, 3))
        if kind not in ("offset", "weld") and draw(st.booleans()):
            kw["category"] = draw(st.sampled_from(("time-varying", "constant")))
        if draw(st.booleans()):
            kw["sensor"] = draw(st.sampled_from(("position", "quaternion")))
        name = f"b{i}"
        b.body(name, kind, parent, **kw)
        bodies.append((name, kind))
    for j in range(draw(st.integers(0, 3))):
        b.marker(f"m{j}", draw(st.sampled_from([nm for nm, _ in bodies])),
                 initial=draw(st.lists(st.floats(-1, 1, allow_nan=False), min_size=3, max_size=3)),
                 known=draw(st.booleans()))
    for j in range(draw(st.integers(0, 2))):
        b.orientation_sensor(f"s{j}", draw(st.sampled_from([nm for nm, _ in bodies])))
    hinges = [nm for nm, k in bodies if k == "hinge"]
    if hinges and draw(st.booleans()):
        b.goniometer(draw(st.sampled_from(hinges)))
    return b


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(builder_models(), st.data())
def test_round_trip_of_random_builder_models(builder, data):
    """Any model the format describes (dummy segments, known entries, values, couplings of
    random scalar entries with random functions) writes and reads back to the same segment
    matrix, names, known entries, x0, prior std and couplings (exactly)."""
    try:
        mf = builder.build()
    except ModelError as exc:  # a goniometer drawn on a hinge that already has a sensor
        assert "already carries" in str(exc)
        return
    m = mf.model
    seg_of = np.repeat(np.arange(m.n_segments), m.x_size)
    scalar = [i for i in range(m.nX) if m.joint[seg_of[i]] in (1, 2, 3)]
    deps = [i for i in scalar if m.sensor[seg_of[i]] != 3]
    if len(scalar) >= 2 and deps:
        chosen = data.draw(st.lists(st.sampled_from(deps), min_size=1, max_size=3, unique=True))
        free = [i for i in scalar if i not in chosen]
        if free:
            num = st.floats(-3, 3, allow_nan=False)
            cs = []
            for d in chosen:
                xs = sorted({k / 4 for k in data.draw(st.lists(st.integers(-12, 12), min_size=2, max_size=6))})
                ys = data.draw(st.lists(num, min_size=len(xs), max_size=len(xs)))
                f = data.draw(st.sampled_from([PiecewisePolynomial.polynomial(ys), _piecewise_linear(np.array(xs), np.array(ys))]
                                              + ([_simm_spline(np.array(xs), np.array(ys))] if len(xs) > 1 else [])))
                cs.append(Coupling(m.state_names[d], m.state_names[data.draw(st.sampled_from(free))], f,
                                   *data.draw(st.lists(num, min_size=4, max_size=4)), label=data.draw(st.sampled_from(["", "a \"b\""]))))
            m = m.with_couplings(cs)
    event(f"couplings: {len(m.couplings)}")
    with tempfile.TemporaryDirectory() as d:
        back = load_model_file(write_model_file(m, Path(d) / "m.toml", x0=mf.x0,
                                                prior_std=mf.prior_std, units=mf.units))
    if m.couplings:
        _same_couplings(back.model, m)
        _same_kinematics(back.model, m)
    assert not back.model.couplings or m.couplings
    mf = ModelFile(m, mf.x0, mf.prior_std, mf.units, mf.source)
    np.testing.assert_array_equal(back.model.to_segment_matrix(), mf.model.to_segment_matrix())
    assert back.model.names == mf.model.names and back.model.state_names == mf.model.state_names
    np.testing.assert_array_equal(back.model.known, mf.model.known)
    np.testing.assert_array_equal(back.x0, mf.x0)
    np.testing.assert_array_equal(back.prior_std, mf.prior_std)
    assert back.units == mf.units


@pytest.mark.parametrize("rel", ["opensim_gait2354/subject01_simbody.osim", "upper_limb/wu.osim"])
def test_round_trip_of_imported_opensim_models(rel, data_dir, tmp_path):
    """The real models the OpenSim importer builds (84 and 73 segments, dotted dummy names,
    the knee's spline couplings) write and read back exactly, values and couplings included."""
    from mocap_graph.io.opensim import import_osim

    imp = import_osim(data_dir / rel)
    back = load_model_file(write_model_file(imp.model, tmp_path / "m.toml", x0=imp.x0, units="m"))
    np.testing.assert_array_equal(back.model.to_segment_matrix(), imp.model.to_segment_matrix())
    assert back.model.names == imp.model.names and back.model.state_names == imp.model.state_names
    np.testing.assert_array_equal(back.x0, imp.x0)
    assert bool(imp.model.couplings) == ("gait2354" in rel)  # the knee's splines; wu.osim has none
    if imp.model.couplings:
        _same_couplings(back.model, imp.model)
    _same_kinematics(back.model, imp.model)


# --------------------------------------------------------------------------- coupled entries

_KNEE_X = [-2.0, -1.2, -0.5, 0.0, 0.6]
_KNEE_Y = [-0.38, -0.40, -0.415, -0.42, -0.41]
COUPLING_KINDS = {
    "linear": ({"linear": [0.03, -0.4]}, PiecewisePolynomial.polynomial([0.03, -0.4])),
    "polynomial": ({"polynomial": [-0.42, 0.01, 0.02, -0.005]},
                   PiecewisePolynomial.polynomial([-0.005, 0.02, 0.01, -0.42])),
    "piecewise_linear": ({"piecewise_linear": {"x": _KNEE_X, "y": _KNEE_Y}},
                         _piecewise_linear(np.array(_KNEE_X), np.array(_KNEE_Y))),
    "spline": ({"spline": {"x": _KNEE_X, "y": _KNEE_Y}}, _simm_spline(np.array(_KNEE_X), np.array(_KNEE_Y))),
}


def _knee_builder(**function) -> ModelBuilder:
    """A thigh hinge, a knee slide along y coupled to the shank hinge, a second coupling chained
    on the first (the shank marker's lateral offset), markers to see the effect."""
    return (ModelBuilder(units="m")
            .hinge("thigh", axis="z")
            .slide("knee", "thigh", axis="y")
            .hinge("shank", "knee", axis="z")
            .slide("ankle", "shank", axis="x")
            .marker("ank", "ankle", initial=[0.0, -0.05, 0.01])
            .marker("kn", "knee", initial=[0.02, 0.0, 0.0])
            .couple("knee.length.y", "shank.angle", **function, in_scale=-1.0, in_offset=0.1,
                    out_scale=1.5, out_offset=0.01, label="knee ty")
            .couple("ankle.length.x", "knee.length.y", linear=[0.5, 0.02]))


def _python_knee_model(function: PiecewisePolynomial) -> KinematicModel:
    base = (ModelBuilder(units="m").hinge("thigh", axis="z").slide("knee", "thigh", axis="y")
            .hinge("shank", "knee", axis="z").slide("ankle", "shank", axis="x")
            .marker("ank", "ankle", initial=[0.0, -0.05, 0.01]).marker("kn", "knee", initial=[0.02, 0.0, 0.0])
            .build().model)
    return base.with_couplings([
        Coupling("knee.length.y", "shank.angle", function, -1.0, 0.1, 1.5, 0.01, "knee ty"),
        Coupling("ankle.length.x", "knee.length.y", PiecewisePolynomial.polynomial([0.5, 0.02]))])


def _same_couplings(a: KinematicModel, b: KinematicModel) -> None:
    assert len(a.couplings) == len(b.couplings) and a.couplings
    for ca, cb in zip(a.couplings, b.couplings):
        assert (ca.dependent, ca.independent, ca.label) == (cb.dependent, cb.independent, cb.label)
        assert (ca.in_scale, ca.in_offset, ca.out_scale, ca.out_offset) == \
            (cb.in_scale, cb.in_offset, cb.out_scale, cb.out_offset)
        for attr in ("lo", "ref", "coef"):
            np.testing.assert_array_equal(getattr(ca.function, attr), getattr(cb.function, attr), err_msg=attr)


def _same_kinematics(a: KinematicModel, b: KinematicModel, seed: int = 0) -> None:
    X = np.random.default_rng(seed).normal(0, 1.0, (25, a.nX))
    pa, pb = forward_kinematics(a, X), forward_kinematics(b, X)
    np.testing.assert_array_equal(pa.p_world_segment, pb.p_world_segment)
    np.testing.assert_array_equal(pa.q_world_segment, pb.q_world_segment)


@pytest.mark.parametrize("kind", list(COUPLING_KINDS))
def test_coupling_kinds_equal_with_couplings_and_round_trip(kind, tmp_path):
    """Each function kind read from a file (and from the builder) is the model with_couplings
    builds in Python (same Couplings, same forward kinematics), the couplings act (the knee's
    translation moves with the shank angle), and write -> read gives them back exactly."""
    spec, function = COUPLING_KINDS[kind]
    mf = _knee_builder(**spec).build()
    ref = _python_knee_model(function)
    _same_couplings(mf.model, ref)
    _same_kinematics(mf.model, ref)
    assert mf.model.known[mf.model.state_index("knee.length.y")]
    x = mf.x0.copy()  # the markers' offsets; every joint at 0 but the shank
    x[mf.model.state_index("shank.angle")] = 0.3
    xe = mf.model.apply_couplings(x)
    want = 1.5 * function(-0.3 + 0.1) + 0.01
    assert xe[mf.model.state_index("knee.length.y")] == pytest.approx(want, abs=1e-15)
    assert xe[mf.model.state_index("ankle.length.x")] == pytest.approx(0.5 * want + 0.02, abs=1e-15)
    iy = mf.model.segment_index("kn")
    p = forward_kinematics(mf.model, x).p_world_segment[0, iy]
    np.testing.assert_allclose(p, [0.02, want, 0.0], atol=1e-12)  # thigh at 0: the knee slides along y
    # the same in a file
    text = model_file_text(mf.model, x0=mf.x0)
    assert "[[coupling]]" in text
    back = load_model_file(write_model_file(mf.model, tmp_path / "m.toml", x0=mf.x0))
    _same_couplings(back.model, mf.model)
    _same_kinematics(back.model, mf.model, seed=1)
    np.testing.assert_array_equal(back.model.known, mf.model.known)
    np.testing.assert_array_equal(back.model.to_segment_matrix(), mf.model.to_segment_matrix())
    # a hand-written file with the friendly form
    func_toml = {"linear": "linear = [0.03, -0.4]", "polynomial": "polynomial = [-0.42, 0.01, 0.02, -0.005]",
                 "piecewise_linear": f"piecewise_linear = {{ x = {_KNEE_X}, y = {_KNEE_Y} }}",
                 "spline": f"spline = {{ x = {_KNEE_X}, y = {_KNEE_Y} }}"}[kind]
    hand = _write(tmp_path, COUPLED_HEAD + '[[coupling]]\ndependent = "knee.length.y"\nindependent = "shank.angle"\n'
                  f'{func_toml}\nin_scale = -1.0\nin_offset = 0.1\nout_scale = 1.5\nout_offset = 0.01\n'
                  'label = "knee ty"\n\n[[coupling]]\ndependent = "ankle.length.x"\n'
                  'independent = "knee.length.y"\nlinear = [0.5, 0.02]\n', "hand.toml")
    got = load_model_file(hand)
    _same_couplings(got.model, ref)
    _same_kinematics(got.model, ref, seed=2)


COUPLED_HEAD = ('units = "m"\n\n[[body]]\nname = "thigh"\njoint = "hinge"\naxis = "z"\n\n'
                '[[body]]\nname = "knee"\nparent = "thigh"\njoint = "slide"\naxis = "y"\n\n'
                '[[body]]\nname = "shank"\nparent = "knee"\njoint = "hinge"\naxis = "z"\n\n'
                '[[body]]\nname = "ankle"\nparent = "shank"\njoint = "slide"\naxis = "x"\n\n'
                '[[marker]]\nname = "ank"\nbody = "ankle"\ninitial = [0.0, -0.05, 0.01]\n\n'
                '[[marker]]\nname = "kn"\nbody = "knee"\ninitial = [0.02, 0.0, 0.0]\n\n')
_C = '[[coupling]]\ndependent = "knee.length.y"\nindependent = "shank.angle"\n'


@pytest.mark.parametrize("body, needle, nth, expect", [
    (_C + 'linear = [1.0, 0.0]\ncolour = 1\n', "colour", 1, r"\[\[coupling\]\] #1 'knee.length.y': unknown key 'colour'"),
    ('[[coupling]]\ndependent = "knee.lenght.y"\nindependent = "shank.angle"\nlinear = [1.0, 0.0]\n',
     'dependent = "knee.lenght.y"', 1, r"not a state entry of the model \(did you mean 'knee.length.y'\?\)"),
    ('[[coupling]]\ndependent = "knee.length.y"\nindependent = "shank.angel"\nlinear = [1.0, 0.0]\n',
     'independent = "shank.angel"', 1, r"independent 'shank.angel' is not a state entry"),
    (_C + 'linear = [1.0, 0.0]\nspline = { x = [0.0, 1.0], y = [0.0, 1.0] }\n', "spline =", 1,
     r"exactly one function .*got 2: linear, spline"),
    (_C + 'label = "no function"\n', "[[coupling]]", 1, r"exactly one function .*none is given"),
    (_C + 'spline = { x = [0.0, 1.0, 1.0], y = [0.0, 1.0, 2.0] }\n', "spline =", 1, r"x must increase strictly"),
    (_C + 'piecewise_linear = { x = [0.0, 1.0, 2.0], y = [0.0, 1.0] }\n', "piecewise_linear =", 1,
     r"x and y must have the same length, got 3 and 2"),
    (_C + 'linear = [1.0, 0.0, 3.0]\n', "linear =", 1, r"linear = \[slope, intercept\] needs 2 numbers, got 3"),
    (_C + 'linear = [1.0, 0.0]\nout_scale = "big"\n', "out_scale", 1, r"'out_scale' must be a finite number"),
    (_C + 'linear = [1.0, 0.0]\n\n' + _C + 'linear = [2.0, 0.0]\n', 'dependent = "knee.length.y"', 2,
     r"\[\[coupling\]\] #2 'knee.length.y': entry 'knee.length.y' is already the dependent of \[\[coupling\]\] #1$"),
    ('[[coupling]]\ndependent = "knee.length.y"\nindependent = "ankle.length.x"\nlinear = [1.0, 0.0]\n\n'
     '[[coupling]]\ndependent = "ankle.length.x"\nindependent = "knee.length.y"\nlinear = [1.0, 0.0]\n',
     'dependent = "knee.length.y"', 1, r"couplings form a cycle through 'knee.length.y'"),
    ('[[coupling]]\ndependent = "shank.angle"\nindependent = "shank.angle"\nlinear = [1.0, 0.0]\n',
     'dependent = "shank.angle"', 1, r"\[\[coupling\]\] #1 'shank.angle': entry 'shank.angle' cannot depend on itself"),
    ('[[goniometer]]\nbody = "shank"\n\n[[coupling]]\ndependent = "shank.angle"\nindependent = "knee.length.y"\n'
     'linear = [1.0, 0.0]\n', 'dependent = "shank.angle"', 1, r"dependent entry 'shank.angle' carries a goniometer"),
])
def test_coupling_errors_name_file_line_and_entry(tmp_path, body, needle, nth, expect):
    text = COUPLED_HEAD + body
    err = _error(tmp_path, text)
    assert re.search(expect, str(err)), str(err)
    assert err.line == _line_of(text, needle, nth), str(err)


def test_documented_couplings_load(tmp_path):
    """The couplings of docs/model-format.md, on the tests' knee model: the spline, the chain."""
    m = re.search(r"<!-- example couplings -->\n```toml\n(.*?)```", DOCS.read_text(encoding="utf-8"), re.S)
    assert m
    mf = load_model_file(_write(tmp_path, COUPLED_HEAD + m.group(1)))
    names = mf.model.state_names
    assert [(names[c.dependent], names[c.independent]) for c in mf.model.couplings] == \
        [("knee.length.y", "shank.angle"), ("ankle.length.x", "knee.length.y")]
    x = mf.model.apply_couplings(np.zeros(mf.model.nX))
    assert x[mf.model.state_index("knee.length.y")] == pytest.approx(-0.42, abs=1e-15)  # the table at 0
    assert x[mf.model.state_index("ankle.length.x")] == pytest.approx(0.5 * -0.42 + 0.02, abs=1e-15)


def test_coupling_on_a_ball_joint_is_refused(tmp_path):
    text = COUPLED_HEAD + '[[body]]\nname = "foot"\nparent = "ankle"\njoint = "ball"\n\n' \
        '[[coupling]]\ndependent = "foot.rotvec.x"\nindependent = "shank.angle"\nlinear = [1.0, 0.0]\n'
    err = _error(tmp_path, text)
    assert "dependent 'foot.rotvec.x' is a parameter of a rotation segment" in str(err)
    assert err.line == _line_of(text, 'dependent = "foot.rotvec.x"')
    with pytest.raises(ModelError, match=r"\[\[coupling\]\] #1 'foot.rotvec.x', 'dependent': dependent 'foot.rotvec.x'"):
        ModelBuilder().hinge("a").ball("foot", "a").couple("foot.rotvec.x", "a.angle", linear=[1.0, 0.0]).build()
