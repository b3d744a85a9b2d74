"""The lowest withheld-sample RMS ratio (smoother over filter) on a linear-Gaussian model
(``bench/withheld_bound.py``): its exact variances are the posterior's, its isolated-sample
formula is the steady state, and the package's filter and smoother reach the exact ratio."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def wb():
    spec = importlib.util.spec_from_file_location("withheld_bound", ROOT / "bench" / "withheld_bound.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _dense_posterior_variances(q, r, used, p_first):
    """Per-frame posterior variances of the scalar random walk from the dense information matrix:
    filter (frames up to t) and smoother (all frames)."""
    T = used.size
    H = np.zeros((T, T))
    H[0, 0] = 1.0 / p_first
    for t in range(1, T):
        H[t - 1:t + 1, t - 1:t + 1] += np.array([[1.0, -1.0], [-1.0, 1.0]]) / q
    H[np.diag_indices(T)] += np.where(used, 1.0 / r, 0.0)
    smoother = np.diag(np.linalg.inv(H))
    filt = np.empty(T)
    for t in range(T):  # the marginal of x_t given the samples of frames 0..t
        Ht = H[:t + 1, :t + 1].copy()
        if t + 1 < T:
            Ht[t, t] -= 1.0 / q  # the link to frame t+1 is not part of the first t+1 frames' model
        filt[t] = np.linalg.inv(Ht)[t, t]
    return filt, smoother


@pytest.mark.parametrize("q", [0.3, 1.0, 40.0])
def test_exact_variances_are_the_posteriors(wb, q):
    rng = np.random.default_rng(7)
    used = rng.random(12) > 0.35
    used[3:6] = False  # a gap
    Pp, Ps = wb.exact_errors(q, 1.3, used, p_first=2.0)
    filt, smoother = _dense_posterior_variances(q, 1.3, used, 2.0)
    assert np.allclose(Pp, filt, rtol=1e-12) and np.allclose(Ps, smoother, rtol=1e-12)


@pytest.mark.parametrize("q", [0.01, 1.0, 100.0])
def test_isolated_sample_is_the_steady_state(wb, q):
    used = np.ones(4001, bool)
    used[2000] = False
    Pp, Ps = wb.exact_errors(q, 1.0, used, p_first=q)
    exact = np.sqrt((1.0 + Ps[2000]) / (1.0 + Pp[2000]))
    assert exact == pytest.approx(wb.isolated_ratio(q, 1.0), rel=1e-9)
    assert exact > 1.0 / np.sqrt(2.0)


@pytest.mark.parametrize("q", [1.0, 100.0])
def test_filter_and_smoother_reach_the_exact_ratio(wb, q):
    # seeded simulation from the model: the measured RMS ratio and mean squared errors agree with
    # the exact expectations for the same mask. Measured over 3 seeds and 6 values of q/r: ratios
    # within 2.9%, mean squares within 5.5% — the Monte-Carlo spread of a mean over 2 000 samples
    # of 3 axes (relative SD 1.8%); the smoother's predictions equal a textbook RTS smoother's to
    # 2e-5 relative there. A smoother no better than the filter would give a ratio of 1.0
    row = wb.run_case(q, 1.0, 20000, seed=0)
    assert row["smoother_converged"]
    assert row["measured_ratio"] == pytest.approx(row["exact_ratio"], rel=0.04)
    assert row["filter_mse"] == pytest.approx(row["filter_mse_exact"], rel=0.08)
    assert row["smoother_mse"] == pytest.approx(row["smoother_mse_exact"], rel=0.08)
    # even far from the isolated-sample limit the exact ratio stays near 1/sqrt(2)
    assert row["exact_ratio"] > 0.69
