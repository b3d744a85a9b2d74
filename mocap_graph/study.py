"""Whole studies: many subjects and trials, one calibration per subject, run serially or on Dask.

A **study manifest** (TOML, docs/study.md) lists the subjects; each subject is one task: its
model, its static trial(s) and movement trials share one calibration graph (:func:`mocap_graph.fit.fit`)::

    [study]
    name = "walking"            # optional
    [defaults]                  # options of fit() for every subject (optional)
    method = "smoother"
    estimate = "markers"
    [[subject]]
    id = "S01"
    model = "S01/model.osim"    # paths relative to the manifest's folder
    static = ["S01/static.trc"] # optional, a string or a list
    trials = ["S01/walk1.trc", "S01/walk2.trc"]
    map = "vicon_to_osim.csv"   # optional marker mapping
    [subject.options]           # optional, overrides [defaults]
    up_axis = "z"

:func:`run_study` runs every task and returns the **study table** (one row per trial); it writes
``DIR/subjects/<id>/`` (the outputs of :meth:`FitResult.write` plus ``task.json``),
``DIR/study.csv``, ``DIR/study.parquet`` (if ``pyarrow`` is installed) and ``DIR/summary.html`` /
``DIR/summary.png`` (if ``matplotlib`` is installed).

- **Where it runs**: ``client=None`` starts a ``dask.distributed`` local cluster (one worker
  process per core, one thread each, BLAS limited to one thread); a ``distributed.Client`` (or a
  scheduler address) uses an existing cluster, whatever deployed it (Coiled, dask-kubernetes,
  dask-jobqueue); ``client="serial"`` runs in this process without Dask.
- **Failures are contained**: a task that fails on its input (a :class:`~mocap_graph.errors.MocapGraphError`
  or ``OSError``: a corrupt file, a missing one, a model that does not fit the data) is reported
  with its error, not retried; any other exception is retried ``retries`` times (a lost worker
  too: Dask re-runs its tasks elsewhere), then reported. Other tasks carry on.
- **Resumable**: a task whose ``task.json`` exists with the same key is not run again; the key
  hashes the contents of every input file, the task's options and the package version.
  A task's folder is written under a temporary name and renamed when complete.
- **Same numbers everywhere**: the work of a task is the same function in every case, and every
  estimator runs its dense algebra single-threaded, so a trial's result is bit-identical alone, in
  a local batch or on a cluster (tested).
"""

from __future__ import annotations

import hashlib
import inspect
import json
import os
import shutil
import sys
import tempfile
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import FileFormatError, MocapGraphError, OptionError, require_extra

__all__ = ["Manifest", "StudyResult", "SubjectTask", "read_manifest", "run_study", "run_subject"]

#: The study table's columns, in order (units in the names).
COLUMNS = ("subject", "trial", "static", "status", "frames", "missing_fraction", "iterations",
           "converged", "rms_median_mm", "rms_max_mm", "worst_marker", "rms_per_marker_mm",
           "least_identified", "outliers_flagged", "wall_time_s", "error")

_SUBJECT_KEYS = {"id", "model", "static", "trials", "map", "options"}


@dataclass(frozen=True)
class SubjectTask:
    """One subject: paths are absolute; ``options`` are keyword arguments of :func:`~mocap_graph.fit.fit`."""

    subject: str
    model: Path
    trials: tuple[Path, ...]
    static: tuple[Path, ...] = ()
    mapping: Path | None = None
    options: tuple[tuple[str, Any], ...] = ()

    def key(self) -> str:
        """sha256 of the inputs' contents, the options and the package version (the resume key)."""
        from . import __version__

        h = hashlib.sha256()
        h.update(f"mocap_graph {__version__}\n".encode())
        for p in (self.model, *self.static, *self.trials, *([self.mapping] if self.mapping else [])):
            h.update(f"{p.name}\n".encode())
            h.update(_file_digest(p).encode())
        h.update(json.dumps([[k, _jsonable(v)] for k, v in self.options], sort_keys=True).encode())
        return h.hexdigest()


@dataclass(frozen=True)
class Manifest:
    """A study: ``name``, ``path`` of the manifest, ``subjects`` (one :class:`SubjectTask` each)."""

    name: str
    path: Path | None
    subjects: tuple[SubjectTask, ...]


@dataclass(frozen=True)
class StudyResult:
    """What :func:`run_study` returns: ``rows`` (one dict per trial, keys :data:`COLUMNS`),
    ``out`` (the output folder), ``ran`` / ``skipped`` / ``failed`` (subject ids), ``seconds``
    (wall time) and ``files`` (table and summary paths)."""

    rows: list[dict]
    out: Path
    ran: tuple[str, ...]
    skipped: tuple[str, ...]
    failed: tuple[str, ...]
    seconds: float
    files: tuple[Path, ...] = field(default=())

    def column(self, name: str) -> list:
        return [r[name] for r in self.rows]


# ------------------------------------------------------------------------------ the manifest
def _file_digest(path: Path) -> str:
    h = hashlib.sha256()
    try:
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
    except OSError:
        return "missing"  # the task reports the missing file when it runs
    return h.hexdigest()


def _jsonable(v: Any) -> Any:
    if isinstance(v, Path):
        return str(v)
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if hasattr(v, "item") and callable(v.item):
        return v.item()
    return v


def _line_of(text: str, needle: str) -> int | None:
    for i, line in enumerate(text.splitlines(), 1):
        if needle in line:
            return i
    return None


def _fit_options() -> set[str]:
    from .fit import fit

    names = set(inspect.signature(fit).parameters)
    return names - {"model", "trials", "static", "mapping", "progress"}


def read_manifest(path: str | Path) -> Manifest:
    """Parse a study manifest (module docstring). Errors name the file, the line and the subject:
    missing keys, unknown keys or options, duplicate subject ids, input files that do not exist."""
    p = Path(path)
    if p.is_dir():
        raise FileFormatError(p, None, "is a folder, not a study manifest (a .toml file)")
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FileFormatError(p, None, "no such file") from None
    except UnicodeDecodeError as e:
        raise FileFormatError(p, None, f"is not UTF-8 text (byte {e.start})") from None
    if sys.version_info >= (3, 11):
        import tomllib
    else:  # pragma: no cover - Python 3.10
        import tomli as tomllib
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise FileFormatError(p, getattr(e, "lineno", None), f"not valid TOML: {e}") from None
    unknown = set(doc) - {"study", "defaults", "subject"}
    if unknown:
        k = sorted(unknown)[0]
        raise FileFormatError(p, _line_of(text, k), f"unknown table [{k}]; expected [study], [defaults], [[subject]]")
    allowed = _fit_options()
    defaults = dict(doc.get("defaults", {}))
    for k in defaults:
        if k not in allowed:
            raise FileFormatError(p, _line_of(text, k), f"[defaults]: unknown option {k!r}; fit() accepts {sorted(allowed)}")
    subjects = doc.get("subject", [])
    if not isinstance(subjects, list) or not subjects:
        raise FileFormatError(p, None, "no [[subject]] tables: a study needs at least one subject")
    base = p.parent
    tasks: list[SubjectTask] = []
    seen: set[str] = set()
    for i, s in enumerate(subjects, 1):
        where = f"subject {i}"
        sid = s.get("id")
        if not isinstance(sid, str) or not sid.strip():
            raise FileFormatError(p, None, f"{where}: 'id' (a non-empty string) is required")
        line = _line_of(text, f'"{sid}"')
        where = f"subject {sid!r}"
        if sid in seen:
            raise FileFormatError(p, line, f"{where}: duplicate subject id")
        if any(c in sid for c in "/\\") or sid in (".", ".."):
            raise FileFormatError(p, line, f"{where}: the id names a folder; it must not contain '/' or '\\'")
        seen.add(sid)
        extra = set(s) - _SUBJECT_KEYS
        if extra:
            raise FileFormatError(p, line, f"{where}: unknown key {sorted(extra)[0]!r}; expected {sorted(_SUBJECT_KEYS)}")
        for key in ("model", "trials"):
            if key not in s:
                raise FileFormatError(p, line, f"{where}: {key!r} is required")

        def paths(value: Any, key: str) -> tuple[Path, ...]:
            vals = [value] if isinstance(value, str) else value
            if not isinstance(vals, list) or not all(isinstance(v, str) for v in vals):
                raise FileFormatError(p, line, f"{where}: {key!r} must be a path or a list of paths")
            out = tuple((base / v).resolve() for v in vals)
            for v, q in zip(vals, out):
                if not q.exists():
                    raise FileFormatError(p, _line_of(text, v) or line, f"{where}: {key} file {v!r} does not exist ({q})")
            return out

        model = paths(s["model"], "model")
        if len(model) != 1:
            raise FileFormatError(p, line, f"{where}: 'model' must be one path")
        trials = paths(s["trials"], "trials")
        if not trials:
            raise FileFormatError(p, line, f"{where}: 'trials' is empty")
        static = paths(s.get("static", []), "static")
        mapping = paths(s["map"], "map")[0] if "map" in s else None
        opts = dict(defaults)
        own = s.get("options", {})
        if not isinstance(own, dict):
            raise FileFormatError(p, line, f"{where}: 'options' must be a table")
        for k in own:
            if k not in allowed:
                raise FileFormatError(p, _line_of(text, k) or line, f"{where}: unknown option {k!r}; fit() accepts {sorted(allowed)}")
        opts.update(own)
        tasks.append(SubjectTask(sid, model[0], trials, static, mapping, tuple(sorted(opts.items()))))
    name = str(doc.get("study", {}).get("name", p.stem))
    return Manifest(name, p, tuple(tasks))


# ------------------------------------------------------------------------------ one task
def _rows_of(task: SubjectTask, res: Any) -> list[dict]:
    """Study-table rows (one per trial) of a :class:`~mocap_graph.fit.FitResult`."""
    import numpy as np

    weakest = "; ".join(f"{r:.2f}: " + " ".join(f"{w:+.2f} {n}" for n, w in list(c.items())[:3])
                        for r, c in res.weakest[:2])
    rows = []
    for k, t in enumerate(res.trials):
        rms = res.rms_per_marker_mm(k)
        fin = {n: v for n, v in rms.items() if np.isfinite(v)}
        vals = np.array(list(fin.values())) if fin else np.array([np.nan])
        out = res.outliers[k] if k < len(res.outliers) else None
        Y = np.asarray(t.data.Y)
        rows.append({
            "subject": task.subject, "trial": t.name, "static": bool(t.static), "status": "ok",
            "frames": int(t.data.n_frames),
            "missing_fraction": float(np.mean(np.isnan(Y))) if Y.size else 0.0,
            "iterations": int(res.iterations), "converged": bool(res.converged),
            "rms_median_mm": float(np.median(vals)), "rms_max_mm": float(np.max(vals)),
            "worst_marker": max(fin, key=lambda n: fin[n]) if fin else "",
            "rms_per_marker_mm": json.dumps({n: round(float(v), 4) for n, v in fin.items()}),
            "least_identified": weakest,
            "outliers_flagged": int(np.count_nonzero(out)) if out is not None else 0,
            "wall_time_s": float(res.seconds), "error": ""})
    return rows


def _failed_rows(task: SubjectTask, error: str, seconds: float) -> list[dict]:
    base = dict.fromkeys(COLUMNS, None)
    rows = []
    for i, t in enumerate((*task.static, *task.trials)):
        r = dict(base, subject=task.subject, trial=t.name, static=i < len(task.static), status="failed",
                 wall_time_s=seconds, error=error)
        rows.append(r)
    return rows


def _task_dir(out: Path, subject: str) -> Path:
    return out / "subjects" / subject


def _done(out: Path, task: SubjectTask) -> list[dict] | None:
    """The stored rows of a completed task with the same key, else None."""
    f = _task_dir(out, task.subject) / "task.json"
    try:
        rec = json.loads(f.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if rec.get("key") != task.key() or rec.get("status") != "ok":
        return None
    return list(rec["rows"])


def run_subject(task: SubjectTask, out: str | Path) -> dict:
    """Run one subject (all its trials in one :func:`~mocap_graph.fit.fit`) and write its folder.

    Returns ``{"subject", "status" ("ok"/"failed"), "rows", "error", "seconds"}``. An input
    problem (:class:`~mocap_graph.errors.MocapGraphError`, ``OSError``) is a ``"failed"``
    record; any other exception propagates (so Dask can retry it)."""
    from ._threads import single_threaded_blas
    from .fit import fit
    from .io._atomic import atomic_write

    out = Path(out)
    t0 = time.perf_counter()
    final = _task_dir(out, task.subject)
    try:
        with single_threaded_blas(), warnings.catch_warnings():
            warnings.simplefilter("ignore")  # warnings are in the result's fields
            res = fit(task.model, list(task.trials), static=list(task.static) or None,
                      mapping=task.mapping, **dict(task.options))
        rows = _rows_of(task, res)
        final.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{task.subject}.", dir=final.parent))
        try:
            res.write(tmp)
            atomic_write(tmp / "summary.txt", res.summary() + "\n")
            rec = {"key": task.key(), "status": "ok", "subject": task.subject, "rows": rows}
            atomic_write(tmp / "task.json", json.dumps(rec, indent=1, default=_jsonable))
            if final.exists():
                shutil.rmtree(final)
            os.replace(tmp, final)
        finally:
            if tmp.exists():
                shutil.rmtree(tmp, ignore_errors=True)
        return {"subject": task.subject, "status": "ok", "rows": rows, "error": "",
                "seconds": time.perf_counter() - t0}
    except (MocapGraphError, OSError) as e:
        msg = f"{type(e).__name__}: {e}"
        return {"subject": task.subject, "status": "failed", "rows": _failed_rows(task, msg, time.perf_counter() - t0),
                "error": msg, "seconds": time.perf_counter() - t0}


# ------------------------------------------------------------------------------ the study
def _client(client: Any) -> tuple[Any, Callable[[], None]]:
    """(client, close) for ``client``: None -> a new LocalCluster, an address -> Client(address)."""
    distributed = require_extra("distributed", "study")
    if isinstance(client, distributed.Client):
        return client, lambda: None
    if isinstance(client, str):
        c = distributed.Client(client)
        return c, c.close
    env = {k: "1" for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
    cluster = distributed.LocalCluster(n_workers=os.cpu_count() or 1, threads_per_worker=1,
                                       processes=True, dashboard_address=None,
                                       env=env)
    c = distributed.Client(cluster)

    def close() -> None:
        c.close()
        cluster.close()

    return c, close


def run_study(manifest: Manifest | str | Path, out: str | Path, *, client: Any = None, retries: int = 1,
              progress: Callable[[str], None] | None = None, report: bool = True) -> StudyResult:
    """Run every subject of ``manifest`` (a :class:`Manifest` or a path) into ``out``.

    ``client``: None (a local Dask cluster), a ``distributed.Client`` or scheduler address, or
    ``"serial"`` (this process, no Dask). ``retries``: how often a task that raised something
    other than an input error (or lost its worker) is re-run. ``progress``: called with one line
    per finished task. Tasks whose outputs exist with the same key are skipped (module docstring).
    Returns the :class:`StudyResult`; the table is also written as CSV (and Parquet / HTML / PNG
    where the optional packages are installed)."""
    man = manifest if isinstance(manifest, Manifest) else read_manifest(manifest)
    if not isinstance(retries, int) or retries < 0:
        raise OptionError(f"retries must be a non-negative integer, got {retries!r}")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OptionError(f"out {out}: exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    say = progress or (lambda msg: None)
    t0 = time.perf_counter()
    results: dict[str, list[dict]] = {}
    skipped, todo = [], []
    for task in man.subjects:
        rows = _done(out, task)
        if rows is not None:
            results[task.subject] = rows
            skipped.append(task.subject)
        else:
            todo.append(task)
    if skipped:
        say(f"{len(skipped)} of {len(man.subjects)} subjects unchanged since their last run: skipped")
    failed: list[str] = []
    n = len(todo)

    def record(task: SubjectTask, rec: dict, i: int) -> None:
        results[task.subject] = rec["rows"]
        if rec["status"] != "ok":
            failed.append(task.subject)
        say(f"[{i}/{n}] {task.subject}: {rec['status']} ({rec['seconds']:.1f} s)"
            + (f": {rec['error']}" if rec["error"] else ""))

    if todo and client == "serial":
        for i, task in enumerate(todo, 1):
            for attempt in range(retries + 1):
                try:
                    rec = run_subject(task, out)
                    break
                except Exception as e:  # noqa: BLE001 - contained: reported in the table
                    if attempt == retries:
                        msg = f"{type(e).__name__}: {e}"
                        rec = {"subject": task.subject, "status": "failed", "error": msg, "seconds": 0.0,
                               "rows": _failed_rows(task, msg, 0.0)}
            record(task, rec, i)
    elif todo:
        c, close = _client(client)
        try:
            distributed = require_extra("distributed", "study")
            futures = {c.submit(run_subject, task, str(out.resolve()), retries=retries, pure=False,
                                key=f"mocap_graph-{task.subject}-{task.key()[:12]}"): task for task in todo}
            say(f"{n} subjects on {len(c.scheduler_info().get('workers', {}))} Dask workers")
            for i, fut in enumerate(distributed.as_completed(futures), 1):
                task = futures[fut]
                try:
                    rec = fut.result()
                except Exception as e:  # noqa: BLE001 - a task's error or a lost worker: reported
                    msg = f"{type(e).__name__}: {e}"
                    rec = {"subject": task.subject, "status": "failed", "error": msg, "seconds": 0.0,
                           "rows": _failed_rows(task, msg, 0.0)}
                record(task, rec, i)
        finally:
            close()
    rows = [r for task in man.subjects for r in results.get(task.subject, [])]
    files = _write_table(out, rows, man.name, report=report)
    return StudyResult(rows, out, tuple(t.subject for t in todo), tuple(skipped), tuple(failed),
                       time.perf_counter() - t0, tuple(files))


# ------------------------------------------------------------------------------ the table
def _write_table(out: Path, rows: Sequence[Mapping], name: str, *, report: bool) -> list[Path]:
    import csv
    import io

    from .io._atomic import atomic_write

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(COLUMNS)
    for r in rows:
        w.writerow(["" if r.get(k) is None else r.get(k) for k in COLUMNS])
    files = [atomic_write(out / "study.csv", buf.getvalue())]
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        pass
    else:
        table = pa.Table.from_pylist([{k: r.get(k) for k in COLUMNS} for r in rows])
        tmp = out / ".study.parquet.tmp"
        pq.write_table(table, tmp)
        os.replace(tmp, out / "study.parquet")
        files.append(out / "study.parquet")
    if report:
        files += _summary(out, rows, name)
    return files


def _summary(out: Path, rows: Sequence[Mapping], name: str) -> list[Path]:
    """One-page HTML (table + the PNG) of the study."""
    from html import escape

    from .io._atomic import atomic_write

    files = []
    png = None
    try:  # the object API: no pyplot state, the user's backend untouched
        from matplotlib.figure import Figure
    except ImportError:
        Figure = None  # type: ignore[assignment,misc]
    ok = [r for r in rows if r["status"] == "ok"]
    if Figure is not None and ok:
        fig = Figure(figsize=(10, 0.8 + 0.25 * len(ok)))
        a1, a2 = fig.subplots(1, 2)
        labels = [f"{r['subject']}/{Path(r['trial']).stem}" for r in ok]
        a1.barh(labels, [r["rms_median_mm"] for r in ok], color="tab:blue")
        a1.set_xlabel("marker residual RMS, median over markers (mm)")
        a1.invert_yaxis()
        a2.barh(labels, [r["wall_time_s"] for r in ok], color="tab:gray")
        a2.set_xlabel("wall time per subject (s)")
        a2.invert_yaxis()
        a2.set_yticklabels([])
        fig.suptitle(f"{name}: {len(ok)} trials ok, {len(rows) - len(ok)} failed")
        fig.tight_layout()
        png = out / "summary.png"
        import io

        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=100)
        atomic_write(png, buf.getvalue())
        files.append(png)
    shown = ("subject", "trial", "status", "frames", "missing_fraction", "iterations", "converged",
             "rms_median_mm", "rms_max_mm", "worst_marker", "outliers_flagged", "wall_time_s", "error")

    def cell(v: Any) -> str:
        if isinstance(v, float):
            return f"{v:.3g}"
        return escape("" if v is None else str(v))

    body = "".join("<tr>" + "".join(f"<td>{cell(r[k])}</td>" for k in shown) + "</tr>\n" for r in rows)
    html = (f"<!doctype html><meta charset='utf-8'><title>{escape(name)}</title>"
            f"<h1>{escape(name)}</h1><p>{len(rows)} trials, {len(ok)} ok, {len(rows) - len(ok)} failed. "
            "Units: mm for residuals, s for wall time.</p>"
            + (f"<img src='{png.name}' alt='summary plot'>" if png else "")
            + "<table border=1 cellspacing=0 cellpadding=3><tr>" + "".join(f"<th>{k}</th>" for k in shown)
            + "</tr>\n" + body + "</table>")
    files.append(atomic_write(out / "summary.html", html))
    return files


# ------------------------------------------------------------------------------ a synthetic study
def study_arm_model():
    """The model of :func:`write_synthetic_study`: a free base with three markers, a shoulder
    hinge (z) and an elbow hinge (z), two markers per moving segment (metres)::

        world ─T─ base ─R─ trunk ─┬─T─ trunk_m1..m3 [position]
                                  └─H(z)─ shoulder ─T─ upper ─┬─T─ upper_m1, upper_m2 [position]
                                                             └─H(z)─ elbow ─T─ fore_m1, fore_m2 [position]
    """
    from .model import KinematicModel, Segment

    segs = [Segment("world", None),
            Segment("base", "world", "translation", category="time-varying"),
            Segment("trunk", "base", "rotation", category="time-varying")]
    segs += [Segment(f"trunk_m{i}", "trunk", "translation", category="constant", sensor="position") for i in (1, 2, 3)]
    segs += [Segment("shoulder", "trunk", "hinge", "z", "time-varying"),
             Segment("upper", "shoulder", "translation", category="constant")]
    segs += [Segment(f"upper_m{i}", "shoulder", "translation", category="constant", sensor="position") for i in (1, 2)]
    segs += [Segment("elbow", "upper", "hinge", "z", "time-varying")]
    segs += [Segment(f"fore_m{i}", "elbow", "translation", category="constant", sensor="position") for i in (1, 2)]
    return KinematicModel.from_segments(segs)


def _arm_truth(model, rng) -> Any:
    import numpy as np

    x = np.zeros(model.nX)

    def put(name: str, v) -> None:
        i = model.state_index(name)
        x[i:i + len(v)] = v

    put("base.offset.x", [0.2, 0.1, 1.2])
    put("trunk_m1.offset.x", [0.1, 0.0, 0.05] + rng.normal(0, 0.01, 3))
    put("trunk_m2.offset.x", [-0.1, 0.05, 0.0] + rng.normal(0, 0.01, 3))
    put("trunk_m3.offset.x", [0.0, -0.1, 0.1] + rng.normal(0, 0.01, 3))
    put("upper.offset.x", [0.30 * rng.uniform(0.9, 1.1), 0.0, 0.0])
    put("upper_m1.offset.x", [0.1, 0.03, 0.0] + rng.normal(0, 0.005, 3))
    put("upper_m2.offset.x", [0.22, -0.03, 0.02] + rng.normal(0, 0.005, 3))
    put("fore_m1.offset.x", [0.12, 0.02, 0.0] + rng.normal(0, 0.005, 3))
    put("fore_m2.offset.x", [0.25, 0.0, 0.03] + rng.normal(0, 0.005, 3))
    return x


def write_synthetic_study(folder: str | Path, *, n_subjects: int = 6, n_trials: int = 3, frames: int = 200,
                          rate: float = 100.0, seed: int = 0) -> Path:
    """Write a study of ``n_subjects`` x ``n_trials`` simulated trials of :func:`study_arm_model`
    (each subject its own segment length and marker placements; a model file per subject, its
    upper-arm markers placed 5 mm off for the calibration to find; a TRC per trial in millimetres,
    marker noise 1 mm, 2% gaps) and its manifest; returns the manifest's path."""
    import numpy as np

    from .io.trc import MarkerData
    from .io.writers import write_trc
    from .modelfile import write_model_file
    from .simulate import simulate

    if n_subjects < 1 or n_trials < 1 or frames < 2:
        raise OptionError(f"need n_subjects >= 1, n_trials >= 1, frames >= 2; got {n_subjects}, {n_trials}, {frames}")
    root = Path(folder)
    root.mkdir(parents=True, exist_ok=True)
    model = study_arm_model()
    names = tuple(model.names[s] for s in model.sensor_segments)
    motion = np.zeros(model.nX)
    motion[model.time_varying_indices] = 0.1
    for nm, s in (("shoulder.angle", 0.6), ("elbow.angle", 0.6)):
        motion[model.state_index(nm)] = s
    lines = ['[study]', 'name = "synthetic arm study"', '', '[defaults]', 'method = "smoother"', '']
    for i in range(n_subjects):
        sid = f"S{i + 1:02d}"
        rng = np.random.default_rng([seed, i])
        sub = root / sid
        sub.mkdir(exist_ok=True)
        truth = _arm_truth(model, rng)
        # the model file's marker placements: the upper arm's off by 5 mm (fit calibrates them);
        # the root's and the end segment's as measured (fit keeps those known: docs/fit.md)
        guess = truth.copy()
        for nm in ("upper_m1", "upper_m2"):
            i = model.state_index(f"{nm}.offset.x")
            guess[i:i + 3] += rng.normal(0.0, 0.005, 3)
        write_model_file(model, sub / "model.toml", x0=guess, units="m")
        trials = []
        for k in range(n_trials):
            sim = simulate(model, frames, x_base=truth, motion_std=motion, dt=1.0 / rate, position_noise=0.001,
                           angle_noise=0.01, cutoff_hz=1.0, missing_fraction=0.02, seed=rng)
            t = np.arange(frames) / rate
            write_trc(sub / f"trial{k + 1}.trc", MarkerData(names, sim.Y * 1000.0, rate, "mm", t))
            trials.append(f'"{sid}/trial{k + 1}.trc"')
        lines += ["[[subject]]", f'id = "{sid}"', f'model = "{sid}/model.toml"', f"trials = [{', '.join(trials)}]", ""]
    man = root / "study.toml"
    from .io._atomic import atomic_write

    atomic_write(man, "\n".join(lines))
    return man
