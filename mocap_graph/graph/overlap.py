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
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

__all__ = ["prefetched"]

T = TypeVar("T")


def prefetched(calls: Iterable[Callable[[], T]], enabled: bool = True) -> Iterator[T]:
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
