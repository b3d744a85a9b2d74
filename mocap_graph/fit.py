"""One subject from a lab's files to results: :func:`load_model`, :func:`fit`, :func:`compare`.

``fit(model, trials, static=...)`` does, in order (docs/fit.md):

1. load the model (:func:`load_model`: ``.osim``, a segment-matrix text file, a ``.toml``
   model file, or a model already built) and read every trial (``.trc``, ``.c3d``, ``.tsv``,
   ``.csv``);
2. reconcile each trial with the model (:mod:`mocap_graph.mapping`): marker names (a mapping
   file, prefixes, case), length units, up axis; every conversion becomes a note;
3. choose what is estimated (``estimate``) and the priors (:func:`~mocap_graph.priors.physical_priors`
   by default), and an initial state from the markers (:mod:`mocap_graph.initial_pose`);
4. estimate: the batch smoother over all trials at once (one calibration shared by the static
   and the movement trials, :func:`~mocap_graph.graph.smooth_trials`), or the Gauss-Newton filter
   (trial after trial, the constants' posterior carried over), or both;
5. with ``noise="estimate"``, the marker noise and the joints' drift rates estimated from the
   trials by EM on the smoother (:func:`mocap_graph.noise.estimate_noise`, docs/noise.md) and
   the smoother's answer at that noise;
6. return a :class:`FitResult` (``summary()``, ``write(out_dir)``).

``estimate`` — which constants the data may change (what the lower-level ``mode`` argument of
the estimators, 1 time-varying / 2 constants / 3 both, cannot say on its own):

- ``"markers"`` (default): the marker offsets on their segments only (except those of the
  markers on the root body and on end bodies, which joint angles would absorb: docs/fit.md);
  every other constant (segment lengths, joint locations and orientations) is *known*, kept at
  the model's value.
  This is right for a model already scaled to the subject (OpenSim's ``subject01_simbody.osim``):
  re-calibrating its skeletal constants from one session is neither needed nor well posed;
- ``"all"``: every constant is estimated (an unscaled model, with care: see the least-identified
  directions of the summary);
- ``"none"``: no constant is estimated (inverse kinematics with the model as given).
"""

from __future__ import annotations

import time as _time
import warnings
import xml.etree.ElementTree as ET
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from .errors import DataNotFoundError, DataShapeError, FileFormatError, ModelError, MocapGraphWarning, OptionError
from .io.trc import MarkerData
from .model import Category, KinematicModel, SensorType
from .initial_pose import marker_columns
from .priors import Priors, check_priors, constant_kinds, physical_priors

__all__ = ["ESTIMATE_CHOICES", "METHOD_CHOICES", "NOISE_CHOICES", "FitResult", "LoadedModel", "compare", "fit",
           "load_model", "read_segment_file"]

ESTIMATE_CHOICES = ("markers", "all", "none")
METHOD_CHOICES = ("smoother", "filter", "both")
NOISE_CHOICES = ("given", "estimate")
# EM's options a fit passes on (noise_options=): the rest are the fit's own (the per-marker and
# per-entry layout noise.json is written in, the mode, the smoother's config, the first solve)
NOISE_OPTIONS = ("starts", "start_spread", "max_iterations", "tol", "uncertainty", "outlier_rounds", "accelerate",
                 "max_halvings")
_MM = {"m": 1000.0, "cm": 10.0, "mm": 1.0}


# ------------------------------------------------------------------------------ model loading
@dataclass(frozen=True)
class LoadedModel:
    """A model ready for :func:`fit`: ``model``; ``x0`` (nX,) its default state and constants;
    ``marker_names`` its position sensors in measurement order; ``units`` its length unit;
    ``up_axis`` its vertical (``'y'`` for OpenSim, from ``<gravity>``; None when unknown);
    ``osim`` the :class:`~mocap_graph.io.OsimImport` (coordinate names and units) or None;
    ``prior_std`` (nX,) per-entry prior standard deviations from a model file (NaN: use the
    default) or None; ``source``; ``notes``."""

    model: KinematicModel
    x0: np.ndarray
    marker_names: tuple[str, ...]
    units: str = "m"
    up_axis: str | None = None
    osim: Any = None
    prior_std: np.ndarray | None = None
    source: str = ""
    notes: tuple[str, ...] = ()


def read_segment_file(path: str | Path) -> np.ndarray:
    """N x 5 numbers ``parent joint sensor axis category`` from a text file (whitespace or
    commas; ``#`` and ``%`` start comments; format in docs/model-format.md). Errors name the
    file and line (:class:`~mocap_graph.errors.ModelError`)."""
    p = Path(path)
    if not p.exists():
        raise DataNotFoundError(f"segment file {str(path)!r} does not exist")
    if not p.is_file():
        raise ModelError(f"{path}: is a directory, not a segment file")
    rows: list[list[float]] = []
    try:
        content = p.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ModelError(f"{path}: not a text file (byte {exc.start + 1} is not UTF-8); a segment "
                         "file holds N rows of 5 integers") from None
    for lineno, line in enumerate(content.splitlines(), start=1):
        text = line.split("#")[0].split("%")[0].replace(",", " ").strip()
        if not text:
            continue
        try:
            vals = [float(v) for v in text.split()]
        except ValueError:
            raise ModelError(f"{path}, line {lineno} (segment row {len(rows) + 1}): "
                             f"not numbers: {line.strip()!r}") from None
        if len(vals) != 5:
            raise ModelError(f"{path}, line {lineno} (segment row {len(rows) + 1}): expected 5 "
                             f"values [parent joint sensor axis category], got {len(vals)}")
        rows.append(vals)
    if not rows:
        raise ModelError(f"{path}: no segment rows found")
    return np.array(rows)


def _position_sensor_names(model: KinematicModel) -> tuple[str, ...]:
    return tuple(model.names[s] for s in model.sensor_segments if model.sensor[s] == SensorType.POSITION)


def _osim_up_axis(path: Path) -> str | None:
    """The vertical of an ``.osim`` model: minus its ``<gravity>`` rounded to a signed axis."""
    try:
        root = ET.parse(path).getroot()
        g = root.findtext(".//Model/gravity") or root.findtext(".//gravity")
        v = np.array([float(s) for s in (g or "").split()])
    except (ET.ParseError, ValueError, OSError):
        return None
    if v.size != 3 or not np.any(v):
        return None
    k = int(np.argmax(np.abs(v)))
    return ("-" if v[k] > 0 else "") + "xyz"[k]


def _marker_set_beside(path: Path) -> Path | None:
    """A marker-set XML next to an ``.osim`` that has no markers of its own (``*Marker*.xml``;
    the one named after the model's stem first)."""
    cands = sorted(p for p in path.parent.glob("*.xml") if "marker" in p.name.lower())
    if not cands:
        return None
    stem = path.stem.split("_")[0].lower()
    cands.sort(key=lambda p: (not p.name.lower().startswith(stem), p.name))
    return cands[0]


def load_model(model: Any, *, units: str | None = None) -> LoadedModel:
    """A :class:`LoadedModel` from ``model``:

    - a path to an OpenSim ``.osim`` model (imported with :func:`~mocap_graph.io.import_osim`
      in metres; when the file has no markers, a marker set ``*Marker*.xml`` found beside it is
      used, with a note);
    - a path to a ``.toml`` model file (:func:`mocap_graph.modelfile.load_model_file`: model,
      ``x0``, per-entry prior std, units);
    - a path to any other text file: a segment matrix as ``mocap-graph check`` reads it
      (:func:`read_segment_file`; its position sensors are named after their segments, the
      constants start at 0, ``units`` default ``'m'``);
    - an :class:`~mocap_graph.io.OsimImport`, a :class:`~mocap_graph.model.KinematicModel` or a
      :class:`LoadedModel`.
    """
    from .io.opensim import OsimImport, import_osim

    if isinstance(model, LoadedModel):
        return model
    if isinstance(model, OsimImport):
        return LoadedModel(model.model, model.x0.copy(), tuple(model.marker_names), model.length_unit, "y",
                           model, None, model.source, tuple(model.notes))
    if isinstance(model, KinematicModel):
        return LoadedModel(model, np.zeros(model.nX), _position_sensor_names(model), units or "m", None,
                           None, None, "model")
    if not isinstance(model, (str, Path)):
        raise OptionError(f"model must be a path (.osim, .toml, segment file) or a KinematicModel, "
                          f"got {type(model).__name__}")
    p = Path(model)
    if not p.exists():
        raise DataNotFoundError(f"model file {p} does not exist")
    if p.is_dir():
        raise FileFormatError(p, None, "is a directory, not a model file")
    ext = p.suffix.lower()
    if ext == ".osim":
        notes: list[str] = []
        imp = import_osim(p, length_unit=units or "m")
        if not imp.marker_names:
            ms = _marker_set_beside(p)
            if ms is None:
                raise ModelError(f"{p}: the model has no markers and no marker set (*Marker*.xml) "
                                 "lies beside it")
            imp = import_osim(p, length_unit=units or "m", marker_set=ms)
            notes.append(f"markers from {ms.name} (the model file has none)")
        return LoadedModel(imp.model, imp.x0.copy(), tuple(imp.marker_names), imp.length_unit,
                           _osim_up_axis(p) or "y", imp, None, str(p), tuple(notes) + tuple(imp.notes))
    if ext == ".toml":
        try:
            from .modelfile import load_model_file  # type: ignore[attr-defined]
        except ImportError:
            raise OptionError(f"{p}: .toml model files need mocap_graph.modelfile, which this "
                              "version does not have") from None
        mf = load_model_file(p)
        m = mf.model
        std = np.asarray(getattr(mf, "prior_std", np.full(m.nX, np.nan)), float)
        return LoadedModel(m, np.asarray(mf.x0, float).copy(), _position_sensor_names(m),
                           units or getattr(mf, "units", "m") or "m", getattr(mf, "up_axis", None), None,
                           std, str(p))
    seg = read_segment_file(p)
    m = KinematicModel.from_segment_matrix(seg)
    return LoadedModel(m, np.zeros(m.nX), _position_sensor_names(m), units or "m", None, None, None, str(p),
                       ("segment-matrix model: constants start at 0",))


# ------------------------------------------------------------------------------ trials
def _read_trial(trial: Any) -> tuple[MarkerData, str]:
    if isinstance(trial, MarkerData):
        return trial, "trial"
    if not isinstance(trial, (str, Path)):
        raise OptionError(f"a trial must be a path or MarkerData, got {type(trial).__name__}")
    from .io import read_markers

    p = Path(trial)
    return read_markers(p), p.name


def _as_list(x: Any) -> list:
    if x is None:
        return []
    if isinstance(x, (str, Path, MarkerData)):
        return [x]
    return list(x)


# ------------------------------------------------------------------------------ result
@dataclass(frozen=True, eq=False)
class TrialFit:
    """One trial's result: ``name``; ``data`` (MarkerData in the model's marker order and
    units, after the unit and axis conversions); ``estimate`` (an
    :class:`~mocap_graph.results.Estimate`: ``X``, ``Err`` (T, nX), residuals, predictions)."""

    name: str
    data: MarkerData
    estimate: Any
    static: bool = False


@dataclass(frozen=True, eq=False)
class FitResult:
    """What :func:`fit` returns.

    ``model`` (:class:`LoadedModel`), ``trials`` (:class:`TrialFit` per trial, static trials
    first), ``method``, ``estimate`` (the ``estimate`` option), ``constants`` (names of all the
    model's constants), ``W`` / ``W_stderr`` (their values and standard errors; 0 for known
    ones), ``estimated`` (bool mask over the constants), ``priors``, ``iterations``,
    ``converged``, ``outliers`` (per trial a (T, n_sensors) bool mask), ``weakest`` (the
    least-identified directions of the estimated constants, as ``(ratio, {name: weight})``),
    ``notes`` (every conversion and guess), ``warnings``, ``seconds``, ``smoother`` /
    ``filter_estimates`` (the raw results of each method run), ``comparison`` (``method="both"``)
    and ``noise`` (the :class:`~mocap_graph.noise.NoiseEstimate` with ``noise="estimate"``, else
    None; ``priors`` then hold the estimated noise).
    """

    model: LoadedModel
    trials: list[TrialFit]
    method: str
    estimate: str
    constants: tuple[str, ...]
    W: np.ndarray
    W_stderr: np.ndarray
    estimated: np.ndarray
    priors: Priors
    iterations: int
    converged: bool
    outliers: list[np.ndarray]
    weakest: list
    notes: tuple[str, ...]
    warnings: tuple[str, ...] = ()
    seconds: float = 0.0
    smoother: Any = None
    filter_estimates: list | None = None
    comparison: str | None = None
    fitted_model: Any = field(default=None, repr=False)
    noise: Any = None

    @property
    def length_factor_mm(self) -> float:
        """Millimetres per model length unit."""
        return _MM.get(self.model.units, 1.0)

    def rms_per_marker_mm(self, trial: int | None = None) -> dict[str, float]:
        """RMS of the 3D marker residual (observed frames) per marker, in mm, over all trials
        (static ones included) or trial ``trial``."""
        tr = self.trials if trial is None else [self.trials[trial]]
        mk = self.model.marker_names
        s2 = np.zeros(len(mk))
        n = np.zeros(len(mk))
        for t in tr:
            r = np.asarray(t.estimate.residual, float)[:, marker_columns(t.estimate.model, residual=True)]
            d2 = np.sum(r ** 2, axis=2)
            ok = np.isfinite(d2)
            s2 += np.where(ok, d2, 0).sum(axis=0)
            n += ok.sum(axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            v = np.sqrt(s2 / n) * self.length_factor_mm
        return {name: float(x) for name, x in zip(mk, v)}

    def coordinates(self, trial: int = -1) -> tuple[tuple[str, ...], np.ndarray, np.ndarray, tuple[bool, ...]]:
        """``(names, values (T, C), stderr (T, C), rotational)`` of trial ``trial``: OpenSim
        coordinates for an ``.osim`` model (degrees for rotations, metres for translations),
        otherwise the time-varying state entries (degrees for angles, the model's unit for
        lengths)."""
        est = self.trials[trial].estimate
        osim = self.model.osim
        if osim is not None:
            cs = [c for c in osim.coordinates if c.state_index is not None and not c.locked]
            names = tuple(c.name for c in cs)
            vals = np.column_stack([c.from_state(est.X[:, c.state_index], in_degrees=True) for c in cs])
            L = {"m": 1.0, "cm": 0.01, "mm": 0.001}[osim.length_unit]
            se = np.column_stack([est.Err[:, c.state_index] / abs(c.scale) *
                                  (180.0 / np.pi if c.rotational else L) for c in cs])
            # from_state already divides translations by the unit's scale: values are metres
            return names, vals, se, tuple(c.rotational for c in cs)
        m = est.model
        idx = m.time_varying_indices
        rot = m.state_spatial[idx] == 2
        f = np.where(rot, 180.0 / np.pi, 1.0)
        return (tuple(m.state_names[i] for i in idx), est.X[:, idx] * f, est.Err[:, idx] * f,
                tuple(bool(r) for r in rot))

    def summary(self) -> str:
        """Frames, missing fraction, iterations, residual RMS per marker (mm), least-identified
        constants, outliers, notes."""
        lines = [f"fit: {self.model.source or 'model'} ({self.model.model.nP} time-varying entries, "
                 f"{int(self.estimated.sum())} of {len(self.constants)} constants estimated: "
                 f"estimate={self.estimate!r}), method {self.method}"]
        for t in self.trials:
            Y = t.data.Y
            lines.append(f"  {t.name}{' (static)' if t.static else ''}: {t.data.n_frames} frames at "
                         f"{t.data.rate:g} Hz, {np.mean(np.isnan(Y)) if Y.size else 0:.1%} missing")
        lines.append(f"  {self.iterations} iterations, {'converged' if self.converged else 'NOT converged'}, "
                     f"{self.seconds:.1f} s")
        rms = self.rms_per_marker_mm()
        fin = {k: v for k, v in rms.items() if np.isfinite(v)}
        if fin:
            allv = np.array(list(fin.values()))
            lines.append(f"  marker residual RMS (mm): median {np.median(allv):.1f}, max {allv.max():.1f} "
                         f"({max(fin, key=lambda k: fin[k])})")
            lines.append("    " + ", ".join(f"{k} {v:.1f}" for k, v in fin.items()))
        n_out = [int(np.count_nonzero(o)) for o in self.outliers]
        if any(n_out):
            mk = self.model.marker_names
            from .initial_pose import _position_sensors

            ps = _position_sensors(self.model.model)
            counts = np.sum([np.asarray(o, bool)[:, ps].sum(axis=0) for o in self.outliers], axis=0)
            worst = [f"{mk[i]} ({int(counts[i])})" for i in np.argsort(-counts)[:5] if counts[i]]
            lines.append(f"  outliers flagged: {sum(n_out)} marker samples left out; most: {', '.join(worst)}")
        else:
            lines.append("  outliers flagged: none")
        if self.weakest:
            lines.append("  least-identified constants (posterior/prior std along the direction):")
            for ratio, comp in self.weakest[:3]:
                terms = " ".join(f"{w:+.2f} {n}" for n, w in list(comp.items())[:4])
                lines.append(f"    {ratio:.2f}: {terms}")
        for w in self.warnings:
            lines.append(f"  warning: {w}")
        for n in self.notes:
            lines.append(f"  note: {n}")
        if self.comparison:
            lines.append(self.comparison)
        return "\n".join(lines)

    def export_osim(self, path: str | Path, *, template: str | Path | None = None,
                    marker_set: str | Path | None = None) -> Any:
        """The calibrated model as an ``.osim`` (:func:`mocap_graph.io.export_osim`: moved markers
        and joint frames, OpenSim loads it); ``template`` defaults to the ``.osim`` fitted. For a
        scaled fit use :func:`mocap_graph.scaling.export_scaled_osim`."""
        from .io.osim_export import export_osim

        if any(n.startswith("scale.") for n in self.model.model.names):
            raise OptionError("this result is of a scaled model: write it with "
                              "mocap_graph.scaling.export_scaled_osim(scale_fit, path)")
        return export_osim(self, template, path, marker_set=marker_set)

    def write(self, out_dir: str | Path) -> list[Path]:
        """Write every output into ``out_dir`` (created if needed); returns the paths.

        Per movement or static trial ``<stem>``: ``<stem>.mot`` (coordinates; degrees for
        rotations, metres for translations), ``<stem>_stderr.sto`` and ``<stem>_stderr.csv``
        (their standard errors, same units), ``<stem>_markers.trc`` (model-predicted markers for
        every frame: the gaps filled; in the data's file unit as read, the model's unit).
        Once: ``calibration.csv`` / ``calibration.json`` (every constant with its standard error,
        whether it was estimated, and the least-identified directions), with ``noise="estimate"``
        ``noise.json`` (each sensor's and each drift entry's std with its standard error, the
        EM history and its starts), ``fit.npz`` (states,
        standard errors, residuals, predictions, data, constants). Every file is written
        atomically.
        """
        from .io.writers import write_csv, write_json, write_mot, write_npz, write_sto, write_trc

        out = Path(out_dir)
        if out.exists() and not out.is_dir():
            raise OptionError(f"--out {out}: exists and is not a folder")
        out.mkdir(parents=True, exist_ok=True)
        paths: list[Path] = []
        stems: list[str] = []
        arrays: dict[str, np.ndarray] = {}
        for k, t in enumerate(self.trials):
            stem = Path(t.name).stem or f"trial{k + 1}"
            while stem in stems:
                stem += f"_{k + 1}"
            stems.append(stem)
            names, vals, se, rot = self.coordinates(k)
            time = np.asarray(t.data.time, float)
            paths.append(write_mot(out / f"{stem}.mot", time, names, vals, in_degrees=True,
                                   name=f"{stem} (mocap_graph fit)"))
            paths.append(write_sto(out / f"{stem}_stderr.sto", time, names, se, in_degrees=True,
                                   name=f"{stem} standard errors"))
            units = {n: ("deg" if r else "m" if self.model.osim is not None else self.model.units)
                     for n, r in zip(names, rot)}
            paths.append(write_csv(out / f"{stem}_stderr.csv", [f"{n} [{units[n]}]" for n in names], se, time=time))
            pred = np.asarray(t.estimate.prediction, float)[:, marker_columns(self.model.model).ravel()]
            paths.append(write_trc(out / f"{stem}_markers.trc",
                                   MarkerData(tuple(self.model.marker_names), pred, t.data.rate, self.model.units, time)))
            e = t.estimate
            arrays.update({f"{stem}_X": e.X, f"{stem}_stderr": e.Err, f"{stem}_residual": e.residual,
                           f"{stem}_prediction": e.prediction, f"{stem}_data": t.data.Y, f"{stem}_time": time})
        L = "m" if self.model.osim is not None else self.model.units
        m = self.model.model
        ci = m.constant_indices
        unit = [("rad" if m.state_spatial[i] == 2 else self.model.units) for i in ci]
        paths.append(_write_calibration_csv(out / "calibration.csv", self, unit))
        paths.append(write_json(out / "calibration.json", {
            "model": self.model.source, "units": self.model.units, "angles": "rad",
            "estimate": self.estimate, "method": self.method,
            "constants": [{"name": n, "value": float(v), "stderr": float(s), "unit": u, "estimated": bool(e)}
                          for n, v, s, u, e in zip(self.constants, self.W, self.W_stderr, unit, self.estimated)],
            "least_identified": [{"posterior_over_prior_std": float(r), "direction": comp}
                                 for r, comp in self.weakest],
            "notes": list(self.notes), "coordinate_units": {"rotations": "deg", "translations": L}}))
        arrays.update({"constants_value": self.W, "constants_stderr": self.W_stderr,
                       "constants_estimated": self.estimated,
                       "constants_name": np.array(self.constants, dtype=str),
                       "marker_names": np.array(self.model.marker_names, dtype=str),
                       "state_names": np.array(m.state_names, dtype=str)})
        if self.noise is not None:
            paths.append(write_json(out / "noise.json", _noise_json(self)))
        paths.append(write_npz(out / "fit.npz", **arrays))
        return paths


def _noise_json(res: FitResult) -> dict:
    """The estimated noise of ``res.noise`` as JSON: sensors in the model's unit (markers also
    in mm), drift per frame in each entry's unit (rad for rotations)."""
    est, m = res.noise, res.fitted_model
    k = _MM.get(res.model.units, 1.0)
    kinds = {n: SensorType(m.sensor[m.sensor_segments[i]]).name.lower() for i, n in enumerate(m.sensor_names())}
    sensors = []
    for n, v in est.sensor_std.items():
        row = {"name": n, "kind": kinds.get(n, ""), "std": float(v), "stderr": float(est.sensor_std_se[n])}
        if kinds.get(n) == "position":
            row.update(std_mm=float(v) * k, stderr_mm=float(est.sensor_std_se[n]) * k)
        zm, zs = est.standardized.get(n, (float("nan"), float("nan")))
        row.update(standardized_mean=float(zm), standardized_std=float(zs))
        sensors.append(row)
    unit = {n: ("rad" if m.state_spatial[i] == 2 else res.model.units) for i, n in enumerate(m.state_names)}
    drift = [{"name": n, "std_per_frame": float(v), "stderr": float(est.drift_std_se[n]), "unit": unit.get(n, "")}
             for n, v in est.drift_std.items()]
    starts = [{k_: v_ for k_, v_ in r.items() if k_ in ("start", "log_likelihood", "iterations", "converged", "stalled",
                                                          "kept", "failed")} for r in est.info.get("starts", [])]
    return {"units": res.model.units, "sensors": sensors, "drift": drift, "converged": bool(est.converged),
            "iterations": est.iterations, "log_likelihood": [float(x) for x in est.log_likelihood],
            "starts": starts, "warnings": list(est.warnings)}


def _write_calibration_csv(path: Path, res: FitResult, unit: list[str]) -> Path:
    """The calibration table (mixed text and numbers) as CSV, atomically."""
    import csv
    import io

    from .io._atomic import atomic_write

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["constant", "value", "stderr", "unit", "estimated"])
    for n, v, s, u, e in zip(res.constants, res.W, res.W_stderr, unit, res.estimated):
        w.writerow([n, repr(float(v)), repr(float(s)), u, "yes" if e else "no"])
    return atomic_write(path, buf.getvalue())


# ------------------------------------------------------------------------------ fit
def _model_known(model: KinematicModel) -> np.ndarray:
    """(nX,) the entries the model already marks as known (a model file's ``known``)."""
    k = getattr(model, "known", None)
    return np.zeros(model.nX, bool) if k is None else np.asarray(k, bool).copy()


def _known_model(model: KinematicModel, known: np.ndarray) -> tuple[KinematicModel, bool]:
    """``model`` with the entries of mask ``known`` fixed (added to those it already has), if
    the model supports known entries (``with_known``); returns (model, supported)."""
    if hasattr(model, "with_known"):
        return model.with_known([int(i) for i in np.flatnonzero(known | _model_known(model))]), True
    return model, False


#: Keep the offsets of the markers on end bodies (no marker-carrying body below them) known
#: under ``estimate="markers"``, as well as the root body's (docs/fit.md, 'Which offsets').
LEAF_MARKERS_KNOWN = True


def _gauge_markers(model: KinematicModel, *, leaf_bodies: bool = True) -> np.ndarray:
    """Markers (measurement order) whose offsets cannot be told from their body's joint angles:
    those on the root body (its pose is free), and with ``leaf_bodies`` those on an end body —
    one with no marker below it other than its own (turning its joint and its markers' offsets
    the other way moves no marker). Sorted."""
    from .initial_pose import _children, marker_segments, root_body

    msegs = marker_segments(model)
    _, _, own = root_body(model)
    out = {int(j) for j in own}
    if leaf_bodies:
        kids = _children(model)
        is_marker = np.zeros(model.n_segments, bool)
        is_marker[msegs] = True
        order = [k for k in range(model.n_segments) if model.parent[k] < 0]
        for k in order:
            order.extend(kids[k])
        n_below = np.zeros(model.n_segments, int)  # marker segments in the subtree, k included
        for k in reversed(order):
            n_below[k] = int(is_marker[k]) + sum(int(n_below[c]) for c in kids[k])
        for j, s in enumerate(msegs):
            b = int(model.parent[s])
            direct = sum(1 for c in kids[b] if is_marker[c] and not kids[c])
            if b >= 0 and n_below[b] == direct:
                out.add(j)
    return np.array(sorted(out), int)


def _weakest(names: Sequence[str], prior_cov: np.ndarray, post_cov: np.ndarray, n: int = 5) -> list:
    """Least-identified directions: eigen-directions of the prior-whitened posterior covariance
    ``D⁻¹ Σ D⁻¹`` (``D`` the prior std) with the largest eigenvalues; each as
    ``(posterior/prior std along it, {name: weight})`` with the largest weights first."""
    if len(names) == 0:
        return []
    d = np.sqrt(np.maximum(np.diag(prior_cov), 1e-300))
    C = post_cov / np.outer(d, d)
    C = 0.5 * (C + C.T)
    ev, U = np.linalg.eigh(C)
    out = []
    for k in np.argsort(-ev)[:n]:
        u = U[:, k]
        u = u * np.sign(u[np.argmax(np.abs(u))])
        top = np.argsort(-np.abs(u))[:6]
        out.append((float(np.sqrt(max(ev[k], 0.0))), {names[i]: round(float(u[i]), 3) for i in top if abs(u[i]) > 0.05}))
    return out


def _model_points(lm: LoadedModel, x: np.ndarray) -> np.ndarray:
    from .initial_pose import marker_segments
    from .kinematics import forward_kinematics

    return forward_kinematics(lm.model, x).p_world_segment[0][marker_segments(lm.model)]


def _check_located(model: KinematicModel, Ys: list[np.ndarray], marker_names: Sequence[str]) -> np.ndarray:
    """Every time-varying entry that moves a marker of the model must move one seen in some
    trial (else :class:`DataShapeError`); returns the (nX,) mask of the time-varying entries
    that move no marker of the model at all (they are unobservable whatever the data)."""
    from .initial_pose import _children, marker_columns, marker_segments

    msegs = marker_segments(model)
    seen = np.zeros(msegs.size, bool)
    for Y in Ys:
        P = Y[:, marker_columns(model)]
        seen |= np.all(np.isfinite(P), axis=2).any(axis=0)
    kids = _children(model)
    below_seen = np.zeros(model.n_segments, bool)
    below_any = np.zeros(model.n_segments, bool)
    order = [k for k in range(model.n_segments) if model.parent[k] < 0]
    for k in order:
        order.extend(kids[k])
    for k in reversed(order):  # children before their parent
        below_seen[k] = any(below_seen[c] for c in kids[k]) or bool(np.any(seen[msegs == k]))
        below_any[k] = any(below_any[c] for c in kids[k]) or bool(np.any(msegs == k))
    tv_segs = [k for k in range(model.n_segments) if model.category[k] == Category.TIME_VARYING and model.x_size[k]]
    bad = [model.names[k] for k in tv_segs if below_any[k] and not below_seen[k]]
    if bad:
        unseen = [marker_names[j] for j in range(msegs.size) if not seen[j]]
        raise DataShapeError(f"no marker of the data locates {', '.join(bad[:6])}"
                             f"{' ...' if len(bad) > 6 else ''}: every marker below them is missing "
                             f"(missing markers: {', '.join(unseen) or 'none'}); map them with --map")
    free = np.zeros(model.nX, bool)
    for k in tv_segs:
        if not below_any[k]:
            free[int(model.x_start[k]):int(model.x_start[k] + model.x_size[k])] = True
    return free


def fit(model: Any, trials: Any, *, static: Any = None, mapping: Any = None, method: str = "smoother",
        priors: Priors | None = None, up_axis: str | None = None, estimate: str = "markers",
        progress: Callable[[str], None] | None = None, config: Any = None, scale: Any = None,
        noise: str = "given", noise_options: Mapping[str, Any] | None = None) -> FitResult:
    """Fit ``model`` to the marker ``trials`` (module docstring; docs/fit.md).

    ``model``: see :func:`load_model`. ``trials``, ``static``: one or several marker files
    (``.trc``, ``.c3d``, ``.tsv``, ``.csv``) or :class:`~mocap_graph.io.MarkerData`; the static
    trials go first and every trial shares one calibration. ``mapping``: a mapping file
    (:func:`mocap_graph.mapping.read_mapping`) or a dict ``{model_name: data_label}``.
    ``method``: ``"smoother"`` (default: the batch smoother on all trials at once),
    ``"filter"`` (the Gauss-Newton filter, trial after trial) or ``"both"`` (the smoother is the
    result; the filter is run too and compared). ``priors``: a :class:`~mocap_graph.priors.Priors`
    (its ``x0`` supplies the constants; the time-varying part of ``x0`` is replaced by the
    initial pose) or None for :func:`~mocap_graph.priors.physical_priors` at the first trial's
    rate in the model's unit. ``up_axis``: the data's vertical (``'x'``, ``'y'``, ``'z'``,
    ``'-z'``...) or None to detect it. ``estimate``: ``"markers"``, ``"all"`` or ``"none"``
    (module docstring). ``progress``: called with one line of text per stage. ``config``: a
    :class:`~mocap_graph.graph.SmootherConfig` for the smoother. ``scale``: scale an OpenSim
    model's bodies (docs/scaling.md): ``True`` (every body its own factor), a mapping group ->
    bodies, or an OpenSim Scale setup ``.xml`` (its measurements' groups); the factors and
    markers are estimated (``estimate`` and ``priors`` are replaced by the scaling's), the
    factors are the constants ``scale.<group>.length.x``; :func:`mocap_graph.scaling.fit_scaled`
    gives them by group. ``noise``: ``"given"`` (the priors' ``V`` and ``R``) or ``"estimate"``
    (from the trials, by EM on the smoother, starting at the priors' noise: per marker and per
    time-varying entry, :func:`~mocap_graph.noise.estimate_noise`; needs the smoother).
    ``noise_options``: with ``noise="estimate"``, EM's options passed on to
    :func:`~mocap_graph.noise.estimate_noise` (``NOISE_OPTIONS``: ``starts``, ``start_spread``,
    ``max_iterations``, ``tol``, ``uncertainty``, ``outlier_rounds``, ``accelerate``,
    ``max_halvings``), e.g. ``{"starts": 8}`` when EM warns that a higher maximum may exist.

    Raises :class:`~mocap_graph.errors.OptionError` for options and irreconcilable units or
    names, :class:`~mocap_graph.errors.DataShapeError` when a moving segment has no marker in
    the data, and the readers' errors (naming the file and line).
    """
    from .graph import SmootherConfig
    from .initial_pose import initial_state
    from .mapping import match_markers, read_mapping, reconcile_units, rotate_markers, up_rotation

    say = progress or (lambda msg: None)
    t_start = _time.perf_counter()
    if method not in METHOD_CHOICES:
        raise OptionError(f"method must be one of {', '.join(METHOD_CHOICES)}, got {method!r}")
    if estimate not in ESTIMATE_CHOICES:
        raise OptionError(f"estimate must be one of {', '.join(ESTIMATE_CHOICES)}, got {estimate!r}")
    if noise not in NOISE_CHOICES:
        raise OptionError(f"noise must be one of {', '.join(NOISE_CHOICES)}, got {noise!r}")
    if noise == "estimate" and method == "filter":
        raise OptionError("noise='estimate' needs the smoother: method 'smoother' or 'both', got 'filter'")
    if noise == "estimate" and scale is not None:
        raise OptionError("noise='estimate' is not available with scale= (the scaling sets its own priors)")
    noise_kw = _check_noise_options(noise, noise_options)
    if up_axis is not None:
        from .mapping import axis_vector

        axis_vector(up_axis)  # checked before any work
    if config is not None and not isinstance(config, SmootherConfig):
        raise OptionError(f"config must be a SmootherConfig, got {type(config).__name__}")
    lm = load_model(model)
    if scale is not None:
        from .scaling import fit_scaled, scale_model, setup_groups

        if lm.osim is None:
            raise OptionError(f"scale= needs an OpenSim model (.osim or OsimImport); {lm.source or 'the model'} is not one")
        if priors is not None:
            raise OptionError("scale= sets its own priors (docs/scaling.md); do not pass priors= with it")
        if isinstance(scale, (str, Path)):
            bodies: Any = {g: tuple(b for b in bs if b in lm.osim.body_segments)
                           for g, bs in setup_groups(scale).items()}
        else:
            bodies = None if scale is True else scale
        return fit_scaled(scale_model(lm.osim, bodies=bodies), trials, static=static, mapping=mapping,
                          method=method, up_axis=up_axis, progress=progress, config=config).result
    say(f"model {lm.source or 'given'}: {lm.model.nX} state entries, {len(lm.marker_names)} markers")
    if not lm.marker_names:
        raise ModelError(f"{lm.source or 'the model'} has no position sensors (markers) to fit")
    mapping_d = read_mapping(mapping) if isinstance(mapping, (str, Path)) else dict(mapping or {})
    static_l, trial_l = _as_list(static), _as_list(trials)
    if not trial_l and not static_l:
        raise OptionError("no trials given")
    items = [(s, True) for s in static_l] + [(t, False) for t in trial_l]
    raw: list[tuple[MarkerData, str, bool]] = []
    for it, is_static in items:
        d, name = _read_trial(it)
        if isinstance(it, MarkerData):  # no file name: static1, trial1, trial2 ...
            kind = "static" if is_static else "trial"
            name = f"{kind}{len([1 for _, _, s in raw if s == is_static]) + 1}"
        if d.n_frames == 0:
            raise DataShapeError(f"{name}: no frames")
        raw.append((d, name, is_static))
    say(f"read {len(raw)} trial(s): {', '.join(n for _, n, _ in raw)}")
    notes: list[str] = list(lm.notes)
    x_base = np.asarray(priors.x0 if priors is not None else lm.x0, float).ravel()
    if x_base.size != lm.model.nX:
        raise DataShapeError(f"priors.x0 has {x_base.size} entries, the model has nX = {lm.model.nX}")
    mp = _model_points(lm, x_base)
    datas: list[MarkerData] = []
    for d, name, _ in raw:
        rec = match_markers(lm.marker_names, d, mapping_d, source=name)
        notes += list(rec.notes)
        dd, n_u = reconcile_units(rec.data, lm.units, model_points=mp, source=name)
        notes += n_u
        if lm.up_axis is not None or up_axis is not None:
            R, n_a = up_rotation(dd, mp, lm.up_axis or "y", up_axis=up_axis, source=name)
            if n_a:
                dd = rotate_markers(dd, R)
                notes += n_a
        datas.append(dd)
    rates = sorted({float(d.rate) for d in datas})
    dt = 1.0 / datas[-1].rate
    if len(rates) > 1:
        notes.append(f"trials have different rates {rates} Hz; the motion prior uses {1 / dt:g} Hz")
    cols = marker_columns(lm.model).ravel()
    Ys = []
    for d in datas:  # the model's measurement layout; sensors without data (orientation, goniometer) missing
        Y = np.full((d.n_frames, lm.model.nY), np.nan)
        Y[:, cols] = d.Y
        Ys.append(Y)
    if lm.model.nY != cols.size:
        notes.append(f"the model's {lm.model.n_sensors - len(lm.marker_names)} non-marker sensors have no "
                     "data in marker files: missing throughout")
    unmoved = _check_located(lm.model, Ys, lm.marker_names)

    # what is estimated
    m0 = lm.model
    kinds = constant_kinds(m0)
    const = m0.state_type == Category.CONSTANT
    if estimate == "markers":
        known = const & ~kinds["marker_offset"]
        from .initial_pose import marker_segments

        kept = _gauge_markers(m0, leaf_bodies=LEAF_MARKERS_KNOWN)
        for j in kept:
            k = int(marker_segments(m0)[j])
            known[int(m0.x_start[k]):int(m0.x_start[k] + m0.x_size[k])] = True
        if kept.size:
            notes.append(f"offsets kept at the model's values (markers of the root body"
                         f"{' and of end bodies' if LEAF_MARKERS_KNOWN else ''}, see docs/fit.md): "
                         f"{', '.join(lm.marker_names[j] for j in kept)}")
    elif estimate == "none":
        known = const.copy()
    else:
        known = np.zeros(m0.nX, bool)
    mode = 1 if estimate == "none" else 3
    known |= _model_known(m0)  # what a model file marks as known stays known
    mk, supported = m0, True
    if unmoved.any():
        known = known | unmoved
        notes.append(f"moving no marker of the model, kept at their default: "
                     f"{', '.join(m0.state_names[i] for i in np.flatnonzero(unmoved))}")
    if known.any():
        mk, supported = _known_model(m0, known if mode == 3 else (unmoved | _model_known(m0)))
    if priors is None:
        pr = physical_priors(m0, dt, units=lm.units, x0=x_base)
        if lm.prior_std is not None:
            s = np.sqrt(np.diag(pr.S0)).copy()
            ok = np.isfinite(lm.prior_std)
            s[ok] = lm.prior_std[ok]
            pr = Priors(pr.x0, np.diag(s ** 2), pr.R, pr.V)
    else:
        pr = check_priors(m0, priors)
    if not supported:  # no known entries in this model version: pin them
        s0 = pr.S0.copy()
        s0[np.ix_(known, known)] = 0.0
        s0[known, known] = (1e-9 * (1.0 if lm.units == "m" else 1000.0)) ** 2
        pr = Priors(pr.x0, s0, pr.R, pr.V)
        notes.append("known constants pinned by a 1e-9 prior std (this model version has no known entries)")

    # initial pose from the first trial
    say("initial pose: rigid fit of the root markers, then the Gauss-Newton filter")
    try:
        x_init, rf = initial_state(mk, pr, Ys[0])
        notes.append(f"initial pose from {raw[0][1]} frame {rf.frame + 1}: root fitted to {rf.markers.size} "
                     f"markers, RMS {rf.rms * _MM.get(lm.units, 1.0):.1f} mm")
    except OptionError as exc:  # e.g. a segment-matrix model whose constants are all 0
        x_init = pr.x0
        notes.append(f"initial pose: no rigid fit of the root markers ({exc}); starting from x0")
    x0 = x_base.copy()
    tv = m0.state_type == Category.TIME_VARYING
    x0[tv] = x_init[tv]
    pr = Priors(x0, pr.S0, pr.R, pr.V)

    wlist: list[str] = []
    sm = None
    filt = None
    iterations = 0
    converged = True
    noise_est = None
    if method in ("smoother", "both"):
        # the smoother's start: the Gauss-Newton filter on each trial from its own initial pose
        # with the constants held at the model's values (mode 1). A filter that also
        # calibrates drifts along the directions the data leave free (a body's marker offsets
        # against its joint angles), and the smoother would stop in that flat valley.
        say("starting trajectories: Gauss-Newton filter per trial, constants at the model's values ...")
        start = _filter_trials(mk, Ys, pr, 1, initial_state, [])
        from .graph.factors import GraphProblem
        from .graph.smoother import solve_problem

        cfg = config or SmootherConfig(warn=False)
        if progress is not None and cfg.callback is None:
            cfg = replace(cfg, callback=lambda rec: say(f"  iteration {rec.iteration}: objective {rec.objective:.6g}"))
        say(f"batch smoother on {len(Ys)} trial(s), {sum(Y.shape[0] for Y in Ys)} frames ...")
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", MocapGraphWarning)
            problem = GraphProblem.create(mk, Ys, pr, mode=mode, robust=cfg.robust, rotations=cfg.rotations)
            sm = solve_problem(problem, cfg, [np.ascontiguousarray(e.X) for e in start],
                               w_init=problem.x0[problem.w_idx])
        wlist += list(sm.warnings) + [str(w.message) for w in caught if str(w.message) not in sm.warnings]
        if noise == "estimate":
            noise_est = _estimate_noise(mk, Ys, pr, mode, cfg, sm, say, wlist, notes, lm, noise_kw)
            sm, pr = noise_est.result, noise_est.priors
        iterations, converged = sm.iterations, bool(sm.converged)
        ests = list(sm.estimates)
        W = np.asarray(sm.W, float)
        Wcov = np.asarray(sm.W_covariance, float)
        outliers = [np.asarray(o, bool) for o in sm.outliers] or [np.zeros((Y.shape[0], mk.n_sensors), bool) for Y in Ys]
    if method in ("filter", "both"):
        say("Gauss-Newton filter, trial after trial ...")
        filt = _filter_trials(mk, Ys, pr, mode, initial_state, wlist)
    if sm is None:
        assert filt is not None
        ests = filt
        last = filt[-1]
        ci = m0.constant_indices
        W = last.X[-1, ci].copy()
        Wcov = last.S_last[np.ix_(ci, ci)].copy()
        iterations = int(sum(int(np.sum(e.iterations)) for e in filt if e.iterations is not None))
        outliers = [np.asarray(e.info.get("outliers", np.zeros((e.n_frames, mk.n_sensors), bool)), bool) for e in filt]
    ci = m0.constant_indices
    estimated = ~known[ci] if mode == 3 else np.zeros(ci.size, bool)
    W_std = np.sqrt(np.maximum(np.diag(Wcov), 0.0))
    W_std[~estimated] = 0.0
    W[~estimated] = x0[ci][~estimated]
    e_idx = np.flatnonzero(estimated)
    names_c = tuple(m0.state_names[i] for i in ci)
    weakest = _weakest([names_c[i] for i in e_idx], pr.S0[np.ix_(ci[e_idx], ci[e_idx])],
                       Wcov[np.ix_(e_idx, e_idx)]) if e_idx.size else []
    comparison = None
    if method == "both" and sm is not None and filt is not None:
        comparison = _comparison_table(lm, filt, list(sm.estimates), [n for _, n, _ in raw])
    trials_out = [TrialFit(name, d, e, is_static) for (_, name, is_static), d, e in zip(raw, datas, ests)]
    return FitResult(model=lm, trials=trials_out, method=method, estimate=estimate, constants=names_c, W=W,
                     W_stderr=W_std, estimated=estimated, priors=pr, iterations=iterations,
                     converged=converged, outliers=outliers, weakest=weakest, notes=tuple(dict.fromkeys(notes)),
                     warnings=tuple(dict.fromkeys(wlist)), seconds=_time.perf_counter() - t_start, smoother=sm,
                     filter_estimates=filt, comparison=comparison, fitted_model=mk, noise=noise_est)


def _check_noise_options(noise: str, options: Mapping[str, Any] | None) -> dict[str, Any]:
    """``fit``'s ``noise_options`` as keyword arguments of ``estimate_noise``, their names and
    values checked before any solve (by ``estimate_noise``'s own check, the others at their
    defaults)."""
    if options is None:
        return {}
    if not isinstance(options, Mapping):
        raise OptionError(f"noise_options must be a mapping of EM options, got {type(options).__name__}")
    if noise != "estimate":
        raise OptionError(f"noise_options are EM's options: they need noise='estimate', got noise={noise!r}")
    bad = [k for k in options if k not in NOISE_OPTIONS]
    if bad:
        raise OptionError(f"noise_options: unknown option(s) {', '.join(map(repr, bad))}; "
                          f"expected some of {', '.join(NOISE_OPTIONS)}")
    import inspect

    from .noise import _check_options, estimate_noise

    sig = inspect.signature(estimate_noise).parameters
    _check_options("sensor", "entry", **{k: options.get(k, sig[k].default) for k in NOISE_OPTIONS})
    return dict(options)


def _estimate_noise(mk: KinematicModel, Ys: list[np.ndarray], pr: Priors, mode: int, cfg: Any, sm: Any,
                    say: Callable[[str], None], wlist: list[str], notes: list[str], lm: LoadedModel,
                    options: dict[str, Any]) -> Any:
    """EM on the smoother from the priors' noise; the smoother's answer ``sm`` at that noise
    (from the fit's own start) stands in for EM's first solve when the priors are diagonal;
    ``options``: EM's own (``fit``'s ``noise_options``)."""
    from .initial_pose import _position_sensors
    from .noise import estimate_noise

    diagonal = all(np.count_nonzero(M - np.diag(np.diag(M))) == 0 for M in (pr.R, pr.V))
    say("noise levels by EM on the smoother (docs/noise.md) ...")
    est = estimate_noise(mk, Ys, pr, mode=mode, config=replace(cfg, warn=False), initial=sm if diagonal else None,
                         **options)
    wlist += list(est.warnings)
    k = _MM.get(lm.units, 1.0)
    names = mk.sensor_names()
    v = np.array([est.sensor_std[names[i]] for i in _position_sensors(mk) if names[i] in est.sensor_std]) * k
    if v.size:
        state = "converged" if est.converged else "NOT converged"
        notes.append(f"noise estimated by EM ({est.iterations} iterations, {state}): "
                     f"marker noise std median {np.median(v):.2f} mm, range {v.min():.2f}-{v.max():.2f} mm "
                     "(noise.json)")
    return est


def _filter_trials(model: KinematicModel, Ys: list[np.ndarray], pr: Priors, mode: int, initial_state,
                   wlist: list[str]) -> list:
    """The Gauss-Newton filter trial after trial: each trial starts at its own initial pose
    with the prior's spread on the time-varying entries, and with the previous trial's last
    constants and their covariance."""
    from .filters import gauss_newton_filter

    ests = []
    x_prev, S_prev = pr.x0.copy(), pr.S0.copy()
    tv = model.state_type == Category.TIME_VARYING
    ci = model.constant_indices
    for Y in Ys:
        p_i = Priors(x_prev, S_prev, pr.R, pr.V)
        try:
            xi, _ = initial_state(model, p_i, Y)
        except OptionError:  # no rigid fit possible (see fit): the prior's mean
            xi = pr.x0
        x_start = x_prev.copy()
        x_start[tv] = xi[tv]
        S = pr.S0.copy()
        S[np.ix_(ci, ci)] = S_prev[np.ix_(ci, ci)]
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", MocapGraphWarning)
            e = gauss_newton_filter(model, Y, Priors(x_start, S, pr.R, pr.V), mode=mode)
        wlist += [str(w.message) for w in caught]
        ests.append(e)
        x_prev = x_prev.copy()
        x_prev[ci] = e.X[-1, ci]
        S_prev = e.S_last.copy()
        S_prev = 0.5 * (S_prev + S_prev.T)
    return ests


def _comparison_table(lm: LoadedModel, filt: list, smo: list, names: Sequence[str]) -> str:
    """Filter vs smoother: per time-varying coordinate the RMS difference and the median
    standard error of each (degrees or the coordinate's length unit), on the last trial."""
    f, s = filt[-1], smo[-1]
    m = lm.model
    if lm.osim is not None:
        cs = [c for c in lm.osim.coordinates if c.state_index is not None and not c.locked]
        rows = [(c.name, c.state_index, c.rotational, abs(c.scale)) for c in cs]
    else:
        rows = [(m.state_names[i], int(i), m.state_spatial[i] == 2, 1.0) for i in m.time_varying_indices]
    w = max(12, max(len(r[0]) for r in rows))
    out = [f"filter vs smoother on {names[-1]}:",
           f"  {'coordinate':<{w}} {'unit':>4} {'RMS diff':>9} {'SE filter':>9} {'SE smooth':>9}"]
    for name, i, rot, sc in rows:
        k = (180.0 / np.pi if rot else _MM.get(lm.units, 1.0)) / sc
        d = (f.X[:, i] - s.X[:, i]) * k
        out.append(f"  {name:<{w}} {'deg' if rot else 'mm':>4} {np.sqrt(np.nanmean(d ** 2)):>9.3f} "
                   f"{np.nanmedian(f.Err[:, i]) * k:>9.3f} {np.nanmedian(s.Err[:, i]) * k:>9.3f}")
    rf = np.sqrt(np.nanmean(f.residual ** 2)) * _MM.get(lm.units, 1.0)
    rs = np.sqrt(np.nanmean(s.residual ** 2)) * _MM.get(lm.units, 1.0)
    out.append(f"  marker residual RMS per axis (mm): filter {rf:.2f}, smoother {rs:.2f}")
    return "\n".join(out)


def compare(model: Any, trial: Any, **kwargs: Any) -> FitResult:
    """Filter vs smoother on one trial: :func:`fit` with ``method="both"``; the table is
    ``result.comparison`` (also at the end of ``result.summary()``)."""
    kwargs.pop("method", None)
    return fit(model, trial, method="both", **kwargs)
