"""Ctrl-C during every estimator: a clean ``KeyboardInterrupt``, promptly, in the first call of
a process and in later calls; and the filters' chunked loop gives bit for bit the numbers of
one uninterrupted kernel call.

The interrupt cases run in child processes (two, to keep the cost down: each starts Python and
loads the numba cache once). The child prints ``running <case>`` just before each call; the
parent waits for that line, lets the call run for a moment, sends SIGINT and expects the line
``interrupted <case>`` (the child caught ``KeyboardInterrupt``) within 1 s, then the next case.
The data are large enough that no call can finish before the signal arrives (a call that
finishes prints ``finished <case>``, which fails the test). The first case of each child is
the first call of that estimator in the process: its compiled functions are loaded from
numba's cache (or compiled) during that call.
"""

from __future__ import annotations

import os
import queue
import signal
import subprocess
import sys
import textwrap
import threading
import time

import numpy as np
import pytest

from mocap_graph import filters
from mocap_graph.filters import FilterConfig, run_filter
from mocap_graph.simulate import simulate_five_finger_hand, simulate_three_link

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="SIGINT to a child needs POSIX")

#: seconds allowed between the signal and the child's KeyboardInterrupt
PROMPT = 1.0

_CHILD = textwrap.dedent('''
    import sys, time
    import numpy as np
    from mocap_graph import (simulate_three_link, gauss_newton_filter, extended_kalman_filter,
                             smooth, estimate_incremental)
    setup, sim, pr = simulate_three_link(400, 0)
    m = setup.model
    Y_filter = np.tile(sim.Y, (500, 1))   # 200 000 frames
    Y_graph = np.tile(sim.Y, (50, 1))     # 20 000 frames
    calls = {
        "gn": lambda: gauss_newton_filter(m, Y_filter, pr),
        "ekf": lambda: extended_kalman_filter(m, Y_filter, pr),
        "smooth": lambda: smooth(m, Y_graph, pr),
        "incremental": lambda: estimate_incremental(m, Y_graph, pr),
    }
    print("ready", flush=True)
    for case in sys.argv[1:]:
        name = case.split(":")[0]
        try:
            print("running", case, flush=True)
            calls[name]()
            print("finished", case, flush=True)
        except KeyboardInterrupt:
            print("interrupted", case, flush=True)
        except BaseException as exc:
            print("error", case, type(exc).__name__, str(exc).replace("\\n", " "), flush=True)
''')


def _run_child(cases: list[tuple[str, float]], env_extra: dict[str, str] | None = None,
               prompt: float = PROMPT, patience: float = 30.0) -> list[str]:
    """Run the child over ``cases`` ((name, seconds to let the call run before SIGINT));
    returns the failures (empty when every case was interrupted cleanly, within ``prompt``
    seconds; ``patience``: how long to wait for the child's answer at all)."""
    env = dict(os.environ, **(env_extra or {}))
    env.setdefault("PYTHONUNBUFFERED", "1")
    labels = [f"{name}:{i}" for i, (name, _) in enumerate(cases)]
    # the child gets SIGINT's default disposition, as a process started from a terminal: a test
    # run that is itself a background job of a non-interactive shell inherits SIGINT ignored,
    # and Python then installs no KeyboardInterrupt handler at all
    proc = subprocess.Popen([sys.executable, "-c", _CHILD, *labels], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    lines: queue.Queue[str | None] = queue.Queue()

    def pump():
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.put(line.strip())
        lines.put(None)

    threading.Thread(target=pump, daemon=True).start()

    def next_line(timeout: float) -> str | None:
        try:
            return lines.get(timeout=timeout)
        except queue.Empty:
            return "<timeout>"

    failures = []
    rc = None
    try:
        assert next_line(300) == "ready"
        for label, (_, delay) in zip(labels, cases):
            line = next_line(300)
            if line != f"running {label}":
                failures.append(f"{label}: expected 'running', got {line!r}")
                break
            time.sleep(delay)
            sent = time.monotonic()
            proc.send_signal(signal.SIGINT)
            line = next_line(patience)
            waited = time.monotonic() - sent
            if line != f"interrupted {label}":
                failures.append(f"{label}: after SIGINT got {line!r}")
                break
            if waited > prompt:
                failures.append(f"{label}: KeyboardInterrupt {waited:.2f} s after SIGINT (> {prompt} s)")
        if failures:  # the child goes on with uninterrupted calls: stop it
            proc.kill()
        rc = proc.wait(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    err = proc.stderr.read() if proc.stderr else ""
    if rc != 0 and not failures:
        failures.append(f"child exit code {rc}: {err[-2000:]}")
    for bad in ("SystemError", "Segmentation", "Fatal Python error", "core dumped"):
        if bad in err:
            failures.append(f"child stderr has {bad!r}: {err[-2000:]}")
    # numba's compiler, interrupted, may leave "Exception ignored on calling ctypes callback"
    # notes (its LLVM object-cache hooks outliving the aborted compilation); any other traceback
    # is a failure
    if err.count("Traceback") > err.count("Exception ignored"):
        failures.append(f"child stderr has a traceback: {err[-2000:]}")
    return failures


def test_sigint_filters_first_and_later_calls():
    """GN filter: first call (0.3 s in: loading or compiling the kernel, or its first chunks),
    later calls early and deep in the loop; the EKF after it (same kernel) likewise."""
    cases = [("gn", 0.3), ("gn", 0.5), ("gn", 2.0), ("ekf", 0.3), ("ekf", 1.0)]
    assert _run_child(cases) == []


def test_sigint_graph_solvers_first_and_later_calls():
    """The smoother (first call: its start filters and GTSAM; later calls at 0.5 s and 3 s) and
    the incremental solver (first and later call), each as the first estimator of the process."""
    cases = [("smooth", 0.5), ("smooth", 0.5), ("smooth", 3.0), ("incremental", 0.5),
             ("incremental", 2.0), ("ekf", 0.2)]
    assert _run_child(cases) == []


def test_sigint_ekf_first_call_in_process():
    """The EKF as the very first estimator call of a process, signalled while its compiled
    functions are still being loaded (0.05 s) and, in a later call, mid-loop."""
    assert _run_child([("ekf", 0.05), ("ekf", 0.5)]) == []


def test_sigint_while_numba_compiles(tmp_path):
    """With an empty numba cache (``NUMBA_CACHE_DIR``) the first filter call compiles its
    kernel (tens of seconds): Ctrl-C 2 s into it stops the compiler cleanly, and so it does in
    the next call, which compiles again. Not promptly in every run: a signal that lands in one
    of LLVM's callbacks is swallowed there (numba prints "Exception ignored") and is raised
    again when that compilation step returns (filters._DeferredInterrupt), which can take the
    rest of the compilation; the bound here is only that it comes, cleanly."""
    assert _run_child([("gn", 2.0), ("gn", 2.0)], {"NUMBA_CACHE_DIR": str(tmp_path)},
                      prompt=300.0, patience=300.0) == []


def _all_fields(out) -> dict[str, np.ndarray]:
    return {f: getattr(out, f) for f in ("X", "Err", "residual", "prediction", "cost", "S_last",
                                         "iterations", "observed", "gated")}


@pytest.mark.parametrize("ekf", [False, True])
@pytest.mark.parametrize("rotations", ["manifold", "additive"])
def test_chunked_filter_is_bit_identical(monkeypatch, ekf, rotations):
    """One frame per chunk (CHUNK_SECONDS = 0) against the whole trial in one kernel call, on
    the 3-link arm and the five-finger hand with missing data and the gate on (its memory of
    recent innovations crosses chunk boundaries): every output equal bit for bit."""
    arm, arm_sim, arm_pr = simulate_three_link(150, 3, missing_fraction=0.1)
    hand, hand_sim, hand_pr = simulate_five_finger_hand(40, 1, missing_fraction=0.05)
    Y_arm = arm_sim.Y.copy()
    Y_arm[70, :3] += 50.0  # a glitch the gate rejects
    cfg = FilterConfig(rotations=rotations)
    for model, Y, pr in ((arm.model, Y_arm, arm_pr), (hand.model, hand_sim.Y, hand_pr)):
        monkeypatch.setattr(filters, "_FIRST_CHUNK", 10**9)
        whole = _all_fields(run_filter(model, Y, pr, ekf=ekf, config=cfg))
        monkeypatch.setattr(filters, "_FIRST_CHUNK", 1)
        monkeypatch.setattr(filters, "CHUNK_SECONDS", 0.0)
        chunked = _all_fields(run_filter(model, Y, pr, ekf=ekf, config=cfg))
        monkeypatch.undo()
        for f, a in whole.items():
            assert a.shape == chunked[f].shape, f
            assert np.array_equal(a, chunked[f], equal_nan=True), f
        if not ekf and model is arm.model:
            assert whole["gated"].any()  # the gate's state did cross chunks


def test_deferred_interrupt_delivers_to_previous_handler():
    """Inside the deferral a SIGINT only sets a flag; check() hands it to the handler that was
    installed before (here a custom one), and the handler is restored afterwards."""
    seen = []
    old = signal.signal(signal.SIGINT, lambda s, f: seen.append(s))
    try:
        with filters._DeferredInterrupt() as d:
            signal.raise_signal(signal.SIGINT)
            assert d.pending and not seen
            d.check()
            assert seen == [signal.SIGINT] and not d.pending
        assert signal.getsignal(signal.SIGINT) is not d._handler
        with pytest.raises(KeyboardInterrupt):
            signal.signal(signal.SIGINT, signal.default_int_handler)
            with filters._DeferredInterrupt():
                signal.raise_signal(signal.SIGINT)
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    finally:
        signal.signal(signal.SIGINT, old)


def test_deferred_interrupt_on_exit_leaves_previous_handler_installed():
    """A SIGINT recorded inside the deferral and delivered on leaving it, to a handler that
    does not raise (a batch tool's flag-setting handler): the handler runs once and stays the
    installed handler, so the next Ctrl-C reaches it too."""
    seen = []

    def flag(s, f):
        seen.append(s)

    old = signal.signal(signal.SIGINT, flag)
    try:
        with filters._DeferredInterrupt():
            signal.raise_signal(signal.SIGINT)
            assert not seen
        assert seen == [signal.SIGINT]
        assert signal.getsignal(signal.SIGINT) is flag
        signal.raise_signal(signal.SIGINT)
        assert seen == [signal.SIGINT] * 2
    finally:
        signal.signal(signal.SIGINT, old)


@pytest.mark.parametrize("code", ["JointType", "SensorType", "Category"])
def test_comparing_numpy_values_with_codes_runs_no_python_frame(code):
    """NumPy looks up special names (``__array_ufunc__``, ...) on the class of each operand and
    swallows whatever that lookup raises; a Ctrl-C handled in a Python frame there is lost
    (Python 3.10/3.11's ``EnumMeta.__getattr__`` was such a frame, hit by per-frame code such
    as ``model.sensor[s] == SensorType.QUATERNION``). Comparisons of NumPy values with our codes
    run no Python frame, and give the same answers as with plain ints."""
    from mocap_graph import model as model_module

    enum_cls = getattr(model_module, code)
    member = list(enum_cls)[-1]
    values = np.arange(6)
    frames: list[str] = []

    def profile(frame, event, arg):
        if event == "call":
            frames.append(f"{frame.f_code.co_filename}:{frame.f_code.co_name}")

    sys.setprofile(profile)
    try:
        scalar = values[int(member)] == member
        array = values == member
        other = np.int64(99) != member
    finally:
        sys.setprofile(None)
    assert frames == []
    assert scalar and other
    assert np.array_equal(array, values == int(member))
    assert getattr(enum_cls, member.name) is member and enum_cls(int(member)) is member
    with pytest.raises(AttributeError):
        getattr(enum_cls, "NO_SUCH_CODE")



def test_ctrl_c_in_the_compiler_drops_partial_compilations(monkeypatch):
    """A KeyboardInterrupt out of the compile step (``immediate=True``), raised or swallowed by
    numba and re-raised on leaving, drops the kernels' compiled overloads, so the next call
    compiles again instead of linking a half-built library; a normal exit keeps them."""
    import mocap_graph._jit as jit

    class FakeDispatcher:
        def __init__(self):
            self.resets = 0

        def _reset_overloads(self):
            self.resets += 1

    fakes = [FakeDispatcher(), FakeDispatcher()]
    monkeypatch.setattr(jit, "kernel_dispatchers", lambda: fakes)
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with filters._DeferredInterrupt(immediate=True):
            pass
        assert [f.resets for f in fakes] == [0, 0]
        with pytest.raises(KeyboardInterrupt):
            with filters._DeferredInterrupt(immediate=True):
                signal.raise_signal(signal.SIGINT)
        assert [f.resets for f in fakes] == [1, 1]
        with pytest.raises(KeyboardInterrupt):  # swallowed inside (as in LLVM's callbacks)
            with filters._DeferredInterrupt(immediate=True):
                try:
                    signal.raise_signal(signal.SIGINT)
                except KeyboardInterrupt:
                    pass
        assert [f.resets for f in fakes] == [2, 2]
    finally:
        signal.signal(signal.SIGINT, old)
