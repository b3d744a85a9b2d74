"""Property-based tests of the estimators' contract (issue 12), with Hypothesis (derandomized,
few examples: the whole file runs in about a minute).

- Random valid trees (every joint, sensor, axis and category: the tree strategy of
  tests/test_observability_oracle.py) with simulated data and random gaps (NaN samples and whole
  missing stretches): the Gauss-Newton filter, the EKF and the smoother return finite states and
  standard errors, or say why not with a :class:`~mocap_graph.errors.MocapGraphWarning`.
- Random invalid segment matrices, measurement shapes, covariances and options: the only
  exceptions are ``mocap_graph.errors`` ones (never a bare ``ValueError``, ``IndexError``,
  ``TypeError`` or ``LinAlgError``).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_observability_oracle import segment_matrices

import mocap_graph as mg
from mocap_graph.errors import MocapGraphError, MocapGraphWarning
from mocap_graph.filters import FilterConfig
from mocap_graph.graph.factors import RobustLoss
from mocap_graph.model import KinematicModel
from mocap_graph.priors import Priors, check_priors, compressed_priors
from mocap_graph.residuals import check_measurements

FEW = settings(max_examples=10, deadline=None, derandomize=True, database=None,
               suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def _trial(segment: np.ndarray, seed: int, n_frames: int, gaps: float):
    """Model, measurements with gaps, priors of a random tree (compressed priors around the
    truth's constants, time-varying prior mean zero)."""
    model = KinematicModel.from_segment_matrix(segment)
    rng = np.random.default_rng(seed)
    x_base = np.where(model.state_spatial == 1, rng.uniform(-2, 2, model.nX), rng.uniform(-0.5, 0.5, model.nX))
    sim = mg.simulate(model, n_frames, x_base=x_base, motion_std=0.3, dt=0.05, position_noise=0.05,
                      angle_noise=0.01, missing_fraction=gaps, seed=rng)
    Y = sim.Y.copy()
    if n_frames > 6 and model.n_sensors:  # a whole stretch of one sensor missing
        s = int(rng.integers(model.n_sensors))
        a = int(rng.integers(0, n_frames - 4))
        Y[a:a + 4, model.sensor_y_rows(s)] = np.nan
    x0 = np.where(model.state_type == mg.Category.CONSTANT, x_base, 0.0)
    pr = compressed_priors(model, 0.05, [1.0, 3.0], [0.0, 3.0], 0.05, 5.0, x0=x0)
    return model, Y, pr


def _finite_or_warned(X: np.ndarray, Err: np.ndarray, caught: list) -> None:
    warned = any(issubclass(w.category, MocapGraphWarning) for w in caught)
    ok = bool(np.all(np.isfinite(X)) and np.all(np.isfinite(Err)))
    assert ok or warned, "non-finite result without a MocapGraphWarning"
    assert not any(issubclass(w.category, RuntimeWarning) for w in caught), \
        [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]


@FEW
@given(segment_matrices(max_segments=6), st.integers(0, 2**31 - 1), st.integers(2, 25),
       st.sampled_from([0.0, 0.1, 0.4]), st.booleans(), st.sampled_from(["manifold", "additive"]))
def test_filters_on_random_trees_give_finite_results_or_warn(segment, seed, n_frames, gaps, ekf, rotations):
    model, Y, pr = _trial(segment, seed, n_frames, gaps)
    run = mg.extended_kalman_filter if ekf else mg.gauss_newton_filter
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        est = run(model, Y, pr, config=FilterConfig(rotations=rotations))
    assert est.X.shape == (n_frames, model.nX)
    _finite_or_warned(est.X, est.Err, caught)


@settings(FEW, max_examples=6)
@given(segment_matrices(max_segments=5), st.integers(0, 2**31 - 1), st.integers(2, 15),
       st.sampled_from([0.0, 0.2]))
def test_smoother_on_random_trees_gives_finite_results_or_warns(segment, seed, n_frames, gaps):
    model, Y, pr = _trial(segment, seed, n_frames, gaps)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            res = mg.smooth(model, Y, pr, config=mg.SmootherConfig(max_iter=30))
    except MocapGraphError as exc:
        # the smoother refuses a constants-only R or a zero prior variance by name (documented);
        # nothing else is acceptable
        assert "positive definite" in str(exc) or "must be zero on the constants" in str(exc), str(exc)
        return
    est = res.estimates[0]
    assert est.X.shape == (n_frames, model.nX)
    _finite_or_warned(est.X, est.Err, caught)


# ------------------------------------------------------------------------------ invalid inputs
def _only_library_errors(f, *args, **kwargs):
    """Call ``f``; an exception other than a MocapGraphError fails the test."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return f(*args, **kwargs)
    except MocapGraphError:
        return None


cells = st.one_of(st.integers(-3, 9), st.sampled_from([np.nan, np.inf, 0.5, -1.5, 1e9]))


@FEW
@given(st.integers(0, 7), st.integers(0, 7), st.data())
def test_random_segment_matrices_raise_only_model_errors(rows, cols, data):
    seg = np.array(data.draw(st.lists(st.lists(cells, min_size=cols, max_size=cols),
                                      min_size=rows, max_size=rows)), dtype=float).reshape(rows, cols)
    m = _only_library_errors(KinematicModel.from_segment_matrix, seg)
    if m is not None:
        assert m.nX >= 0 and m.nY == sum(m.sensor_y_rows(i).stop - m.sensor_y_rows(i).start
                                         for i in range(m.n_sensors))


@pytest.fixture(scope="module")
def arm():
    setup, sim, pr = mg.simulate_three_link(12, 0)
    return setup.model, sim.Y, pr


shapes = st.lists(st.integers(0, 16), min_size=0, max_size=3)
fills = st.sampled_from([0.0, np.nan, np.inf, 1j, "x", None])


@settings(FEW, max_examples=25)
@given(shapes, fills, st.integers(0, 1))
def test_random_measurement_shapes_raise_only_data_errors(arm, shape, fill, axis):
    model, Y, pr = arm
    a = np.full(shape, 0.0, dtype=object if fill in ("x", None) else (complex if fill == 1j else float))
    if a.size:
        a.flat[0] = fill
    _only_library_errors(check_measurements, model, a, frames_axis=axis)
    if len(shape) == 2 and shape[1] == model.nY:
        _only_library_errors(mg.gauss_newton_filter, model, a, pr)


matrices = st.one_of(
    st.sampled_from(["indefinite", "nan", "asymmetric", "complex", "wrong-shape", "vector",
                     "negative-diagonal", "singular", "strings", "scalar", "huge", "zero"]))


def _bad(kind: str, M: np.ndarray):
    M = np.array(M, dtype=float)
    n = M.shape[0]
    if kind == "indefinite" and n > 1:
        M[0, 1] = M[1, 0] = 3 * np.sqrt(M[0, 0] * M[1, 1]) + 1
    elif kind == "nan":
        M[-1, -1] = np.nan
    elif kind == "asymmetric" and n > 1:
        M[0, 1] += 1.0
    elif kind == "complex":
        return M + 1j
    elif kind == "wrong-shape":
        return M[:-1]
    elif kind == "vector":
        return np.diag(M)[:-1]
    elif kind == "negative-diagonal":
        M[0, 0] = -1.0
    elif kind == "singular" and n > 1:
        M[0, 1] = M[1, 0] = np.sqrt(M[0, 0] * M[1, 1])
    elif kind == "strings":
        return np.array([["a"] * n] * n)
    elif kind == "scalar":
        return 1.0
    elif kind == "huge":
        return np.where(M != 0, 1e300, 0.0)  # finite, but its square overflows
    elif kind == "zero":
        return np.zeros_like(M)
    return M


@settings(FEW, max_examples=30)
@given(st.sampled_from(["S0", "R", "V", "x0"]), matrices, st.sampled_from(["check", "gn", "ekf", "smooth"]))
def test_random_invalid_covariances_raise_only_library_errors(arm, which, kind, call):
    model, Y, pr = arm
    parts = {"x0": pr.x0, "S0": pr.S0, "R": pr.R, "V": pr.V}
    if which == "x0":
        bad = {"nan": np.full(model.nX, np.nan), "complex": pr.x0 + 1j, "wrong-shape": pr.x0[:-1],
               "strings": np.array(["a"] * model.nX)}.get(kind, pr.x0)
    else:
        bad = _bad(kind, parts[which])
    parts[which] = bad
    p = Priors(parts["x0"], parts["S0"], parts["R"], parts["V"])
    f = {"check": lambda: check_priors(model, p),
         "gn": lambda: mg.gauss_newton_filter(model, Y, p),
         "ekf": lambda: mg.extended_kalman_filter(model, Y, p),
         "smooth": lambda: mg.smooth(model, Y, p, config=mg.SmootherConfig(max_iter=5))}[call]
    _only_library_errors(f)


option_values = st.one_of(st.sampled_from([-1, 0, 1, 2, 0.5, -0.5, 1e9, np.nan, np.inf, True, None, "x",
                                           "huber", "manifold", (1,)]),
                          st.floats(allow_nan=True, allow_infinity=True))


@settings(FEW, max_examples=40)
@given(st.sampled_from(["FilterConfig", "RobustLoss", "SmootherConfig", "IncrementalConfig"]), st.data())
def test_random_options_raise_only_option_errors(cls_name, data):
    cls = {"FilterConfig": FilterConfig, "RobustLoss": RobustLoss, "SmootherConfig": mg.SmootherConfig,
           "IncrementalConfig": mg.IncrementalConfig}[cls_name]
    fields = [f for f in cls.__dataclass_fields__ if not f.startswith("_")]
    name = data.draw(st.sampled_from(fields))
    value = data.draw(option_values)
    _only_library_errors(cls, **{name: value})
