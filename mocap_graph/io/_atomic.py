"""Atomic file writes: every writer of mocap_graph goes through :func:`atomic_write`.

The text is written to a temporary file in the destination's folder (same file system, so the
rename is atomic), flushed and ``fsync``-ed, then moved over the destination with
:func:`os.replace`. A reader therefore sees the old file or the complete new one, never a
truncated one; if writing fails (full disk, interrupt) the destination is left untouched and
the temporary file is removed.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

__all__ = ["atomic_write"]


def atomic_write(path: str | Path, data: str | bytes, *, encoding: str = "utf-8") -> Path:
    """Write ``data`` (text, encoded with ``encoding``, or bytes) to ``path`` atomically.

    Returns the destination path. The destination keeps the permissions a new file would get
    (the temporary file is created ``0600`` by :mod:`tempfile`, so it is ``chmod``-ed to
    ``0666 & ~umask`` before the rename).
    """
    path = Path(path)
    payload = data.encode(encoding) if isinstance(data, str) else bytes(data)
    folder = path.parent if str(path.parent) else Path(".")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=folder)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(payload)
            fh.flush()
            os.fsync(fh.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    try:  # make the rename itself durable (POSIX); not possible on every platform
        dfd = os.open(folder, os.O_RDONLY)
    except OSError:
        return path
    try:
        os.fsync(dfd)
    except OSError:
        pass
    finally:
        os.close(dfd)
    return path
