"""An independent oracle for the observability tests, and property tests on random trees.

The oracle builds, for the SAME sampled configurations as :func:`observability`, the full
stacked Jacobian of all samples

    A = [ blockdiag(J_p1, …, J_pn) | [J_w1; …; J_wn] ]      (n·nR, n·nP + nW),

scales every column by its own (unprojected) norm, takes the null space by a dense SVD
(singular values <= tol · largest), keeps the constants' part of that null space and
orthonormalises it. That is the constants' part of null(M), M = AᵀA the block-arrow information
matrix, computed without the Schur complement, the per-sample projections or any helper of
``mocap_graph.observability._linalg``.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mocap_graph.errors import ModelError
from mocap_graph.model import KinematicModel
from mocap_graph.observability import (
    check,
    frames_information,
    identifiability,
    noise_free_jacobians,
    observability,
    sample_configurations,
)

RANK_TOL = 1e-10  # the same relative tolerance as ObservabilityConfig.rank_tol
PROPERTY = settings(max_examples=25, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow])


# --------------------------------------------------------------------------- the oracle
def oracle_constant_null_space(model: KinematicModel, X: np.ndarray, tol: float = RANK_TOL) -> np.ndarray:
    """Orthonormal basis (nW, k) of the constants' part of the null space of the dense stacked
    Jacobian of all samples ``X`` (n, nX)."""
    J = noise_free_jacobians(model, X)
    n, nR = X.shape[0], model.nR
    tv, cs = model.time_varying_indices, model.constant_indices
    nP, nW = tv.size, cs.size
    A = np.zeros((n * nR, n * nP + nW))
    for i in range(n):
        A[i * nR:(i + 1) * nR, i * nP:(i + 1) * nP] = J[i][:, tv]
        A[i * nR:(i + 1) * nR, n * nP:] = J[i][:, cs]
    d = np.linalg.norm(A, axis=0)
    big = d.max() if d.size else 0.0
    d = np.where(d > 1e-14 * big, d, big if big > 0 else 1.0)  # unseen parameters stay zero
    _, s, Vt = np.linalg.svd(A / d, full_matrices=True)
    s_full = np.zeros(A.shape[1])
    s_full[:s.size] = s
    null = s_full <= tol * s_full.max() if s_full.max() > 0 else np.ones(A.shape[1], bool)
    Ns = Vt[null].T  # orthonormal, scaled coordinates
    Ws = Ns[n * nP:]  # constants' part (scaled coordinates)
    if Ws.shape[1] == 0:
        return np.zeros((nW, 0))
    u, sw, _ = np.linalg.svd(Ws, full_matrices=False)
    # a pure time-varying null direction has a constants' part at rounding level
    basis = u[:, sw > 1e-6] / d[n * nP:, None]
    q, _ = np.linalg.qr(basis)
    return q


def subspace_distance(A: np.ndarray, B: np.ndarray) -> float:
    """Sine of the largest principal angle between span(A) and span(B) (same dimension)."""
    qa, _ = np.linalg.qr(A)
    qb, _ = np.linalg.qr(B)
    assert qa.shape[1] == qb.shape[1]
    if qa.shape[1] == 0:
        return 0.0
    return float(np.linalg.norm(qa - qb @ (qb.T @ qa), 2))


def assert_matches_oracle(model: KinematicModel, seed: int = 0):
    """observability(model) against the oracle on the samples observability used."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        rep = observability(model, seed=seed)
    if model.nW == 0:
        assert rep.full.passed and not rep.full.applicable and rep.full.dimension == 0
        return rep
    X = rep.samples[rep.full.parameter_set]
    oracle = oracle_constant_null_space(model, X)
    assert rep.full.dimension == oracle.shape[1], (model.to_segment_matrix().tolist(),
                                                   rep.full.singular_values)
    assert subspace_distance(rep.full.null_space, oracle) < 1e-6
    N = rep.full.null_space
    np.testing.assert_allclose(N.T @ N, np.eye(N.shape[1]), atol=1e-10)
    return rep


# --------------------------------------------------------------------------- the user's models
FREE_BODY_SLIDE = [[0, 0, 0, 0, 0], [1, 2, 0, 0, 1], [2, 4, 0, 0, 1], [3, 1, 2, 1, 2]]
FREE_TRANSLATION_SLIDES = [[0, 0, 0, 0, 0], [1, 2, 0, 0, 1], [2, 1, 0, 1, 2], [3, 1, 2, 2, 2]]
CONSTANT_TRANSLATION_MARKER = [[0, 0, 0, 0, 0], [1, 2, 0, 0, 1], [2, 2, 2, 0, 2]]
NO_CONSTANTS = [[0, 0, 0, 0, 0], [1, 2, 0, 0, 1], [2, 3, 2, 3, 1]]


def test_free_body_slide_is_not_identifiable(capsys):
    """Regression: the free translation absorbs the slide completely; the old rank decision
    equilibrated the rounding-noise residue and said "Full SysID OK"."""
    m = KinematicModel.from_segment_matrix(FREE_BODY_SLIDE)
    N1, N2, N3 = check(m, seed=0)
    out = capsys.readouterr().out.splitlines()
    assert out[1:] == ["1-sample SysID OK", "Full SysID FAILED (null space dim 1)"]
    assert N3.shape == (1, 1)
    rep = assert_matches_oracle(m)
    d = rep.full.directions[0]
    assert d.names == ("seg4.length.x",)
    assert set(d.compensation_names) <= {"seg2.offset.x", "seg2.offset.y", "seg2.offset.z"}
    assert "gauge freedom" in d.explanation and "seg2.offset" in d.explanation
    # what is left of J_w after projection is rounding noise, far below the tolerance
    assert rep.full.singular_values.max() < 1e-12


@pytest.mark.parametrize("segment", [FREE_TRANSLATION_SLIDES, CONSTANT_TRANSLATION_MARKER])
def test_translation_absorbed_constants_do_not_crash(segment):
    """Regression: IndexError in _hinge_marker_sentence. Every constant here only translates the
    marker, so the free translation absorbs all of them: the null space is every constant."""
    m = KinematicModel.from_segment_matrix(segment)
    rep = assert_matches_oracle(m)
    assert rep.full.dimension == m.nW
    for d in rep.full.directions:
        assert len(d.names) == 1 and d.compensation_constant
        assert "gauge freedom" in d.explanation
        assert d.compensation_names[0].startswith("seg2.offset.")
        assert "a marker at the origin of seg2" in d.explanation


def test_model_without_constants(capsys):
    """Regression: reshape ValueError. Estimation is tested; system identification is trivially
    OK and says so."""
    m = KinematicModel.from_segment_matrix(NO_CONSTANTS)
    N1, N2, N3 = check(m, seed=0)
    out = capsys.readouterr().out.splitlines()
    # translation + hinge with one marker: 4 time-varying entries, 3 readings
    assert out == ["Estimation FAILED (null space dim 1)",
                   "1-sample SysID OK (trivially: the model has no constants to identify)",
                   "Full SysID OK (trivially: the model has no constants to identify)"]
    assert N1.shape == (4, 1) and N2.shape == (0, 0) and N3.shape == (0, 0)
    rep = observability(m, seed=0)
    assert not rep.one_sample.applicable and not rep.full.applicable and rep.estimation.applicable
    assert "trivially" in str(rep)


def test_model_without_time_varying_entries(capsys):
    """A model with constants only: estimation is trivially OK; every sample is the same frame,
    so tests 2 and 3 agree (checked against the oracle)."""
    m = KinematicModel.from_segment_matrix([[0, 0, 0, 0, 0], [1, 3, 0, 3, 2], [2, 2, 2, 0, 2]])
    check(m, seed=0)
    out = capsys.readouterr().out.splitlines()
    assert out[0] == "Estimation OK (trivially: the model has no time-varying entries)"
    rep = assert_matches_oracle(m)
    assert not rep.estimation.applicable
    # the marker's world position is R_z(a) t: a and the in-plane angle of t trade off
    assert rep.full.dimension == 1 and rep.one_sample.dimension == 1


def test_model_without_sensors_raises():
    m = KinematicModel.from_segment_matrix([[0, 0, 0, 0, 0], [1, 3, 0, 3, 1], [2, 1, 0, 1, 2]])
    with pytest.raises(ModelError, match="no sensors"):
        observability(m)
    with pytest.raises(ModelError, match="no sensors"):
        check(m, verbose=False)


def test_zero_columns_raise_no_runtime_warning():
    """A constant no sensor depends on (a slide below the only marker's segment, with no sensor
    below it) gives zero Jacobian columns: no division by a zero norm anywhere."""
    m = KinematicModel.from_segment_matrix([[0, 0, 0, 0, 0], [1, 3, 0, 3, 1], [2, 1, 2, 1, 2],
                                            [2, 1, 0, 2, 2], [4, 2, 0, 0, 2]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        rep = observability(m, seed=0)
        X = sample_configurations(m, 8, np.random.default_rng(0))
        info = frames_information(m, X, np.eye(m.nR))
        S0 = np.diag(np.linspace(1.0, 4.0, m.nW))
        idr = identifiability(m, S0, information=np.linalg.inv(S0) + info)
    unseen = {"seg4.length.y", "seg5.offset.x", "seg5.offset.y", "seg5.offset.z"}
    assert unseen <= set(rep.full.parameter_names)
    Nw = rep.full.null_space
    for name in unseen:  # each unseen constant is a null direction on its own
        e = np.zeros(m.nW)
        e[rep.full.parameter_names.index(name)] = 1.0
        assert np.linalg.norm(e - Nw @ (Nw.T @ e)) < 1e-10
    assert set(idr.unidentified_names) >= unseen
    assert_matches_oracle(m)


# --------------------------------------------------------------------------- random trees
JOINTS = (1, 2, 3, 4)  # slide, translation, hinge, rotation
SENSORS = (0, 2, 4)  # none, position, quaternion (+ goniometer on hinges)


@st.composite
def segment_matrices(draw, max_segments: int = 7):
    """A valid segment matrix of at most ``max_segments`` rows: random tree, every joint type,
    axis and category, sensors only where legal (none on the root, a goniometer only on a
    hinge's own segment), at least one sensor; optionally a free base (time-varying
    translation + rotation under the root), and all-time-varying / all-constant variants."""
    free_base = draw(st.booleans())
    kind = draw(st.sampled_from(("mixed", "mixed", "no-constants", "no-time-varying")))
    rows = [[0, 0, 0, 0, 0]]
    if free_base:
        rows += [[1, 2, 0, 0, 1], [2, 4, 0, 0, 1]]
    n_more = draw(st.integers(1, max_segments - len(rows)))
    for _ in range(n_more):
        k = len(rows)
        lo = 3 if free_base else 1  # below the free body
        parent = draw(st.integers(lo, k))
        joint = draw(st.sampled_from(JOINTS))
        axis = draw(st.integers(1, 3)) if joint in (1, 3) else 0
        if kind == "no-constants":
            cat = 1
        elif kind == "no-time-varying":
            cat = 2
        else:
            cat = draw(st.sampled_from((1, 2)))
        sensor = draw(st.sampled_from(SENSORS + ((3,) if joint == 3 else ())))
        rows.append([parent, joint, sensor, axis, cat])
    if kind == "no-time-varying" and free_base:
        for r in rows[1:3]:
            r[4] = 2
    if all(r[2] == 0 for r in rows):
        rows[-1][2] = 2
    return np.array(rows)


def _ancestors(model: KinematicModel, k: int) -> list[int]:
    out = []
    while model.parent[k] >= 0:
        k = int(model.parent[k])
        out.append(k)
    return out


@PROPERTY
@given(segment_matrices())
def test_oracle_equals_check_on_random_trees(segment):
    """Dimension and subspace of test 3 equal the dense oracle's, no crash and no warning."""
    m = KinematicModel.from_segment_matrix(segment)
    rep = assert_matches_oracle(m, seed=1)
    assert len(rep.verdicts) == 3
    for t in rep.tests:
        assert t.null_space.shape[1] == len(t.directions)
        for d in t.directions:
            assert d.explanation


def _with_free_translation(segment: np.ndarray) -> np.ndarray:
    """The same tree hung below a new time-varying translation at the root."""
    seg = np.asarray(segment).copy()
    seg[1:, 0] += 1
    return np.vstack([seg[:1], [[1, 2, 0, 0, 1]], seg[1:]])


@PROPERTY
@given(segment_matrices(max_segments=6))
def test_free_translation_absorbs_translation_only_constants(segment):
    """Adding a free translation at the root makes unidentifiable in test 3, and the oracle
    agrees, every constant whose only effect is a translation (a constant slide or translation
    with only slides and translations above it) and that lies on the path of every position
    sensor: the root's translation moves by -d, the constant by +d, and no sensor sees it.
    (On one branch of two, only the shift common to both branches' constants is absorbed: two
    constant offsets under the root, each with its marker, are found by their difference.)"""
    from mocap_graph.model import SensorType

    m2 = KinematicModel.from_segment_matrix(_with_free_translation(segment))
    rep = assert_matches_oracle(m2, seed=2)
    names = rep.full.parameter_names
    N = rep.full.null_space
    position = [int(s) for s in m2.sensor_segments if m2.sensor[s] == SensorType.POSITION]
    pure = [k for k in range(1, m2.n_segments)
            if m2.category[k] == 2 and m2.joint[k] in (1, 2)
            and all(m2.joint[a] in (0, 1, 2) for a in _ancestors(m2, k))
            and all(s == k or k in _ancestors(m2, s) for s in position)]
    for k in pure:
        for i in range(m2.x_start[k], m2.x_start[k] + m2.x_size[k]):
            e = np.zeros(len(names))
            e[names.index(m2.state_names[i])] = 1.0
            assert np.linalg.norm(e - N @ (N.T @ e)) < 1e-8, m2.state_names[i]


def test_two_branches_under_a_free_translation_share_one_null_direction_per_axis():
    """The case Hypothesis 6.173 found: two constant offsets under a free root translation,
    each with a marker. Only their common shift is unidentifiable (3 directions, one per
    axis); each offset alone is not."""
    segment = np.array([[0, 0, 0, 0, 0], [1, 2, 2, 0, 2], [1, 2, 2, 0, 2]])
    m2 = KinematicModel.from_segment_matrix(_with_free_translation(segment))
    rep = assert_matches_oracle(m2, seed=2)
    names = rep.full.parameter_names
    N = rep.full.null_space
    assert N.shape[1] == 3
    for ax in "xyz":
        common = np.zeros(len(names))
        common[[names.index(f"seg3.offset.{ax}"), names.index(f"seg4.offset.{ax}")]] = 1 / np.sqrt(2)
        alone = np.zeros(len(names))
        alone[names.index(f"seg3.offset.{ax}")] = 1.0
        assert np.linalg.norm(common - N @ (N.T @ common)) < 1e-8
        assert np.linalg.norm(alone - N @ (N.T @ alone)) > 0.5


@settings(PROPERTY, max_examples=12)
@given(segment_matrices(max_segments=5), st.integers(1, 3), st.data())
def test_distal_single_marker_hinge_zero(segment, axis, data):
    """Hang a time-varying hinge with a single marker (constant translation) on a random
    segment: the marker's offset turned about the hinge axis, against the hinge's zero, is a
    null direction of test 3. A second marker on that segment does not remove the gauge (both
    markers turning together stays null) but it does remove the single-marker direction. On a
    fixed chain (no time-varying joint above the hinge, which could absorb the turn), a
    goniometer on the hinge removes the single-marker direction too."""
    seg = np.asarray(segment)
    host = data.draw(st.integers(1, seg.shape[0]))
    h = seg.shape[0] + 1  # 1-based row of the hinge
    one = np.vstack([seg, [[host, 3, 0, axis, 1]], [[h, 2, 2, 0, 2]]])
    m1 = KinematicModel.from_segment_matrix(one)
    rng = np.random.default_rng(5)
    parms = rng.normal(0.0, 20.0, m1.nW)
    ax = axis - 1
    a, b = [c for c in range(3) if c != ax]

    def turn(model, markers, p):
        """Unit step turning the listed markers' offsets about the hinge axis (nW,)."""
        names = tuple(model.state_names[i] for i in model.constant_indices)
        v = np.zeros(model.nW)
        for mk in markers:
            i0 = names.index(f"{mk}.offset.x")
            v[i0 + a], v[i0 + b] = -p[i0 + b], p[i0 + a]
        return v / np.linalg.norm(v)

    def in_null(N, v):
        return np.linalg.norm(v - N @ (N.T @ v)) < 1e-6

    r1 = observability(m1, parms=parms, seed=3)
    mk1 = m1.names[-1]
    assert in_null(r1.full.null_space, turn(m1, [mk1], parms))
    assert_matches_oracle(m1, seed=3)
    # a second marker on the hinge's segment
    two = np.vstack([one, [[h, 2, 2, 0, 2]]])
    m2 = KinematicModel.from_segment_matrix(two)
    parms2 = np.concatenate([parms, rng.normal(0.0, 20.0, 3)])
    r2 = observability(m2, parms=parms2, seed=3)
    mk2 = m2.names[-1]
    assert not in_null(r2.full.null_space, turn(m2, [mk1], parms2))
    assert in_null(r2.full.null_space, turn(m2, [mk1, mk2], parms2))
    assert_matches_oracle(m2, seed=3)
    # a goniometer on the hinge of a fixed chain
    chain = [host - 1] + _ancestors(m1, host - 1)
    if all(m1.category[k] != 1 for k in chain):
        gon = one.copy()
        gon[h - 1, 2] = 3
        mg = KinematicModel.from_segment_matrix(gon)
        rg = observability(mg, parms=parms, seed=3)
        assert not in_null(rg.full.null_space, turn(mg, [mk1], parms))
        assert rg.full.dimension < r1.full.dimension


@PROPERTY
@given(segment_matrices(), st.integers(0, 2**31 - 1))
def test_weakest_directions_orthonormal_on_random_trees(segment, seed):
    """identifiability's directions are orthonormal in the prior metric (whitened), and in
    parameter units when the prior stds are equal; no RuntimeWarning on any valid tree."""
    m = KinematicModel.from_segment_matrix(segment)
    if m.nW == 0:
        return
    rng = np.random.default_rng(seed)
    X = sample_configurations(m, 6, rng)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        info = frames_information(m, X, np.eye(m.nR))
        for S0 in (np.eye(m.nW) * 4.0, np.diag(rng.uniform(0.5, 3.0, m.nW) ** 2)):
            rep = identifiability(m, S0, information=np.linalg.inv(S0) + info, n_weakest=m.nW)
            U = np.array([w.whitened for w in rep.weakest]).T
            np.testing.assert_allclose(U.T @ U, np.eye(m.nW), atol=1e-9)
            V = np.array([w.vector for w in rep.weakest]).T
            # v_j ∝ L u_j: Σ₀⁻¹-orthogonal
            G = V.T @ np.linalg.inv(S0) @ V
            np.testing.assert_allclose(G - np.diag(np.diag(G)), 0.0, atol=1e-9 * np.abs(G).max())
    # equal prior stds: orthonormal in parameter units
    rep = identifiability(m, np.eye(m.nW) * 4.0, information=np.eye(m.nW) / 4.0 + info,
                          n_weakest=m.nW)
    V = np.array([w.vector for w in rep.weakest]).T
    np.testing.assert_allclose(V.T @ V, np.eye(m.nW), atol=1e-9)


def test_five_finger_hand_weakest_directions_orthonormal():
    """Regression: on the five-finger hand with the original's priors (ratio 1) the weakest
    directions were near-duplicates (the canonical basis of the 9-dim data-null space is not
    orthogonal). They are orthonormal now, and they span the structural null space."""
    from mocap_graph.observability import constants_prior_covariance
    from mocap_graph.simulate import simulate_five_finger_hand

    setup, sim, pr = simulate_five_finger_hand(150, seed=0, ratio=1)
    m = setup.model
    S0 = constants_prior_covariance(m, pr)
    np.testing.assert_allclose(np.sqrt(np.diag(S0)), np.sqrt(S0[0, 0]))  # equal prior stds
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        info = frames_information(m, sim.X_true, pr.V)
        rep = identifiability(m, S0, information=np.linalg.inv(S0) + info, n_weakest=12)
    V = np.array([w.vector for w in rep.weakest]).T
    np.testing.assert_allclose(V.T @ V, np.eye(V.shape[1]), atol=1e-9)
    # 9 structural null directions: the hand frame's origin (3), its turn about z (1, absorbed
    # by the knuckle abductions and the thumb base), and the five tip markers' hinge zeros (5)
    k = int(np.count_nonzero(rep.spectrum < 1e-8 * rep.spectrum.max()))
    assert k == 9
    structural = observability(m, parms=setup.x_base, seed=0).full
    assert structural.dimension == 9
    # the data-null directions of this recording are the structural null space at these
    # constants, up to the recording's own linearisation point (X_true: the same constants)
    assert subspace_distance(V[:, :9], structural.null_space) < 1e-5
    gauge = [d for d in structural.directions if d.compensation_names]
    assert len(gauge) == 9 and all("gauge freedom" in d.explanation for d in gauge)


def test_canonical_basis_large_ill_conditioned_subspace():
    """Regression: the echelon form divided by tiny pivots and returned nearly dependent
    directions for a 159-dim null space (OpenSim gait model). The basis must stay orthonormal,
    span the subspace and not depend on the input basis."""
    from mocap_graph.observability._linalg import canonical_basis

    rng = np.random.default_rng(1)
    n, k = 300, 150
    B = rng.normal(size=(n, k)) * np.logspace(-6, 3, n)[:, None]  # loadings over 9 decades
    C1 = canonical_basis(B)
    C2 = canonical_basis(B @ rng.normal(size=(k, k)))
    assert C1.shape == (n, k)
    np.testing.assert_allclose(C1.T @ C1, np.eye(k), atol=1e-8)
    assert subspace_distance(C1, B) < 1e-8
    np.testing.assert_allclose(C1, C2, atol=1e-7)
