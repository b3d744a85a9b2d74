"""IncrementalConfig(lag > 0) is unsupported on nonlinear models: the evidence (its filtered
constants drift from the Gauss-Newton filter's far beyond their standard errors on the
five-finger hand, while lag 0 is the filter) and the warning it gives."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import mocap_graph as mg
from mocap_graph.graph.incremental import IncrementalConfig, estimate_incremental


@pytest.fixture(scope="module")
def hand():
    setup, sim, pr = mg.simulate_five_finger_hand(150, seed=0, ratio=50.0)
    m = setup.model
    f = mg.gauss_newton_filter(m, sim.Y, pr, config=mg.FilterConfig(gate=None, warn=False))
    return m, sim, pr, f


def _drift(res, f, m) -> np.ndarray:
    """Per frame the largest |constant - filter's| / filter's standard error."""
    c = m.constant_indices
    return np.max(np.abs(res.filtered.X[:, c] - f.X[:, c]) / np.maximum(f.Err[:, c], 1e-12), axis=1)


def test_lag_zero_is_the_filter_and_does_not_warn(hand):
    m, sim, pr, f = hand
    with warnings.catch_warnings():
        warnings.simplefilter("error", mg.MocapGraphWarning)
        res = estimate_incremental(m, sim.Y, pr, config=IncrementalConfig(lag=0))
    assert _drift(res, f, m).max() < 1e-6


def test_lag_above_zero_warns_and_drifts_from_the_filter(hand):
    m, sim, pr, f = hand
    with pytest.warns(mg.MocapGraphWarning, match=r"lag=3\) is exact only for linear-Gaussian"):
        res = estimate_incremental(m, sim.Y, pr, config=IncrementalConfig(lag=3))
    assert _drift(res, f, m)[-1] > 5.0
