"""The next block linearised in a second thread (mocap_graph.graph.overlap) and the chains filled
straight from GTSAM's Bayes nets (marginals.ChainBuilder): the same numbers as the serial path."""

from __future__ import annotations

import threading

import gtsam
import numpy as np
import pytest

import mocap_graph as mg
from mocap_graph.graph import smoother as S
from mocap_graph.graph.factors import W_KEY, GraphProblem
from mocap_graph.graph.marginals import ChainBuilder, chain_from_blocks, conditionals_of
from mocap_graph._signals import Cancelled, raise_if_cancelled
from mocap_graph.graph.overlap import Memo, in_background, prefetched


def _workers() -> int:
    return sum(t.name.startswith(("mocap_graph-prefetch", "mocap_graph-background")) for t in threading.enumerate())


def test_prefetched_keeps_order_runs_ahead_and_raises_where_the_failing_call_is():
    seen = []

    def call(k):
        def f():
            seen.append((k, threading.current_thread() is threading.main_thread()))
            return k * k
        return f

    assert list(prefetched([call(k) for k in range(6)])) == [0, 1, 4, 9, 16, 25]
    assert sorted(k for k, _ in seen) == list(range(6))
    on_main = dict(seen)
    assert on_main[0] and not any(on_main[k] for k in range(1, 6))  # the first in the caller's thread
    seen.clear()
    assert list(prefetched([call(k) for k in range(4)], enabled=False)) == [0, 1, 4, 9]
    assert all(m for _, m in seen)
    assert list(prefetched([])) == []

    def boom():
        raise ValueError("block 3 failed")

    got = []
    with pytest.raises(ValueError, match="block 3 failed"):
        for r in prefetched([call(1), call(2), boom, call(4)]):
            got.append(r)
    assert got == [1, 4]  # the results before the failing call were delivered
    assert _workers() == 0


def test_prefetched_stops_its_worker_when_the_caller_stops_early():
    gen = prefetched([(lambda k=k: k) for k in range(10)])
    assert next(gen) == 0 and next(gen) == 1
    gen.close()  # as when the caller raises (an error, Ctrl-C) in the middle
    assert _workers() == 0


@pytest.fixture(scope="module")
def hand():
    setup, sim, pr = mg.simulate_five_finger_hand(40, seed=2, ratio=5.0)
    Y = sim.Y.copy()
    Y[9:13, 3:9] = np.nan
    p = GraphProblem.create(setup.model, [Y], pr)
    rng = np.random.default_rng(1)
    Xp = [sim.X_true[:, p.p_idx] + 0.02 * rng.standard_normal((Y.shape[0], p.nPa))]
    w = sim.X_true[0, p.w_idx] + 0.3 * rng.standard_normal(p.nWa)
    return p, Xp, w


def test_solve_with_overlap_is_bit_for_bit_the_serial_solve(hand):
    p, Xp, w = hand
    lam = np.zeros(Xp[0].shape[0])
    lam[[2, 7, 8, 30]] = [0.5, 2.0, 1.0, 0.1]
    for damping in (None, [lam]):
        a = S.solve_linear(p, Xp, w, chunk=7, damping=damping, overlap=True)  # six chunks
        b = S.solve_linear(p, Xp, w, chunk=7, damping=damping, overlap=False)
        assert np.array_equal(a[0][0], b[0][0]) and np.array_equal(a[1], b[1])
        for name in ("R", "S", "U", "d"):
            assert np.array_equal(getattr(a[2][0], name), getattr(b[2][0], name))
        assert np.array_equal(a[3], b[3])
    # pieces of 3 frames within the chunks of 7: the same factors in the same order
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(S, "PIECE", 3)
        kept: list = []
        c = S.solve_linear(p, Xp, w, chunk=7, damping=[lam], keep=kept)
    d = S.solve_linear(p, Xp, w, chunk=7, damping=[lam])
    assert np.array_equal(c[0][0], d[0][0]) and np.array_equal(c[1], d[1])
    assert np.array_equal(c[2][0].R, d[2][0].R) and np.array_equal(c[2][0].U, d[2][0].U)
    starts = [fb.start for fb in kept[0]]
    stops = [fb.stop for fb in kept[0]]
    assert starts[0] == 0 and stops[-1] == Xp[0].shape[0] and starts[1:] == stops[:-1]  # a partition
    assert max(b - a for a, b in zip(starts, stops)) <= 3
    # and chunking does not change the step (one chunk against six)
    one = S.solve_linear(p, Xp, w, chunk=1000)
    six = S.solve_linear(p, Xp, w, chunk=7)
    assert np.allclose(one[0][0], six[0][0], rtol=1e-9, atol=1e-12)


def test_chain_builder_reads_the_bayes_net_as_the_blocks_do(hand):
    # [R S d] from augmentedJacobianUnweighted() against R(), S(), d() block by block, with the
    # constants as a separator (U) and the next frame (S)
    p, Xp, w = hand
    keys = p.frame_keys(0)
    T = len(keys)
    g = gtsam.GaussianFactorGraph()
    for f in p.frame_factors(0, Xp[0], w, 0, T):
        g.add(f)
    o = gtsam.Ordering()
    for k in keys:
        o.push_back(int(k))
    bn, _ = g.eliminatePartialSequential(o)
    dims = {int(k): p.nPa for k in keys}
    dims[W_KEY] = p.nWa
    ref = chain_from_blocks(conditionals_of(bn, dims), keys, p.nPa, W_KEY, p.nWa)
    b = ChainBuilder(keys, p.nPa, W_KEY, p.nWa)
    b.add_bayes_net(bn)
    got = b.chain()
    assert np.abs(ref.U).max() > 0 and np.abs(ref.S).max() > 0  # both kinds of separator present
    for name in ("R", "S", "U", "d"):
        assert np.array_equal(getattr(got, name), getattr(ref, name)), name


def test_smoother_results_do_not_depend_on_overlap(monkeypatch):
    # 1 500 frames: two chunks of S.CHUNK; three iterations of one descent are enough to compare
    import mocap_graph.graph.overlap as OV

    pools = []

    class Counting(OV.ThreadPoolExecutor):
        def __init__(self, *args, **kwargs):
            pools.append(1)
            super().__init__(*args, **kwargs)

    monkeypatch.setattr(OV, "ThreadPoolExecutor", Counting)
    assert S.CHUNK < 1500
    setup, sim, pr = mg.simulate_five_finger_hand(1500, seed=5, ratio=20.0)
    a = mg.smooth(setup.model, sim.Y, pr, config=S.SmootherConfig(max_iter=3, warn=False, init="two-pass", restart=False, outliers=None))
    n_on = len(pools)
    b = mg.smooth(setup.model, sim.Y, pr, config=S.SmootherConfig(max_iter=3, warn=False, init="two-pass", restart=False, outliers=None, overlap=False))
    assert n_on > 0 and len(pools) == n_on  # overlap=False: no second thread anywhere
    assert a.objective == b.objective and len(a.history) == len(b.history)
    assert np.array_equal(a.estimate.X, b.estimate.X) and np.array_equal(a.estimate.Err, b.estimate.Err)


def test_in_background_returns_the_result_and_stops_the_worker_when_the_caller_raises():
    with in_background(lambda: threading.current_thread().name) as fut:
        assert fut.result().startswith("mocap_graph-background")
    with in_background(lambda: threading.current_thread().name, enabled=False) as fut:
        assert fut.result() == threading.current_thread().name
    started, stopped = threading.Event(), threading.Event()

    def endless():
        started.set()
        try:
            while True:  # as the filters' chunk loop: checks between chunks
                raise_if_cancelled()
                threading.Event().wait(0.001)
        except Cancelled:
            stopped.set()
            raise

    with pytest.raises(KeyError):
        with in_background(endless):
            assert started.wait(10)
            raise KeyError("the caller fails (or Ctrl-C)")
    assert stopped.is_set() and _workers() == 0
    raise_if_cancelled()  # nothing to cancel in the caller's thread


def test_memo_computes_each_key_once_across_threads_and_shares_its_exception():
    memo, calls, gate = Memo(), [], threading.Event()

    def slow():
        calls.append(1)
        gate.wait(10)
        return np.arange(3)

    with in_background(lambda: memo.get("a", slow)) as fut:
        while not calls:
            threading.Event().wait(0.001)
        gate.set()
        here = memo.get("a", slow)  # computed by the worker: waited for, not run again
        assert np.array_equal(here, fut.result()) and len(calls) == 1

    def bad():
        calls.append(2)
        raise ValueError("the filter failed")

    for _ in range(2):
        with pytest.raises(ValueError, match="the filter failed"):
            memo.get("b", bad)
    assert calls.count(2) == 1


@pytest.mark.parametrize("calibrated", [False, True])
def test_concurrent_starts_are_the_serial_starts(calibrated):
    setup, sim, pr = mg.simulate_five_finger_hand(300, seed=3, ratio=20.0)
    m = setup.model
    if calibrated:  # no constants: two-pass and reverse are one EKF pass, shared across threads
        m = m.with_known(sorted(set(np.flatnonzero(m.known).tolist()) | set(m.constant_indices.tolist())))
    p = GraphProblem.create(m, [sim.Y], pr)
    mg.gauss_newton_filter(setup.model, sim.Y[:5], pr)  # the filters' kernel loaded: the worker may run
    from mocap_graph.filters import kernels_ready

    assert kernels_ready()
    from threadpoolctl import ThreadpoolController

    ctl = ThreadpoolController()
    before = [lib.num_threads for lib in ctl.lib_controllers]
    a, fa = S._candidate_starts(p, S.STARTS, concurrent=True)
    assert [lib.num_threads for lib in ctl.lib_controllers] == before  # BLAS threads as the caller had them
    b, fb = S._candidate_starts(p, S.STARTS, concurrent=False)
    assert fa == fb == {} and [s.name for s in a] == [s.name for s in b] == list(S.STARTS)
    for x, y in zip(a, b):
        assert np.array_equal(x.w, y.w) and all(np.array_equal(u, v) for u, v in zip(x.Xp, y.Xp))
    # two-pass and reverse: different passes with constants to estimate, one pass without
    assert np.array_equal(a[1].Xp[0], a[2].Xp[0]) == calibrated
    assert a[1].Xp[0] is not a[2].Xp[0]  # each start its own arrays
