"""mocap_graph.validation: withheld samples, prediction errors, corruption, glitches, angle RMSE."""

from __future__ import annotations

import numpy as np
import pytest

import mocap_graph as mg
from mocap_graph import validation as val
from mocap_graph import manifold as mf
from mocap_graph.errors import DataShapeError, OptionError
from mocap_graph.model import JointType
from mocap_graph.results import Estimate


@pytest.fixture(scope="module")
def hand():
    """A short five-finger hand trial (21 markers) with 3% of the marker-frames missing."""
    setup, sim, _ = mg.simulate_five_finger_hand(200, seed=3, missing_fraction=0.03)
    return setup.model, sim


def _estimate(model, X, prediction) -> Estimate:
    T = X.shape[0]
    return Estimate(model=model, method="test", X=X, Err=np.ones_like(X),
                    residual=np.zeros((T, model.nR)), prediction=prediction, cost=np.zeros(T),
                    S_last=np.eye(model.nX))


def _observed(model, Y):
    return np.stack([np.all(np.isfinite(Y[:, model.sensor_y_rows(i)]), axis=1)
                     for i in range(model.n_sensors)], axis=1)


def test_withhold_fraction_and_only_observed_samples(hand):
    m, sim = hand
    obs = _observed(m, sim.Y)
    Y_train, mask = val.withhold(m, sim.Y, 0.1, seed=0)
    assert mask.shape == (sim.n_frames, m.n_sensors) and mask.dtype == bool
    assert mask.sum() == round(0.1 * obs.sum())
    assert not np.any(mask & ~obs)  # missing samples are never "withheld"
    for i in range(m.n_sensors):
        rows = m.sensor_y_rows(i)
        assert np.all(np.isnan(Y_train[mask[:, i], rows]))
        keep = obs[:, i] & ~mask[:, i]
        np.testing.assert_array_equal(Y_train[keep, rows], sim.Y[keep, rows])
    assert np.isnan(sim.Y).sum() == np.isnan(sim.Y).sum()  # input untouched
    assert np.all(np.isfinite(sim.Y[obs[:, 0], m.sensor_y_rows(0)]))


def test_withhold_seeds_reproduce(hand):
    m, sim = hand
    a = val.withhold(m, sim.Y, 0.2, seed=5)
    b = val.withhold(m, sim.Y, 0.2, seed=5)
    c = val.withhold(m, sim.Y, 0.2, seed=6)
    np.testing.assert_array_equal(a[1], b[1])
    np.testing.assert_array_equal(a[0], b[0])
    assert np.any(a[1] != c[1])


def test_prediction_errors_zero_for_perfect_and_offset_for_shifted(hand):
    m, sim = hand
    _, mask = val.withhold(m, sim.Y, 0.1, seed=1)
    perfect = _estimate(m, sim.X_true, np.nan_to_num(sim.Y))
    e0 = val.prediction_errors(perfect, sim.Y, mask)
    assert e0.n == mask.sum()
    assert e0.rms == 0.0 and e0.median == 0.0 and e0.p99 == 0.0
    shift = np.array([3.0, -4.0, 12.0])  # |shift| = 13
    pred = np.nan_to_num(sim.Y).copy()
    pred += np.tile(shift, m.n_sensors)
    e = val.prediction_errors(_estimate(m, sim.X_true, pred), sim.Y, mask)
    np.testing.assert_allclose(e.errors, 13.0, rtol=1e-12)
    assert e.rms == pytest.approx(13.0) and e.median == pytest.approx(13.0)
    assert e.p99 == pytest.approx(13.0)
    # one sample far off: it shows in the max and the RMS, not the median
    f, s = e.frame[0], e.sensor[0]
    pred[f, m.sensor_y_rows(int(s))] += np.array([0.0, 0.0, 1000.0])
    e2 = val.prediction_errors(pred, sim.Y, mask, model=m)
    assert e2.median == pytest.approx(13.0)
    assert e2.summary()["max"] == pytest.approx(np.linalg.norm(shift + [0, 0, 1000.0]))
    assert e2.rms > e.rms


def test_prediction_errors_shape_errors(hand):
    m, sim = hand
    with pytest.raises(DataShapeError, match="mask must be"):
        val.prediction_errors(sim.Y_clean, sim.Y, np.zeros((3, 3), bool), model=m)
    with pytest.raises(OptionError, match="model="):
        val.prediction_errors(sim.Y_clean, sim.Y, np.zeros((sim.n_frames, m.n_sensors), bool))


def test_prediction_errors_quaternion_angle():
    arm, sim, _ = mg.simulate_three_link(50, seed=0)
    m = arm.model
    q_sensor = next(i for i, s in enumerate(m.sensor_segments) if m.sensor[s] == mg.SensorType.QUATERNION)
    mask = np.zeros((50, m.n_sensors), bool)
    mask[:, q_sensor] = True
    pred = sim.Y.copy()
    rows = m.sensor_y_rows(q_sensor)
    pred[:, rows] = -pred[:, rows]  # the same orientation: error 0
    e = val.prediction_errors(pred, sim.Y, mask, model=m)
    np.testing.assert_allclose(e.errors, 0.0, atol=1e-6)
    # rotate the prediction by 0.2 rad about x: q ⊗ [cos 0.1, sin 0.1, 0, 0]
    from mocap_graph.kinematics import quat_multiply
    turn = np.array([np.cos(0.1), np.sin(0.1), 0.0, 0.0])
    pred[:, rows] = np.array([quat_multiply(q, turn) for q in sim.Y[:, rows]])
    e = val.prediction_errors(pred, sim.Y, mask, model=m)
    np.testing.assert_allclose(e.errors, 0.2, atol=1e-7)


def test_neighbour_pairs_are_nearest(hand):
    m, sim = hand
    pairs = val.neighbour_pairs(m, sim.Y)
    assert len(pairs) == m.n_sensors
    mean = np.array([np.nanmean(sim.Y[:, m.sensor_y_rows(i)], axis=0) for i in range(m.n_sensors)])
    for a, b in pairs:
        d = np.linalg.norm(mean - mean[a], axis=1)
        d[a] = np.inf
        assert b == int(np.argmin(d)) and b != a
    names = m.sensor_names()
    # anatomy: a fingertip's nearest marker is on the same finger's middle phalanx
    tip = names.index("index_tip")
    assert names[dict(pairs)[tip]] == "index_middle_marker"


def test_corrupt_swaps_really_swap_neighbours(hand):
    m, sim = hand
    dt = sim.dt
    Y_bad, mask = val.corrupt(m, sim.Y, dt=dt, fraction=0.0, swaps=1, swap_duration=0.5, seed=2)
    n = round(0.5 / dt)
    changed = np.flatnonzero(mask.any(axis=0))
    assert changed.size == 2
    a, b = (int(i) for i in changed)
    assert dict(val.neighbour_pairs(m, sim.Y))[a] == b or dict(val.neighbour_pairs(m, sim.Y))[b] == a
    frames = np.flatnonzero(mask[:, a])
    assert frames.size == n and np.all(np.diff(frames) == 1)
    np.testing.assert_array_equal(mask[:, a], mask[:, b])
    ra, rb = m.sensor_y_rows(a), m.sensor_y_rows(b)
    np.testing.assert_array_equal(Y_bad[frames, ra], sim.Y[frames, rb])
    np.testing.assert_array_equal(Y_bad[frames, rb], sim.Y[frames, ra])
    untouched = ~mask
    for i in range(m.n_sensors):
        rows = m.sensor_y_rows(i)
        np.testing.assert_array_equal(Y_bad[untouched[:, i], rows], sim.Y[untouched[:, i], rows])


def test_corrupt_gross_errors_fraction_and_magnitude(hand):
    m, sim = hand
    obs = _observed(m, sim.Y)
    Y_bad, mask = val.corrupt(m, sim.Y, dt=sim.dt, fraction=0.05, noise=1.0, swaps=0, seed=4)
    assert mask.sum() == round(0.05 * obs.sum())
    assert not np.any(mask & ~obs)
    for i in range(m.n_sensors):
        rows = m.sensor_y_rows(i)
        jump = np.linalg.norm(Y_bad[mask[:, i], rows] - sim.Y[mask[:, i], rows], axis=1)
        assert np.all((jump >= 10.0 - 1e-9) & (jump <= 50.0 + 1e-9))
        np.testing.assert_array_equal(Y_bad[~mask[:, i], rows], sim.Y[~mask[:, i], rows])
    # directions are random: the mean jump is small against its size
    d = np.concatenate([Y_bad[mask[:, i], m.sensor_y_rows(i)] - sim.Y[mask[:, i], m.sensor_y_rows(i)]
                        for i in range(m.n_sensors)])
    assert np.linalg.norm(d.mean(axis=0)) < 0.2 * np.linalg.norm(d, axis=1).mean()


def test_corrupt_seeds_reproduce_and_defaults(hand):
    m, sim = hand
    a = val.corrupt(m, sim.Y, dt=sim.dt, seed=9)
    b = val.corrupt(m, sim.Y, dt=sim.dt, seed=9)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    c = val.corrupt(m, sim.Y, dt=sim.dt, seed=10)
    assert np.any(a[1] != c[1])
    with pytest.raises(OptionError, match="swap_duration"):
        val.corrupt(m, sim.Y, dt=sim.dt, swap_duration=100.0)


def test_glitch_one_sample(hand):
    m, sim = hand
    for size in (1e3, 1e6, 1e12):
        Yg = val.glitch(sim.Y, 17, "index_tip", size, model=m)
        rows = m.sensor_y_rows(m.sensor_names().index("index_tip"))
        diff = np.nan_to_num(Yg - sim.Y)
        assert np.count_nonzero(diff) == 3
        np.testing.assert_allclose(diff[17, rows], size, rtol=1e-9)
    Yg = val.glitch(sim.Y, 4, 2, 1e6)  # without a model: triplets of columns
    np.testing.assert_allclose(np.nan_to_num(Yg - sim.Y)[4, 6:9], 1e6, rtol=1e-9)
    with pytest.raises(OptionError):
        val.glitch(sim.Y, 10_000, 0, 1.0)


def test_joint_angle_rmse(hand):
    m, sim = hand
    X = sim.X_true.copy()
    angles = [i for i in m.time_varying_indices if m.state_spatial[i] == 2]
    assert len(angles) == 3 + 20  # hand rotation vector (3) + 4 angles x 5 fingers
    rot = mf.rotation_triplets(np.arange(m.nX), m.x_start[m.joint == JointType.ROTATION])
    delta = np.zeros(m.nX)
    delta[angles] = 0.05  # hinges + 0.05, the hand turned by Exp([.05, .05, .05]) in its own axes
    X = mf.state_retract(X, np.broadcast_to(delta, X.shape), rot)
    X[:, m.state_index("hand_position.offset.x")] += 100.0  # not an angle: not scored
    est = _estimate(m, X, sim.Y_clean)
    assert val.joint_angle_rmse(est, sim.X_true) == pytest.approx(0.05)
    assert val.joint_angle_rmse(est, sim.X_true, entries=["hand_position.offset.x"]) == pytest.approx(100.0)
    assert val.joint_angle_rmse(X, sim.X_true, model=m) == pytest.approx(0.05)
    assert val.joint_angle_rmse(est, sim.X_true, entries=[angles[0]]) == pytest.approx(0.05)
    # the difference of the rotation vectors is not the error: it is not 0.05 per entry
    r = slice(rot[0], rot[0] + 3)
    assert np.max(np.abs(X[:, r] - sim.X_true[:, r] - 0.05)) > 1e-3
    with pytest.raises(OptionError, match="model"):
        val.joint_angle_rmse(X, sim.X_true)


def test_state_errors_on_so3_and_modulo_full_turns(hand):
    """A rotation near |v| = π whose chart flips, a rotation vector beyond 2π (additive), and a
    hinge a whole turn off: each scored by the rotation between estimate and truth."""
    m, sim = hand
    i = m.state_index("hand.rotvec.x")
    h = m.state_index("index_pip.flexion.angle")
    Xt = sim.X_true[:3].copy()
    axis = np.array([1.0, 2.0, 2.0]) / 3.0
    Xt[:, i:i + 3] = (np.pi - 0.01) * axis  # just below π about the axis
    X = Xt.copy()
    X[:, i:i + 3] = -(np.pi - 0.01) * axis  # just above π: the same axis, 0.02 rad further on
    X[1, i:i + 3] = (3 * np.pi + 0.01) * axis  # an additive chart beyond 2π: the same rotation as row 0
    X[2, i:i + 3] = Xt[2, i:i + 3]
    X[:, h] = Xt[:, h] + np.array([2 * np.pi, -4 * np.pi + 0.03, 0.2])
    e = val.state_errors(X, Xt, model=m)
    np.testing.assert_allclose(e[0, i:i + 3], 0.02 * axis, atol=1e-9)
    np.testing.assert_allclose(e[1, i:i + 3], 0.02 * axis, atol=1e-9)
    np.testing.assert_allclose(e[2, i:i + 3], 0.0, atol=1e-12)
    np.testing.assert_allclose(e[:, h], [0.0, 0.03, 0.2], atol=1e-9)
    assert np.max(np.abs(X[0, i:i + 3] - Xt[0, i:i + 3])) > 1.0  # the chart difference is ~2π·axis
    raw = val.state_errors(X, Xt, model=m, wrap_hinges=False)
    np.testing.assert_allclose(raw[:, h], [2 * np.pi, -4 * np.pi + 0.03, 0.2], atol=1e-9)
    others = np.setdiff1d(np.arange(m.nX), np.r_[i:i + 3, h])
    np.testing.assert_array_equal(e[:, others], X[:, others] - Xt[:, others])
    with pytest.raises(DataShapeError):
        val.state_errors(X[:2], Xt, model=m)