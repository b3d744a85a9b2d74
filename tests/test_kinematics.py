"""Forward kinematics and analytic residual Jacobians against central differences."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import assert_jacobian_matches_fd, random_segment_matrix

from mocap_graph.kinematics import forward_kinematics, quat_multiply, quat_to_rotmat, rotvec_to_quat
from mocap_graph.model import KinematicModel, Segment, SensorType
from mocap_graph.residuals import evaluate_residuals


def _random_measurement(model, rng):
    y = rng.normal(size=model.nY) * 5
    for i, s in enumerate(model.sensor_segments):
        if model.sensor[s] == SensorType.QUATERNION:
            rows = model.sensor_y_rows(i)
            q = rng.normal(size=4)
            y[rows] = q / np.linalg.norm(q)
    return y


def _rf(model, y):
    return lambda x: evaluate_residuals(model, y, x, jacobian=False).residual[0]


@pytest.mark.parametrize("seed", range(8))
def test_jacobian_random_trees(seed):
    rng = np.random.default_rng(seed)
    model = KinematicModel.from_segment_matrix(random_segment_matrix(rng, 14))
    # every joint type, sensor type, axis and category is present
    assert set(model.joint[1:]) == {1, 2, 3, 4}
    assert set(model.sensor[1:]) >= {2, 3, 4}
    assert set(model.axis[model.joint == 3]) == {0, 1, 2} and set(model.axis[model.joint == 1]) == {0, 1, 2}
    assert set(model.category[1:]) == {1, 2}
    y = _random_measurement(model, rng)
    for x in (rng.normal(size=model.nX) * 1.5, rng.normal(size=model.nX) * 1e-7):
        J = evaluate_residuals(model, y, x).jacobian[0]
        assert_jacobian_matches_fd(_rf(model, y), J, x, rtol=1e-6)


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-5, 2e-4, np.pi - 1e-6, np.pi, np.pi + 1e-3, 3.0])
def test_jacobian_rotation_and_hinge_near_0_and_pi(angle):
    """A rotation joint and hinges with angles near 0 and near pi (series branch and its edge)."""
    seg = np.array([[0, 0, 0, 0, 0], [1, 4, 0, 0, 1], [2, 3, 0, 2, 1], [3, 1, 2, 1, 2],
                    [4, 4, 4, 0, 2], [3, 3, 3, 3, 1]])
    model = KinematicModel.from_segment_matrix(seg)
    rng = np.random.default_rng(1)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    x = np.zeros(model.nX)
    x[0:3] = angle * axis  # rotation joint
    x[3] = angle  # hinge
    x[4] = 7.0  # slide
    x[5:8] = angle * axis[::-1]  # constant rotation
    x[8] = -angle  # hinge with goniometer
    y = _random_measurement(model, rng)
    J = evaluate_residuals(model, y, x).jacobian[0]
    assert_jacobian_matches_fd(_rf(model, y), J, x, rtol=1e-6, h=1e-6)


def test_forward_kinematics_by_hand():
    """Planar two-link arm: hinge z, slide x = L1, hinge z, slide x = L2: the tip is at the
    textbook position (L1 cos a + L2 cos(a+b), L1 sin a + L2 sin(a+b), 0)."""
    seg = np.array([[0, 0, 0, 0, 0], [1, 3, 0, 3, 1], [2, 1, 0, 1, 2], [3, 3, 0, 3, 1], [4, 1, 2, 1, 2]])
    m = KinematicModel.from_segment_matrix(seg)
    a, b, L1, L2 = 0.3, -1.1, 2.0, 1.5
    pose = forward_kinematics(m, [a, L1, b, L2])
    tip = pose.p_world_segment[0, 4]
    np.testing.assert_allclose(tip, [L1 * np.cos(a) + L2 * np.cos(a + b), L1 * np.sin(a) + L2 * np.sin(a + b), 0], atol=1e-14)
    q = pose.q_world_segment[0, 4]
    np.testing.assert_allclose(q, [np.cos((a + b) / 2), 0, 0, np.sin((a + b) / 2)], atol=1e-14)


def test_rotation_joint_matches_rotation_matrix():
    v = np.array([0.3, -1.2, 2.0])
    R = quat_to_rotmat(rotvec_to_quat(v))
    th = np.linalg.norm(v)
    k = v / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    np.testing.assert_allclose(R, np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K, atol=1e-14)
    # composition: quat(a) ⊗ quat(b) rotates like R(a) R(b)
    w = np.array([-0.5, 0.1, 0.7])
    np.testing.assert_allclose(quat_to_rotmat(quat_multiply(rotvec_to_quat(v), rotvec_to_quat(w))),
                               R @ quat_to_rotmat(rotvec_to_quat(w)), atol=1e-14)


def test_quaternion_sign_invariance():
    """Replacing y by -y flips r and J together: the cost is sign-independent."""
    seg = np.array([[0, 0, 0, 0, 0], [1, 4, 4, 0, 1]])
    m = KinematicModel.from_segment_matrix(seg)
    y = rotvec_to_quat([0.2, 0.1, -0.4])
    x = np.array([0.1, 0.3, -0.2])
    a = evaluate_residuals(m, y, x)
    b = evaluate_residuals(m, -y, x)
    np.testing.assert_allclose(a.residual, -b.residual)
    np.testing.assert_allclose(a.jacobian, -b.jacobian)


def test_missing_data_rule():
    """First value NaN -> whole sensor missing; later NaN in a position -> that row only;
    any NaN in a quaternion -> whole sensor."""
    seg = np.array([[0, 0, 0, 0, 0], [1, 2, 2, 0, 1], [2, 4, 4, 0, 1]])
    m = KinematicModel.from_segment_matrix(seg)
    x = np.array([1.0, 2.0, 3.0, 0.1, 0.2, 0.3])
    y = np.array([1.0, 2.0, 3.0, 1.0, 0.0, 0.0, 0.0])
    cases = {0: [0, 1, 2], 1: [1], 2: [2], 3: [3, 4, 5], 5: [3, 4, 5]}
    for row, dropped in cases.items():
        yy = y.copy()
        yy[row] = np.nan
        obs = evaluate_residuals(m, yy, x).observed[0]
        assert sorted(np.flatnonzero(~obs)) == dropped, (row, np.flatnonzero(~obs))


# --------------------------------------------------------------------------- manifold rotations
from mocap_graph.kinematics import kernel_arrays  # noqa: E402
from mocap_graph.manifold import state_retract  # noqa: E402


def _aligned_residual_along_retraction(model, y, x):
    """d -> r(x ⊕ d) with each quaternion sensor's residual taken with the sign of its
    quaternion at x (a retraction may re-wrap a rotation vector past π, which flips the
    predicted quaternion and hence the residual's sign; the cost does not change)."""
    rot = model.x_start[model.joint == 4]
    qs = [i for i, s in enumerate(model.sensor_segments) if model.sensor[s] == SensorType.QUATERNION]
    ref = evaluate_residuals(model, y, x, jacobian=False).prediction[0]

    def f(d):
        ev = evaluate_residuals(model, y, state_retract(x, d, rot), jacobian=False)
        r = ev.residual[0].copy()
        for i in qs:
            yr, rr = model.sensor_y_rows(i), model.sensor_r_rows(i)
            r[rr] *= np.sign(ev.prediction[0][yr] @ ref[yr])
        return r
    return f


@pytest.mark.parametrize("seed", range(6))
def test_manifold_jacobian_random_trees_along_retractions(seed):
    """The local Jacobian (rotations="manifold") equals finite differences along x ⊕ h e_i, with
    rotation joints at random angles and at angles near 0, π, 2π and 3π."""
    rng = np.random.default_rng(100 + seed)
    model = KinematicModel.from_segment_matrix(random_segment_matrix(rng, 14))
    assert kernel_arrays(model, "manifold").joint.tolist().count(5) == int(np.sum(model.joint == 4)) > 0
    y = _random_measurement(model, rng)
    rot = model.x_start[model.joint == 4]
    for angle in (None, 1e-7, np.pi - 1e-4, np.pi, 2 * np.pi - 1e-3, 2 * np.pi, 3 * np.pi + 1e-3):
        x = rng.normal(size=model.nX) * 1.5
        if angle is not None:
            for i in rot:
                a = rng.normal(size=3)
                x[i:i + 3] = angle * a / np.linalg.norm(a)
        J = evaluate_residuals(model, y, x, rotations="manifold").jacobian[0]
        assert_jacobian_matches_fd(_aligned_residual_along_retraction(model, y, x), J,
                                   np.zeros(model.nX), rtol=1e-6, h=1e-6)
        # residuals and predictions do not depend on the convention
        ev_a = evaluate_residuals(model, y, x)
        ev_m = evaluate_residuals(model, y, x, rotations="manifold")
        np.testing.assert_array_equal(ev_a.residual, ev_m.residual)
        # the additive Jacobian is unchanged by default; the columns of non-rotation entries agree
        other = np.setdiff1d(np.arange(model.nX), np.concatenate([np.arange(i, i + 3) for i in rot]))
        np.testing.assert_array_equal(ev_a.jacobian[0][:, other], J[:, other])


def test_manifold_jacobian_is_regular_where_the_additive_one_is_singular():
    """At |v| = 2π the additive rotation-vector Jacobian of a quaternion sensor has rank 1; the
    local one has rank 3."""
    m = KinematicModel.from_segments([Segment("world", None),
                                      Segment("b", "world", "rotation", sensor="quaternion")])
    x = 2 * np.pi * np.array([0.6, 0.0, 0.8])
    y = np.array([1.0, 0.0, 0.0, 0.0])
    Ja = evaluate_residuals(m, y, x).jacobian[0]
    Jm = evaluate_residuals(m, y, x, rotations="manifold").jacobian[0]
    sa, sm = np.linalg.svd(Ja, compute_uv=False), np.linalg.svd(Jm, compute_uv=False)
    assert sa[1] < 1e-12 * sa[0]
    np.testing.assert_allclose(sm, 0.5, rtol=1e-12)  # ½ (e_w I - [e_v]x) with e = ±1
