"""The synthetic five-finger hand: layout, anatomy, motion within physiological ranges, seeds."""

from __future__ import annotations

import numpy as np
import pytest

import mocap_graph as mg
from mocap_graph.model import Category, JointType, SensorType
from mocap_graph.simulate import (
    HAND_FINGERS,
    five_finger_hand,
    simulate_five_finger_hand,
    smooth_random_motion,
)


@pytest.fixture(scope="module")
def trial():
    return simulate_five_finger_hand(1000, seed=0)


def test_hand_layout():
    h = five_finger_hand()
    m = h.model
    assert m.n_sensors == 21 and all(m.sensor[s] == SensorType.POSITION for s in m.sensor_segments)
    names = m.sensor_names()
    assert names[:6] == ("wrist_radial", "wrist_ulnar", "dorsum_proximal_radial",
                         "dorsum_proximal_ulnar", "dorsum_distal_radial", "dorsum_distal_ulnar")
    # free base: time-varying translation then rotation
    assert m.joint[m.segment_index("hand_position")] == JointType.TRANSLATION
    assert m.joint[m.segment_index("hand")] == JointType.ROTATION
    tv = [m.state_names[i] for i in m.time_varying_indices]
    assert len(tv) == 6 + 5 * 4
    for f in ("index", "middle", "ring", "little"):
        for e in (f"{f}_mcp.abduction.angle", f"{f}_mcp.flexion.angle", f"{f}_pip.flexion.angle",
                  f"{f}_dip.flexion.angle"):
            assert e in tv
        for c in (f"{f}_knuckle.offset.x", f"{f}_proximal.length.x", f"{f}_middle.length.x",
                  f"{f}_proximal_marker.offset.z", f"{f}_middle_marker.offset.z", f"{f}_tip.offset.y"):
            assert m.state_type[m.state_index(c)] == Category.CONSTANT
    for e in ("thumb_cmc.abduction.angle", "thumb_cmc.flexion.angle", "thumb_mcp.flexion.angle",
              "thumb_ip.flexion.angle"):
        assert e in tv
    # flexion about y, abduction about z of the parent frame
    assert m.axis[m.segment_index("index_mcp.flexion")] == 1
    assert m.axis[m.segment_index("index_mcp.abduction")] == 2
    # every marker hangs on a constant offset; dorsum markers on the hand itself
    for s in m.sensor_segments:
        assert m.category[s] == Category.CONSTANT and m.joint[s] == JointType.TRANSLATION
    for k in range(6):
        assert m.names[m.parent[m.sensor_segments[k]]] == "hand"


def test_hand_anatomy():
    h = five_finger_hand()
    m, x = h.model, h.x_base
    for f in HAND_FINGERS:
        bones = ("metacarpal", "proximal") if f == "thumb" else ("proximal", "middle")
        for b in bones:
            assert 20.0 <= x[m.state_index(f"{f}_{b}.length.x")] <= 50.0
        for b in bones + ("tip",):
            name = f"{f}_{b}" if b == "tip" else f"{f}_{b}_marker"
            assert 5.0 <= x[m.state_index(f"{name}.offset.z")] <= 10.0  # dorsal of the bone
    # the thumb's base sits elsewhere and is turned: its knuckle is proximal and palmar
    thumb, index = (x[m.state_index(f"{f}_knuckle.offset.x"):][:3] for f in ("thumb", "index"))
    assert thumb[0] < index[0] - 40 and thumb[2] < 0
    assert abs(x[m.state_index("thumb_base.direction.angle")]) > 0.5
    assert abs(x[m.state_index("thumb_base.pronation.angle")]) > 0.5


def test_hand_motion_within_ranges(trial):
    h, sim, _ = trial
    m, X = h.model, sim.X_true
    deg = np.rad2deg
    for f in ("index", "middle", "ring", "little"):
        for joint, hi in (("mcp", 90), ("pip", 100), ("dip", 70)):
            a = deg(X[:, m.state_index(f"{f}_{joint}.flexion.angle")])
            assert a.min() >= 0.0 and a.max() <= hi
            assert a.max() - a.min() > 0.3 * hi  # it really moves
        ab = deg(X[:, m.state_index(f"{f}_mcp.abduction.angle")])
        assert ab.min() >= -15.0 and ab.max() <= 15.0
    # grasp-like: the fingers' flexions move together
    flex = np.stack([X[:, m.state_index(f"{f}_mcp.flexion.angle")] for f in ("index", "middle", "ring", "little")])
    c = np.corrcoef(flex)
    assert np.mean(c[np.triu_indices(4, 1)]) > 0.4
    assert np.min(c[np.triu_indices(4, 1)]) < 0.99  # with individual variation
    # the hand base moves tens of mm and turns tens of degrees
    p = X[:, m.state_index("hand_position.offset.x"):][:, :3]
    assert 20.0 < np.ptp(p, axis=0).max() < 300.0
    r = deg(X[:, m.state_index("hand.rotvec.x"):][:, :3])
    assert 20.0 < np.ptp(r, axis=0).max() < 120.0
    # constants do not move
    c_idx = m.constant_indices
    assert np.all(X[:, c_idx] == X[0, c_idx])


def test_hand_motion_frequency_content(trial):
    h, sim, _ = trial
    m, X = h.model, sim.X_true
    a = X[:, m.state_index("index_pip.flexion.angle")]
    spec = np.abs(np.fft.rfft(a - a.mean())) ** 2
    freq = np.fft.rfftfreq(a.size, h.dt)
    assert spec[freq > 4.0].sum() < 1e-3 * spec.sum()  # smooth: nothing above a few Hz
    assert spec[(freq >= 0.2) & (freq <= 2.0)].sum() > 0.3 * spec.sum()


def test_hand_markers_and_noise(trial):
    h, sim, _ = trial
    m = h.model
    assert sim.Y.shape == (1000, 63) and sim.dt == 0.01
    noise = sim.Y - sim.Y_clean
    assert np.std(noise) == pytest.approx(1.0, rel=0.05)
    # predictions are the model's: the index tip sits beyond its middle-phalanx marker
    tip = sim.Y_clean[:, m.sensor_y_rows(m.sensor_names().index("index_tip"))]
    knuckle_marker = sim.Y_clean[:, m.sensor_y_rows(m.sensor_names().index("index_proximal_marker"))]
    d = np.linalg.norm(tip - knuckle_marker, axis=1)
    assert 20.0 < d.min() and d.max() < 90.0


def test_hand_priors_calibration_error(trial):
    h, sim, pr = trial
    m = h.model
    c = m.constant_indices
    err = pr.x0[c] - h.x_base[c]
    pos = m.state_spatial[c] == 1
    assert 1.5 < np.std(err[pos]) < 5.0  # a few mm off, as a real calibration
    assert np.all(pr.x0[m.time_varying_indices] == 0.0)
    # ratio: angular std divided by it; 1 gives the original's settings
    ang = m.state_index("index_pip.flexion.angle")
    assert np.sqrt(pr.R[ang, ang]) == pytest.approx(np.sqrt(0.01) * 50 / 50)
    _, _, pr1 = simulate_five_finger_hand(50, seed=0, ratio=1)
    assert np.sqrt(pr1.R[ang, ang]) == pytest.approx(np.sqrt(0.01) * 50)
    assert np.sqrt(pr1.S0[ang, ang]) == pytest.approx(50.0)


def test_hand_seeds_reproduce():
    a = simulate_five_finger_hand(100, seed=7, missing_fraction=0.1)
    b = simulate_five_finger_hand(100, seed=7, missing_fraction=0.1)
    c = simulate_five_finger_hand(100, seed=8, missing_fraction=0.1)
    np.testing.assert_array_equal(a[1].Y, b[1].Y)
    np.testing.assert_array_equal(a[2].x0, b[2].x0)
    assert not np.allclose(np.nan_to_num(a[1].Y), np.nan_to_num(c[1].Y))
    frac = np.isnan(a[1].Y[:, ::3]).mean()
    assert 0.05 < frac < 0.15


def test_three_link_unchanged_by_the_refactor():
    """simulate() draws the motion, then the noise, then the missing pattern: same stream."""
    arm, sim, pr = mg.simulate_three_link(40, seed=0)
    std = np.sqrt(np.diag(arm.priors().S0)) * 0.3
    std[arm.model.constant_indices] = 0.0
    rng = np.random.default_rng(0)
    X = arm.x_true_base + smooth_random_motion(rng, 40, std, dt=arm.dt, cutoff_hz=1.0)
    np.testing.assert_array_equal(sim.X_true, X)
    noise = sim.Y - sim.Y_clean
    pos = arm.model.sensor_y_rows(0)
    assert np.std(noise[:, pos]) == pytest.approx(arm.datV, rel=0.3)


def test_hand_null_space_is_the_gauges_only():
    """Full system identification leaves exactly the documented freedoms: 5 tip offsets against
    their last hinge's zero, 3 for the hand frame's origin, 1 for its turn about z."""
    m = five_finger_hand().model
    full = mg.observability(m, seed=0).full
    assert not full.passed and full.null_space.shape[1] == 9
    names = full.parameter_names
    N = full.null_space
    for f in HAND_FINGERS:
        # each tip offset turned about the DIP (y) axis is in the null space: a unit direction in
        # its (x, z) plane, so the null space's projection onto that plane is at least 1. (Each
        # component alone depends on the offset drawn by the test's random constants.)
        ix, iz = names.index(f"{f}_tip.offset.x"), names.index(f"{f}_tip.offset.z")
        assert np.linalg.norm(N[[ix, iz]], 2) > 0.99
        # bone lengths are determined: (almost) orthogonal to the null space
        b = "metacarpal" if f == "thumb" else "proximal"
        assert np.linalg.norm(N[names.index(f"{f}_{b}.length.x")]) < 1e-6
