"""C3D marker data through ``ezc3d`` (optional extra ``io``), imported only when used.

``POINT:LABELS`` (and ``LABELS2``, ``LABELS3``... when there are more than 255 points) name the
markers; ``POINT:RATE`` and ``POINT:UNITS`` give the rate and the length unit. A point whose
residual is negative is invalid in the C3D convention: it becomes NaN like ezc3d's own gaps;
so does a point whose three coordinates are all exactly 0 (some exporters' "not seen", the same
rule as the TRC reader) and a non-finite coordinate (with a
:class:`~mocap_graph.errors.MocapGraphWarning`).
Analog channels are not read here.

Robustness: ``ezc3d`` is native code that can crash the interpreter or spin on a corrupt file,
so :func:`read_c3d` first checks the header and the parameter section in pure Python
(:func:`~mocap_graph.io._c3d_check.check_c3d`: every record offset inside the section, types,
dimensions, ``POINT:USED`` / ``POINT:FRAMES`` / ``POINT:DATA_START`` against the header, the
processor type, the expected data size against the file size). A file that fails raises
:class:`~mocap_graph.errors.FileFormatError` naming the byte or parameter. If the checks find
something they cannot rule out as harmless (:attr:`C3DLayout.risks`), ``ezc3d`` runs in a
child process (``isolate="auto"``), so a crash there is an error here, not a dead interpreter.
Reading in a child costs about 0.3 s more CPU per file (interpreter start, numpy and ezc3d
import; measured on the 2.2 MB upper-limb trial, whose in-process read takes 0.1 s), and more
wall time on a busy machine, which is why a file the checks pass is read in-process;
``isolate="always"`` forces the child. (Fuzzing: none of 400 seeded mutations of the real
trial that passed the checks crashed ezc3d in-process.)

A file shorter than its header announces (a copy cut short) is read up to its last complete
frame, with a :class:`~mocap_graph.errors.MocapGraphWarning` naming the frames read and
expected; one without a single complete frame is an error.
"""

from __future__ import annotations

import os
import pickle
import signal
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path

import numpy as np

from ..errors import DataNotFoundError, FileFormatError, MocapGraphWarning, OptionError, require_extra
from ._c3d_check import C3DLayout, check_c3d
from .trc import MarkerData

__all__ = ["read_c3d", "check_c3d", "C3DLayout"]

_ISOLATE = ("auto", "always", "never")
_CHILD_SCRIPT = Path(__file__).with_name("_c3d_child.py")  # run as a script: imports numpy and ezc3d only


def read_c3d(path: str | Path, *, strip_prefix: bool = False, isolate: str = "auto",
             timeout: float = 120.0) -> MarkerData:
    """Read the 3D points of a C3D file as :class:`MarkerData` (``Y`` (T, 3M), NaN for gaps).

    ``strip_prefix``: drop a Vicon subject prefix (``"subject:RASI"`` -> ``"RASI"``) from labels.
    ``isolate``: ``"auto"`` (run ezc3d in a child process when the file checks leave a doubt),
    ``"always"`` or ``"never"``; ``timeout`` (s) bounds the child.
    Needs ``ezc3d``: ``pip install 'mocap_graph[io]'``.

    Raises :class:`DataNotFoundError` (no such path), :class:`FileFormatError` (a directory, a
    malformed file: the message names the byte offset or the parameter; ezc3d rejecting,
    crashing or timing out on it), :class:`OptionError` (``isolate``).
    """
    path = Path(path)
    if isolate not in _ISOLATE:
        raise OptionError(f"isolate must be one of {_ISOLATE}, got {isolate!r}")
    if not path.exists():
        raise DataNotFoundError(f"C3D file {path} does not exist")
    require_extra("ezc3d", "io")
    layout = check_c3d(path)
    if layout.n_points == 0:
        raise FileFormatError(path, None, "has no 3D points (header word 2 and POINT:USED are 0)")
    if layout.n_frames_complete == 0:
        raise FileFormatError(path, None, f"holds no complete frame: the header announces "
                              f"{layout.n_frames_expected} frames of {layout.frame_bytes} bytes from byte "
                              f"{layout.data_start}, the file has {path.stat().st_size} bytes")
    if isolate == "always" or (isolate == "auto" and layout.risks):
        raw = _read_in_child(path, timeout)
    else:
        from ._c3d_child import raw_from_ezc3d

        try:
            raw = raw_from_ezc3d(str(path))
        except Exception as exc:  # ezc3d raises plain RuntimeError/OSError on corrupt files
            raise FileFormatError(path, None, f"ezc3d could not read it as C3D ({exc})") from exc
    return _marker_data(path, raw, layout, strip_prefix)


def _read_in_child(path: Path, timeout: float) -> dict:
    """Run ezc3d on ``path`` in a fresh interpreter; its crash or hang becomes a FileFormatError."""
    script = _CHILD_SCRIPT
    fd, out = tempfile.mkstemp(suffix=".pkl", prefix="mocap_graph_c3d_")
    os.close(fd)
    try:
        try:
            proc = subprocess.run([sys.executable, str(script), str(path), out], capture_output=True,
                                  timeout=timeout, stdin=subprocess.DEVNULL)
        except subprocess.TimeoutExpired:
            raise FileFormatError(path, None, f"ezc3d did not finish reading it within {timeout:g} s "
                                  f"(a corrupt file?)") from None
        if proc.returncode != 0:
            rc = proc.returncode
            how = (f"crashed with signal {signal.Signals(-rc).name}" if rc < 0 and -rc in signal.valid_signals()
                   else f"exited with status {rc}")
            tail = proc.stderr.decode("utf-8", "replace").strip().splitlines()[-1:] or [""]
            raise FileFormatError(path, None, f"ezc3d {how} while reading it; the file is corrupt in a way "
                                  f"the header and parameter checks did not catch {tail[0][:200]}".rstrip())
        with open(out, "rb") as fh:
            result = pickle.load(fh)  # written by our own child script
    finally:
        try:
            os.unlink(out)
        except FileNotFoundError:
            pass
    if "error" in result:
        raise FileFormatError(path, None, f"ezc3d could not read it as C3D ({result['error']})")
    return result["ok"]


def _marker_data(path: Path, raw: dict, layout: C3DLayout, strip_prefix: bool) -> MarkerData:
    pts = np.asarray(raw["points"], float)  # (4, M, T)
    if pts.ndim != 3 or pts.shape[0] < 3:
        raise FileFormatError(path, None, f"ezc3d returned points of shape {pts.shape}, expected (4, M, T)")
    n_pts = pts.shape[1]
    if n_pts != layout.n_points:
        raise FileFormatError(path, None, f"ezc3d read {n_pts} points, the header says {layout.n_points}")
    labels: list[str] = list(raw["labels"])
    if len(labels) < n_pts:
        raise FileFormatError(path, None, f"POINT:LABELS has {len(labels)} labels for {n_pts} points",
                              at="parameter POINT:LABELS")
    labels = [lab.strip() for lab in labels[:n_pts]]
    if strip_prefix:
        labels = [lab.split(":", 1)[1] if ":" in lab else lab for lab in labels]
    T = min(pts.shape[2], layout.n_frames_complete)  # a partial last frame is not data
    xyz = np.transpose(pts[:3, :, :T], (2, 1, 0)).copy()  # (T, M, 3)
    res = raw.get("residuals")
    if res is not None and np.size(res):
        xyz[np.asarray(res)[:, :T].T < 0] = np.nan
    bad = np.isinf(xyz)
    if bad.any():
        warnings.warn(f"{path}: {int(bad.any(axis=2).sum())} point samples have infinite coordinates; "
                      f"they are treated as gaps (NaN)", MocapGraphWarning, stacklevel=3)
    xyz[np.any(~np.isfinite(xyz), axis=2) | np.all(xyz == 0.0, axis=2)] = np.nan
    if T < layout.n_frames_expected:
        warnings.warn(f"{path}: read {T} of the {layout.n_frames_expected} frames the header announces "
                      f"(frames {layout.first_frame}..{layout.last_frame}); the file ends early (truncated copy?)",
                      MocapGraphWarning, stacklevel=3)
    rate = float(raw["rate"])
    if not (np.isfinite(rate) and rate > 0):
        raise FileFormatError(path, None, f"POINT:RATE must be a positive number, got {rate!r}",
                              at="parameter POINT:RATE")
    units = str(raw.get("units") or "mm")
    time = (int(raw.get("first_frame", 0)) + np.arange(T)) / rate
    return MarkerData(tuple(labels), xyz.reshape(T, 3 * n_pts), rate, units, time)
