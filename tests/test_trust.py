"""Acceptance of the trustworthy smoother on the synthetic five-finger hand (issue 9).

N_TRIALS seeded trials of :func:`mocap_graph.simulate_five_finger_hand` (N_FRAMES frames at
100 Hz, 21 markers, 1 mm noise, constants initialised with calibration error), 10% of the marker
samples withheld at random; per trial and setting the Gauss-Newton filter and the default
smoother on the rest (``bench/trust_study.py``'s :func:`run_trial`, the same code the study
runs). Settings: ``ratio50`` (the original's hand settings at 100 Hz with ratio 50) and
``original`` (ratio 1: the prior lets angles jump by radians per frame).

- every trial converges within the iteration cap, and the smoother's objective is at most
  that of the filter's trajectory in the same graph (both settings);
- ratio 50: withheld-sample RMS of the smoother below the filter's on every trial, median ratio
  at most 0.7;
- original: withheld-sample median of the smoother at most the filter's on at least 90% of the
  trials (27 of 30), 99th percentile at most 1.5x the filter's on every trial.

The full size (30 x 1 000) is the acceptance; it takes tens of minutes on 2 cores.
"""

from __future__ import annotations

import importlib.util
import math
import statistics
import sys
from pathlib import Path

import pytest

N_TRIALS = 30
N_FRAMES = 1000

_BENCH = Path(__file__).resolve().parent.parent / "bench" / "trust_study.py"
_spec = importlib.util.spec_from_file_location("trust_study", _BENCH)
assert _spec is not None and _spec.loader is not None
trust_study = importlib.util.module_from_spec(_spec)
sys.modules.setdefault("trust_study", trust_study)
_spec.loader.exec_module(trust_study)

_CACHE: dict[tuple[int, str], dict] = {}


def _trial(seed: int, setting: str) -> dict:
    key = (seed, setting)
    if key not in _CACHE:
        _CACHE[key] = trust_study.run_trial(seed, setting, N_FRAMES)
    return _CACHE[key]


SEEDS = list(range(N_TRIALS))


@pytest.mark.parametrize("setting", ["ratio50", "original"])
@pytest.mark.parametrize("seed", SEEDS)
def test_converges_and_objective_at_most_filter(seed, setting):
    r = _trial(seed, setting)
    assert r["converged"], f"seed {seed} ({setting}): not converged in {r['iterations']} iterations ({r['stop_reason']})"
    assert r["smoother_objective"] <= r["filter_objective"], (
        f"seed {seed} ({setting}): smoother objective {r['smoother_objective']:.6g} > filter's "
        f"{r['filter_objective']:.6g}")


@pytest.mark.parametrize("seed", SEEDS)
def test_ratio50_withheld_rms_below_filter(seed):
    r = _trial(seed, "ratio50")
    assert r["smoother_rms"] < r["filter_rms"], (
        f"seed {seed}: withheld-sample RMS smoother {r['smoother_rms']:.4g} mm, filter {r['filter_rms']:.4g} mm")


def test_ratio50_median_rms_ratio():
    ratios = [_trial(s, "ratio50")["rms_ratio"] for s in SEEDS]
    assert statistics.median(ratios) <= 0.7, f"median smoother/filter RMS ratio {statistics.median(ratios):.3g}"


def test_original_median_error_at_most_filter_on_most_trials():
    rows = [_trial(s, "original") for s in SEEDS]
    k = sum(r["smoother_median"] <= r["filter_median"] for r in rows)
    need = math.ceil(0.9 * N_TRIALS)
    assert k >= need, f"smoother median <= filter median on {k} of {N_TRIALS} trials (need {need}); " \
                      f"ratios {[round(r['median_ratio'], 3) for r in rows]}"


@pytest.mark.parametrize("seed", SEEDS)
def test_original_p99_at_most_1_5x_filter(seed):
    r = _trial(seed, "original")
    assert r["smoother_p99"] <= 1.5 * r["filter_p99"], (
        f"seed {seed}: 99th percentile smoother {r['smoother_p99']:.4g} mm, filter {r['filter_p99']:.4g} mm")
