"""The next block's numerical work in a second thread while this one is eliminated.

A Gauss-Newton solve of the smoother linearises a trial block by block (compiled residual and
Jacobian kernels, NumPy) and hands each block to GTSAM, which builds factors and eliminates them
while holding the interpreter. The two parts do not depend on each other across blocks, so
:func:`prefetched` computes block ``k + 1`` in a worker thread while the caller eliminates block
``k``: the compiled kernels release the interpreter (``nogil``), so on a machine with a free
core the linearisation costs almost nothing next to the elimination. The results are the same
numbers in the same order (``tests/test_overlap.py``); ``SmootherConfig.overlap=False`` runs
everything in the calling thread.

The first call always runs in the calling thread: it compiles (or loads) the kernels there, so
a Ctrl-C during compilation is raised at once, as everywhere else (``_signals``). A Ctrl-C or an
error in the caller stops the iteration after at most the one block the worker is computing.

The smoother's candidate starts are independent filter passes (the Gauss-Newton filter forwards,
the EKF, the reverse-time pass): :func:`in_background` runs one start in a worker thread while
the caller makes the others, and :class:`Memo` lets the two share a pass (with no constants to
estimate, the two-pass and reverse starts are one EKF pass). When the caller stops, the worker's
filter stops at its next chunk (``_signals.raise_if_cancelled``).

Callers hold one BLAS thread limit (``_threads.single_threaded_blas``) around both threads: the
limit is process-wide, and NumPy work of one thread outside a limit of its own would otherwise get
one or all of BLAS's threads, and a different rounding, depending on where the other thread is.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Generator, Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager
from typing import Any, TypeVar

from .._signals import run_cancellable

__all__ = ["Memo", "in_background", "prefetched"]

T = TypeVar("T")


def prefetched(calls: Iterable[Callable[[], T]], enabled: bool = True) -> Generator[T, None, None]:
    """Each of ``calls``' results, in order; with ``enabled``, call ``k + 1`` runs in a worker
    thread while the caller works on result ``k`` (the first call runs in the caller's thread).
    An exception of a call is raised when its result is reached."""
    it = iter(calls)
    first = next(it, None)
    if first is None:
        return
    if not enabled:
        yield first()
        for call in it:
            yield call()
        return
    current = first()
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="mocap_graph-prefetch") as pool:
        nxt = next(it, None)
        future = pool.submit(nxt) if nxt is not None else None
        while True:
            yield current
            if future is None:
                return
            current = future.result()
            nxt = next(it, None)
            future = pool.submit(nxt) if nxt is not None else None


class Memo:
    """Results by key, each computed once, by whichever thread asks first; a thread that asks
    while another computes it waits for that result (or its exception)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._futures: dict[Any, Future] = {}

    def get(self, key: Any, fn: Callable[[], T]) -> T:
        with self._lock:
            existing = self._futures.get(key)
            if existing is None:
                mine: Future = Future()
                self._futures[key] = mine
        if existing is not None:
            return existing.result()
        try:
            mine.set_result(fn())
        except BaseException as exc:
            mine.set_exception(exc)
            raise
        return mine.result()


class _InCaller:
    """:func:`in_background` disabled: ``result()`` computes in the caller's thread."""

    def __init__(self, fn: Callable[[], Any]) -> None:
        self._fn = fn

    def result(self) -> Any:
        return self._fn()


@contextmanager
def in_background(fn: Callable[[], T], enabled: bool = True) -> Iterator[Any]:
    """``fn()`` started in a worker thread; yields its future (``result()`` waits for it and
    raises its exception). On leaving the context the worker is told to stop
    (:func:`~mocap_graph._signals.run_cancellable`) and waited for. Disabled: ``result()``
    runs ``fn()`` in the caller's thread."""
    if not enabled:
        yield _InCaller(fn)
        return
    stop = threading.Event()
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="mocap_graph-background") as pool:
        future = pool.submit(run_cancellable, fn, stop)
        try:
            yield future
        finally:
            stop.set()
