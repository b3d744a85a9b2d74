"""Results that say when they are unsure, and glitches that do not wreck them (the trust issue's
basic cases; the 30-trial study is bench/trust_study.py: it takes hours, so it is not a test)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

import mocap_graph as mg
from mocap_graph.errors import DataShapeError, OptionError
from mocap_graph.graph import SmootherConfig


def _rmse(est, sim, idx):
    return float(np.sqrt(np.mean((est.X[:, idx] - sim.X_true[:, idx]) ** 2)))


@pytest.fixture(scope="module")
def arm():
    arm, sim, pr = mg.simulate_three_link(300, seed=0)
    return arm.model, sim, pr


@pytest.fixture(scope="module")
def clean(arm):
    m, sim, pr = arm
    return mg.smooth(m, sim.Y, pr), mg.gauss_newton_filter(m, sim.Y, pr)


@pytest.mark.parametrize("size", [1e3, 1e6, 1e12])
def test_single_glitch_changes_nothing(arm, clean, size):
    """One marker sample moved by 1e3, 1e6 or 1e12 units: the default smoother's and filter's
    RMSE change by less than 10%, nothing raises, the sample is reported as an outlier; the
    plain Gaussian filter is wrecked (the contrast)."""
    m, sim, pr = arm
    tv = m.time_varying_indices
    Y = sim.Y.copy()
    Y[150, 0:3] += size
    with pytest.warns(mg.MocapGraphWarning, match="outliers"):
        s = mg.smooth(m, Y, pr)
    assert abs(_rmse(s.estimate, sim, tv) / _rmse(clean[0].estimate, sim, tv) - 1) < 0.1
    assert s.outliers[0][150, 0] and s.outliers[0].sum() <= 2 and s.converged
    with pytest.warns(mg.MocapGraphWarning, match="outliers"):
        f = mg.gauss_newton_filter(m, Y, pr)
    assert abs(_rmse(f, sim, tv) / _rmse(clean[1], sim, tv) - 1) < 0.1
    assert f.info["outliers"][150, 0]
    if size == 1e3:  # the original's filter follows the glitch
        plain = mg.gauss_newton_filter(m, Y, pr, config=mg.FilterConfig(gate=None, warn=False))
        assert _rmse(plain, sim, tv) > 5 * _rmse(clean[1], sim, tv)


def test_clean_data_has_no_outliers_and_no_warnings(arm, clean):
    s, f = clean
    assert not s.warnings and s.info["n_outliers"] == 0 and s.converged
    assert not f.info["warnings"] and not f.info["outliers"].any()
    assert s.stop_reason and math.isfinite(s.gradient_norm) and 0 < s.measurement_chi2 < 4
    assert s.start in ("filter", "two-pass", "reverse", "x0")


def test_wrong_hinge_axis_warns(arm):
    """Data from the arm, a model whose elbow hinge turns about the wrong axis: the fit is far
    worse than the noise model, and both estimators say so."""
    m, sim, pr = arm
    seg = m.to_segment_matrix().copy()
    elbow = [k for k in range(seg.shape[0]) if seg[k, 1] == 3 and seg[k, 3] == 2][0]
    seg[elbow, 3] = 3
    wrong = mg.KinematicModel.from_segment_matrix(seg, names=list(m.names))
    with pytest.warns(mg.MocapGraphWarning, match="far worse than the noise model"):
        s = mg.smooth(wrong, sim.Y, pr, config=SmootherConfig(outliers=None))
    assert s.measurement_chi2 > 4
    with pytest.warns(mg.MocapGraphWarning, match="far worse than the noise model"):
        mg.gauss_newton_filter(wrong, sim.Y, pr)


def test_not_converged_warns(arm):
    m, sim, pr = arm
    with pytest.warns(mg.MocapGraphWarning, match="did not converge"):
        s = mg.smooth(m, sim.Y, pr, config=SmootherConfig(max_iter=1, init="x0"))
    assert not s.converged and s.stop_reason == "iteration cap"


def test_nan_in_X_init_is_an_error(arm):
    m, sim, pr = arm
    X = sim.X_true.copy()
    X[17, 2] = np.nan
    with pytest.raises(DataShapeError, match=r"frame 17"):
        mg.smooth(m, sim.Y, pr, X_init=X)
    with pytest.raises(DataShapeError, match="shape"):
        mg.smooth(m, sim.Y, pr, X_init=X[:-1])


@pytest.mark.parametrize("field,value", [("rel_tol", float("nan")), ("rel_tol", -1.0),
                                         ("max_iter", -1), ("max_iter", 2.5),
                                         ("divergence_chi2", 0.0), ("divergence_chi2", float("inf")),
                                         ("max_halvings", -3), ("init", "bogus")])
def test_config_rejects_bad_numbers(field, value):
    with pytest.raises(OptionError, match=field if field != "init" else "init"):
        SmootherConfig(**{field: value})


@pytest.mark.parametrize("kw", [dict(tail=0.0), dict(tail=float("nan")), dict(huber_scale=-1.0),
                                dict(max_rounds=0)])
def test_outlier_rule_rejects_bad_numbers(kw):
    with pytest.raises(OptionError):
        mg.graph.smoother.OutlierRejection(**kw)


def test_filter_gate_option_checked():
    with pytest.raises(OptionError, match="gate"):
        mg.FilterConfig(gate=2.0)


def test_every_sample_kept_without_rejection(arm):
    m, sim, pr = arm
    Y = sim.Y.copy()
    Y[150, 0:3] += 1e3
    s = mg.smooth(m, Y, pr, config=dataclasses.replace(SmootherConfig(), outliers=None, warn=False))
    assert s.info["n_outliers"] == 0 and not s.outliers[0].any()


def test_gate_median_is_numpys():
    """The filters' gate takes the median of a sensor's recent innovations with a small compiled
    insertion sort (numba's general median costs seconds of first-run compilation): the same
    number as ``np.median`` for every window length the gate uses, with ties and both parities."""
    from mocap_graph.filters import _GATE_WINDOW, _median_of_first

    rng = np.random.default_rng(3)
    for k in range(1, _GATE_WINDOW + 1):
        for a in (rng.chisquare(3, _GATE_WINDOW), np.round(rng.normal(size=_GATE_WINDOW), 1)):
            assert _median_of_first(a, k) == np.median(a[:k])


def test_rms_residual_of_a_sensor_never_seen_is_nan_without_a_warning(arm):
    """A marker missing from a whole trial is normal input: its rows' RMS is NaN, quietly; the
    other rows are the RMS over the frames where they were observed."""
    import warnings

    m, sim, pr = arm
    a, b = m.sensor_names().index("upper_marker"), m.sensor_names().index("hand_marker")
    Y = sim.Y.copy()
    Y[:, m.sensor_y_rows(a)] = np.nan  # one marker never seen
    Y[::2, m.sensor_y_rows(b)] = np.nan  # the other every other frame
    est = mg.gauss_newton_filter(m, Y, pr)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        rms = est.rms_residual()
    ra, rb = slice(m.r_start[a], m.r_start[a] + 3), slice(m.r_start[b], m.r_start[b] + 3)
    assert np.all(np.isnan(rms[ra])) and np.all(np.isfinite(rms[rb]))
    r = est.residual[1::2, rb]
    assert np.allclose(rms[rb], np.sqrt(np.mean(r**2, axis=0)))


def test_a_constant_far_from_its_prior_mean_is_named(arm, clean):
    """The prior-data conflict check: with the prior mean of ``hand_marker.length.x`` put 5 prior
    standard deviations (15) below the truth, which the markers determine to 0.1, the answer goes
    to the data and the smoother names that constant, alone, with its distance
    ``(W - μ) / sd`` (diagonal prior: computed here by hand); with the family's own prior (every
    constant within 1.4 prior standard deviations) nothing is named; ``inf`` turns it off."""
    m, sim, pr = arm
    assert clean[0].info["prior_conflict"] == []
    assert max(abs(z) for z in clean[0].info["constants_prior_z"].values()) < 2.0
    j = m.state_names.index("hand_marker.length.x")
    x0 = pr.x0.copy()
    x0[j] = sim.X_true[0, j] - 5 * math.sqrt(pr.S0[j, j])
    bad = dataclasses.replace(pr, x0=x0)
    with pytest.warns(mg.MocapGraphWarning, match=r"hand_marker\.length\.x \+[45]\.\d"):
        res = mg.smooth(m, sim.Y, bad)
    assert res.info["prior_conflict"] == ["hand_marker.length.x"]
    z = res.info["constants_prior_z"]["hand_marker.length.x"]
    assert z == pytest.approx((res.estimate.X[0, j] - x0[j]) / math.sqrt(pr.S0[j, j]), rel=1e-9)
    assert abs(res.estimate.X[0, j] - sim.X_true[0, j]) < 0.5  # the data won
    off = mg.smooth(m, sim.Y, bad, config=SmootherConfig(prior_conflict_z=math.inf, warn=False))
    assert off.info["prior_conflict"] == [] and not any("prior standard" in w for w in off.warnings)
    for v in (math.nan, -1.0, 0.0):
        with pytest.raises(OptionError, match="prior_conflict_z"):
            SmootherConfig(prior_conflict_z=v)


def test_trust_study_parts_merge_into_the_whole_study_and_report_the_noise_floor(tmp_path, capsys):
    """``bench/trust_study.py --first-seed`` parts joined by ``--merge`` give the rows and the
    acceptance lines of one run over the same seeds; parts of different studies, a repeated seed
    and a part holding an outlier study are refused (naming the file). Every row carries the
    noise-free truth's errors at the withheld samples: with 1 mm per axis their RMS is the
    noise floor sqrt(3) mm (a seeded draw of ~10% of 40 x 21 samples: within 25%)."""
    import json
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "bench"))
    import trust_study as ts

    common = ["--frames", "40", "--settings", "ratio50", "--calibrated", "--no-outliers"]
    whole, p0, p1 = (str(tmp_path / f) for f in ("whole.json", "p0.json", "p1.json"))
    ts.main(common + ["--trials", "2", "--out", whole])
    ts.main(common + ["--trials", "1", "--first-seed", "1", "--out", p1])
    ts.main(common + ["--trials", "1", "--first-seed", "0", "--out", p0])
    merged = ts.main(["--merge", p1, p0, "--out", str(tmp_path / "merged.json")])
    ref = json.loads(Path(whole).read_text())
    keys = ("seed", "setting", "smoother_objective", "filter_objective", "filter_rms", "smoother_rms",
            "oracle_rms", "oracle_rms_ratio", "iterations", "converged")
    assert [{k: r[k] for k in keys} for r in merged["trust"]["rows"]] == \
        [{k: r[k] for k in keys} for r in ref["trust"]["rows"]]
    assert [(c["check"], c["holds"], c["measured"]) for c in merged["acceptance"]] == \
        [(c["check"], c["holds"], c["measured"]) for c in ref["acceptance"]]
    assert merged["settings"]["seeds"] == [0, 1] and merged["settings"]["calibrated"] is True
    for r in ref["trust"]["rows"]:
        assert r["noise"] == 1.0 and r["calibrated"] is True
        assert r["oracle_rms"] == pytest.approx(math.sqrt(3.0), rel=0.25)
        assert r["oracle_rms_ratio"] == pytest.approx(r["oracle_rms"] / r["filter_rms"])
    assert any("the floor" in c["measured"] for c in ref["acceptance"])
    with pytest.raises(ValueError, match="seed 0 is also in"):
        ts.merge_studies([p0, whole])
    other = tmp_path / "other.json"
    rep = json.loads(Path(p1).read_text())
    rep["settings"]["noise"] = 0.5
    other.write_text(json.dumps(rep))
    with pytest.raises(ValueError, match="other.json.*settings.noise"):
        ts.merge_studies([p0, str(other)])
    rep["settings"]["noise"] = 1.0
    rep["outliers"] = {"rows": []}
    other.write_text(json.dumps(rep))
    with pytest.raises(ValueError, match="outlier study"):
        ts.merge_studies([p0, str(other)])
    with pytest.raises(SystemExit):  # argparse: the message names --merge and the file
        ts.main(["--merge", p0, str(tmp_path / "missing.json"), "--out", str(tmp_path / "x.json")])
    assert "--merge" in capsys.readouterr().err


def test_constants_bound_uses_the_studys_samples_and_a_calibrated_model():
    """``bench/constants_bound.py``: the smoother told the true constants is compared with the
    trust study's estimating filter on the study's own withheld samples (the same mask and data
    as ``trust_study.run_trial`` for that seed), with every constant known in its model and none
    in the filter's; its predictions are better than that filter's and worse than the noise-free
    truth's (seeded; 150 frames, ratio 50)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "bench"))
    import constants_bound as cb
    import trust_study as ts
    from mocap_graph import validation as val

    row = cb.run_trial(3, "ratio50", 150)
    m, sim, priors = ts.trial_data(3, 50.0, 150)
    Y_train, mask = ts.training_data(3, m, sim)
    assert row["withheld"] == int(mask.sum()) > 0
    assert row["constants_known_model"] == 0 and row["constants_estimated"] == m.constant_indices.size > 0
    f = mg.gauss_newton_filter(m, Y_train, priors)
    assert row["filter_rms"] == pytest.approx(val.prediction_errors(f, sim.Y, mask).rms, rel=1e-12)
    assert row["oracle_rms"] < row["known_smoother_rms"] < row["filter_rms"]
    for who, short in (("known_smoother", "known"), ("known_filter", "known_filter"), ("oracle", "oracle")):
        for k in ("rms", "median", "p99"):
            assert row[f"{short}_{k}_ratio"] == pytest.approx(row[f"{who}_{k}"] / row[f"filter_{k}"])
    lines = cb.summary([row], ("ratio50",))
    assert lines[0]["trials"] == 1 and lines[0]["known_rms_ratio_median"] == row["known_rms_ratio"]


def test_constants_bound_parts_merge_into_the_whole_run(tmp_path):
    """``bench/constants_bound.py --first-seed`` parts joined by ``--merge`` give the rows and the
    summary of one run over the same seeds; a repeated seed or other frames are refused, naming
    the file."""
    import json
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "bench"))
    import constants_bound as cb

    common = ["--frames", "40", "--settings", "ratio50"]
    whole, p0, p1 = (str(tmp_path / f) for f in ("whole.json", "p0.json", "p1.json"))
    ref = cb.main(common + ["--trials", "2", "--out", whole])
    cb.main(common + ["--trials", "1", "--first-seed", "1", "--out", p1])
    cb.main(common + ["--trials", "1", "--first-seed", "0", "--out", p0])
    merged = cb.main(["--merge", p1, p0, "--out", str(tmp_path / "merged.json")])
    keys = ("seed", "setting", "filter_rms", "known_smoother_rms", "oracle_rms", "known_rms_ratio")
    assert [{k: r[k] for k in keys} for r in merged["rows"]] == [{k: r[k] for k in keys} for r in ref["rows"]]
    assert merged["summary"] == ref["summary"] and merged["settings"]["seeds"] == [0, 1]
    with pytest.raises(ValueError, match="seed 0 is also in"):
        cb.merge([p0, whole])
    rep = json.loads(Path(p1).read_text())
    rep["settings"]["frames"] = 41
    other = tmp_path / "other.json"
    other.write_text(json.dumps(rep))
    with pytest.raises(ValueError, match="other.json.*settings.frames"):
        cb.merge([p0, str(other)])
