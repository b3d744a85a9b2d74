"""Coupled entries (a joint parameter that is a function of another entry): OpenSim's functions
against OpenSim itself, the kinematic and residual Jacobians against central differences and
against the chain rule on the uncoupled model, the column subsets of the bulk linearisation, the
filter's covariance, the smoother's gradient, and the model's rules."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import assert_jacobian_matches_fd, numerical_jacobian, random_segment_matrix

from mocap_graph.errors import ModelError
from mocap_graph.filters import FilterConfig, run_filter
from mocap_graph.graph.factors import GraphProblem
from mocap_graph.io.opensim import _natural_spline, _piecewise_linear, _simm_spline
from mocap_graph.kinematics import column_map, forward_kinematics, kernel_arrays
from mocap_graph.model import Coupling, KinematicModel, PiecewisePolynomial, Segment, SensorType
from mocap_graph.priors import Priors, compressed_priors
from mocap_graph.residuals import batch_residuals, evaluate_residuals
from mocap_graph.simulate import simulate

# gait2354's knee_r translation1 (SimmSpline of knee_angle_r)
KNEE_X = np.array([-2.0944, -1.74533, -1.39626, -1.0472, -0.698132, -0.349066, -0.174533, 0.197344,
                   0.337395, 0.490178, 1.52146, 2.0944])
KNEE_Y = np.array([-0.0032, 0.00179, 0.00411, 0.0041, 0.00212, -0.001, -0.0031, -0.005227, -0.005435,
                   -0.005574, -0.005435, -0.00525])


# ----------------------------------------------------------------------------- functions
def test_piecewise_polynomial_values_and_derivatives():
    rng = np.random.default_rng(0)
    c = rng.normal(size=5)
    f = PiecewisePolynomial.polynomial(c)
    u = rng.uniform(-3, 3, 50)
    np.testing.assert_allclose(f(u), np.polyval(c, u), rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(f(u, 1), np.polyval(np.polyder(c), u), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(f(u, 2), np.polyval(np.polyder(c, 2), u), rtol=1e-12, atol=1e-12)
    # pieces: the last piece with lo <= u, the first one below
    g = PiecewisePolynomial([0.0, 1.0], [0.0, 1.0], [[1.0, 2.0], [5.0, -1.0]])
    np.testing.assert_array_equal(g([-1.0, 0.5, 1.0, 3.0]), [-1.0, 2.0, 5.0, 3.0])
    with pytest.raises(ModelError, match="must not decrease"):
        PiecewisePolynomial([1.0, 0.0], [0, 0], [[1.0], [2.0]])
    with pytest.raises(ModelError, match="finite"):
        PiecewisePolynomial([0.0], [np.nan], [[1.0]])


def _osim_value(f, u, order=0):
    osim = pytest.importorskip("opensim")
    x = osim.Vector(1, float(u))
    if order == 0:
        return f.calcValue(x)
    d = osim.StdVectorInt()
    for _ in range(order):
        d.append(0)
    return f.calcDerivative(d, x)


@pytest.mark.parametrize("n", [2, 3, 4, 5, 12, "knee"])
@pytest.mark.parametrize("kind", ["SimmSpline", "PiecewiseLinearFunction"])
def test_spline_tables_match_opensim(kind, n):
    """SimmSpline and PiecewiseLinearFunction: value, first and second derivative equal
    OpenSim's ``calcValue`` / ``calcDerivative`` inside the table, at the knots and beyond both
    ends (OpenSim extrapolates along the end tangent)."""
    osim = pytest.importorskip("opensim")
    rng = np.random.default_rng(3 if n == "knee" else n)
    if n == "knee":
        x, y = KNEE_X, KNEE_Y
    else:
        x = np.cumsum(rng.uniform(0.1, 1.0, n)) - 1.5
        y = rng.normal(size=n)
    f = getattr(osim, kind)()
    for a, b in zip(x, y):
        f.addPoint(float(a), float(b))
    ours = (_simm_spline if kind == "SimmSpline" else _piecewise_linear)(x, y)
    us = np.concatenate([np.linspace(x[0] - 1.0, x[-1] + 1.0, 157), x])
    for order in (0, 1, 2):
        if order and kind == "PiecewiseLinearFunction":
            us_d = us[~np.isclose(us[:, None], x[None, :], atol=1e-9).any(1)]  # kinks at knots
        else:
            us_d = us
        ref = np.array([_osim_value(f, u, order) for u in us_d])
        if order == 2 and kind == "SimmSpline":
            # at a knot the second derivative is continuous; OpenSim evaluates it from the
            # piece on either side, so compare away from the knots
            keep = ~np.isclose(us_d[:, None], x[None, :], atol=1e-9).any(1)
            us_d, ref = us_d[keep], ref[keep]
        scale = max(1.0, np.abs(ref).max())
        assert np.abs(ours(us_d, order) - ref).max() <= 1e-12 * scale, (kind, n, order)


def test_opensim_reads_natural_cubic_spline_as_simm_spline(tmp_path):
    """OpenSim 4 renames the old NaturalCubicSpline type to SimmSpline when it reads a file (the
    loaded function's class is SimmSpline), so the importer reads it as a SimmSpline too; the
    model-level match is in tests/test_osim_vs_opensim.py."""
    osim = pytest.importorskip("opensim")
    fn = osim.OpenSimObject.getDefaultInstanceOfType("NaturalCubicSpline")
    assert fn is not None and fn.getConcreteClassName() == "SimmSpline"
    from mocap_graph.io.opensim import _parse_function, _Src
    import xml.etree.ElementTree as ET

    el = ET.fromstring("<NaturalCubicSpline><x>-1 0 0.5 2</x><y>0 1 0.5 3</y></NaturalCubicSpline>")
    f = _parse_function(el, "test", _Src(tmp_path / "x.osim", {}))
    ref = _simm_spline(np.array([-1, 0, 0.5, 2.0]), np.array([0, 1, 0.5, 3.0]))
    u = np.linspace(-2, 3, 11)
    np.testing.assert_array_equal(f.table()(u), ref(u))
    assert not np.allclose(_natural_spline(np.array([-1, 0, 0.5, 2.0]), np.array([0, 1, 0.5, 3.0]))(u), ref(u))


# ----------------------------------------------------------------------------- coupled models
def _coupled_model(seed):
    """A random tree with every joint and sensor type and three couplings: a SimmSpline of an
    entry that comes later in the state (as the knee's translations of the knee angle), a cubic
    of that dependent entry (a chain) and a line."""
    rng = np.random.default_rng(seed)
    m = KinematicModel.from_segment_matrix(random_segment_matrix(rng, 16))
    seg_of = np.repeat(np.arange(m.n_segments), m.x_size)
    scalar = [i for i in range(m.nX) if m.joint[seg_of[i]] in (1, 2, 3)
              and m.sensor[seg_of[i]] != SensorType.GONIOMETER]
    d1, i1 = scalar[0], scalar[-1]
    d2, d3, i3 = rng.choice(scalar[1:-1], size=3, replace=False)
    xs = np.cumsum(rng.uniform(0.3, 0.8, 8)) - 2.5
    cs = [Coupling(d1, i1, _simm_spline(xs, rng.normal(size=8)), 0.8, 0.1, 1.5, -0.2, label="spline"),
          Coupling(int(d2), d1, PiecewisePolynomial.polynomial([0.3, -0.5, 0.2, 1.0]), out_scale=0.7,
                   label="chain"),
          Coupling(int(d3), int(i3), PiecewisePolynomial.polynomial([2.0, 0.5]), label="line")]
    return m, m.with_couplings(cs), rng


def _random_measurement(model, rng):
    y = rng.normal(size=model.nY) * 3
    for i, s in enumerate(model.sensor_segments):
        if model.sensor[s] == SensorType.QUATERNION:
            q = rng.normal(size=4)
            y[model.sensor_y_rows(i)] = q / np.linalg.norm(q)
    return y


def _chain_rule(mc, x):
    """D = ∂xe/∂x (nX, nX) of the effective state xe = apply_couplings(x), by numpy."""
    xe = mc.apply_couplings(x)
    D = np.eye(mc.nX)
    for c in mc.couplings:  # evaluation order: the independent's row is final
        d, i = int(c.dependent), int(c.independent)
        D[d] = c.slope(xe[i]) * D[i]
    return D


@pytest.mark.parametrize("seed", range(6))
def test_coupled_jacobian_matches_central_differences(seed):
    m, mc, rng = _coupled_model(seed)
    assert [c.label for c in mc.couplings][-1] in ("chain", "line")  # chain after its source
    y = _random_measurement(m, rng)
    for x in (rng.normal(size=m.nX), rng.normal(size=m.nX) * 1e-6, rng.normal(size=m.nX) * 3):
        ev = evaluate_residuals(mc, y, x)
        assert_jacobian_matches_fd(lambda v: evaluate_residuals(mc, y, v, jacobian=False).residual[0],
                                   ev.jacobian[0], x, rtol=1e-6)
        # the pose is the uncoupled model's at the coupled values, whatever x holds there
        xe = mc.apply_couplings(x)
        ev_u = evaluate_residuals(m, y, xe)
        np.testing.assert_array_equal(ev.residual, ev_u.residual)
        np.testing.assert_array_equal(forward_kinematics(mc, x).p_world_segment,
                                      forward_kinematics(m, xe).p_world_segment)
        # exact chain rule: J_coupled(x) = J_uncoupled(xe) ∂xe/∂x, zero on the dependent columns
        for rot in ("additive", "manifold"):
            J = evaluate_residuals(mc, y, x, rotations=rot).jacobian[0]
            Ju = evaluate_residuals(m, y, xe, rotations=rot).jacobian[0]
            np.testing.assert_allclose(J, Ju @ _chain_rule(mc, x), rtol=1e-12, atol=1e-12)
            assert np.all(J[:, mc.coupled] == 0.0)


@pytest.mark.parametrize("seed", range(3))
def test_coupled_column_subsets_equal_full_jacobian(seed):
    """The bulk linearisation asks for some columns only (column_map): each equals the full
    Jacobian's column, including free entries that carry coupled effects from earlier
    segments."""
    m, mc, rng = _coupled_model(seed)
    k = kernel_arrays(mc)
    X = rng.normal(size=(4, mc.nX))
    Y = np.array([_random_measurement(m, rng) for _ in range(4)])
    Jfull = evaluate_residuals(mc, Y, X).jacobian
    roots = sorted({int(c.independent) for c in mc.couplings if not mc.coupled[int(c.independent)]})
    for cols in (np.array(roots), np.sort(rng.choice(mc.nX, 9, replace=False)),
                 np.flatnonzero(~mc.known)):
        cols = np.unique(np.concatenate([cols, roots[:1]]))
        col_of, col_end = column_map(mc, cols)
        _, _, J = batch_residuals(k, Y, X, True, (col_of, col_end))
        np.testing.assert_array_equal(J, Jfull[:, :, cols])


def test_filter_covariance_uses_the_coupled_jacobian():
    """Frame 1 of the Gauss-Newton filter: S = (P⁻¹ + Jᵀ V⁻¹ J)⁻¹ at its estimate, with J the
    (finite-difference-checked) coupled Jacobian; the dependent entries stay at x0."""
    m, mc, rng = _coupled_model(11)
    pr = compressed_priors(mc, 0.05, [1.0, 2.0], [0.0, 2.0], 0.3, 2.0)
    x_true = rng.normal(size=mc.nX) * 0.4
    sim = simulate(mc, 3, x_base=x_true, motion_std=0.2, dt=0.02, position_noise=0.05,
                   angle_noise=0.02, seed=rng)
    pr = Priors(x_true + 0.05 * rng.normal(size=mc.nX), pr.S0, pr.R, pr.V)
    out = run_filter(mc, sim.Y, pr, mode=3,
                     config=FilterConfig(max_iter=50, rotations="additive", gate=None))
    dep = np.flatnonzero(mc.coupled)
    np.testing.assert_array_equal(out.X[:, dep], np.broadcast_to(pr.x0[dep], (3, dep.size)))
    b = np.flatnonzero(~mc.known)
    J = evaluate_residuals(mc, sim.Y[0], out.X[0]).jacobian[0][:, b]
    P = (pr.S0 + pr.R)[np.ix_(b, b)]
    S = np.linalg.inv(np.linalg.inv(P) + J.T @ np.linalg.solve(pr.V, J))
    np.testing.assert_allclose(out.Err[0, b], np.sqrt(np.diag(S)), rtol=1e-8)
    # without the coupled columns (the independent entries' derivative through the couplings
    # left out) the covariance would differ: the test can tell
    Jx = evaluate_residuals(m, sim.Y[0], out.X[0]).jacobian[0][:, b]
    Sx = np.linalg.inv(np.linalg.inv(P) + Jx.T @ np.linalg.solve(pr.V, Jx))
    assert np.abs(np.sqrt(np.diag(Sx)) - out.Err[0, b]).max() > 1e-4


def test_smoother_gradient_of_coupled_model_matches_finite_differences():
    """The smoother's bulk linearisation: the gradient of its objective (information vector of
    the linearised graph) equals central differences of the objective."""
    m, mc, rng = _coupled_model(4)
    pr = compressed_priors(mc, 0.05, [1.0, 2.0], [0.0, 2.0], 0.3, 2.0)
    x_true = rng.normal(size=mc.nX) * 0.4
    sim = simulate(mc, 3, x_base=x_true, motion_std=0.2, dt=0.02, position_noise=0.05,
                   angle_noise=0.02, seed=rng)
    prob = GraphProblem.create(mc, [sim.Y], Priors(x_true, pr.S0, pr.R, pr.V), mode=3,
                               rotations="additive")
    assert not np.isin(np.flatnonzero(mc.coupled), np.concatenate([prob.p_idx, prob.w_idx])).any()
    Xp, w = prob.initial_values([sim.X_true])
    Xp = [Xp[0] + 0.1 * rng.normal(size=Xp[0].shape)]
    w = w + 0.1 * rng.normal(size=w.shape)
    _, eta = prob.linearize(Xp, w).hessian(prob.ordering())
    v0 = np.concatenate([Xp[0].ravel(), w])
    n = Xp[0].size

    def F(v):
        return np.array([prob.objective([v[:n].reshape(Xp[0].shape)], v[n:])])

    g = numerical_jacobian(F, v0, h=1e-6)[0]
    np.testing.assert_allclose(-np.asarray(eta, float), g, rtol=1e-6, atol=1e-6 * np.abs(g).max())


def test_gait_model_jacobian_matches_central_differences(data_dir):
    """The imported gait model (knee translations coupled to the knee angles) at a random pose:
    the whole residual Jacobian against central differences; the knee angle's column carries
    the splines' effect (it differs from the frozen model's)."""
    from mocap_graph.io import import_osim

    path = data_dir / "opensim_gait2354" / "subject01_simbody.osim"
    imp = import_osim(path)
    m = imp.model
    rng = np.random.default_rng(7)
    x = imp.x0.copy()
    free = m.free_time_varying_indices
    x[free] += rng.uniform(-0.6, 0.6, free.size)
    x[imp.coordinate("knee_angle_r").state_index] = -1.2
    y = rng.normal(size=m.nY)
    J = evaluate_residuals(m, y, x).jacobian[0]
    assert_jacobian_matches_fd(lambda v: evaluate_residuals(m, y, v, jacobian=False).residual[0], J, x,
                               rtol=1e-6)
    with pytest.warns(Warning):
        frozen = import_osim(path, couplings=False)
    names, q = imp.state_to_coordinates(x)
    xf = frozen.coordinates_to_state(names, q)
    # the same pose apart from the knee translations, the same residual rows
    assert frozen.model.residual_names == m.residual_names
    Jf = evaluate_residuals(frozen.model, y, xf).jacobian[0]
    knee, knee_f = imp.coordinate("knee_angle_r").state_index, frozen.coordinate("knee_angle_r").state_index
    assert np.abs(J[:, knee] - Jf[:, knee_f]).max() > 1e-3


@pytest.mark.parametrize("rotations", ["additive", "manifold"])
def test_custom_factor_graph_of_coupled_model_equals_bulk_linearisation(rotations):
    """GTSAM's linearisation of the CustomFactor graph equals the bulk one on a coupled model
    (the same check as tests/test_graph_factors.py, with couplings)."""
    from test_graph_factors import chart_transform, information

    from mocap_graph.graph.factors import build_nonlinear_graph

    m, mc, rng = _coupled_model(6)
    pr = compressed_priors(mc, 0.05, [1.0, 2.0], [0.0, 2.0], 0.3, 2.0)
    x_true = rng.normal(size=mc.nX) * 0.4
    sim = simulate(mc, 4, x_base=x_true, motion_std=0.2, dt=0.02, position_noise=0.05,
                   angle_noise=0.02, seed=rng)
    prob = GraphProblem.create(mc, [sim.Y], Priors(x_true, pr.S0, pr.R, pr.V), mode=3, rotations=rotations)
    Xp, w = prob.initial_values([sim.X_true])
    Xp = [Xp[0] + 0.1 * rng.normal(size=Xp[0].shape)]
    w = w + 0.1 * rng.normal(size=w.shape)
    graph, values = build_nonlinear_graph(prob, Xp, w)
    o = prob.ordering()
    T = chart_transform(prob, Xp, w)
    H1, g1 = information(graph.linearize(values), o)
    H2, g2 = information(prob.linearize(Xp, w), o)
    H2, g2 = T.T @ H2 @ T, T.T @ g2
    np.testing.assert_allclose(H1, H2, rtol=1e-10, atol=1e-10 * np.abs(H1).max())
    np.testing.assert_allclose(g1, g2, rtol=1e-10, atol=1e-10 * max(1, np.abs(g1).max()))
    assert graph.error(values) == pytest.approx(prob.objective(Xp, w), rel=1e-12)


def test_observability_of_a_coupled_hinge(load_ref):
    """The hand's seg9 hinge coupled to seg7's by a spline: seg9's angle is no longer a test-1
    parameter, and the null direction it absorbed (seg17's offset turned about seg9's axis) is
    gone, as for a locked hinge (tests/test_known.py); seg22's remains."""
    from mocap_graph.observability import observability

    hand = KinematicModel.from_segment_matrix(load_ref("ref_hand")["segment"])
    parms = np.random.default_rng(7).normal(0, 20, hand.nW)
    base = observability(hand, parms=parms, seed=11)
    assert base.full.dimension == 2
    f = _simm_spline(np.array([-2, -1, 0, 1, 2.0]), np.array([-1.5, -0.8, 0.1, 0.7, 1.6]))
    k = hand.with_couplings([Coupling("seg9.angle", "seg7.angle", f)])
    rep = observability(k, parms=parms, seed=11)
    assert "seg9.angle" not in rep.estimation.parameter_names
    assert len(rep.estimation.parameter_names) == hand.nP - 1
    assert rep.full.dimension == 1
    (d,) = rep.full.directions
    assert set(d.names) == {"seg22.offset.y", "seg22.offset.z"} and d.compensation_names == ("seg16.angle",)


# ----------------------------------------------------------------------------- model rules
def _small():
    return KinematicModel.from_segments([
        Segment("world", None), Segment("a", "world", "hinge", axis="z"),
        Segment("b", "a", "slide", axis="x", sensor="position"),
        Segment("c", "b", "rotation", sensor="quaternion"),
        Segment("d", "c", "hinge", axis="y", sensor="goniometer"),
        Segment("e", "d", "translation", category="constant", sensor="position")])


def test_coupling_rules_name_the_entries():
    m = _small()
    line = PiecewisePolynomial.polynomial([1.0, 0.0])
    with pytest.raises(ModelError, match=r"'c.rotvec.x'.*rotation joint"):
        m.with_couplings([Coupling("c.rotvec.x", "a.angle", line)])
    with pytest.raises(ModelError, match=r"'d.angle' carries a goniometer"):
        m.with_couplings([Coupling("d.angle", "a.angle", line)])
    with pytest.raises(ModelError, match="cycle"):
        m.with_couplings([Coupling("a.angle", "b.length.x", line), Coupling("b.length.x", "a.angle", line)])
    with pytest.raises(ModelError, match=r"'b.length.x' is already the dependent"):
        m.with_couplings([Coupling("b.length.x", "a.angle", line), Coupling("b.length.x", "e.offset.y", line)])
    with pytest.raises(ModelError, match="'nope' is not a state entry"):
        m.with_couplings([Coupling("nope", "a.angle", line)])
    with pytest.raises(ModelError, match="itself"):
        m.with_couplings([Coupling("a.angle", "a.angle", line)])


def test_dependent_entries_are_known_and_stay_known():
    m = _small()
    mc = m.with_couplings([Coupling("b.length.x", "a.angle", PiecewisePolynomial.polynomial([2.0, 1.0])),
                           Coupling("e.offset.z", "b.length.x", PiecewisePolynomial.polynomial([3.0, 0.0]))])
    dep = [m.state_index("b.length.x"), m.state_index("e.offset.z")]
    assert mc.coupled[dep].all() and mc.coupled.sum() == 2
    assert mc.known[dep].all() and not mc.active_mask(3)[dep].any()
    assert mc.unknown().known[dep].all() and mc.with_known(["e.offset.x"]).known.sum() == 3
    # the chain: e.offset.z = 3 (2 a + 1)
    x = np.zeros(mc.nX)
    x[m.state_index("a.angle")] = 0.25
    assert mc.apply_couplings(x)[dep].tolist() == [1.5, 4.5]
    # a new set of couplings replaces the old one
    assert mc.with_couplings([]).known.sum() == 0
