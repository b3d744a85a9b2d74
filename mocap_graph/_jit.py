"""numba's on-disk cache, kept honest.

numba decides whether a cached kernel is still valid from the timestamp of the file that
defines it. Our kernels call each other across modules (the filters' loop inlines
``residuals._residual_into``, which calls ``kinematics._forward``), so an edit of
``kinematics.py`` alone left the cached residual and filter kernels running the old kinematics
(measured: a wrong chain-rule factor survived in the cache). :func:`check_kernel_cache` stamps
every folder holding our cached kernels with a hash of all kernel sources and the numba version,
and removes our cached kernels from it when the stamp differs. It runs once, when the package is
imported, before any kernel is loaded; it never touches other packages' cache files.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

__all__ = ["check_kernel_cache", "kernel_dispatchers"]

#: modules that define numba kernels (relative to the package folder)
KERNEL_MODULES = ("kinematics.py", "residuals.py", "filters.py", "manifold.py", "graph/marginals.py",
                  "graph/factors.py")
_STAMP = "mocap_graph_kernels.sha256"


def _sources_hash() -> str:
    import numba

    pkg = Path(__file__).parent
    h = hashlib.sha256(f"numba {numba.__version__}\n".encode())
    for rel in KERNEL_MODULES:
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
