"""Thread hygiene around GTSAM.

GTSAM's wheel runs TBB worker threads; after a GTSAM elimination they stay busy-waiting for a
while, and OpenBLAS's own threads then fight them for the cores. On this 2-core machine a
single 8 x 8 triangular solve took 5 ms instead of 10 µs (the marginals of a 400-frame trial:
1.87 s instead of 0.044 s). Our dense blocks are small (tens of rows), so BLAS threads never pay:
the solvers run inside :func:`single_threaded_blas`, which limits BLAS to one thread for the
duration of the call and restores the caller's setting afterwards.

The controller that finds the loaded BLAS libraries is built once: building it reads
``/proc/self/maps``, which was a third of the incremental solver's time per frame when done on
every frame.
"""

from __future__ import annotations

import contextlib
from typing import Iterator

from threadpoolctl import ThreadpoolController

_controller: ThreadpoolController | None = None


@contextlib.contextmanager
def single_threaded_blas() -> Iterator[None]:
    global _controller
    if _controller is None:
        _controller = ThreadpoolController()
    with _controller.limit(limits=1, user_api="blas"):
        yield
