"""Figures of estimation results: trajectories with error bands, filter vs smoother, residuals.

matplotlib is optional (``pip install 'mocap_graph[plot]'``); it is imported on first use, with the
non-interactive Agg backend when there is no display (a server, CI, ``ssh`` without X). Every
function returns the :class:`matplotlib.figure.Figure` and, given ``path=``, also saves it as
a PNG (or whatever the extension says).

Conventions in every figure:

- the x axis is the frame number, or seconds when ``dt`` is given;
- rotational entries (hinge angles, rotation vectors: ``state_spatial == 2``) are drawn in
  degrees, translational ones in the model's length unit;
- bands are ``±1.96`` standard errors (95% if the errors are Gaussian and the standard errors
  right); the truth, when known, is a dashed black line.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .errors import DataShapeError, require_extra
from .model import KinematicModel
from .results import Estimate

__all__ = ["plot_filter_vs_smoother", "plot_residuals", "plot_states", "pyplot"]

Z95 = 1.96
_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")


def pyplot():
    """``matplotlib.pyplot``, imported lazily; Agg when there is no display and no backend chosen.

    Raises :class:`~mocap_graph.errors.MissingExtraError` naming the ``plot`` extra when matplotlib
    is not installed.
    """
    if "matplotlib.pyplot" not in sys.modules:
        mpl = require_extra("matplotlib", "plot")
        headless = sys.platform.startswith("linux") and not (
            os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
        if headless and not os.environ.get("MPLBACKEND"):
            mpl.use("Agg")
    return require_extra("matplotlib.pyplot", "plot")


# ----------------------------------------------------------------------------- helpers
def _unit(model: KinematicModel, i: int) -> tuple[float, str]:
    """(scale, unit label) used to draw state entry ``i``: degrees for rotational entries."""
    if model.state_spatial[i] == 2:
        return 180.0 / np.pi, "deg"
    return 1.0, "length"


def _truth_array(truth, model: KinematicModel, T: int) -> np.ndarray | None:
    """``truth`` as (T, nX): an array, or anything with ``X_true`` (a :class:`Simulation`)."""
    if truth is None:
        return None
    X = np.asarray(getattr(truth, "X_true", truth), float)
    if X.ndim == 1 and X.size == model.nX:
        X = np.broadcast_to(X, (T, model.nX))
    if X.shape != (T, model.nX):
        raise DataShapeError(f"truth must be (T, nX) = ({T}, {model.nX}), got shape {X.shape}")
    return X


def _time(T: int, dt: float | None) -> tuple[np.ndarray, str]:
    if dt is None:
        return np.arange(1, T + 1), "frame"
    return np.arange(T) * float(dt), "time (s)"


def _indices(model: KinematicModel, names: Sequence[str] | None, default: np.ndarray) -> list[int]:
    if names is None:
        return [int(i) for i in default]
    return [model.state_index(n) for n in names]


def _grid(plt, n: int, ncols: int, width: float = 4.2, height: float = 2.6):
    ncols = max(1, min(ncols, n))
    nrows = int(np.ceil(n / ncols))
    fig, axes = plt.subplots(nrows, ncols, figsize=(width * ncols, height * nrows), squeeze=False,
                             layout="constrained")
    for ax in axes.ravel()[n:]:
        ax.set_visible(False)
    return fig, list(axes.ravel()[:n])


def _band(ax, t, x, se, color, label, scale, *, lw=1.2, alpha=0.22):
    x, se = x * scale, se * scale
    ax.fill_between(t, x - Z95 * se, x + Z95 * se, color=color, alpha=alpha, lw=0)
    ax.plot(t, x, color=color, lw=lw, label=label)


def _clip_bands(ax, values: np.ndarray, lows: list[np.ndarray], highs: list[np.ndarray]) -> None:
    """Keep the trajectories readable when a band is huge (an entry the data do not determine,
    e.g. a hinge angle traded off against a marker offset): limit the y axis to the lines' range
    plus that range again either side, and say so in the title."""
    v = values[np.isfinite(values)]
    if v.size == 0:
        return
    lo_l, hi_l = float(v.min()), float(v.max())
    span = max(hi_l - lo_l, 1e-12)
    lo_b = float(np.nanmin(np.concatenate(lows)))
    hi_b = float(np.nanmax(np.concatenate(highs)))
    if lo_b < lo_l - span or hi_b > hi_l + span:
        ax.set_ylim(max(lo_b, lo_l - span), min(hi_b, hi_l + span))
        ax.set_title(ax.get_title() + " (bands clipped)", fontsize=10)


def _finish(fig, path) -> Any:
    if path is not None:
        fig.savefig(os.fspath(path), dpi=110)
    return fig


def _check_same_model(estimates: Mapping[str, Estimate]) -> tuple[KinematicModel, int]:
    if not estimates:
        raise DataShapeError("estimates is empty: give at least one {label: Estimate}")
    first = next(iter(estimates.values()))
    for k, e in estimates.items():
        if e.model.nX != first.model.nX or e.n_frames != first.n_frames:
            raise DataShapeError(f"estimate {k!r} has {e.n_frames} frames and nX={e.model.nX}, "
                                 f"the first has {first.n_frames} and nX={first.model.nX}")
    return first.model, first.n_frames


# ----------------------------------------------------------------------------- figures
def plot_states(estimates: Mapping[str, Estimate], names: Sequence[str] | None = None,
                truth=None, ax=None, *, dt: float | None = None, ncols: int = 3, path=None):
    """Trajectories of the state entries ``names`` for each estimate, with ±1.96 SE bands.

    ``estimates``: ``{label: Estimate}`` on the same model and frames. ``names``: state entry
    names (default: every time-varying entry). ``truth``: (T, nX) true states or a
    :class:`~mocap_graph.simulate.Simulation`, drawn dashed. ``ax``: an Axes (one name) or a
    sequence of Axes (one per name) to draw into instead of a new figure.
    Returns the Figure.
    """
    plt = pyplot()
    model, T = _check_same_model(estimates)
    idx = _indices(model, names, model.time_varying_indices)
    X_true = _truth_array(truth, model, T)
    t, tlabel = _time(T, dt)
    if ax is None:
        fig, axes = _grid(plt, len(idx), ncols)
    else:
        axes = list(np.atleast_1d(ax).ravel())
        if len(axes) != len(idx):
            raise DataShapeError(f"got {len(axes)} Axes for {len(idx)} state entries")
        fig = axes[0].figure
    for a, i in zip(axes, idx):
        scale, unit = _unit(model, i)
        for k, (label, est) in enumerate(estimates.items()):
            _band(a, t, est.X[:, i], est.Err[:, i], _COLORS[k % len(_COLORS)], label, scale)
        if X_true is not None:
            a.plot(t, X_true[:, i] * scale, "k--", lw=1.0, label="truth")
        a.set_title(model.state_names[i], fontsize=10)
        a.set_ylabel(unit)
        a.set_xlabel(tlabel)
    axes[0].legend(fontsize=8, loc="best")
    return _finish(fig, path)


def _default_tv(model: KinematicModel, filt: Estimate, smo: Estimate, n: int) -> np.ndarray:
    """The ``n`` time-varying entries where filter and smoother differ most (RMS difference in
    units of the smoother's standard error), in state order."""
    p = model.time_varying_indices
    if p.size <= n:
        return p
    with np.errstate(divide="ignore", invalid="ignore"):
        d = np.sqrt(np.mean(((filt.X[:, p] - smo.X[:, p]) / smo.Err[:, p]) ** 2, axis=0))
    d = np.nan_to_num(d, nan=0.0, posinf=0.0)
    return np.sort(p[np.argsort(-d, kind="stable")[:n]])


def _default_constants(model: KinematicModel, filt: Estimate, smo: Estimate, n: int) -> np.ndarray:
    """The ``n`` constants whose filtered value moves most on the way to the smoother's (in
    units of the smoother's standard error): the ones whose convergence is worth seeing."""
    c = model.constant_indices
    if c.size <= n:
        return c
    with np.errstate(divide="ignore", invalid="ignore"):
        d = np.abs(filt.X[0, c] - smo.X[-1, c]) / smo.Err[-1, c]
    d = np.nan_to_num(d, nan=0.0, posinf=0.0)
    return np.sort(c[np.argsort(-d, kind="stable")[:n]])


def plot_filter_vs_smoother(filtered: Estimate, smoothed: Estimate, truth=None, *,
                            names: Sequence[str] | None = None,
                            constants: Sequence[str] | None = None, n_entries: int = 3,
                            dt: float | None = None, title: str | None = None,
                            labels: tuple[str, str] = ("filter", "smoother"), path=None):
    """The filter and the smoother side by side (the point of the factor graph).

    Row 1: a few time-varying entries, filter and smoother with ±1.96 SE bands, truth dashed.
    Row 2 (only with ``truth``): their errors against the truth, with the same bands centred on
    zero, so "is the error inside the band?" and "whose band is narrower?" read directly.
    Last row: the constants' convergence — the filter's running estimate (each frame given the
    data up to it) with its band, against the smoother's single value from all the data (line,
    band and an error bar at the right), truth dashed.

    ``names`` / ``constants``: entries to show (default: the ``n_entries`` time-varying entries
    where the two estimates differ most, and the ``n_entries`` constants that move most while
    the filter converges). ``truth``: (T, nX) or a :class:`~mocap_graph.simulate.Simulation`.
    Returns the Figure.
    """
    plt = pyplot()
    model, T = _check_same_model({labels[0]: filtered, labels[1]: smoothed})
    X_true = _truth_array(truth, model, T)
    tv = _indices(model, names, _default_tv(model, filtered, smoothed, n_entries))
    cs = _indices(model, constants, _default_constants(model, filtered, smoothed, n_entries))
    rows = [tv] + ([tv] if X_true is not None else []) + ([cs] if cs else [])
    ncols = max(len(r) for r in rows)
    fig, grid = plt.subplots(len(rows), ncols, figsize=(4.4 * ncols, 2.8 * len(rows)),
                             squeeze=False, layout="constrained")
    t, tlabel = _time(T, dt)
    cf, cs_ = _COLORS[0], _COLORS[1]
    r = 0
    for a, i in zip(grid[r], tv):
        scale, unit = _unit(model, i)
        _band(a, t, filtered.X[:, i], filtered.Err[:, i], cf, labels[0], scale)
        _band(a, t, smoothed.X[:, i], smoothed.Err[:, i], cs_, labels[1], scale)
        lines = [filtered.X[:, i], smoothed.X[:, i]]
        if X_true is not None:
            a.plot(t, X_true[:, i] * scale, "k--", lw=1.0, label="truth")
            lines.append(X_true[:, i])
        a.set_title(model.state_names[i], fontsize=10)
        a.set_ylabel(unit)
        _clip_bands(a, np.concatenate(lines) * scale,
                    [(e.X[:, i] - Z95 * e.Err[:, i]) * scale for e in (filtered, smoothed)],
                    [(e.X[:, i] + Z95 * e.Err[:, i]) * scale for e in (filtered, smoothed)])
    grid[r][0].legend(fontsize=8, loc="best")
    if X_true is not None:
        r += 1
        for a, i in zip(grid[r], tv):
            scale, unit = _unit(model, i)
            for est, col, lab in ((filtered, cf, labels[0]), (smoothed, cs_, labels[1])):
                e = (est.X[:, i] - X_true[:, i]) * scale
                se = est.Err[:, i] * scale
                a.fill_between(t, -Z95 * se, Z95 * se, color=col, alpha=0.18, lw=0)
                rmse = float(np.sqrt(np.mean(e ** 2)))
                a.plot(t, e, color=col, lw=0.9, label=f"{lab}: RMSE {rmse:.3g} {unit}")
            a.axhline(0, color="k", lw=0.6)
            a.set_title(f"{model.state_names[i]}: error vs truth", fontsize=10)
            a.set_ylabel(unit)
            a.legend(fontsize=7, loc="upper right")
    if cs:
        r += 1
        for a, i in zip(grid[r], cs):
            scale, unit = _unit(model, i)
            _band(a, t, filtered.X[:, i], filtered.Err[:, i], cf, f"{labels[0]} (running)", scale)
            v, se = smoothed.X[-1, i] * scale, smoothed.Err[-1, i] * scale
            a.axhspan(v - Z95 * se, v + Z95 * se, color=cs_, alpha=0.22, lw=0)
            a.axhline(v, color=cs_, lw=1.2, label=f"{labels[1]} (all data)")
            a.errorbar([t[-1]], [v], yerr=[Z95 * se], fmt="o", color=cs_, ms=4, capsize=4)
            if X_true is not None:
                a.axhline(X_true[-1, i] * scale, color="k", ls="--", lw=1.0, label="truth")
            # the first frames of the filter are prior-dominated and far off: zoom on the rest
            lo = np.nanpercentile((filtered.X[:, i] - Z95 * filtered.Err[:, i])[T // 10:], 2) * scale
            hi = np.nanpercentile((filtered.X[:, i] + Z95 * filtered.Err[:, i])[T // 10:], 98) * scale
            lo, hi = min(lo, v - 3 * se), max(hi, v + 3 * se)
            if X_true is not None:
                lo, hi = min(lo, X_true[-1, i] * scale), max(hi, X_true[-1, i] * scale)
            pad = 0.1 * (hi - lo) if hi > lo else 1.0
            a.set_ylim(lo - pad, hi + pad)
            a.set_title(f"{model.state_names[i]} (constant)", fontsize=10)
            a.set_ylabel(unit)
        grid[r][0].legend(fontsize=7, loc="best")
    for row, idx in zip(grid, rows):
        for a in row[len(idx):]:
            a.set_visible(False)
        for a in row[:len(idx)]:
            a.set_xlabel(tlabel)
    if title:
        fig.suptitle(title, fontsize=11)
    return _finish(fig, path)


def plot_residuals(estimate: Estimate, *, dt: float | None = None, path=None):
    """Where and how well the model fits the measurements.

    Top: the norm of each sensor's residual over time (sensors down, frames across; grey where
    the sensor was missing). Bottom: RMS of each residual row over the observed frames, grouped
    by sensor. Position rows are in length units; quaternion rows are the vector part of the
    rotation error (about half the angle in radians). Returns the Figure.
    """
    plt = pyplot()
    m = estimate.model
    T = estimate.n_frames
    res = estimate.residual
    norms = np.full((m.n_sensors, T), np.nan)
    for s in range(m.n_sensors):
        rows = res[:, m.sensor_r_rows(s)]
        ok = ~np.all(np.isnan(rows), axis=1)
        norms[s, ok] = np.sqrt(np.nansum(rows[ok] ** 2, axis=1))
    sensors = m.sensor_names()
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(10, 2.2 + 0.28 * m.n_sensors + 2.8),
                                 height_ratios=[max(1.0, 0.28 * m.n_sensors), 2.8],
                                 layout="constrained")
    t, tlabel = _time(T, dt)
    cmap = plt.get_cmap("viridis").with_extremes(bad="0.8")
    finite = norms[np.isfinite(norms)]
    vmax = float(np.percentile(finite, 99)) if finite.size else 1.0
    im = a1.imshow(np.ma.masked_invalid(norms), aspect="auto", interpolation="nearest", cmap=cmap,
                   vmin=0, vmax=vmax, extent=(t[0], t[-1], m.n_sensors - 0.5, -0.5))
    a1.set_yticks(range(m.n_sensors), sensors, fontsize=7)
    a1.set_xlabel(tlabel)
    a1.set_title(f"{estimate.method}: residual norm per sensor (grey: missing)", fontsize=10)
    fig.colorbar(im, ax=a1, label="|r|")
    rms = estimate.rms_residual()
    colors = [_COLORS[int(m.residual_sensor[j]) % 2] for j in range(m.nR)]
    a2.bar(np.arange(m.nR), rms, color=colors)
    centers = [(m.sensor_r_rows(s).start + m.sensor_r_rows(s).stop - 1) / 2 for s in range(m.n_sensors)]
    a2.set_xticks(centers, sensors, rotation=60, ha="right", fontsize=7)
    a2.set_ylabel("RMS residual")
    a2.set_title("RMS of each residual row (x, y, z per sensor), over observed frames", fontsize=10)
    a2.set_xlim(-0.7, m.nR - 0.3)
    return _finish(fig, path)

