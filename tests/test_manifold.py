"""Rotation joints on SO(3): the manifold primitives against scipy and finite differences along
retractions, the local Jacobians of the factors, and the three-turn acceptance test (a segment
turning through three full turns is tracked as well as through one)."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import numerical_jacobian
from scipy.spatial.transform import Rotation

from mocap_graph import manifold as mf

ANGLES = [0.0, 1e-9, 1e-5, 2e-4, 0.5, np.pi / 2, np.pi - 1e-6, np.pi, np.pi + 1e-4, 2 * np.pi - 0.1,
          2 * np.pi, 2 * np.pi + 0.3, 3 * np.pi - 1e-3, 3 * np.pi + 0.2]


def _vectors(rng, n_random=20):
    axes = rng.normal(size=(len(ANGLES) + n_random, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    ang = np.concatenate([ANGLES, rng.uniform(0, 10, n_random)])
    return axes * ang[:, None]


def _R(v):
    return Rotation.from_rotvec(v).as_matrix()


def test_exp_log_match_scipy_at_all_angles():
    rng = np.random.default_rng(0)
    V = _vectors(rng)
    q = mf.exp_quat(V)
    ref = Rotation.from_rotvec(V).as_quat()  # scalar last
    ref = np.concatenate([ref[:, 3:], ref[:, :3]], axis=1)
    # same rotation (up to the quaternion sign, which scipy picks differently beyond π)
    np.testing.assert_allclose(np.abs(np.sum(q * ref, axis=1)), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-14)
    w = mf.wrap(V)
    assert np.all(np.linalg.norm(w, axis=1) <= np.pi + 1e-12)
    np.testing.assert_allclose(_R(w), _R(V), atol=1e-12)
    # away from π (where ±v are the same rotation) the log is scipy's
    ok = np.abs(np.linalg.norm(w, axis=1) - np.pi) > 1e-6
    np.testing.assert_allclose(w[ok], Rotation.from_rotvec(V[ok]).as_rotvec(), atol=1e-11)


def test_retract_and_minus_are_rotation_products_and_inverse():
    rng = np.random.default_rng(1)
    V = _vectors(rng)
    D = rng.normal(size=V.shape) * rng.uniform(0, 3, size=(V.shape[0], 1))
    Vn = mf.retract(V, D)
    np.testing.assert_allclose(_R(Vn), _R(V) @ _R(D), atol=1e-11)
    d = mf.minus(Vn, V)
    np.testing.assert_allclose(_R(d), _R(V).transpose(0, 2, 1) @ _R(Vn), atol=1e-11)
    # (v ⊕ d) = v ⊕ (v ⊕ δ ⊖ v) is the same rotation as v ⊕ δ
    np.testing.assert_allclose(_R(mf.retract(V, d)), _R(Vn), atol=1e-11)
    small = np.linalg.norm(D, axis=1) < np.pi - 1e-6
    np.testing.assert_allclose(d[small], D[small], atol=1e-10)


def test_jacobians_match_finite_differences_along_retractions():
    rng = np.random.default_rng(2)
    for v in _vectors(rng, 10):
        for phi in (v, mf.wrap(v)):
            th = np.linalg.norm(phi)
            if abs(th - 2 * np.pi) < 0.05 or abs(th - 4 * np.pi) < 0.05:
                continue  # J_r⁻¹ is singular at 2π (why the chart is wrapped)
            # J_r: Exp(φ + ε) = Exp(φ) Exp(J_r(φ) ε)
            Jr = numerical_jacobian(lambda e: mf.minus(phi + e, phi), np.zeros(3), h=1e-6)
            np.testing.assert_allclose(mf.right_jacobian(phi), Jr, atol=1e-7)
            np.testing.assert_allclose(mf.right_jacobian_inverse(phi) @ mf.right_jacobian(phi),
                                       np.eye(3), atol=1e-9)
        # minus: ∂(v ⊕ δ ⊖ r)/∂δ = J_r⁻¹(d), ∂(v ⊖ (r ⊕ ε))/∂ε = -J_l⁻¹(d)
        r = mf.retract(v, rng.normal(size=3) * 0.8)
        d = mf.minus(v, r)
        Jx = numerical_jacobian(lambda e: mf.minus(mf.retract(v, e), r), np.zeros(3), h=1e-6)
        Jref = numerical_jacobian(lambda e: mf.minus(v, mf.retract(r, e)), np.zeros(3), h=1e-6)
        np.testing.assert_allclose(mf.right_jacobian_inverse(d), Jx, atol=1e-7)
        np.testing.assert_allclose(-mf.left_jacobian_inverse(d), Jref, atol=1e-7)
        Dx, Dr = mf.state_minus_jacobians(np.concatenate([[1.0], d]), np.array([1]))
        np.testing.assert_allclose(Dx[1:, 1:], Jx, atol=1e-7)
        np.testing.assert_allclose(Dr[1:, 1:], Jref, atol=1e-7)
        assert Dx[0, 0] == 1.0 and Dr[0, 0] == -1.0


def test_numba_versions_equal_numpy_versions():
    rng = np.random.default_rng(3)
    rot = np.array([1, 5], dtype=np.int64)
    for _ in range(20):
        x = rng.normal(size=8) * 4
        dx = rng.normal(size=8) * 2
        np.testing.assert_allclose(mf._nb_state_retract(x, dx, rot), mf.state_retract(x, dx, rot), atol=1e-13)
        np.testing.assert_allclose(mf._nb_state_minus(x, dx, rot), mf.state_minus(x, dx, rot), atol=1e-13)
        d = mf.state_minus(x, dx, rot)
        np.testing.assert_allclose(mf._nb_minus_jacobian(d, rot), mf.state_minus_jacobians(d, rot)[0], atol=1e-13)
        # plain entries are Euclidean
        np.testing.assert_allclose(mf.state_retract(x, dx, rot)[[0, 4]], (x + dx)[[0, 4]])


# --------------------------------------------------------------------------- three full turns
from mocap_graph.filters import FilterConfig, extended_kalman_filter, gauss_newton_filter  # noqa: E402
from mocap_graph.graph import SmootherConfig, smooth  # noqa: E402
from mocap_graph.model import KinematicModel, Segment  # noqa: E402
from mocap_graph.priors import Priors  # noqa: E402
from mocap_graph.residuals import evaluate_residuals  # noqa: E402


def turning_model() -> KinematicModel:
    """world ─ torso (free translation) ─ body (rotation joint, quaternion sensor)
    ─ m1, m2, m3 (constant offsets on the body, position sensors)."""
    return KinematicModel.from_segments([
        Segment("world", None),
        Segment("torso", "world", "translation", category="time-varying"),
        Segment("body", "torso", "rotation", category="time-varying", sensor="quaternion"),
        Segment("m1", "body", "translation", category="constant", sensor="position"),
        Segment("m2", "body", "translation", category="constant", sensor="position"),
        Segment("m3", "body", "translation", category="constant", sensor="position"),
    ])


def turning_trial(turns: int, T: int = 200, seed: int = 0):
    """The body turns ``turns`` full turns about a wobbling, tilted axis, in three steps (it
    slows to a stop at every third of the trial: a turn on the spot in three steps; the one-turn
    control has the same profile scaled by 1/3). Markers 60-100 mm from the joint with 3 mm
    noise, the quaternion sensor 1° of noise (0.5° per axis), a Brownian prior of 0.05 rad per
    frame on the rotation (tight against the 0.19 rad/frame peak speed of the 3-turn trial, so
    the prior's geometry matters). Measurements are the model's predictions plus noise."""
    m = turning_model()
    rng = np.random.default_rng(seed)
    s = np.arange(T) / (T - 1)
    theta = 2 * np.pi * (3 * s - np.sin(6 * np.pi * s) / (2 * np.pi)) * turns / 3
    axis = np.stack([0.3 * np.sin(7 * np.pi * s), 0.3 * np.cos(5 * np.pi * s), np.ones(T)], 1)
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    X = np.zeros((T, m.nX))
    X[:, 0:3] = 50 * np.stack([np.sin(2 * np.pi * s), np.cos(3 * np.pi * s), np.sin(np.pi * s)], 1)
    X[:, 3:6] = theta[:, None] * axis  # unwrapped: |v| reaches 2π·turns
    X[:, 6:9], X[:, 9:12], X[:, 12:15] = [100, 0, 0], [0, 80, 0], [0, 0, 60]
    Y = evaluate_residuals(m, np.zeros((T, m.nY)), X, jacobian=False).prediction.copy()
    sq = np.radians(0.5)
    Y[:, 4:] += rng.normal(size=(T, m.nY - 4)) * 3.0
    q = Y[:, 0:4] + rng.normal(size=(T, 4)) * sq
    Y[:, 0:4] = q / np.linalg.norm(q, axis=1, keepdims=True)
    tv = m.state_type == 1
    S0 = np.diag(np.where(tv, 1.0, 1e-4))
    S0[0:3, 0:3] *= 100.0
    Rn = np.diag(np.where(tv, 0.05**2, 0.0))
    Rn[0:3, 0:3] = np.eye(3) * 25.0
    V = np.diag(np.r_[np.full(3, sq**2), np.full(9, 9.0)])
    return m, X, Y, Priors(X[0].copy(), S0, Rn, V)


def rms_angle_deg(est, X) -> float:
    """RMS over frames of the geodesic angle between the estimated and the true rotation."""
    qe = est.orientation("body")
    qt = mf.exp_quat(X[:, 3:6])
    ang = 2 * np.degrees(np.arccos(np.clip(np.abs(np.sum(qe * qt, axis=1)), 0, 1)))
    return float(np.sqrt(np.mean(ang**2)))


def _errors(turns: int, rotations: str) -> dict[str, float]:
    m, X, Y, pr = turning_trial(turns)
    fc = FilterConfig(rotations=rotations)
    out = {"gn": gauss_newton_filter(m, Y, pr, mode=1, config=fc),
           "ekf": extended_kalman_filter(m, Y, pr, mode=1, config=fc)}
    sm = smooth(m, Y, pr, mode=1, config=SmootherConfig(rotations=rotations))
    assert sm.converged
    out["smoother"] = sm.estimate
    return {k: rms_angle_deg(e, X) for k, e in out.items()}


@pytest.fixture(scope="module")
def turn_errors():
    return {(turns, rot): _errors(turns, rot) for turns in (1, 3) for rot in ("manifold", "additive")}


def test_three_turns_tracked_as_well_as_one(turn_errors):
    """Acceptance: the 3-turn trial's orientation error is within 2x of the 1-turn trial's, for
    the Gauss-Newton filter, the EKF and the smoother (measured: ~1.05x, ~1.5° RMS)."""
    one, three = turn_errors[(1, "manifold")], turn_errors[(3, "manifold")]
    for k in ("gn", "ekf", "smoother"):
        assert three[k] <= 2.0 * one[k], (k, one[k], three[k])
        assert three[k] < 2.5  # degrees; the quaternion sensor alone gives ~1.7° per frame


def test_additive_rotation_vector_loses_track_through_full_turns(turn_errors):
    """Without the fix: the seed's additive rotation vector, whose Jacobian is singular at
    |v| = 2π, 4π, tracks the same 3-turn trial much worse (measured: 2.3-3.7x the manifold's
    error). It copes with a steady crossing of 2π under a loose prior; here the segment slows
    down at every full turn under a tight prior, and it does not."""
    man, add = turn_errors[(3, "manifold")], turn_errors[(3, "additive")]
    for k in ("gn", "ekf", "smoother"):
        assert add[k] >= 1.8 * man[k], (k, man[k], add[k])
    # the filters would fail the acceptance criterion with additive rotations
    for k in ("gn", "ekf"):
        assert add[k] > 2.0 * turn_errors[(1, "additive")][k] or add[k] > 2.0 * turn_errors[(1, "manifold")][k]


def test_incremental_solver_on_three_turns_matches_filter_and_smoother():
    """The incremental solver with manifold rotations: with lag 0 its filtered orientations
    track the 3-turn trial like the Gauss-Newton filter, and its backward pass like the batch
    smoother (both well under the additive filter's error)."""
    from mocap_graph.graph import IncrementalConfig, estimate_incremental

    m, X, Y, pr = turning_trial(3)
    inc = estimate_incremental(m, Y, pr, mode=1, config=IncrementalConfig(rotations="manifold"))
    gn = gauss_newton_filter(m, Y, pr, mode=1, config=FilterConfig(rotations="manifold"))
    e_f, e_s, e_gn = rms_angle_deg(inc.filtered, X), rms_angle_deg(inc.smoothed, X), rms_angle_deg(gn, X)
    assert e_f <= 1.1 * e_gn and e_s <= e_f
    assert e_s < 2.0
    # orientation standard errors are tangent-space (radians about the body's axes): the
    # per-axis errors are mostly within 1.96 of them
    qe, qt = inc.smoothed.orientation("body"), mf.exp_quat(X[:, 3:6])
    err = mf.log_quat(mf._qmul(mf.exp_quat(-mf.log_quat(qe)), qt))  # Log(R_estᵀ R_true)
    se = inc.smoothed.orientation_stderr("body")
    assert 0.85 <= np.mean(np.abs(err) <= 1.96 * se) <= 1.0


def test_orientation_readers():
    m, X, Y, pr = turning_trial(1, T=40)
    est = gauss_newton_filter(m, Y, pr, mode=1, config=FilterConfig(rotations="manifold"))
    q = est.orientation("body")
    assert q.shape == (40, 4) and np.all(q[:, 0] >= 0)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    # the joint's rotation is Exp of its three entries, whatever their wrapping
    np.testing.assert_allclose(Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix(),
                               _R(est.X[:, 3:6]), atol=1e-12)
    # the torso only translates: world orientation = the joint's
    np.testing.assert_allclose(est.orientation("body", world=True), q, atol=1e-12)
    np.testing.assert_array_equal(est.orientation_stderr("body"), est.Err[:, 3:6])
    assert est.rotations == "manifold"
    with pytest.raises(Exception, match="translation joint"):
        est.orientation("m1")
    add = gauss_newton_filter(m, Y, pr, mode=1, config=FilterConfig(rotations="additive"))
    assert add.rotations == "additive"
    se_add = add.orientation_stderr("body")
    assert se_add.shape == (40, 3) and np.all(np.isfinite(se_add))
