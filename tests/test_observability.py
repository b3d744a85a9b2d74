"""Observability tests (docs/observability.md), identifiability and design ranking.

Expected null spaces are derived independently (from the geometry or from the dense block-arrow
matrix M), never hard-coded from a previous run.
"""

from __future__ import annotations


import numpy as np
import pytest

from mocap_graph.errors import DataShapeError, OptionError
from mocap_graph.model import KinematicModel, Segment
from mocap_graph.observability import (
    CalibrationPosture,
    ExtraMarker,
    Goniometer,
    check,
    filter_linearisation,
    frames_information,
    identifiability,
    noise_free_jacobians,
    observability,
    rank_candidates,
    recording_identifiability,
    sample_configurations,
)
from mocap_graph.observability._linalg import canonical_basis
from mocap_graph.priors import compressed_priors


def _subspace_distance(A: np.ndarray, B: np.ndarray) -> float:
    """Largest principal-angle sine between span(A) and span(B) (same dimension)."""
    qa, _ = np.linalg.qr(A)
    qb, _ = np.linalg.qr(B)
    assert qa.shape[1] == qb.shape[1]
    return float(np.linalg.norm(qa - qb @ (qb.T @ qa), 2))


def slides_model() -> KinematicModel:
    """world -H(z, tv)- link -S(x, const)- upper -S(x, const)- lower [position]."""
    return KinematicModel.from_segments([
        Segment("world", None),
        Segment("link", "world", "hinge", "z", "time-varying"),
        Segment("upper", "link", "slide", "x", "constant"),
        Segment("lower", "upper", "slide", "x", "constant", "position"),
    ])


def coaxial_model() -> KinematicModel:
    """Two time-varying hinges about the same axis in series, one marker: estimation fails."""
    return KinematicModel.from_segments([
        Segment("world", None),
        Segment("a", "world", "hinge", "z", "time-varying"),
        Segment("b", "a", "hinge", "z", "time-varying"),
        Segment("tip", "b", "slide", "x", "constant", "position"),
    ])


@pytest.fixture(scope="module")
def hand(load_ref):
    return KinematicModel.from_segment_matrix(load_ref("ref_hand")["segment"])


# --------------------------------------------------------------------------- the original's examples
@pytest.mark.parametrize("name", ["ref_example1", "ref_example2_rep1"])
@pytest.mark.parametrize("seed", [0, 1])
def test_examples_pass_all_three(load_ref, name, seed, capsys):
    N1, N2, N3 = check(load_ref(name)["segment"], seed=seed)
    out = capsys.readouterr().out.splitlines()
    assert out == ["Estimation OK", "1-sample SysID OK", "Full SysID OK"]
    assert N1.shape[1] == N2.shape[1] == N3.shape[1] == 0


def test_hand_verdicts_and_shapes(hand, capsys):
    N1, N2, N3 = check(hand, seed=3)
    out = capsys.readouterr().out.splitlines()
    assert out == ["Estimation OK", "1-sample SysID FAILED (null space dim 5)",
                   "Full SysID FAILED (null space dim 2)"]
    assert N1.shape == (hand.nP, 0) and N2.shape == (hand.nW, 5) and N3.shape == (hand.nW, 2)
    for N in (N2, N3):  # orthonormal columns
        np.testing.assert_allclose(N.T @ N, np.eye(N.shape[1]), atol=1e-10)
    # one-sample null space really is null for J_w at the reported sample, full-rank elsewhere
    rep = observability(hand, seed=3)
    X = rep.samples[rep.one_sample.parameter_set, rep.one_sample.sample]
    Jw = noise_free_jacobians(hand, X)[0][:, hand.constant_indices]
    assert np.abs(Jw @ N2).max() < 1e-8 * np.abs(Jw).max()


def test_hand_full_sysid_null_space_is_distal_marker_rotation(hand):
    """The two null directions: each distal single marker's offset turned about its hinge axis
    (x), i.e. (0, -t_z, t_y) for offset t, with the hinge angle's zero shifted the other way."""
    rng = np.random.default_rng(7)
    parms = rng.normal(0, 20, hand.nW)
    rep = observability(hand, parms=parms, seed=11)
    full = rep.full
    assert not full.passed and full.dimension == 2
    names = full.parameter_names
    expected = np.zeros((hand.nW, 2))
    for k, (marker, hinge) in enumerate((("seg17", "seg9"), ("seg22", "seg16"))):
        iy, iz = names.index(f"{marker}.offset.y"), names.index(f"{marker}.offset.z")
        ty, tz = parms[iy], parms[iz]
        expected[iy, k], expected[iz, k] = -tz, ty
        d = next(d for d in full.directions if marker in d.names[0])
        assert set(d.names) == {f"{marker}.offset.y", f"{marker}.offset.z"}
        assert d.compensation_names == (f"{hinge}.angle",) and d.compensation_constant
        # a rotation δ of the offset is absorbed by -δ on the hinge: |δθ| = |δt| / |t_perp|
        assert abs(d.compensation_loadings[0]) == pytest.approx(1 / np.hypot(ty, tz), rel=1e-6)
        assert "perpendicular" in d.explanation and f"{hinge}.angle" in d.explanation
    assert _subspace_distance(full.null_space, expected) < 1e-8
    # canonical: a different seed (other random postures) gives the same basis for these parms
    rep2 = observability(hand, parms=parms, seed=12)
    np.testing.assert_allclose(rep2.full.null_space, full.null_space, atol=1e-8)
    assert [d.names for d in rep2.full.directions] == [d.names for d in full.directions]


# --------------------------------------------------------------------------- built-to-fail models
def test_collinear_slides_only_sum_identifiable():
    m = slides_model()
    rep = observability(m, seed=5)
    assert rep.estimation.passed
    assert rep.full.dimension == 1
    d = rep.full.directions[0]
    assert set(d.names) == {"upper.length.x", "lower.length.x"}
    assert d.loading("upper.length.x") == pytest.approx(-d.loading("lower.length.x"), abs=1e-9)
    assert abs(d.loading("upper.length.x")) == pytest.approx(np.sqrt(0.5), abs=1e-9)
    assert d.compensation_names == ()  # no time-varying entry is needed to absorb it
    assert "upper.length.x + lower.length.x" in d.explanation and "difference" in d.explanation
    assert "Full SysID FAILED (null space dim 1)" in str(rep)
    # canonical: sign and order do not depend on the random postures, despite the ±1/√2 tie
    for seed in range(20):
        other = observability(m, seed=seed).full.directions[0]
        np.testing.assert_allclose(other.vector, d.vector, atol=1e-12)
        assert other.names == d.names


def test_coaxial_hinges_fail_estimation():
    rep = observability(coaxial_model(), seed=0)
    assert not rep.estimation.passed and rep.estimation.dimension == 1
    d = rep.estimation.directions[0]
    assert d.loading("a.angle") == pytest.approx(-d.loading("b.angle"), abs=1e-9)
    assert rep.estimation.sample == 0
    assert rep.verdicts[0] == "Estimation FAILED (null space dim 1)"


@pytest.mark.parametrize("builder", [slides_model, "ref_example1", "ref_example2_rep1"])
def test_schur_null_space_equals_dense_block_arrow(builder, load_ref):
    """The constants' part of null(M), M the dense block-arrow information matrix of §6,
    equals our Schur-complement null space (dimension and subspace)."""
    m = builder() if callable(builder) else KinematicModel.from_segment_matrix(load_ref(builder)["segment"])
    rep = observability(m, seed=2, config=None)
    X = rep.samples[rep.full.parameter_set]
    J = noise_free_jacobians(m, X)
    n, nP, nW = X.shape[0], m.nP, m.nW
    A = np.zeros((n * m.nR, n * nP + nW))
    for i in range(n):
        A[i * m.nR:(i + 1) * m.nR, i * nP:(i + 1) * nP] = J[i][:, m.time_varying_indices]
        A[i * m.nR:(i + 1) * m.nR, n * nP:] = J[i][:, m.constant_indices]
    _, s, Vt = np.linalg.svd(A)
    s_full = np.zeros(A.shape[1])
    s_full[:s.size] = s
    null = Vt[s_full <= 1e-9 * s_full[0]].T
    Wpart = null[n * nP:]
    u, sw, _ = np.linalg.svd(Wpart, full_matrices=False)
    Wbasis = u[:, sw > 1e-8]
    assert Wbasis.shape[1] == rep.full.dimension
    if Wbasis.shape[1]:
        assert _subspace_distance(Wbasis, rep.full.null_space) < 1e-6


def test_seeded_and_deterministic(hand):
    a, b = observability(hand, seed=4), observability(hand, seed=4)
    assert str(a) == str(b)
    np.testing.assert_array_equal(a.full.null_space, b.full.null_space)


def test_canonical_basis_is_basis_independent():
    rng = np.random.default_rng(0)
    B = np.linalg.qr(rng.normal(size=(9, 3)))[0]
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    C1, C2 = canonical_basis(B), canonical_basis(B @ R * 3.0)
    np.testing.assert_allclose(C1, C2, atol=1e-12)
    assert _subspace_distance(C1, B) < 1e-12
    np.testing.assert_allclose(np.linalg.norm(C1, axis=0), 1.0)
    assert np.all(C1[np.argmax(np.abs(C1), axis=0), np.arange(3)] > 0)


def test_parms_validation(hand):
    with pytest.raises(DataShapeError, match="47 constants"):
        observability(hand, parms=np.zeros(5))
    full = np.zeros(hand.nX)
    full[hand.constant_indices] = np.arange(hand.nW)
    rep = observability(hand, parms=full, seed=0)
    np.testing.assert_array_equal(rep.samples[0, 0, hand.constant_indices], np.arange(hand.nW))


# --------------------------------------------------------------------------- identifiability
def test_identifiability_from_known_information():
    m = slides_model()
    S0 = np.diag([4.0, 9.0])
    data = np.array([[1.0, 1.0], [1.0, 1.0]])  # only the sum is measured
    rep = identifiability(m, S0, information=np.linalg.inv(S0) + data)
    post = np.linalg.inv(np.linalg.inv(S0) + data)
    np.testing.assert_allclose(rep.posterior_std, np.sqrt(np.diag(post)))
    np.testing.assert_allclose(rep.prior_std, [2.0, 3.0])
    # whitened data information L^T D L has eigenvalues 0 and 4 + 9
    np.testing.assert_allclose(rep.spectrum, [0.0, 13.0], atol=1e-10)
    w = rep.weakest[0]
    # the data-null direction in parameter units is L u, u ⟂ L^T (1, 1): ∝ (2·3, -3·2)... -> (1, -1)
    np.testing.assert_allclose(abs(w.vector[0]), abs(w.vector[1]), rtol=1e-9)
    assert w.vector[0] * w.vector[1] < 0 and w.variance_ratio == pytest.approx(1.0)
    # posterior equal to prior: every constant unidentified
    rep2 = identifiability(m, S0, posterior_covariance=S0)
    assert rep2.unidentified.all() and np.allclose(rep2.ratio, 1.0)
    with pytest.raises(OptionError):
        identifiability(m, S0)


def test_frames_information_equals_dense_marginal(load_ref):
    """Independent frames: the constants' marginal of the dense joint information (each frame
    with its own time-varying block and no prior on it) equals (Σ₀⁻¹ + frames_information)⁻¹."""
    d = load_ref("ref_example2_rep1")
    m = KinematicModel.from_segment_matrix(d["segment"])
    rng = np.random.default_rng(3)
    X = sample_configurations(m, 6, rng)
    V = np.diag(rng.uniform(0.5, 2.0, m.nR))
    obs = rng.uniform(size=(6, m.nR)) > 0.1
    obs[:, :3] = True  # keep every frame's time-varying block determined
    S0w = np.diag(rng.uniform(1.0, 5.0, m.nW))
    info = frames_information(m, X, V, observed=obs)
    J = noise_free_jacobians(m, X)
    n, nP, nW = 6, m.nP, m.nW
    H = np.zeros((n * nP + nW, n * nP + nW))
    H[n * nP:, n * nP:] = np.linalg.inv(S0w)
    for i in range(n):
        rows = np.flatnonzero(obs[i])
        Jo = J[i][rows]
        Vi = np.linalg.inv(V[np.ix_(rows, rows)])
        cols = np.r_[np.arange(i * nP, (i + 1) * nP), np.arange(n * nP, n * nP + nW)]
        Jx = np.hstack([Jo[:, m.time_varying_indices], Jo[:, m.constant_indices]])
        H[np.ix_(cols, cols)] += Jx.T @ Vi @ Jx
    assert np.linalg.matrix_rank(H) == H.shape[0], "the seeded masks must keep every frame determined"
    marg = np.linalg.inv(H)[n * nP:, n * nP:]
    np.testing.assert_allclose(np.linalg.inv(np.linalg.inv(S0w) + info), marg, rtol=1e-7, atol=1e-10)


@pytest.fixture(scope="module")
def hand_recording(hand):
    from mocap_graph.data import load_mat

    Y = load_mat("seed/hand_data.mat")["data"].T
    pr = compressed_priors(hand, 1 / 66, [10, 50], [0, 50], 1, 1)
    return Y, pr


def test_hand_recording_identifiability_independent_frames(hand, hand_recording):
    Y, pr = hand_recording
    rep = recording_identifiability(hand, Y, pr, method="independent-frames")
    names = tuple(hand.state_names[i] for i in hand.constant_indices)
    assert rep.names == names and len(names) == 47
    np.testing.assert_allclose(rep.prior_std, 10.0)
    text = str(rep)
    for n in names:
        assert n in text
    assert "frames treated as independent" in text
    # the structural null space (two distal markers) is the data's null space too
    assert np.count_nonzero(rep.spectrum < 1e-8 * rep.spectrum.max()) == 2
    perp = [names.index(f"{mk}.offset.{c}") for mk in ("seg17", "seg22") for c in "yz"]
    for w in rep.weakest[:2]:
        assert np.linalg.norm(np.delete(w.vector, perp)) < 1e-6
        assert w.variance_ratio == pytest.approx(1.0, abs=1e-6)
    assert set(rep.unidentified_names) <= {names[i] for i in perp}
    assert rep.unidentified.sum() >= 1
    # the recording determines the finger lengths and the hand markers well
    assert rep.row("seg6.length.y")["ratio"] < 0.2


def test_recording_identifiability_smoother(hand, hand_recording):
    from mocap_graph.graph import smooth

    Y, pr = hand_recording
    res = smooth(hand, Y, pr, mode=3)
    rep = recording_identifiability(hand, Y, pr, method="smoother")
    np.testing.assert_allclose(rep.posterior_std, np.sqrt(np.diag(res.W_covariance)), rtol=1e-9)
    # a result already in hand gives the same report without smoothing again
    again = recording_identifiability(hand, Y, pr, method="smoother", smoothed=res)
    np.testing.assert_array_equal(again.posterior_std, rep.posterior_std)
    assert len(rep.names) == 47 and all(n in str(rep) for n in rep.names)
    np.testing.assert_allclose(rep.prior_std, 10.0)
    # the weakest directions of the smoother's information are the structural null space
    perp = [rep.names.index(f"{mk}.offset.{c}") for mk in ("seg17", "seg22") for c in "yz"]
    for w in rep.weakest[:2]:
        assert np.linalg.norm(np.delete(w.vector, perp)) < 0.2
        assert w.variance_ratio > 0.95
    approx = recording_identifiability(hand, Y, pr, method="independent-frames")
    assert set(approx.unidentified_names) == set(rep.unidentified_names)
    assert 0.7 < np.median(approx.posterior_std / rep.posterior_std) < 1.5


# --------------------------------------------------------------------------- design
def test_rank_candidates_hand(hand, hand_recording):
    Y, pr = hand_recording
    X, obs = filter_linearisation(hand, Y[:300], pr)
    cands = [Goniometer("seg9", noise_std=1e3, name="useless goniometer"),
             Goniometer("seg9", noise_std=0.01), Goniometer("seg9", noise_std=0.1),
             CalibrationPosture({"seg16": None}, frame=100), ExtraMarker("seg9", offset=(3, 8, 4))]
    r = rank_candidates(hand, cands, pr, X, observed=obs)
    gains = [s.gain_bits for s in r.scores]
    assert gains == sorted(gains, reverse=True)
    by = {s.label: s for s in r.scores}
    assert by["useless goniometer"].gain_bits == pytest.approx(0.0, abs=1e-2)
    assert by["goniometer on seg9"].gain_bits > 0
    # a more precise goniometer shrinks uncertainty more
    precise = [s for s in r.scores if s.candidate is cands[1]][0]
    coarse = [s for s in r.scores if s.candidate is cands[2]][0]
    assert precise.gain_bits > coarse.gain_bits > 0
    assert np.all(precise.posterior_std <= coarse.posterior_std + 1e-9)
    # a reading of the distal hinge fixes its marker's angular position; the posture at seg16
    # fixes seg22's
    i17 = r.names.index("seg17.offset.y")
    assert precise.posterior_std[i17] < 0.5 * r.base_posterior_std[i17]
    post = by["calibration posture: seg16"]
    j = [r.names.index(f"seg22.offset.{c}") for c in "yz"]
    assert np.all(post.posterior_std[j] <= r.base_posterior_std[j] + 1e-9)
    assert min(post.std_reduction[j]) >= 0 and max(post.std_reduction[j]) > 0.3
    assert "goniometer on seg9" in str(r)
    with pytest.raises(OptionError, match="hinge"):
        rank_candidates(hand, [Goniometer("seg6")], pr, X, observed=obs)


# --------------------------------------------------------------------------- notebook
def test_notebook_executes(data_dir):
    """notebooks/observability.ipynb runs headless (it only calls the package)."""
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "notebooks" / "observability.ipynb"
    nb = nbformat.read(str(path), as_version=4)
    nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                            resources={"metadata": {"path": str(path.parent)}}).execute()
    text = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code"
                   for o in c.get("outputs", []))
    assert "Full SysID FAILED (null space dim 2)" in text
