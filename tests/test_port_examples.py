"""The toolbox's ``map`` struct and ``prepare(segment, mode)``, and the two examples ported from
Matlab line by line (``examples/port_example1.py``, ``port_example2.py``).

The map's addresses are checked against the model's own layouts (``y_start``, ``r_start``,
``x_start``, the time-varying / constant index lists) and against the Jacobian itself; the
examples' numbers against the Pythonic API run on the same data.
"""

from __future__ import annotations

import os
import runpy
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import mocap_graph as mg
from mocap_graph import compat
from mocap_graph.errors import OptionError
from mocap_graph.model import Category
from mocap_graph.priors import Priors
from helpers import numerical_jacobian

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
SEG1 = np.array([[0, 0, 0, 0, 0], [1, 3, 0, 3, 1], [2, 1, 2, 1, 1], [3, 3, 4, 2, 2]])
NOISE1 = (0.05, [3, 20], [0, 5], 1.0, 10.0)
#: The Pythonic filters configured as the original's (what compat runs): no outlier gating.
ORIGINAL = mg.FilterConfig(gate=None, rotations="additive")


def _example(name: str) -> dict:
    """The globals of examples/<name>.py (its ``main`` and helpers), without running it."""
    return runpy.run_path(str(EXAMPLES / f"{name}.py"), run_name=f"port_{name}")


def _png_ok(path: Path) -> None:
    assert path.is_file(), f"{path} was not written"
    with open(path, "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n", f"{path} is not a PNG"
    assert path.stat().st_size > 20_000, f"{path} is suspiciously small"


@pytest.fixture(scope="module")
def ex1(tmp_path_factory):
    pytest.importorskip("matplotlib")
    png = tmp_path_factory.mktemp("ex1") / "e1.png"
    res = _example("port_example1")["main"](["--frames", "300", "--out", str(png)])
    return res, png


@pytest.fixture(scope="module")
def ex2(tmp_path_factory):
    pytest.importorskip("matplotlib")
    png = tmp_path_factory.mktemp("ex2") / "sub_e2.png"
    res = _example("port_example2")["main"](["--out", str(png)])
    return res, png


# --------------------------------------------------------------------------- the map's fields
def _check_map(map_: compat.ToolboxMap, model: mg.KinematicModel, mode: int) -> None:
    """Every field of ``map_`` against ``model``'s layouts and its Jacobian."""
    n = model.n_segments
    for f in ("active", "aR", "aY", "aJ", "aP", "aW"):
        assert getattr(map_, f).shape == (n,), f
    assert (map_.nX, map_.nP, map_.nW, map_.nY, map_.nR) == (
        model.nX, model.nP, model.nW, model.nY, model.nR)
    # y and r: the first row of each sensor; 0 on segments without one
    sensor_of = {int(s): i for i, s in enumerate(model.sensor_segments)}
    for k in range(n):
        if k in sensor_of:
            i = sensor_of[k]
            assert map_.aY[k] - 1 == model.y_start[i] and map_.aR[k] - 1 == model.r_start[i]
        else:
            assert map_.aY[k] == 0 and map_.aR[k] == 0
    # active: the segment's category bit is in mode; never the root
    cat = model.category
    expected_active = [int(k > 0 and (int(cat[k]) & mode) != 0) for k in range(n)]
    assert map_.active.tolist() == expected_active
    # aP / aW: the segment's parameters are consecutive entries of x[type==1] / x[type==2]
    tv, const = np.flatnonzero(model.state_type == 1), np.flatnonzero(model.state_type == 2)
    for k in range(1, n):
        own = np.arange(model.x_start[k], model.x_start[k] + model.x_size[k])
        if cat[k] == Category.TIME_VARYING:
            assert map_.aW[k] == 0
            assert np.array_equal(tv[map_.aP[k] - 1: map_.aP[k] - 1 + own.size], own)
        else:
            assert map_.aP[k] == 0
            assert np.array_equal(const[map_.aW[k] - 1: map_.aW[k] - 1 + own.size], own)
    assert map_.aP[0] == map_.aW[0] == map_.aJ[0] == 0
    # aJ: the columns of residual()'s J that are ∂r/∂(segment k's parameters)
    rng = np.random.default_rng(3)
    x = rng.standard_normal(model.nX)
    y = np.zeros(model.nY)
    seg = model.to_segment_matrix()
    r, _, J = compat.residual(y, x, seg, map_)
    jac = mg.evaluate_residuals(model, y, x).jacobian
    assert jac is not None
    full = jac[0]
    assert J.shape == (model.nR, map_.nJ) and map_.nJ == int(sum(
        model.x_size[k] for k in range(n) if expected_active[k]))
    covered: list[int] = []
    for k in range(1, n):
        cols = slice(map_.aJ[k] - 1, map_.aJ[k] - 1 + model.x_size[k])
        own_cols = slice(model.x_start[k], model.x_start[k] + model.x_size[k])
        if expected_active[k]:
            np.testing.assert_array_equal(J[:, cols], full[:, own_cols])
            covered.extend(range(cols.start, cols.stop))
        else:
            assert map_.aJ[k] == 0
    assert sorted(covered) == list(range(map_.nJ)), "active segments tile J's columns"
    if mode == 3:
        assert np.array_equal(map_.aJ[1:] - 1, model.x_start[1:]) and map_.nJ == model.nX
    # the Pythonic extras agree with the toolbox fields
    for k in range(n):
        if map_.aY[k]:
            assert map_.iY[k][0] == map_.aY[k] and map_.iR[k][0] == map_.aR[k]
        assert map_.iY[k].size == (0 if not map_.aY[k] else map_.iY[k].size)
    assert np.array_equal(map_.iA - 1, np.flatnonzero(model.active_mask(mode)))


def _fd_check_aJ(map_: compat.ToolboxMap, model: mg.KinematicModel) -> None:
    """J[:, aJ[k]-1 ...] is ∂r/∂(segment k's parameters) by central differences."""
    seg = model.to_segment_matrix()
    rng = np.random.default_rng(5)
    x = 0.5 * rng.standard_normal(model.nX)
    y = compat.residual(np.zeros(model.nY), x, seg, map_)[1]      # a consistent measurement
    y = y + 0.1 * rng.standard_normal(model.nY)
    _, _, J = compat.residual(y, x, seg, map_)
    for k in np.flatnonzero(map_.active):
        own = np.arange(model.x_start[k], model.x_start[k] + model.x_size[k])

        def r_of(v, own=own):
            xx = x.copy()
            xx[own] = v
            return compat.residual(y, xx, seg, map_)[0]

        cols = slice(map_.aJ[k] - 1, map_.aJ[k] - 1 + own.size)
        np.testing.assert_allclose(J[:, cols], numerical_jacobian(r_of, x[own]), atol=1e-6)


@pytest.mark.parametrize("mode", [1, 2, 3])
def test_map_example1_and_arm_match_layouts(mode):
    for model in (mg.KinematicModel.from_segment_matrix(SEG1), mg.three_link_arm().model):
        map_, info = compat.prepare(model.to_segment_matrix(), mode)
        _check_map(map_, map_.model, mode)
        _fd_check_aJ(map_, map_.model)
        assert np.array_equal(info.type, model.state_type)


def test_map_example1_by_hand():
    """The seed's example 1, written out: x = [θ, d, φ], y = [p (3), q (4)], r = [3, 3]."""
    m3, _ = compat.prepare(SEG1, 3)
    assert m3.aY.tolist() == [0, 0, 1, 4] and m3.aR.tolist() == [0, 0, 1, 4]
    assert m3.aJ.tolist() == [0, 1, 2, 3] and m3.active.tolist() == [0, 1, 1, 1]
    assert m3.aP.tolist() == [0, 1, 2, 0] and m3.aW.tolist() == [0, 0, 0, 1]
    assert (m3.nX, m3.nP, m3.nW, m3.nY, m3.nR, m3.nJ) == (3, 2, 1, 7, 6, 3)
    m1, _ = compat.prepare(SEG1, 1)
    assert m1.active.tolist() == [0, 1, 1, 0] and m1.aJ.tolist() == [0, 1, 2, 0] and m1.nJ == 2
    m2, _ = compat.prepare(SEG1, 2)
    assert m2.active.tolist() == [0, 0, 0, 1] and m2.aJ.tolist() == [0, 0, 0, 1] and m2.nJ == 1


@pytest.mark.parametrize("mode", [1, 3])
def test_map_hand_matches_layouts(load_ref, mode):
    d = load_ref("ref_hand")
    model = mg.KinematicModel.from_segment_matrix(d["segment"])
    map_, info = compat.prepare(d["segment"], mode)
    _check_map(map_, map_.model, mode)
    assert np.array_equal(info.type, model.state_type)
    # 14 position markers, 3 rows each, in segment order
    assert np.count_nonzero(map_.aY) == 14
    assert sorted(map_.aY[map_.aY > 0].tolist()) == list(range(1, 42, 3))
    if mode == 1:
        assert map_.nJ == 14


def test_map_hand_jacobian_columns_fd(load_ref):
    d = load_ref("ref_hand")
    map_, _ = compat.prepare(d["segment"], 3)
    _fd_check_aJ(map_, map_.model)


# --------------------------------------------------------------------------- prepare's forms
def test_prepare_forms():
    out2 = compat.prepare(SEG1, 1)
    assert len(out2) == 2
    map1, info1 = out2
    # mode 1: exactly the time-varying segments are active
    model = map1.model
    assert np.array_equal(map1.active.astype(bool), model.category == Category.TIME_VARYING)
    assert map1.mode == 1 and map1.nJ == model.nP
    # no mode: 3, every non-root segment active
    map_d, _ = compat.prepare(SEG1)
    assert map_d.mode == 3 and map_d.active.tolist() == [0, 1, 1, 1]
    # all noise settings: the 5-tuple; S, R, V as the Pythonic compressed priors
    out5 = compat.prepare(SEG1, 3, *NOISE1)
    assert len(out5) == 5
    pr = mg.compressed_priors(model, *NOISE1)
    for ours, theirs in zip(out5[2:], (pr.S0, pr.R, pr.V)):
        np.testing.assert_array_equal(ours, theirs)
    # keywords work as well, and a Matlab scalar mode (1 x 1 float array) is accepted
    kw = compat.prepare(SEG1, np.array([[3.0]]), dt=0.05, datS=[3, 20], datR=[0, 5], datV=1.0,
                        ratio=10.0)
    assert len(kw) == 5 and kw[0].mode == 3
    np.testing.assert_array_equal(kw[2], out5[2])
    # the 2-tuple's map drives the estimators: mode 1 leaves the constant where x0 put it
    _, _, S, R, V = out5
    Y = np.tile(compat.residual(np.zeros(7), np.array([0.3, 2.0, 0.4]), SEG1, map1)[1], (20, 1)).T
    X, *_ = compat.estimate(Y, [0.0, 1.0, 0.1], S, SEG1, map1, info1, R, V)
    assert np.all(X[2] == 0.1) and abs(X[1, -1] - 2.0) < 0.1


@pytest.mark.parametrize("given", [
    {"dt": 0.05},
    {"dt": 0.05, "datS": [3, 20], "datR": [0, 5], "datV": 1.0},
    {"ratio": 10.0},
    {"datS": [3, 20], "datV": 1.0},
])
def test_prepare_partial_noise_settings(given):
    with pytest.raises(OptionError) as exc:
        compat.prepare(SEG1, 3, **given)
    msg = str(exc.value)
    missing = [k for k in ("dt", "datS", "datR", "datV", "ratio") if k not in given]
    assert msg.endswith("missing " + ", ".join(missing)), msg
    assert "got " + ", ".join(given) in msg


def test_prepare_partial_positional():
    with pytest.raises(OptionError, match="missing datV, ratio$"):
        compat.prepare(SEG1, 3, 0.05, [3, 20], [0, 5])


@pytest.mark.parametrize("mode", [0, 4, 2.5, "3", [1, 2]])
def test_prepare_bad_mode(mode):
    with pytest.raises(OptionError, match="mode must be 1 .*, 2 .* or 3"):
        compat.prepare(SEG1, mode)


def test_prepare_mode_left_out():
    """``prepare(segment, dt, datS, ...)`` (mode forgotten) names mode and the argument order."""
    with pytest.raises(OptionError) as exc:
        compat.prepare(SEG1, 0.05, [3, 20], [0, 5], 1.0, 10.0)
    assert "got 0.05" in str(exc.value)
    assert "prepare(segment, mode, dt, datS, datR, datV, ratio)" in str(exc.value)


# --------------------------------------------------------------------------- port_example1
@pytest.mark.parametrize("name", ["port_example1", "port_example2"])
def test_docstring_draws_the_tree(name):
    doc = _example(name)["__doc__"]
    assert doc.lstrip().startswith("Example") and "└─" in doc


def test_port_example1_segment_is_the_reference(load_ref):
    d = load_ref("ref_example1")
    np.testing.assert_array_equal(SEG1, d["segment"])


def test_port_example1_measurements(ex1):
    res, _ = ex1
    np.testing.assert_array_equal(res["segment"], SEG1)
    model = res["map"].model
    # the noise-free Y, built by map.aY indexing, is the model's prediction of the truth
    clean = mg.evaluate_residuals(model, res["Y0"].T, res["xTrue"].T, jacobian=False).prediction
    np.testing.assert_allclose(res["Y0"], clean.T, atol=1e-12)
    # the noise went to the right rows: std datV = 1 on the position, unit quaternions
    E = res["Y"] - res["Y0"]
    assert np.all(np.abs(np.std(E[0:3], axis=1) - 1.0) < 0.1)
    np.testing.assert_allclose(np.linalg.norm(res["Y"][3:7], axis=0), 1.0, atol=1e-12)
    assert 0.05 < np.std(E[3:7]) < 0.15


def test_port_example1_matches_pythonic(ex1):
    res, png = ex1
    model, info = res["map"].model, res["info"]
    pr = Priors(res["x0"], res["S"], res["R"], res["V"])
    gn = mg.gauss_newton_filter(model, res["Y"].T, pr, mode=1, config=ORIGINAL)
    ekf = mg.extended_kalman_filter(model, res["Y"].T, pr, mode=1, config=ORIGINAL)
    np.testing.assert_allclose(res["X"], gn.X.T, rtol=0, atol=1e-12)
    np.testing.assert_allclose(res["Err"], gn.Err.T, rtol=0, atol=1e-12)
    np.testing.assert_allclose(res["X_ekf"], ekf.X.T, rtol=0, atol=1e-12)
    tv = model.time_varying_indices
    np.testing.assert_array_equal(np.flatnonzero(info.type == 1), tv)
    rmse = np.sqrt(np.mean((gn.X[:, tv] - res["xTrue"].T[:, tv]) ** 2, axis=0))
    np.testing.assert_allclose(res["rmse_gn"], rmse, rtol=1e-12)
    # mode 1: the tilt is not estimated and stays at x0 (the truth, 10 rad)
    assert np.all(res["X"][2] == 10.0)
    # the filter beats the raw position noise (std 1) on d, and its bands hold the truth
    assert res["rmse_gn"][1] < 1.0
    assert 0.85 < np.mean(res["coverage_gn"]) <= 1.0
    assert res["plot"] == str(png)
    _png_ok(png)


def test_port_example1_mode3_finds_the_tilt(tmp_path, capsys):
    pytest.importorskip("matplotlib")
    res = _example("port_example1")["main"](["--frames", "300", "--mode", "3",
                                             "--out", str(tmp_path / "m3.png")])
    assert "tilt at T" in capsys.readouterr().out
    assert res["x0"][2] == pytest.approx(10.3)
    assert abs(res["X"][2, -1] - 10.0) < 3 * res["Err"][2, -1] and res["Err"][2, -1] < 0.05
    pr = Priors(res["x0"], res["S"], res["R"], res["V"])
    gn = mg.gauss_newton_filter(res["map"].model, res["Y"].T, pr, mode=3, config=ORIGINAL)
    np.testing.assert_allclose(res["X"], gn.X.T, rtol=0, atol=1e-12)


def test_port_example1_without_matplotlib(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    monkeypatch.setitem(sys.modules, "matplotlib.pyplot", None)
    res = _example("port_example1")["main"](["--frames", "50", "--out", str(tmp_path / "x.png")])
    err = capsys.readouterr().err
    assert "no plot" in err and "plot" in err and "pip install" in err
    assert res["plot"] is None and not (tmp_path / "x.png").exists()
    assert res["X"].shape == (3, 50)


def test_port_example1_runs_as_a_script(tmp_path):
    path = os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])
    env = dict(os.environ, PYTHONPATH=path, MPLBACKEND="Agg")
    p = subprocess.run([sys.executable, str(EXAMPLES / "port_example1.py"), "--frames", "100",
                        "--out", "p1.png"], cwd=tmp_path, env=env, capture_output=True, text=True,
                       timeout=300, check=False)
    assert p.returncode == 0, p.stderr
    assert "seg3.length.x" in p.stdout
    _png_ok(tmp_path / "p1.png")


# --------------------------------------------------------------------------- port_example2
def test_port_example2_segment_is_the_reference(load_ref, ex2):
    d = load_ref("ref_example2_rep1")
    np.testing.assert_array_equal(ex2[0]["segment"], d["segment"])
    np.testing.assert_array_equal(mg.three_link_arm().model.to_segment_matrix(), d["segment"])


def test_port_example2_matches_pythonic(ex2):
    res, png = ex2
    np.testing.assert_array_equal(res["segment"], mg.three_link_arm().model.to_segment_matrix())
    map_, map1, info = res["map"], res["map1"], res["info"]
    model = map_.model
    assert res["x0"].shape == (17,) and (map_.nP, map_.nW) == (8, 9)
    clean = mg.evaluate_residuals(model, res["Y0"].T, res["xTrue"].T, jacobian=False).prediction
    np.testing.assert_allclose(res["Y0"], clean.T, atol=1e-12)
    E = res["Y"] - res["Y0"]
    pos = np.concatenate([np.arange(a - 1, a + 2) for a in (map_.aY[6], map_.aY[8])])
    assert np.all(np.abs(np.std(E[pos], axis=1) - 0.2) < 0.03)
    # first pass = the Pythonic filter on the same data and priors
    pr = Priors(res["x0"], res["S"], res["R"], res["V"])
    gn = mg.gauss_newton_filter(model, res["Y"].T, pr, mode=3, config=ORIGINAL)
    np.testing.assert_allclose(res["X"], gn.X.T, rtol=0, atol=1e-12)
    np.testing.assert_allclose(res["S_T"], gn.S_last, rtol=0, atol=1e-12)
    ekf = mg.extended_kalman_filter(model, res["Y"].T, pr, mode=3, config=ORIGINAL)
    np.testing.assert_allclose(res["X_ekf"], ekf.X.T, rtol=0, atol=1e-12)
    # second pass: map1 = prepare(segment, 1) is the time-varying map, started from pass 1
    assert map1.mode == 1 and np.array_equal(map1.active.astype(bool),
                                             model.category == Category.TIME_VARYING)
    w, p = model.constant_indices, model.time_varying_indices
    x1, S1 = res["x1"], res["S1"]
    np.testing.assert_array_equal(x1[w], gn.X[-1, w])
    np.testing.assert_array_equal(x1[p], res["x0"][p])
    np.testing.assert_array_equal(S1[np.ix_(p, p)], res["S"][np.ix_(p, p)])
    np.testing.assert_array_equal(S1[np.ix_(w, w)], gn.S_last[np.ix_(w, w)])
    np.testing.assert_array_equal(S1[np.ix_(p, w)], gn.S_last[np.ix_(p, w)])
    fixed = mg.gauss_newton_filter(model, res["Y"].T, Priors(x1, S1, res["R"], res["V"]), mode=1,
                                   config=ORIGINAL)
    np.testing.assert_allclose(res["X1"], fixed.X.T, rtol=0, atol=1e-12)
    assert np.ptp(res["X1"][w][:, 1:], axis=1).max() < 1e-7      # constants stay put
    np.testing.assert_array_equal(np.flatnonzero(info.type == 1), p)
    rmse = np.sqrt(np.mean((fixed.X[:, p] - res["xTrue"].T[:, p]) ** 2, axis=0))
    np.testing.assert_allclose(res["rmse_fixed"], rmse, rtol=1e-12)
    # what the example shows: constants found to about their standard errors; the second pass
    # (constants known from the start) tracks the motion better than the first
    z = np.asarray(res["const_z"])
    assert z.shape == (9,) and np.sqrt(np.mean(z ** 2)) < 2.5
    assert 0.85 < np.mean(res["coverage_gn"]) <= 1.0
    assert np.mean(res["rmse_fixed"] / res["rmse_gn"]) < 1.0
    assert res["plot"] == str(png)
    _png_ok(png)


@pytest.mark.parametrize("ref", ["ref_example2_rep1", "ref_example2_rep2", "ref_example2_rep3"])
def test_port_example2_second_pass_prior_is_the_originals(load_ref, ref):
    """The example's S1 recipe, applied to the original's first pass, gives the original's S1
    exactly (and its x1's time-varying part)."""
    d = load_ref(ref)
    start = _example("port_example2")["fixed_constants_start"]
    _, info = compat.prepare(d["segment"], 3)
    x1, S1 = start(d["x0"], d["S"], d["X_gn"], d["S_gn"], info)
    np.testing.assert_array_equal(S1, d["S1"])
    p = info.type == 1
    np.testing.assert_array_equal(x1[p], d["x1"][p, 0])
