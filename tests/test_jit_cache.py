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


def test_a_copy_of_the_package_elsewhere_loads_the_kernels_compiled_by_another(tmp_path):
    """The kernel cache folder depends on the sources, not on where the package was imported
    from (an installed copy, the source tree, the build step's copy): a copy of the package in
    another folder finds the forward kinematics compiled by the first and compiles nothing."""
    import shutil

    import mocap_graph

    cache = tmp_path / "cache"
    code = ("import numpy as np, mocap_graph as mg\n"
            "from mocap_graph.kinematics import _forward_batch\n"
            "arm = mg.three_link_arm()\n"
            "mg.forward_kinematics(arm.model, np.zeros((2, arm.model.nX)))\n"
            "s = _forward_batch.stats\n"
            "print(mg.__file__, _forward_batch._cache._cache_path, sum(s.cache_hits.values()), sum(s.cache_misses.values()))\n")
    first = _run(code, cache).split()
    copy = tmp_path / "elsewhere"
    shutil.copytree(Path(mocap_graph.__file__).parent, copy / "mocap_graph",
                    ignore=shutil.ignore_patterns("__pycache__"))
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), PYTHONPATH=str(copy))
    second = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                            timeout=600, check=True, cwd=str(copy)).stdout.split()
    assert Path(second[0]).parent == copy / "mocap_graph"  # really the copy
    assert first[1] == second[1]  # the same cache folder
    assert Path(first[1]).parent == cache / "mocap_graph"
    assert first[2:] == ["0", "1"]  # compiled once by the first ...
    assert second[2:] == ["1", "0"]  # ... and loaded by the copy


def test_old_kernel_folders_are_pruned_and_nothing_else_touched(tmp_path):
    base = tmp_path / "mocap_graph"
    base.mkdir()
    old = []
    for k in range(6):
        p = base / f"kernels-{k:016x}"
        p.mkdir()
        (p / "x.f-1.py311.nbi").write_bytes(b"x")
        os.utime(p, (1e9 + k, 1e9 + k))  # k = 0 the least recently used
        old.append(p)
    keep = base / "notes"
    keep.mkdir()
    _run("import mocap_graph\n", tmp_path)
    left = sorted(p.name for p in base.iterdir())
    from mocap_graph._jit import _KEEP_FOLDERS

    assert [p.exists() for p in old] == [k >= 6 - _KEEP_FOLDERS for k in range(6)]
    assert keep.exists()
    assert len([n for n in left if n.startswith("kernels-")]) == _KEEP_FOLDERS + 1  # + the current one


def test_compile_kernels_returns_at_once_when_the_folder_is_complete(tmp_path, monkeypatch):
    import subprocess as sp

    import pytest

    from mocap_graph import _jit

    folder = tmp_path / "kernels-test"
    folder.mkdir()
    (folder / _jit._COMPLETE).write_text("filters graph\n")
    monkeypatch.setattr(_jit, "_FOLDER", folder)

    def no_child(*a, **k):
        raise AssertionError("a complete cache started a compilation")

    monkeypatch.setattr(sp, "Popen", no_child)
    assert _jit.compile_kernels() == folder
    with pytest.raises(AssertionError, match="complete cache"):
        _jit.compile_kernels(force=True)


def test_compile_kernels_reports_a_failed_warm_up_and_marks_nothing_complete(tmp_path, monkeypatch):
    import pytest

    from mocap_graph import _jit

    folder = tmp_path / "kernels-test"
    monkeypatch.setattr(_jit, "_FOLDER", folder)
    monkeypatch.setattr(_jit, "WARM_PARTS", ("no-such-part",))  # the child's _warm rejects it
    with pytest.raises(RuntimeError, match="unknown warm-up part 'no-such-part'"):
        _jit.compile_kernels()
    assert not (folder / _jit._COMPLETE).exists()
