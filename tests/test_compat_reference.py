"""The seed functions reproduce the original toolbox's outputs (run under GNU Octave 7.3).

Tolerance, per the issue: max |ours - reference| <= 1e-6 * (1 + max |reference|) per output.
"""

from __future__ import annotations

import numpy as np
import pytest

from mocap_graph import compat

REFS = ["ref_example1", "ref_example2_rep1", "ref_example2_rep2", "ref_example2_rep3", "ref_hand"]


def assert_close_ref(name: str, ours, ref) -> None:
    ours = np.asarray(ours, float)
    ref = np.asarray(ref, float)
    assert ours.shape == ref.shape, f"{name}: shape {ours.shape}, reference {ref.shape}"
    nan_o, nan_r = np.isnan(ours), np.isnan(ref)
    assert np.array_equal(nan_o, nan_r), f"{name}: NaN pattern differs ({nan_o.sum()} vs {nan_r.sum()})"
    tol = 1e-6 * (1.0 + np.nanmax(np.abs(ref)))
    err = np.nanmax(np.abs(ours - ref))
    assert err <= tol, f"{name}: max difference {err:.3e} > {tol:.3e}"


def _scalar(d, k):
    return float(np.asarray(d[k]).ravel()[0])


@pytest.mark.parametrize("ref", REFS)
def test_prepare_reproduces_S_R_V(load_ref, ref):
    d = load_ref(ref)
    map_, info, S, R, V = compat.prepare(d["segment"], _scalar(d, "mode"), _scalar(d, "dt"), d["datS"],
                                         d["datR"], _scalar(d, "datV"), _scalar(d, "ratio"))
    np.testing.assert_array_equal(S, d["S"])
    np.testing.assert_array_equal(R, d["R"])
    np.testing.assert_array_equal(V, d["V"])
    assert (map_.nX, map_.nY, map_.nR) == (d["S"].shape[0], d["Y"].shape[0], d["V"].shape[0])
    assert map_.nP + map_.nW == map_.nX
    assert info.type.shape == info.spatial.shape == (map_.nX,)


@pytest.mark.parametrize("ref", REFS)
@pytest.mark.parametrize("method", ["gn", "ekf"])
def test_filters_reproduce_reference(load_ref, ref, method):
    d = load_ref(ref)
    map_, info, *_ = compat.prepare(d["segment"], _scalar(d, "mode"), _scalar(d, "dt"), d["datS"],
                                    d["datR"], _scalar(d, "datV"), _scalar(d, "ratio"))
    fn = compat.estimate if method == "gn" else compat.estimate_ekf
    X, Err, S, Res, Pred, Cost = fn(d["Y"], d["x0"], d["S"], d["segment"], map_, info, d["R"], d["V"])
    for name, ours in [("X", X), ("Err", Err), ("S", S), ("Res", Res), ("Pred", Pred), ("Cost", Cost)]:
        key = f"{name}_{method}"
        if key in d:
            assert_close_ref(key, ours, d[key])


@pytest.mark.parametrize("ref", ["ref_example2_rep1", "ref_example2_rep2", "ref_example2_rep3"])
def test_fixed_constants_rerun(load_ref, ref):
    """The paper's second pass: constants fixed at the first pass's values (mode 1)."""
    d = load_ref(ref)
    map1, info, *_ = compat.prepare(d["segment"], 1, _scalar(d, "dt"), d["datS"], d["datR"],
                                    _scalar(d, "datV"), _scalar(d, "ratio"))
    X, Err, *_ = compat.estimate(d["Y"], d["x1"], d["S1"], d["segment"], map1, info, d["R"], d["V"])
    assert_close_ref("X_fixed", X, d["X_fixed"])
    assert_close_ref("Err_fixed", Err, d["Err_fixed"])
    # The constants get no data term. S1 couples them to the time-varying entries, so (in the
    # original as here) they move once, in the first frame, through the prior's cross-covariance,
    # and stay put afterwards.
    w = map1.iW - 1
    assert np.ptp(X[w][:, 1:], axis=1).max() < 1e-7
    assert np.abs(X[w, 0] - d["x1"][w, 0]).max() < 1e-3


def test_hand_layout(load_ref):
    d = load_ref("ref_hand")
    map_, info, *_ = compat.prepare(d["segment"], 3, 1 / 66, [10, 50], [0, 50], 1, 1)
    assert map_.nX == 61 and map_.nP == 14 and map_.nW == 47
    hinges = np.flatnonzero((info.type == 1) & (info.spatial == 2)) + 1
    hinge_1d = [i for i in hinges if map_.model.joint[np.searchsorted(map_.model.x_start, i - 1, side="right") - 1] == 3]
    assert hinge_1d == [7, 8, 10, 12, 14, 15, 17, 19]


def test_residual_matches_reference_prediction(load_ref):
    """compat.residual at the reference's estimated state reproduces its residual/prediction."""
    d = load_ref("ref_hand")
    map_, *_ = compat.prepare(d["segment"], 3, 1 / 66, [10, 50], [0, 50], 1, 1)
    for t in (0, 500, 999):
        r, pred, J = compat.residual(d["Y"][:, t], d["X_gn"][:, t], d["segment"], map_)
        ok = ~np.isnan(d["Res_gn"][:, t])
        np.testing.assert_allclose(r[ok], d["Res_gn"][ok, t], atol=1e-8)
        assert J.shape == (map_.nR, map_.iA.size)
