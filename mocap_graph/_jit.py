"""numba's on-disk cache, kept honest.

numba decides whether a cached kernel is still valid from the timestamp of the file that
defines it. Our kernels call each other across modules (the filters' loop inlines
``residuals._residual_into``, which calls ``kinematics._forward``), so an edit of
``kinematics.py`` alone left the cached residual and filter kernels running the old kinematics
(measured: a wrong chain-rule factor survived in the cache). :func:`check_kernel_cache` stamps
every folder holding our cached kernels with a hash of all kernel sources and the numba version,
and removes our cached kernels from it when the stamp differs. It runs once, when the package is
imported, before any kernel is loaded; it never touches other packages' cache files.

Where the cache lives (:class:`KernelCacheLocator`): one folder per version of the kernel
sources, ``<user cache>/mocap_graph/kernels-<hash>`` (``~/.cache/mocap_graph`` on Linux; under
``$NUMBA_CACHE_DIR`` when that is set), whatever folder the package was imported from. numba
validates a cached kernel by a hash of its source file's content, so the kernels compiled while
the package is installed (:func:`compile_kernels`, run by ``pip install``'s build step; see
``setup.py``) are the ones a later process loads, from an installed copy, the source tree or a
notebook alike. When that folder cannot be written, numba's own locations are used.
"""

from __future__ import annotations

import functools
import hashlib
from pathlib import Path
from typing import Any

__all__ = ["check_kernel_cache", "compile_kernels", "kernel_cache_folder", "kernel_dispatchers"]

#: modules that define numba kernels (relative to the package folder)
KERNEL_MODULES = ("kinematics.py", "residuals.py", "filters.py", "manifold.py", "graph/marginals.py",
                  "graph/factors.py", "graph/viterbi.py")
#: hashed with the kernel modules: where the codes the kernels are handed are defined
_HASHED_TOO = ("model.py",)
_STAMP = "mocap_graph_kernels.sha256"
_COMPLETE = "complete"  # written by compile_kernels once every warm-up part compiled
_KEEP_FOLDERS = 4  # kernel folders of other source versions kept (most recently used first)
_PKG = Path(__file__).resolve().parent


def _sources_hash() -> str:
    import numba
    import numpy

    pkg = Path(__file__).parent
    h = hashlib.sha256(f"numba {numba.__version__}\nnumpy {numpy.__version__}\n".encode())
    for rel in KERNEL_MODULES + _HASHED_TOO:
        try:
            h.update(rel.encode() + b"\n" + (pkg / rel).read_bytes())
        except OSError:
            h.update(rel.encode() + b" missing\n")
    return h.hexdigest()


def kernel_dispatchers() -> list:
    """Every cached numba dispatcher of the kernel modules."""
    import importlib

    out = []
    for rel in KERNEL_MODULES:
        mod = importlib.import_module("mocap_graph." + rel[:-3].replace("/", "."))
        for v in vars(mod).values():
            if getattr(v, "_cache", None) is not None and getattr(v, "__module__", None) == mod.__name__:
                out.append(v)
    return out


def check_kernel_cache() -> list[Path]:
    """Remove our cached kernels from every cache folder whose stamp does not match the current
    sources (module docstring); returns the files removed. Errors (a read-only install, a
    locator numba changed) are ignored: the cache is an optimisation."""
    removed: list[Path] = []
    try:
        stamp = _sources_hash()
        folders: dict[Path, set[str]] = {}
        for d in kernel_dispatchers():
            folder = Path(d._cache._cache_path)
            folders.setdefault(folder, set()).add(Path(d.py_func.__code__.co_filename).stem + ".")
        for folder, prefixes in folders.items():
            f = folder / _STAMP
            try:
                if f.read_text(encoding="ascii").strip() == stamp:
                    continue
            except OSError:
                pass
            folder.mkdir(parents=True, exist_ok=True)
            for p in folder.iterdir():
                if p.suffix in (".nbi", ".nbc") and any(p.name.startswith(x) for x in prefixes):
                    p.unlink(missing_ok=True)
                    removed.append(p)
            f.write_text(stamp + "\n", encoding="ascii")
        current = kernel_cache_folder()
        if current.is_dir():
            import os

            os.utime(current)  # most recently used: kept by the pruning below
            _prune_old_folders()
    except Exception:  # noqa: BLE001 - never let the cache check break an import
        return removed
    return removed


def kernels_cached() -> bool:
    """Whether the main kernels (kinematics, residuals, the filters' loop) have a cache entry, i.e.
    whether the first call will load rather than compile (for a notice only when compiling)."""
    try:
        from .filters import _filter_kernel
        from .kinematics import _forward
        from .residuals import _residual_batch

        kernels: tuple[Any, ...] = (_forward, _residual_batch, _filter_kernel)
        return all(Path(d._cache._cache_file._index_path).exists() for d in kernels)
    except Exception:  # noqa: BLE001 - unknown: say nothing misleading
        return True


# ----------------------------------------------------------------------------- where the cache lives
def _cache_base() -> Path:
    """``$NUMBA_CACHE_DIR/mocap_graph`` when set, else the user's cache folder for mocap_graph."""
    from numba.core import config

    user_dir = getattr(config, "CACHE_DIR", "")  # numba's reading of NUMBA_CACHE_DIR
    if user_dir:
        return Path(user_dir) / "mocap_graph"
    from numba.misc.appdirs import AppDirs

    return Path(AppDirs(appname="mocap_graph", appauthor=False).user_cache_dir)


_FOLDER: Path | None = None


def kernel_cache_folder() -> Path:
    """The folder holding the kernels compiled from these sources (module docstring)."""
    global _FOLDER
    if _FOLDER is None:
        _FOLDER = _cache_base() / f"kernels-{_sources_hash()[:16]}"
    return _FOLDER


def _file_hash(path: str) -> str:
    """Content hash of a kernel module, read once per version of the file (every kernel of the
    module asks; an edited file, its time or size changed, is read again)."""
    st = Path(path).stat()
    return _hash_of(path, st.st_mtime_ns, st.st_size)


@functools.lru_cache(maxsize=None)
def _hash_of(path: str, mtime_ns: int, size: int) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _make_locator() -> type:
    from numba.core.caching import _CacheLocator, _SourceFileBackedLocatorMixin

    class KernelCacheLocator(_SourceFileBackedLocatorMixin, _CacheLocator):
        """numba cache locator for this package's kernels: :func:`kernel_cache_folder` plus the
        module's folder inside the package (``graph/``), the same for every copy of the same
        sources. Other packages' functions are left to numba's locators."""

        def __init__(self, py_func, py_file):
            self._py_file = py_file
            self._lineno = py_func.__code__.co_firstlineno
            rel = Path(py_file).resolve().parent.relative_to(_PKG)
            self._cache_path = str(kernel_cache_folder() / rel)

        def get_cache_path(self):
            return self._cache_path

        def get_source_stamp(self):
            # the content, not the file's time (as numba >= 0.61 does): a copy of the same
            # source file elsewhere, written at another time, finds the kernels compiled from it
            return _file_hash(self._py_file)

        @classmethod
        def from_function(cls, py_func, py_file):
            try:
                Path(py_file).resolve().relative_to(_PKG)
            except (ValueError, OSError):
                return None
            return super().from_function(py_func, py_file)  # None when not writable

    return KernelCacheLocator


def _register_locator() -> None:
    """Put :class:`KernelCacheLocator` first in numba's list (before any kernel is defined:
    ``mocap_graph/__init__.py`` imports this module first). Without numba's internals as expected,
    numba's own locators are used."""
    try:
        from numba.core import caching

        impl = getattr(caching, "CacheImpl", None) or getattr(caching, "_CacheImpl")  # numba < 0.61
        if not any(getattr(c, "__name__", "") == "KernelCacheLocator" for c in impl._locator_classes):
            impl._locator_classes.insert(0, _make_locator())
    except Exception:  # noqa: BLE001 - the cache is an optimisation
        pass


def _prune_old_folders(keep: int = _KEEP_FOLDERS) -> list[Path]:
    """Remove the kernel folders of other source versions beyond the ``keep`` most recently
    used (each holds only our cache files). Returns the folders removed."""
    import shutil

    current = kernel_cache_folder()
    try:
        others = [p for p in current.parent.glob("kernels-*") if p.is_dir() and p != current]
        others.sort(key=lambda p: p.stat().st_mtime, reverse=True)
    except OSError:
        return []
    removed = []
    for p in others[keep:]:
        shutil.rmtree(p, ignore_errors=True)
        removed.append(p)
    return removed


# ----------------------------------------------------------------------------- ahead of first use
#: what :func:`compile_kernels` runs, in this order, in one child process. The smoother's
#: candidate starts run the filters, so "graph" compiles nearly everything and "filters" then
#: only loads (measured, empty cache, 2 cores: graph 59 s then filters 3 s; the other order
#: 62 s + 13 s). Two processes at once duplicate that shared compilation: 80 s wall, 132 s CPU,
#: against 71 s and 70 s in one process.
WARM_PARTS = ("graph", "filters")


def _warm(part: str) -> None:
    """Run ``part``'s estimators on short simulated trials: every kernel specialisation those
    estimators use is compiled (or loaded) and cached. The 3-link arm (positions, quaternions,
    hinges, slides) and the five-finger hand (a free base: manifold rotations) together reach
    every kernel."""
    import warnings

    import numpy as np

    import mocap_graph as mg

    if part not in WARM_PARTS:
        raise ValueError(f"unknown warm-up part {part!r}; expected one of {WARM_PARTS}")
    arm, sim, pri = mg.simulate_three_link(12, 0)
    hand, hsim, hpri = mg.simulate_five_finger_hand(12, 0)
    with warnings.catch_warnings():  # a dozen frames fit nothing well
        warnings.simplefilter("ignore")
        for model, Y, priors in ((arm.model, sim.Y, pri), (hand.model, hsim.Y, hpri)):
            if part == "filters":
                mg.extended_kalman_filter(model, Y, priors)
                mg.gauss_newton_filter(model, Y, priors)
            else:
                mg.forward_kinematics(model, np.zeros((2, model.nX)))
                mg.smooth(model, Y, priors)
                mg.estimate_incremental(model, Y, priors)


def compile_kernels(*, force: bool = False, verbose: bool = False) -> Path:
    """Compile (or check) every numba kernel the estimators use and cache them in
    :func:`kernel_cache_folder`, so that later processes only load them (a first run then takes
    seconds instead of about a minute more). ``pip install`` runs this in the package's build
    step; call it yourself after an editable install, or on a cluster's login node before a
    batch. The :data:`WARM_PARTS` run in one child process (the caller's state is untouched); a
    folder already marked complete returns at once unless ``force``. Returns the folder. Raises
    ``RuntimeError`` (with the end of the child's error output) when the child fails.
    """
    import subprocess
    import sys
    import time

    folder = kernel_cache_folder()
    done = folder / _COMPLETE
    if done.exists() and not force:
        if verbose:
            print(f"mocap_graph: kernels already compiled in {folder}", file=sys.stderr, flush=True)
        return folder
    t0 = time.perf_counter()
    if verbose:
        print(f"mocap_graph: compiling the numba kernels into {folder} (about a minute on 2 cores) ...",
              file=sys.stderr, flush=True)
    code = (f"import sys; sys.path.insert(0, {str(_PKG.parent)!r}); from mocap_graph._jit import _warm; "
            f"[_warm(p) for p in {WARM_PARTS!r}]")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    try:
        _, err = proc.communicate()
    finally:
        if proc.poll() is None:  # interrupted: do not leave the child compiling
            proc.kill()
            proc.wait()
    if proc.returncode != 0:
        tail = "\n".join(err.strip().splitlines()[-5:])
        raise RuntimeError(f"compile_kernels: the warm-up run failed (exit code {proc.returncode}):\n{tail}")
    folder.mkdir(parents=True, exist_ok=True)
    done.write_text(" ".join(WARM_PARTS) + "\n", encoding="ascii")
    if verbose:
        print(f"mocap_graph: kernels compiled in {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    return folder


_register_locator()
