"""One named test per estimator input case of issue 12 ("never crash, invalid numbers") not
covered elsewhere: each asserts the documented behaviour (a ``mocap_graph.errors`` exception
naming the array, row, frame or matrix; a ``MocapGraphWarning`` where the input is usable; or
a working answer), never a raw numpy/GTSAM error. The readers' cases are in
tests/test_io_fuzz.py and the reader tests; Ctrl-C in tests/test_interrupts.py."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import mocap_graph as mg
from mocap_graph import compat
from mocap_graph.errors import DataShapeError, MocapGraphError, MocapGraphWarning, ModelError
from mocap_graph.graph.factors import BlockWhitening, GraphProblem
from mocap_graph.model import KinematicModel, Segment
from mocap_graph.priors import MAX_SCALE_RATIO, Priors, compressed_priors
from mocap_graph.residuals import QUATERNION_NORM_TOLERANCE, check_measurements, evaluate_residuals


@pytest.fixture(scope="module")
def arm():
    setup, sim, pr = mg.simulate_three_link(40, 0)
    return setup, sim, pr


ESTIMATORS = {
    "gn": lambda m, Y, p: mg.gauss_newton_filter(m, Y, p),
    "ekf": lambda m, Y, p: mg.extended_kalman_filter(m, Y, p),
    "smooth": lambda m, Y, p: mg.smooth(m, Y, p),
    "incremental": lambda m, Y, p: mg.estimate_incremental(m, Y, p),
}


# ---------------------------------------------------------------------------- 0 frames
@pytest.mark.parametrize("name", ["gn", "ekf", "smooth", "incremental"])
def test_zero_frames(arm, name):
    setup, sim, pr = arm
    with pytest.raises(DataShapeError, match="0 frames|no frames"):
        ESTIMATORS[name](setup.model, sim.Y[:0], pr)


def test_zero_frames_in_one_of_several_trials_names_the_trial(arm):
    setup, sim, pr = arm
    with pytest.raises(DataShapeError, match=r"trial 2 has 0 frames"):
        mg.smooth_trials(setup.model, [sim.Y, sim.Y[:0]], pr)


# ---------------------------------------------------------------------------- degenerate models
def _no_sensor_model() -> KinematicModel:
    return KinematicModel.from_segments([Segment("world", None),
                                         Segment("a", "world", "hinge", "z", "time-varying"),
                                         Segment("b", "a", "slide", "x", "constant")])


@pytest.mark.parametrize("name", ["gn", "ekf", "smooth"])
def test_model_without_sensors_is_a_model_error(name):
    m = _no_sensor_model()
    pr = compressed_priors(m, 0.01, [1, 1], [0, 1], 1.0, 1.0)
    with pytest.raises(ModelError, match="no sensors"):
        ESTIMATORS[name](m, np.zeros((5, 0)), pr)


def test_root_only_model_priors_are_empty_and_estimators_refuse_it():
    m = compat._model_for(np.array([[0, 0, 0, 0, 0]], float))
    pr = compressed_priors(m, 0.01, [1, 1], [0, 1], 1.0, 1.0)  # was: zero-size reduction ValueError
    assert pr.S0.shape == (0, 0) and pr.V.shape == (0, 0)
    with pytest.raises(ModelError, match="no sensors"):
        mg.gauss_newton_filter(m, np.zeros((3, 0)), pr)
    with pytest.raises(ModelError, match="no sensors"):
        mg.observability(m)


def test_check_and_observability_of_a_model_without_constants():
    seg = np.array([[0, 0, 0, 0, 0], [1, 2, 0, 0, 1], [2, 3, 2, 3, 1]], float)
    m = compat._model_for(seg)
    assert m.nW == 0
    rep = mg.observability(m)
    text = str(rep)
    assert "trivially" in text  # the SysID tests have nothing to identify


# ---------------------------------------------------------------------------- X_init
@pytest.mark.parametrize("rows,cols", [(-1, 0), (0, 1)])
def test_wrong_length_X_init(arm, rows, cols):
    setup, sim, pr = arm
    X = np.zeros((sim.Y.shape[0] + rows, setup.model.nX + cols))
    with pytest.raises(DataShapeError, match="X_init"):
        mg.smooth(setup.model, sim.Y, pr, X_init=X)


# ---------------------------------------------------------------------------- extreme scales
@pytest.mark.parametrize("name", ["gn", "ekf", "smooth"])
@pytest.mark.parametrize("datS,datV", [((3.0, 20.0), 1e-12), ((1e10, 1e10), 0.2)])
def test_extreme_noise_scales_are_refused_by_name(arm, name, datS, datV):
    setup, sim, pr = arm
    p = compressed_priors(setup.model, setup.dt, datS, setup.datR, datV, setup.ratio, x0=pr.x0)
    with pytest.raises(DataShapeError, match="too far apart") as err:
        ESTIMATORS[name](setup.model, sim.Y, p)
    assert f"{MAX_SCALE_RATIO:g}" in str(err.value)


@pytest.mark.parametrize("name", ["gn", "ekf"])
def test_filter_with_zero_prior_and_motion_covariance(arm, name):
    setup, sim, pr = arm
    p = Priors(pr.x0, np.zeros_like(pr.S0), np.zeros_like(pr.R), pr.V)
    with pytest.raises(DataShapeError, match=r"S0 \+ R must be positive .* entry 1 "):
        ESTIMATORS[name](setup.model, sim.Y, p)


def test_smoother_with_zero_prior_covariance(arm):
    setup, sim, pr = arm
    p = Priors(pr.x0, np.zeros_like(pr.S0), np.zeros_like(pr.R), pr.V)
    with pytest.raises(MocapGraphError, match="positive definite"):
        mg.smooth(setup.model, sim.Y, p)


@pytest.mark.parametrize("name", ["gn", "ekf"])
def test_moderate_scale_ratio_still_works(arm, name):
    """Inside the bound the filters give a finite answer (the check is not too strict for
    unusual but sane settings: datV 1e-4 against a prior std of 20, ratio 2e6). The smoother
    is not included: on this 40-frame trial GTSAM's elimination still reports an
    "Indeterminate linear system" (a RuntimeError from smoother.py) at this ratio."""
    setup, sim, pr = arm
    p = compressed_priors(setup.model, setup.dt, setup.datS, setup.datR, 1e-4, setup.ratio, x0=pr.x0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MocapGraphWarning)
        est = ESTIMATORS[name](setup.model, sim.Y, p)
    est = est.estimates[0] if name == "smooth" else est
    assert np.all(np.isfinite(est.X)) and np.all(np.isfinite(est.Err))


# ---------------------------------------------------------------------------- complex / non-numeric
@pytest.mark.parametrize("name", ["gn", "ekf", "smooth", "incremental"])
def test_complex_Y_is_a_data_shape_error(arm, name):
    setup, sim, pr = arm
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no ComplexWarning on the way
        with pytest.raises(DataShapeError, match="complex"):
            ESTIMATORS[name](setup.model, sim.Y + 0j, pr)


def test_non_numeric_Y_is_a_data_shape_error(arm):
    setup, sim, pr = arm
    Y = sim.Y.astype(object)
    Y[3, 2] = "abc"
    with pytest.raises(DataShapeError, match="numbers"):
        evaluate_residuals(setup.model, Y, np.zeros(setup.model.nX))


# ---------------------------------------------------------------------------- quaternions
def _quat_rows(model):
    return [model.sensor_y_rows(i) for i, s in enumerate(model.sensor_segments)
            if model.sensor[s] == mg.SensorType.QUATERNION]


def test_non_unit_quaternions_are_normalised_with_a_warning(arm):
    """Twice the quaternion used to act as a weight (standard errors 0.6x); now it is
    normalised (warning) and the estimate equals that of the unit data."""
    setup, sim, pr = arm
    m = setup.model
    Y2 = sim.Y.copy()
    for rows in _quat_rows(m):
        Y2[:, rows] *= 2.0
    unit = check_measurements(m, sim.Y)
    with pytest.warns(MocapGraphWarning, match="normalised"):
        got = check_measurements(m, Y2)
    assert np.allclose(got, unit / np.where(np.isnan(unit), 1, 1), atol=2e-3)  # same direction
    for rows in _quat_rows(m):
        assert np.allclose(np.linalg.norm(got[:, rows], axis=1), 1.0, rtol=1e-12)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MocapGraphWarning)
        a = mg.gauss_newton_filter(m, sim.Y, pr)
        b = mg.gauss_newton_filter(m, Y2, pr)
    assert np.allclose(a.Err, b.Err, rtol=3e-3)
    assert np.allclose(a.X, b.X, rtol=1e-3, atol=1e-3)


def test_quaternions_within_tolerance_are_used_as_given(arm):
    setup, sim, pr = arm
    Y = sim.Y.copy()
    for rows in _quat_rows(setup.model):
        Y[:, rows] *= 1.0 + 0.5 * QUATERNION_NORM_TOLERANCE
    with warnings.catch_warnings():
        warnings.simplefilter("error", MocapGraphWarning)
        got = check_measurements(setup.model, Y)
    assert np.array_equal(got, Y, equal_nan=True)


def test_all_zero_quaternions_are_missing_data(arm):
    setup, sim, pr = arm
    m = setup.model
    rows = _quat_rows(m)[0]
    Y = sim.Y.copy()
    Y[5:9, rows] = 0.0
    with pytest.warns(MocapGraphWarning, match="all-zero quaternion"):
        ev = evaluate_residuals(m, Y, sim.X_true)
    s = next(i for i, s in enumerate(m.sensor_segments) if m.sensor[s] == mg.SensorType.QUATERNION)
    r = slice(int(m.r_start[s]), int(m.r_start[s]) + 3)
    assert not ev.observed[5:9, r].any()
    assert ev.observed[:5, r].all() and ev.observed[9:, r].all()
    assert np.all(Y[5:9, rows] == 0.0)  # the caller's array is untouched


# ---------------------------------------------------------------------------- definiteness
def _indefinite(M: np.ndarray, i: int = 0, j: int = 1) -> np.ndarray:
    M = M.copy()
    M[i, j] = M[j, i] = 2.0 * np.sqrt(M[i, i] * M[j, j])  # correlation 2
    return M


@pytest.mark.parametrize("which", ["S0", "R", "V"])
@pytest.mark.parametrize("name", ["gn", "smooth"])
def test_indefinite_covariances_are_refused_with_the_smallest_eigenvalue(arm, which, name):
    setup, sim, pr = arm
    m = setup.model
    tv = np.flatnonzero(m.state_type == mg.Category.TIME_VARYING)
    mats = {"S0": pr.S0, "R": pr.R, "V": pr.V}
    mats[which] = _indefinite(mats[which], *(tv[:2] if which == "R" else (0, 1)))
    p = Priors(pr.x0, mats["S0"], mats["R"], mats["V"])
    with pytest.raises(DataShapeError, match=rf"^{which} must be positive (semi)?definite: its smallest eigenvalue is -"):
        ESTIMATORS[name](m, sim.Y, p)


def test_singular_V_is_refused(arm):
    setup, sim, pr = arm
    V = pr.V.copy()
    V[0, 1] = V[1, 0] = np.sqrt(V[0, 0] * V[1, 1])  # correlation exactly 1
    with pytest.raises(DataShapeError, match="V must be positive definite"):
        mg.gauss_newton_filter(setup.model, sim.Y, Priors(pr.x0, pr.S0, pr.R, V))


# ---------------------------------------------------------------------------- block-diagonal V
def _per_sensor_V(model, V_diag: np.ndarray, rng) -> np.ndarray:
    """A per-sensor block-diagonal V: each sensor's rows correlated (random SPD blocks)."""
    V = np.diag(np.diag(V_diag)).astype(float)
    for s in range(model.n_sensors):
        r0 = int(model.r_start[s])
        r1 = int(model.r_start[s + 1]) if s + 1 < model.n_sensors else model.nR
        n = r1 - r0
        if n > 1:
            A = rng.standard_normal((n, n)) * 0.3
            sd = np.sqrt(np.diag(V_diag)[r0:r1])
            C = np.eye(n) + 0.5 * (A + A.T) * 0.5
            C = C @ C.T
            d = np.sqrt(np.diag(C))
            V[r0:r1, r0:r1] = (C / np.outer(d, d)) * np.outer(sd, sd)
    return V


def test_block_diagonal_V_whitening_equals_the_dense_path():
    """The compact per-block whitening gives the numbers of the dense (T, nR, nR) path (to
    rounding: the dense products add exact zeros, in another order) on the five-finger hand
    with missing markers, and stores O(T) numbers per block instead of T nR²."""
    rng = np.random.default_rng(4)
    hand, sim, pr = mg.simulate_five_finger_hand(60, 2, missing_fraction=0.2)
    m = hand.model
    Y = sim.Y.copy()
    Y[10:13, 1] = np.nan  # a marker with a missing later component (partial pattern)
    V = _per_sensor_V(m, pr.V, rng)
    p = Priors(pr.x0, pr.S0, pr.R, V)
    prob = GraphProblem.create(m, [Y], p)
    _, M = prob._whiten[0]
    assert isinstance(M, BlockWhitening)
    assert len(M.blocks) == m.n_sensors
    stored = M.pattern.size + sum(b.size for b in M.mats)
    assert stored < Y.shape[0] * m.nR**2 / 10
    dense = prob._measurement_whitening(prob.Ys[0], compact=False)
    # the whitening of a sensor's own 3 x 3 block and that block of the frame's whole observed
    # V_oo's Cholesky factor agree to the last bit or two (measured: 25 of 238 140 entries
    # differ, by at most 2.2e-16)
    assert np.allclose(M.dense(), dense[1], rtol=0, atol=1e-15 * np.abs(dense[1]).max())
    assert np.array_equal(M.dense() == 0, dense[1] == 0)  # same zero pattern
    Xp = sim.X_true[:, prob.p_idx] + 0.01 * rng.standard_normal((Y.shape[0], prob.nPa))
    w = sim.X_true[0, prob.w_idx] + 0.1 * rng.standard_normal(prob.nWa)
    a = prob.evaluate_block(prob.Ys[0], prob._whiten[0], Xp, w, True)
    b = prob.evaluate_block(prob.Ys[0], dense, Xp, w, True)
    for f in ("e_meas", "A_meas", "B_meas"):
        x, y = getattr(a, f), getattr(b, f)
        assert np.allclose(x, y, rtol=1e-13, atol=1e-13 * np.abs(y).max()), f
    assert np.abs(a.e_meas).max() > 0 and np.abs(a.A_meas).max() > 0
    # frame slices (the chunked linearisation) agree with the whole
    sl = prob.evaluate_block(prob.Ys[0][20:30], (None, M[20:30]), Xp[20:30], w, True)
    assert np.array_equal(sl.e_meas, a.e_meas[20:30])
    # and the smoother's objective through each
    prob_d = GraphProblem.create(m, [Y], p)
    prob_d._whiten = [dense]
    F1, F2 = prob.objective([Xp], w), prob_d.objective([Xp], w)
    assert abs(F1 - F2) <= 1e-12 * abs(F2)


def test_smoother_with_block_diagonal_V_matches_dense_whitening(monkeypatch):
    """End to end: the smoother's answer with the compact whitening equals the answer with
    the dense one (monkeypatched back in) on the 3-link arm with a per-sensor V."""
    setup, sim, pr = mg.simulate_three_link(60, 1, missing_fraction=0.1)
    m = setup.model
    V = _per_sensor_V(m, pr.V, np.random.default_rng(0))
    p = Priors(pr.x0, pr.S0, pr.R, V)
    cfg = mg.SmootherConfig(outliers=None)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MocapGraphWarning)
        a = mg.smooth(m, sim.Y, p, config=cfg)
        orig = GraphProblem._measurement_whitening
        monkeypatch.setattr(GraphProblem, "_measurement_whitening",
                            lambda self, Y, compact=True: orig(self, Y, compact=False))
        b = mg.smooth(m, sim.Y, p, config=cfg)
    ea, eb = a.estimates[0], b.estimates[0]
    assert np.allclose(ea.X, eb.X, rtol=1e-9, atol=1e-9)
    assert np.allclose(ea.Err, eb.Err, rtol=1e-9, atol=1e-12)


def test_smoother_singular_system_is_a_data_shape_error_not_a_raw_gtsam_error():
    """datV 1e-4 on a 40-frame arm trial (prior/noise scales 2e6 apart: under MAX_SCALE_RATIO)
    made GTSAM raise its raw 'Indeterminate linear system' RuntimeError; now a DataShapeError
    naming the trial and frames and what to check."""
    import warnings

    from mocap_graph.priors import compressed_priors

    arm, sim, pr = mg.simulate_three_link(40, seed=0)
    p = compressed_priors(arm.model, 0.05, arm.datS, arm.datR, 1e-4, arm.ratio, x0=pr.x0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            mg.smooth(arm.model, sim.Y, p)
        except DataShapeError as exc:
            assert "singular at trial 1, frames" in str(exc) and "S0, R, V" in str(exc)
        # (a working answer is fine too: what must not happen is a bare RuntimeError)
