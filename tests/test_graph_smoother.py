"""Acceptance of the batch smoother and the incremental solver on the paper's 3-link arm and on
the real hand recording (issue 3)."""

from __future__ import annotations

import numpy as np
import pytest

import mocap_graph as mg
from mocap_graph import compat
from mocap_graph.graph import IncrementalConfig, SmootherConfig, estimate_incremental, smooth
from mocap_graph.model import SensorType
from mocap_graph.priors import Priors


def _r2(X, truth):
    return 1 - np.sum((X - truth) ** 2, 0) / np.sum((truth - truth.mean(0)) ** 2, 0)


@pytest.fixture(scope="module")
def three_link_runs():
    """30 seeded sequences (example 2's settings, 400 frames, constants initialised with error):
    per sequence the filter, the paper's two-pass procedure and the smoother."""
    out = []
    for seed in range(30):
        arm, sim, pr = mg.simulate_three_link(400, seed)
        m = arm.model
        c = m.constant_indices
        f = mg.gauss_newton_filter(m, sim.Y, pr)
        x1 = pr.x0.copy()
        x1[c] = f.X[-1, c]
        two = mg.gauss_newton_filter(m, sim.Y, Priors(x1, pr.S0, pr.R, pr.V), mode=1)
        s = smooth(m, sim.Y, pr)
        out.append((m, sim, f, two, s))
    return out


def test_three_link_smoother_beats_filter_and_matches_two_pass(three_link_runs):
    whole, first, vs_two = [], [], []
    for m, sim, f, two, s in three_link_runs:
        tv = m.time_varying_indices
        rm = lambda X, sl=slice(None): np.sqrt(np.mean((X[sl][:, tv] - sim.X_true[sl][:, tv]) ** 2))
        whole.append(rm(s.estimate.X) / rm(f.X))
        first.append(rm(s.estimate.X, slice(0, 40)) / rm(f.X, slice(0, 40)))
        vs_two.append(rm(s.estimate.X) / rm(two.X))
    assert np.median(whole) <= 0.75
    assert np.median(first) <= 0.4
    assert np.median(vs_two) <= 1.05


def test_three_link_no_divergence_and_calibrated_errors(three_link_runs):
    inside, total = 0, 0
    for m, sim, f, two, s in three_link_runs:
        tv = m.time_varying_indices
        e = s.estimate
        assert s.converged
        assert _r2(e.X[:, tv], sim.X_true[:, tv]).min() >= 0.95
        inside += np.count_nonzero(np.abs(e.X[:, tv] - sim.X_true[:, tv]) <= 1.96 * e.Err[:, tv])
        total += e.X[:, tv].size
    assert 0.92 <= inside / total <= 0.98


def test_start_chosen_by_objective_recovers_a_diverged_filter():
    """Seed 26 is one of the paper's 8%: the forward filter diverges, and a smoother started from
    its trajectory or from the paper's two passes ends in a wrong local minimum (higher
    objective). The default smoother evaluates the objective at every start, solves from the
    lowest (here the reverse-time filter's) and finds the right solution, without warnings."""
    arm, sim, pr = mg.simulate_three_link(400, 26)
    m = arm.model
    tv = m.time_varying_indices
    f = mg.gauss_newton_filter(m, sim.Y, pr)
    assert _r2(f.X[:, tv], sim.X_true[:, tv]).min() < 0.5
    auto = smooth(m, sim.Y, pr)
    assert auto.start not in ("filter", "two-pass")
    assert auto.objective <= min(auto.info["start_objectives"].values())
    assert _r2(auto.estimate.X[:, tv], sim.X_true[:, tv]).min() >= 0.95 and not auto.warnings
    for init in ("filter", "two-pass"):
        alone = smooth(m, sim.Y, pr, config=SmootherConfig(init=init, restart=False))
        assert _r2(alone.estimate.X[:, tv], sim.X_true[:, tv]).min() < 0.5
        assert alone.objective > auto.objective + 10


def test_diverged_fit_restarts_and_warns():
    """Constants started 1000 units off: the fit from the two-pass start is far worse than the
    noise model, so the other starts are solved too (and reported); none fits, and the result
    says so instead of reporting a quiet "converged"."""
    arm, sim, pr = mg.simulate_three_link(300, 0)
    m = arm.model
    x0 = pr.x0.copy()
    x0[m.constant_indices] += 1000.0
    with pytest.warns(mg.MocapGraphWarning, match="far worse than the noise model"):
        r = smooth(m, sim.Y, mg.Priors(x0, pr.S0, pr.R, pr.V), config=SmootherConfig(init="two-pass"))
    tried = [x["init"] for x in r.info["restarts"]]
    assert set(tried) == {"filter", "reverse", "x0"}
    assert r.objective <= min(x["first_objective"] for x in r.info["restarts"])
    assert r.measurement_chi2 > 4 and any("far worse" in w for w in r.warnings)


@pytest.fixture(scope="module")
def hand(data_dir):
    from mocap_graph.data import load_mat

    seg = load_mat("reference/ref_hand.mat")["segment"]
    m = mg.KinematicModel.from_segment_matrix(seg)
    Y = load_mat("seed/hand_data.mat")["data"].T
    pr = mg.compressed_priors(m, 1 / 66, [10, 50], [0, 50], 1, 1)
    return m, Y, pr, seg


def test_hand_smoother_objective_below_filter(hand):
    m, Y, pr, _ = hand
    s = smooth(m, Y, pr)
    f = mg.gauss_newton_filter(m, Y, pr)
    prob = s.problem
    F_filter = prob.objective([f.X[:, prob.p_idx]], f.X[-1, prob.w_idx])
    assert s.converged and s.objective < F_filter
    # the objective reported equals the graph's value at the solution
    assert s.objective == pytest.approx(prob.objective([s.estimate.X[:, prob.p_idx]], s.estimate.X[0, prob.w_idx]), rel=1e-12)
    assert np.sum(s.estimate.cost) == pytest.approx(s.objective, rel=1e-9)


def test_hand_withheld_markers_predicted_better_by_smoother(hand):
    m, Y, pr, _ = hand
    rng = np.random.default_rng(0)
    pos = [i for i in range(m.n_sensors) if m.sensor[m.sensor_segments[i]] == SensorType.POSITION]
    Yw = Y.copy()
    withheld = np.zeros((Y.shape[0], m.n_sensors), bool)
    for i in pos:
        rows = m.sensor_y_rows(i)
        gone = (rng.random(Y.shape[0]) < 0.10) & ~np.isnan(Y[:, rows.start])
        withheld[:, i] = gone
        Yw[gone, rows] = np.nan
    s = smooth(m, Yw, pr).estimate
    f = mg.gauss_newton_filter(m, Yw, pr)
    err_s, err_f = [], []
    for i in pos:
        rows = m.sensor_y_rows(i)
        g = withheld[:, i]
        err_s.append(s.prediction[g, rows] - Y[g, rows])
        err_f.append(f.prediction[g, rows] - Y[g, rows])
    rms_s = np.sqrt(np.mean(np.concatenate(err_s) ** 2))
    rms_f = np.sqrt(np.mean(np.concatenate(err_f) ** 2))
    assert withheld.sum() > 1000
    assert rms_s < rms_f


def test_hand_incremental_filtered_within_3_se_of_estimate(hand):
    m, Y, pr, seg = hand
    map_, info, S, R, V = compat.prepare(seg, 3, 1 / 66, [10, 50], [0, 50], 1, 1)
    X, Err, *_ = compat.estimate(Y.T, np.zeros(61), S, seg, map_, info, R, V)
    inc = estimate_incremental(m, Y, pr)
    z = np.abs(inc.filtered.X.T - X) / Err
    assert np.mean(z <= 3) >= 0.95
    # and its per-frame cost does not grow with the sequence (a flat-cost solver): iterations
    # are bounded by the configuration
    assert inc.iterations.max() <= IncrementalConfig().max_iter


def test_mode_semantics(hand):
    """mode 1 keeps the constants at x0; mode 2 keeps the time-varying entries at x0."""
    m, Y, pr, _ = hand
    Ys = Y[:200]
    x0 = pr.x0.copy()
    f = mg.gauss_newton_filter(m, Ys, pr)
    x0[m.constant_indices] = f.X[-1, m.constant_indices]
    pr1 = Priors(x0, pr.S0, pr.R, pr.V)
    s1 = smooth(m, Ys, pr1, mode=1).estimate
    np.testing.assert_array_equal(s1.X[:, m.constant_indices], np.tile(x0[m.constant_indices], (200, 1)))
    x2 = x0.copy()
    x2[m.time_varying_indices] = s1.X[0, m.time_varying_indices]
    s2 = smooth(m, Ys[:1], Priors(x2, pr.S0, pr.R, pr.V), mode=2).estimate
    np.testing.assert_array_equal(s2.X[:, m.time_varying_indices], x2[None, m.time_varying_indices])


def test_broad_real_orientation_gaps_filled_by_smoother(data_dir):
    """Real orientation data (BROAD: optical reference quaternions of an IMU, 3 minutes, gaps):
    one rotation joint seen through a quaternion sensor. With 10% of the samples withheld, the
    smoother predicts them better than the filter, and well under a degree."""
    h5py = pytest.importorskip("h5py")
    with h5py.File(data_dir / "broad" / "02_undisturbed_slow_rotation_B.hdf5", "r") as f:
        q = f["opt_quat"][:][::5]
        dt = 5.0 / float(f.attrs["sampling_rate"])
    m = mg.KinematicModel.from_segments([
        mg.Segment("world", None),
        mg.Segment("imu", "world", "rotation", category="time-varying", sensor="quaternion")])
    pr = Priors(np.zeros(3), np.eye(3) * 4.0, np.eye(3) * dt * 2.0**2, np.eye(3) * np.radians(0.5) ** 2)
    rng = np.random.default_rng(0)
    held = (rng.random(len(q)) < 0.1) & ~np.isnan(q[:, 0])
    Yw = q.copy()
    Yw[held] = np.nan
    f = mg.gauss_newton_filter(m, Yw, pr)
    s = smooth(m, Yw, pr)

    def angle_deg(pred, y):  # angle between unit quaternions, sign-independent
        return 2 * np.degrees(np.arccos(np.clip(np.abs(np.sum(pred * y, axis=1)), 0, 1)))

    rms_f = np.sqrt(np.mean(angle_deg(f.prediction[held], q[held]) ** 2))
    rms_s = np.sqrt(np.mean(angle_deg(s.estimate.prediction[held], q[held]) ** 2))
    assert held.sum() > 900 and s.converged
    assert rms_s < 0.5 * rms_f
    assert rms_s < 1.0


def test_geodesic_acceleration_reaches_the_same_optimum():
    """The accelerated steps (opt-in) end at the plain Gauss-Newton solution: same objective and
    states, on the 3-link arm."""
    arm, sim, pr = mg.simulate_three_link(200, 3)
    plain = smooth(arm.model, sim.Y, pr, config=SmootherConfig(rel_tol=1e-10, max_iter=100))
    acc = smooth(arm.model, sim.Y, pr, config=SmootherConfig(rel_tol=1e-10, max_iter=100, acceleration=True))
    assert plain.converged and acc.converged
    assert acc.objective == pytest.approx(plain.objective, rel=1e-7)
    assert np.allclose(acc.estimate.X, plain.estimate.X, atol=1e-4 * (1 + np.abs(plain.estimate.X).max()))
