"""Time ``check`` on the original's three examples (the hand must take < 2 s).

    PYTHONPATH=. python bench/bench_check.py
"""

from __future__ import annotations

import time

from mocap_graph.data import load_mat
from mocap_graph.model import KinematicModel
from mocap_graph.observability import check


def main(repeats: int = 5) -> None:
    for name in ("ref_example1", "ref_example2_rep1", "ref_hand"):
        model = KinematicModel.from_segment_matrix(load_mat(f"reference/{name}.mat")["segment"])
        check(model, seed=0, verbose=False)  # warm-up: numba cache, BLAS threads
        times = []
        for k in range(repeats):
            t = time.perf_counter()
            check(model, seed=k, verbose=False)
            times.append(time.perf_counter() - t)
        print(f"{name:<20} nX={model.nX:>3} nW={model.nW:>3}  check: best {min(times) * 1e3:7.1f} ms, "
              f"worst {max(times) * 1e3:7.1f} ms")


if __name__ == "__main__":
    main()
