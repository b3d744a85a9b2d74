"""Thread hygiene around GTSAM.

GTSAM's wheel runs TBB worker threads; after a GTSAM elimination they stay busy-waiting for a
while, and OpenBLAS's own threads then fight them for the cores. On this 2-core machine a
single 8 x 8 triangular solve took 5 ms instead of 10 µs (the marginals of a 400-frame trial:
1.87 s instead of 0.044 s). Our dense blocks are small (tens of rows), so BLAS threads never pay:
the solvers run inside :func:`single_threaded_blas`, which limits BLAS to one thread for the
duration of the call and restores the caller's setting afterwards.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

from threadpoolctl import threadpool_limits


@contextlib.contextmanager
def single_threaded_blas() -> Iterator[None]:
    with threadpool_limits(limits=1, user_api="blas"):
        yield
