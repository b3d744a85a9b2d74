"""Ctrl-C around compiled code.

A SIGINT that Python's handler turns into ``KeyboardInterrupt`` while a numba kernel holds the
interpreter can surface inside the compiled call as ``SystemError: CPUDispatcher ... returned a
result with an exception set``, or be lost in one of numba's LLVM callbacks while it compiles or
loads a kernel. :class:`_DeferredInterrupt` records the signal and raises it in plain Python
once the compiled call returns; :func:`call_kernel` is one kernel call made that way (the
filters' loop runs in short chunks between which it checks, ``filters._run_kernel``).
"""

from __future__ import annotations

import threading
from typing import Any

__all__ = ["Cancelled", "call_kernel", "raise_if_cancelled", "run_cancellable"]

_local = threading.local()


class Cancelled(BaseException):
    """Work in a worker thread stopped because the thread that started it no longer wants it (it
    raised: Ctrl-C, an error). A ``BaseException``, so no ``except Exception`` on the way keeps
    the worker going."""


def run_cancellable(fn: Any, event: threading.Event) -> Any:
    """``fn()`` in this (worker) thread; :func:`raise_if_cancelled` raises :class:`Cancelled`
    inside it once ``event`` is set."""
    _local.cancel = event
    try:
        return fn()
    finally:
        _local.cancel = None


def raise_if_cancelled() -> None:
    """Raise :class:`Cancelled` when this thread runs work (:func:`run_cancellable`) whose
    event was set; called between chunks of compiled work, where the main thread checks for
    Ctrl-C."""
    event = getattr(_local, "cancel", None)
    if event is not None and event.is_set():
        raise Cancelled()


class _DeferredInterrupt:
    """Ctrl-C while compiled code runs, delivered between chunks.

    A SIGINT that Python's own handler turns into ``KeyboardInterrupt`` while a numba function
    holds the interpreter can surface inside the compiled call (``SystemError: CPUDispatcher
    ... returned a result with an exception set``) or be lost. Inside this context the Python
    handler of SIGINT only records the signal; :meth:`check` (called between chunks) and the
    exit put the previous handler back and raise the signal again, so the caller's handler
    (normally ``KeyboardInterrupt``) runs in plain Python. Outside the main thread (where
    handlers cannot be set) or when SIGINT is ignored or left to the OS, nothing changes.

    ``immediate=True`` (around numba's compiler, which is Python code): the previous handler
    runs at once, as without this context, but a ``KeyboardInterrupt`` it raises that gets
    swallowed (the compiler's LLVM callbacks print "Exception ignored" and go on) is raised
    again on leaving the context, so Ctrl-C is never lost."""

    def __init__(self, immediate: bool = False) -> None:
        self.pending = False
        self.immediate = immediate
        self._old: Any = None
        self._active = False

    def _install(self) -> None:
        import signal
        import threading

        if threading.current_thread() is not threading.main_thread():
            return
        old = signal.getsignal(signal.SIGINT)
        if not callable(old):  # SIG_IGN, SIG_DFL or set outside Python: nothing to defer
            return
        self._old = old
        signal.signal(signal.SIGINT, self._handler)
        self._active = True

    def _handler(self, signum, frame) -> None:
        self.pending = True
        if self.immediate and self._old is not None:
            self._old(signum, frame)  # KeyboardInterrupt, normally (then pending stays set)
            self.pending = False  # a handler that returned: delivered

    def _restore(self) -> None:
        import signal

        if self._active:
            signal.signal(signal.SIGINT, self._old)
            self._active = False

    def check(self, _reinstall: bool = True) -> None:
        """Deliver a recorded SIGINT to the previous handler (raises ``KeyboardInterrupt``)."""
        if self.pending:
            import signal

            self.pending = False
            self._restore()
            signal.raise_signal(signal.SIGINT)
            if _reinstall:  # a handler that did not raise, inside the context: keep deferring
                self._install()

    def __enter__(self) -> _DeferredInterrupt:
        self._install()
        return self

    def __exit__(self, *exc) -> None:
        self._restore()
        interrupted = exc[0] is not None and issubclass(exc[0], KeyboardInterrupt)
        if self.immediate and (self.pending or interrupted):
            forget_partial_compilations()
        if exc[0] is None:
            self.check(_reinstall=False)  # the previous handler stays installed on leaving


def forget_partial_compilations() -> None:
    """Drop every compiled overload of the package's kernels (they reload from numba's cache or
    compile again on their next call). A Ctrl-C inside numba's compiler can leave a callee's
    library finalised without its object code; the next compilation that links it then fails
    with numba's ``RuntimeError: no compiled object yet for <Library ...>`` instead of running
    (seen in ``tests/test_interrupts.py::test_sigint_while_numba_compiles``)."""
    from ._jit import kernel_dispatchers

    for d in kernel_dispatchers():
        reset = getattr(d, "_reset_overloads", None)  # numba's own reset of a dispatcher
        if reset is not None:
            reset()


def call_kernel(kernel: Any, *args: Any) -> Any:
    """``kernel(*args)`` with Ctrl-C raised cleanly: compiled or loaded from numba's cache first
    (a call on zero frames: the leading axis of ``args[0]`` and ``args[1]`` sliced to 0, which
    keeps their types) with Ctrl-C raised at once in numba's compiler (Python code), then run
    with a SIGINT deferred until it returns (:class:`_DeferredInterrupt`). For kernels whose
    first two arguments are per-frame arrays and whose calls take well under a second."""
    if not getattr(kernel, "signatures", True):
        with _DeferredInterrupt(immediate=True):
            kernel(args[0][:0], args[1][:0], *args[2:])
    with _DeferredInterrupt():
        return kernel(*args)
