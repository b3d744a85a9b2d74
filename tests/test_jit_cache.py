"""The kernel-cache guard (mocap_graph/_jit.py): a cache written for other kernel sources is
removed before use, one written for these sources is kept, other files are never touched."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path


def _run(code: str, cache: Path) -> str:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache))
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                          timeout=600, check=True).stdout


def test_stale_kernel_cache_is_removed_and_a_fresh_one_kept(tmp_path):
    code = ("import numpy as np, mocap_graph as mg\n"
            "from mocap_graph.kinematics import _forward\n"
            "arm = mg.three_link_arm()\n"
            "mg.forward_kinematics(arm.model, np.zeros(arm.model.nX))\n"
            "print(_forward._cache._cache_path)\n")
    folder = Path(_run(code, tmp_path).strip().splitlines()[-1])
    cached = sorted(p.name for p in folder.glob("kinematics.*.nb[ic]"))
    assert cached, "the first run cached the forward kinematics"
    stamp = folder / "mocap_graph_kernels.sha256"
    assert stamp.read_text(encoding="ascii").strip()
    # same sources: a second process keeps (and loads) the cache
    _run(code, tmp_path)
    assert sorted(p.name for p in folder.glob("kinematics.*.nb[ic]")) == cached
    # the kernel sources changed since the cache was written: ours are removed, others' kept
    stamp.write_text("0" * 64 + "\n", encoding="ascii")
    other = folder / "someone_else.f-1.py311.nbi"
    other.write_bytes(b"x")
    check = ("from mocap_graph._jit import check_kernel_cache\n"
             "print(len(check_kernel_cache()))\n")
    out = _run("import mocap_graph\n" + check, tmp_path)  # the import itself cleans up
    assert out.strip().splitlines()[-1] == "0"  # nothing left to remove after the import's check
    assert not list(folder.glob("kinematics.*.nb[ic]"))
    assert other.exists()
    assert stamp.read_text(encoding="ascii").strip() != "0" * 64
