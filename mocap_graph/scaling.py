"""Subject scaling: per-body scale factors as constants of the graph (docs/scaling.md).

:func:`scale_model` turns an imported OpenSim model (:class:`~mocap_graph.io.OsimImport`) into
a :class:`ScaledModel` whose joint-frame offsets on each scaled body are ``s ⊙ t0`` (``t0`` the
template's offsets, known) and whose markers are ``m = s ⊙ m0 + δ``:

- **scale factors** ``s`` (1 entry per group for uniform scaling, 3 with ``per_axis=True``, in
  the body's own axes) are constant entries of a *parameter-only segment*
  ``scale.<group>`` (a slide, or a translation for per-axis factors, hanging from the root
  body with no sensor and no child: it moves nothing by itself). Prior mean 1, prior std
  ``prior_std`` (0.1: ±10 %, the spread of adult segment lengths about a generic model);
- **joint-frame offsets** ``t = s ⊙ t0``: each component of a joint location on a scaled body
  is a coupled entry (:class:`~mocap_graph.model.Coupling`, the line ``t0_j s``) of the
  group's factor: known, computed by every kernel, its chain rule ``∂t_j/∂s = t0_j`` added to
  the factor's Jacobian column, so Jacobians are exact;
- **coupled translations** (gait2354's knee: a spline ``f(θ)`` of the knee angle along axes of
  the femur): OpenSim scales them by the parent body's factor, ``s f(θ)``, a product of two
  entries that one coupling cannot hold. It is split into ``s c + s_fixed (f(θ) - c)`` with
  ``c = f`` at the default pose: the first part a new coupled slide of ``s``, the second the
  template's coupling times a fixed ``s_fixed`` (1 at first). :func:`fit_scaled` refits with
  ``s_fixed`` at the estimate (``passes=2``), after which the model differs from OpenSim's
  ``s f(θ)`` by ``(s - s_fixed)(f(θ) - c)`` (1.7e-5 m on subject 01's shank);
  :func:`export_scaled_osim` writes the fitted model itself, not ``s f(θ)``;
- **markers** keep their own entries ``m`` (the marker segments of the import) and the prior
  carries the scaling: ``m = A s + δ`` with ``A`` the template offsets ``m0`` in the columns
  of their body's factors and ``δ ~ N(0, marker_std² I)`` is linear in ``(s, δ)``, so
  ``(s, m)`` is exactly Gaussian with mean ``(1, m0)`` and covariance
  ``[[Σs, Σs Aᵀ], [A Σs, A Σs Aᵀ + marker_std² I]]``. The posterior is the one of the
  ``(s, δ)`` parametrisation; ``δ = m - s ⊙ m0`` is reported by :meth:`ScaleFit.marker_offsets`.

Every other constant (joint orientations, offsets on unscaled bodies) is known.
"""

from __future__ import annotations

import dataclasses
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import ModelError, OptionError
from .io.opensim import OsimImport
from .model import Category, Coupling, JointType, KinematicModel, PiecewisePolynomial, Segment, SensorType

__all__ = ["ScaleFit", "ScaledModel", "export_scaled_osim", "fit_scaled", "scale_model", "setup_groups"]

_AXES = "xyz"


@dataclass(frozen=True, eq=False)
class ScaledModel:
    """What :func:`scale_model` returns.

    ``imp``: an :class:`~mocap_graph.io.OsimImport` of the scaled model (``model``, ``x0``,
    coordinates remapped to its state), usable wherever an import is (``fit``);
    ``template``: the import it was built from; ``groups``: group -> bodies scaled together;
    ``scale_index``: group -> state indices of its factor(s) (1, or 3 for x, y, z);
    ``per_axis``; ``S0``: (nX, nX) prior covariance of the constants (zero on the others);
    ``prior_std``, ``marker_std``: the prior standard deviations used; ``template_index``:
    (template nX,) state index in ``imp`` of each template entry; ``coupled_scale``: group ->
    the fixed factor multiplying the variable part of its coupled translations;
    ``marker_body``: marker -> the group of its body (None: unscaled); ``notes``.
    """

    imp: OsimImport
    template: OsimImport
    groups: dict = field(repr=False)
    scale_index: dict = field(repr=False)
    per_axis: bool
    S0: np.ndarray = field(repr=False)
    prior_std: float
    marker_std: float
    template_index: np.ndarray = field(repr=False)
    coupled_scale: dict = field(repr=False)
    marker_body: dict = field(repr=False)
    notes: tuple[str, ...] = ()
    options: dict = field(default_factory=dict, repr=False)

    @property
    def model(self) -> KinematicModel:
        return self.imp.model

    @property
    def x0(self) -> np.ndarray:
        return self.imp.x0

    def factors(self, x) -> dict[str, np.ndarray]:
        """group -> its factor(s) (1 or 3 values) in state ``x`` (nX,)."""
        x = np.asarray(x, float)
        return {g: x[list(idx)].copy() for g, idx in self.scale_index.items()}

    def template_state(self, x) -> np.ndarray:
        """The template's state (template nX,) for our state ``x`` (nX,): coupled entries
        computed (scaled joint offsets), markers as estimated. The template's own coupled
        entries (the knee) are the template's functions, unscaled (:func:`export_scaled_osim`
        writes their scale)."""
        xe = self.model.apply_couplings(np.asarray(x, float))
        xt = xe[self.template_index].copy()
        tm = self.template.model
        return tm.apply_couplings(xt) if tm.couplings else xt


def setup_groups(setup: str | Path) -> dict[str, tuple[str, ...]]:
    """Groups of bodies scaled together by an OpenSim Scale setup file: measurement name ->
    the bodies of its ``BodyScaleSet`` (applied measurements only)."""
    root = ET.parse(setup).getroot()
    out: dict[str, tuple[str, ...]] = {}
    for m in root.iter("Measurement"):
        ap = m.find("apply")
        if ap is not None and (ap.text or "").strip().lower() == "false":
            continue
        bodies = tuple(str(b.get("name")) for b in m.iter("BodyScale"))
        if bodies:
            out[str(m.get("name"))] = bodies
    return out


def _segments_of(m: KinematicModel) -> list[Segment]:
    segs = []
    for k in range(m.n_segments):
        p = None if m.parent[k] < 0 else m.names[int(m.parent[k])]
        if k == 0:
            segs.append(Segment(m.names[0], None))
            continue
        ax = _AXES[int(m.axis[k])] if m.axis[k] >= 0 else None
        segs.append(Segment(m.names[k], p, JointType(int(m.joint[k])), ax, Category(int(m.category[k])),
                            SensorType(int(m.sensor[k]))))
    return segs


def scale_model(imp: OsimImport, *, bodies: Iterable[str] | Mapping[str, Sequence[str]] | None = None,
                per_axis: bool = False, prior_std: float = 0.1, marker_std: float = 0.005,
                coupled_scale: Mapping[str, Any] | None = None) -> ScaledModel:
    """A :class:`ScaledModel` of ``imp`` (module docstring; docs/scaling.md).

    ``bodies``: the bodies to scale, each alone (an iterable of names), or groups scaled
    together (a mapping group -> bodies, e.g. :func:`setup_groups` of an OpenSim Scale setup);
    None: every body but the ground, each alone. ``per_axis``: three factors per group (the
    body's x, y, z) instead of one. ``prior_std``: prior std of each factor (mean 1);
    ``marker_std``: prior std of each marker's offset ``δ`` from its scaled template position
    (model length units: 0.005 = 5 mm in metres). ``coupled_scale``: group -> fixed factor(s) of
    the variable part of its coupled translations (default 1; :func:`fit_scaled` sets it).

    Raises :class:`~mocap_graph.errors.ModelError` for unknown or repeated bodies and for a
    per-axis factor on an offset that is not expressed in its body's axes.
    """
    m0 = imp.model
    if not (np.isfinite(prior_std) and prior_std > 0):
        raise OptionError(f"scale_model: prior_std must be a positive number, got {prior_std!r}")
    if not (np.isfinite(marker_std) and marker_std > 0):
        raise OptionError(f"scale_model: marker_std must be a positive number, got {marker_std!r}")
    ground = m0.names[0]
    all_bodies = [b for b in imp.body_segments if b != ground]
    groups: dict[str, tuple[str, ...]]
    if bodies is None:
        groups = {b: (b,) for b in all_bodies}
    elif isinstance(bodies, Mapping):
        groups = {str(g): tuple(str(b) for b in bs) for g, bs in bodies.items()}
    else:
        groups = {str(b): (str(b),) for b in bodies}
    group_of: dict[str, str] = {}
    for g, bs in groups.items():
        if not bs:
            raise ModelError(f"scale_model: group {g!r} has no bodies")
        for b in bs:
            if b not in imp.body_segments or b == ground:
                raise ModelError(f"scale_model: group {g!r}: {b!r} is not a body of {imp.source} "
                                 f"(bodies: {', '.join(all_bodies)})")
            if b in group_of:
                raise ModelError(f"scale_model: body {b!r} is in groups {group_of[b]!r} and {g!r}")
            group_of[b] = g
    frame_body = {seg: b for b, seg in imp.body_segments.items()}
    names = m0.names

    def parent_body(k: int) -> str:
        p = int(m0.parent[k])
        while p >= 0 and names[p] not in frame_body:
            p = int(m0.parent[p])
        return frame_body[names[p]] if p >= 0 else ground

    def child_body(k: int) -> str | None:
        best = None
        for b in imp.body_segments:
            if names[k].startswith(b + ".") and (best is None or len(b) > len(best)):
                best = b
        return best

    coupled = m0.coupled
    dep_coupling = {int(c.dependent): c for c in m0.couplings}
    notes: list[str] = []
    # per segment: (group, kind) for what is scaled
    scaled_seg: dict[int, tuple[str, str]] = {}
    for k in range(1, m0.n_segments):
        s0, n = int(m0.x_start[k]), int(m0.x_size[k])
        j = int(m0.joint[k])
        nm = names[k]
        if m0.sensor[k] == SensorType.POSITION:
            b = parent_body(k)
            if b in group_of:
                scaled_seg[k] = (group_of[b], "marker")
            continue
        if j == JointType.TRANSLATION and m0.category[k] == Category.CONSTANT:
            if nm.endswith(".child_location"):
                b, frame = child_body(k) or ground, "rotated"
            elif nm.endswith(".location"):
                b, frame = parent_body(k), "body"
            else:
                b, frame = parent_body(k), "rotated"
            if b in group_of:
                t0 = imp.x0[s0:s0 + n]
                if per_axis and frame != "body" and np.any(np.abs(t0) > 1e-12):
                    raise ModelError(f"scale_model: per-axis factors: offset {nm!r} is not expressed in "
                                     f"body {b!r}'s axes; use per_axis=False")
                scaled_seg[k] = (group_of[b], "offset")
        elif j == JointType.SLIDE and bool(coupled[s0]):
            c = dep_coupling[s0]
            ind = int(c.independent)
            if m0.state_type[ind] == Category.TIME_VARYING:
                b = parent_body(k)
                if b in group_of:
                    scaled_seg[k] = (group_of[b], "coupled")
        elif j in (JointType.SLIDE, JointType.TRANSLATION) and m0.state_type[s0] == Category.TIME_VARYING:
            b = parent_body(k)
            if b in group_of:
                notes.append(f"{nm}: a translational coordinate on scaled body {b!r} is not scaled "
                             "(OpenSim scales its function)")
    # the root body: the scale segments hang from it (no effect on the initial pose's root fit)
    from .initial_pose import root_body

    root_seg = int(root_body(m0)[0])
    segs0 = _segments_of(m0)
    new_segs: list[Segment] = []
    x_new: list[float] = []
    gnames = list(groups)
    scale_seg_name = {g: f"scale.{g}" for g in gnames}
    split_name: dict[int, str] = {}
    for k, seg in enumerate(segs0):
        parent = seg.parent
        if k in scaled_seg and scaled_seg[k][1] == "coupled":
            sn = f"{seg.name}.scaled_default"
            split_name[k] = sn
            new_segs.append(Segment(sn, parent, JointType.SLIDE, seg.axis, Category.CONSTANT))
            x_new.append(0.0)
            parent = sn
        new_segs.append(dataclasses.replace(seg, parent=parent))
        s0, n = (int(m0.x_start[k]), int(m0.x_size[k])) if k else (0, 0)
        x_new.extend(imp.x0[s0:s0 + n])
        if k == root_seg:
            for g in gnames:
                if per_axis:
                    new_segs.append(Segment(scale_seg_name[g], seg.name, JointType.TRANSLATION,
                                            category=Category.CONSTANT))
                    x_new.extend([1.0, 1.0, 1.0])
                else:
                    new_segs.append(Segment(scale_seg_name[g], seg.name, JointType.SLIDE, "x", Category.CONSTANT))
                    x_new.append(1.0)
    mk = KinematicModel.from_segments(new_segs)
    x1 = np.asarray(x_new, float)
    sidx = {nm: i for i, nm in enumerate(mk.state_names)}
    t_index = np.array([sidx[nm] for nm in m0.state_names], int)
    scale_index = {}
    for g in gnames:
        k = mk.segment_index(scale_seg_name[g])
        scale_index[g] = tuple(range(int(mk.x_start[k]), int(mk.x_start[k] + mk.x_size[k])))
    cs = coupled_scale or {}
    cps: list[Coupling] = []
    seg_of = np.repeat(np.arange(m0.n_segments), m0.x_size)
    for c in m0.couplings:  # the template's couplings, remapped; scaled ones split
        d = int(c.dependent)
        k = int(seg_of[d])
        if k in scaled_seg:
            g = scaled_seg[k][0]
            axis = int(m0.axis[k])
            sf = np.atleast_1d(np.asarray(cs.get(g, 1.0), float))
            sfix = float(sf[axis] if (per_axis and sf.size == 3) else sf[0])
            cdef = float(c.value(imp.x0[int(c.independent)]))
            cps.append(dataclasses.replace(c, dependent=int(t_index[d]), independent=int(t_index[int(c.independent)]),
                                           out_scale=c.out_scale * sfix, out_offset=(c.out_offset - cdef) * sfix,
                                           label=f"{c.label} (variable part, times {sfix:.6g})"))
            kk = mk.segment_index(split_name[k])
            si = scale_index[g][axis if per_axis else 0]
            cps.append(Coupling(int(mk.x_start[kk]), si, PiecewisePolynomial.polynomial([cdef, 0.0]),
                                label=f"scaled default of {names[k]}: {cdef:.6g} s({g})"))
        else:
            cps.append(dataclasses.replace(c, dependent=int(t_index[d]), independent=int(t_index[int(c.independent)])))
    for k, (g, kind) in scaled_seg.items():
        if kind != "offset":
            continue
        s0 = int(m0.x_start[k])
        for j in range(3):
            tj = float(imp.x0[s0 + j])
            if abs(tj) <= 1e-15:
                continue
            si = scale_index[g][j if per_axis else 0]
            cps.append(Coupling(int(t_index[s0 + j]), si, PiecewisePolynomial.polynomial([tj, 0.0]),
                                label=f"{m0.state_names[s0 + j]} = {tj:.6g} s({g})"))
    # known: every constant but the factors and the markers
    const = mk.state_type == Category.CONSTANT
    free = np.zeros(mk.nX, bool)
    for idx in scale_index.values():
        free[list(idx)] = True
    marker_body: dict[str, str | None] = {}
    mseg = {names[k]: k for k in range(m0.n_segments) if m0.sensor[k] == SensorType.POSITION}
    for mname in imp.marker_names:
        sname = mname if mname in mseg else f"marker.{mname}"
        k = mseg[sname]
        free[t_index[int(m0.x_start[k]):int(m0.x_start[k]) + 3]] = True
        marker_body[mname] = scaled_seg[k][0] if k in scaled_seg else None
    known = const & ~free
    kp = np.zeros(mk.nX, bool)  # what the template marks as known stays known
    kp[t_index[~m0.coupled]] = m0.known[~m0.coupled]
    known |= kp
    mk = mk.with_known([int(i) for i in np.flatnonzero(known)]).with_couplings(cps)
    x1 = mk.apply_couplings(x1)
    # the prior of the constants: factors and markers jointly Gaussian (module docstring)
    S0 = np.zeros((mk.nX, mk.nX))
    sidx_all = np.array(sorted(i for idx in scale_index.values() for i in idx), int)
    S0[sidx_all, sidx_all] = prior_std ** 2
    for mname, gm in marker_body.items():
        sname = mname if mname in mseg else f"marker.{mname}"
        k = mseg[sname]
        mi = t_index[int(m0.x_start[k]):int(m0.x_start[k]) + 3]
        S0[mi, mi] = marker_std ** 2
        if gm is None:
            continue
        A = np.zeros((3, mk.nX))
        m0v = imp.x0[int(m0.x_start[k]):int(m0.x_start[k]) + 3]
        for j in range(3):
            A[j, scale_index[gm][j if per_axis else 0]] = m0v[j]
        # Cov(m, s) = A Σs; Cov(m_a, m_b) += A_a Σs A_bᵀ (added for all pairs below)
        S0[np.ix_(mi, sidx_all)] = (A[:, sidx_all] * prior_std ** 2)
        S0[np.ix_(sidx_all, mi)] = S0[np.ix_(mi, sidx_all)].T
    rows = []
    for mname, gm in marker_body.items():
        sname = mname if mname in mseg else f"marker.{mname}"
        k = mseg[sname]
        mi = t_index[int(m0.x_start[k]):int(m0.x_start[k]) + 3]
        A = np.zeros((3, sidx_all.size))
        if gm is not None:
            m0v = imp.x0[int(m0.x_start[k]):int(m0.x_start[k]) + 3]
            for j in range(3):
                A[j, list(sidx_all).index(scale_index[gm][j if per_axis else 0])] = m0v[j]
        rows.append((mi, A))
    mi_all = np.concatenate([r[0] for r in rows]) if rows else np.zeros(0, int)
    A_all = np.vstack([r[1] for r in rows]) if rows else np.zeros((0, sidx_all.size))
    S0[np.ix_(mi_all, mi_all)] += prior_std ** 2 * (A_all @ A_all.T)
    coords = []
    for cmap in imp.coordinates:
        if cmap.state_index is None:
            coords.append(cmap)
        else:
            coords.append(dataclasses.replace(cmap, state_index=int(t_index[cmap.state_index])))
    body_segments = dict(imp.body_segments)
    new_imp = OsimImport(mk, x1, tuple(coords), tuple(imp.marker_names), body_segments, imp.length_unit,
                         tuple(imp.notes) + tuple(notes), imp.source)
    return ScaledModel(new_imp, imp, groups, scale_index, bool(per_axis), S0, float(prior_std),
                       float(marker_std), t_index, {g: cs.get(g, 1.0) for g in gnames}, marker_body,
                       tuple(notes), dict(bodies=groups, per_axis=per_axis, prior_std=prior_std,
                                          marker_std=marker_std))


@dataclass(frozen=True, eq=False)
class ScaleFit:
    """What :func:`fit_scaled` returns: ``scaled`` (the :class:`ScaledModel` of the last pass),
    ``result`` (its :class:`~mocap_graph.fit.FitResult`), ``factors`` / ``factors_stderr``
    (group -> values), ``passes``."""

    scaled: ScaledModel
    result: Any
    factors: dict
    factors_stderr: dict
    passes: int

    def state(self) -> np.ndarray:
        """Our state (nX,) with the estimated constants (time-varying entries at x0)."""
        m = self.scaled.model
        x = self.scaled.x0.copy()
        x[m.constant_indices] = self.result.W
        return m.apply_couplings(x)

    def coordinates(self) -> tuple[int, list[str], np.ndarray]:
        """The first movement trial's estimated motion as OpenSim coordinates: ``(trial index,
        names of the unlocked coordinates, values (T, n))``, rotations in radians, translations
        in the model's length unit, coupled coordinates from their functions."""
        imp = self.scaled.imp
        ti = [i for i, t in enumerate(self.result.trials) if not t.static][0]
        X = self.scaled.model.apply_couplings(np.asarray(self.result.trials[ti].estimate.X, float))
        names, Q = imp.state_to_coordinates(X)
        free = [j for j, n in enumerate(names) if not imp.coordinate(n).locked]
        return ti, [names[j] for j in free], Q[:, free]

    def marker_offsets(self) -> dict[str, np.ndarray]:
        """marker -> ``δ = m - s ⊙ m0`` (3,) in the model's length unit."""
        x = self.state()
        sm = self.scaled
        out = {}
        tm = sm.template
        m0 = tm.model
        for mname in tm.marker_names:
            nm = f"{mname}.offset.x" if f"{mname}.offset.x" in m0.state_names else f"marker.{mname}.offset.x"
            i = m0.state_index(nm)
            m_t = tm.x0[i:i + 3]
            g = sm.marker_body[mname]
            s = np.ones(3) if g is None else np.resize(x[list(sm.scale_index[g])], 3)
            out[mname] = x[sm.template_index[i:i + 3]] - s * m_t
        return out


def fit_scaled(scaled: ScaledModel, trials: Any, *, static: Any = None, passes: int = 2,
               marker_noise_mm: float = 10.0, **fit_kwargs: Any) -> ScaleFit:
    """Estimate the scale factors (and markers, and the motion) with :func:`mocap_graph.fit.fit`
    on ``static`` and movement ``trials`` together (``estimate='all'``: the free constants are
    the factors and the markers; the prior is :attr:`ScaledModel.S0` on them and
    :func:`~mocap_graph.priors.physical_priors` on the motion).

    ``passes``: with coupled translations on scaled bodies (the knee), pass 2 rebuilds the model
    with their variable part scaled by the first pass's factors and fits again (module
    docstring); 1 leaves it unscaled. Other keywords go to ``fit``.
    """
    from .fit import fit
    from .io import MarkerData, read_markers
    from .priors import Priors, physical_priors

    if passes not in (1, 2, 3):
        raise OptionError(f"fit_scaled: passes must be 1, 2 or 3, got {passes!r}")
    tl = list(trials) if isinstance(trials, (list, tuple)) else ([] if trials is None else [trials])
    tl = tl or (list(static) if isinstance(static, (list, tuple)) else ([] if static is None else [static]))
    if not tl:
        raise OptionError("fit_scaled: no trials given (trials and static are both empty)")
    last = tl[-1]
    d = last if isinstance(last, MarkerData) else read_markers(Path(last))
    dt = 1.0 / float(d.rate)
    sm = scaled
    res = None
    for p in range(passes):
        m = sm.model
        pr = physical_priors(m, dt, units=sm.imp.length_unit, x0=sm.x0, marker_noise_mm=marker_noise_mm)
        S0 = pr.S0.copy()
        const = m.state_type == Category.CONSTANT
        S0[np.ix_(const, const)] = sm.S0[np.ix_(const, const)]
        res = fit(sm.imp, trials, static=static, estimate="all", priors=Priors(sm.x0, S0, pr.R, pr.V),
                  **fit_kwargs)
        x = sm.x0.copy()
        x[m.constant_indices] = res.W
        f = sm.factors(x)
        if p + 1 < passes:
            opts = dict(sm.options)
            sm = scale_model(sm.template, bodies=opts["bodies"], per_axis=opts["per_axis"],
                             prior_std=opts["prior_std"], marker_std=opts["marker_std"], coupled_scale=f)
    assert res is not None
    m = sm.model
    ci = list(m.constant_indices)
    x = sm.x0.copy()
    x[m.constant_indices] = res.W
    f = sm.factors(x)
    se = {g: np.array([res.W_stderr[ci.index(i)] for i in idx]) for g, idx in sm.scale_index.items()}
    return ScaleFit(sm, res, f, se, passes)


def _affine_function(fn: ET.Element, r: float, b: float, where: str) -> None:
    """Rewrite the OpenSim function element ``fn`` in place as ``r fn(q) + b`` (the function
    kinds :func:`~mocap_graph.io.import_osim` reads; each is affine in its values: a spline's
    ``y``, a polynomial's coefficients, a multiplier's inner function)."""
    def put(tag: str, vals: np.ndarray) -> None:
        el = fn.find(tag)
        assert el is not None
        el.text = " ".join(repr(float(v)) for v in vals)

    def get(tag: str) -> np.ndarray:
        return np.array([float(v) for v in (fn.findtext(tag) or "").split()], float)

    if fn.tag == "Constant":
        put("value", r * get("value") + b)
    elif fn.tag == "LinearFunction":
        put("coefficients", r * get("coefficients") + np.array([0.0, b]))
    elif fn.tag == "PolynomialFunction":  # coefficients highest power first
        c = r * get("coefficients")
        c[-1] += b
        put("coefficients", c)
    elif fn.tag in ("SimmSpline", "NaturalCubicSpline", "GCVSpline", "PiecewiseLinearFunction"):
        put("y", r * get("y") + b)
    elif fn.tag == "MultiplierFunction":  # m g(q): r m g + b = m (r g + b / m)
        m = float(fn.findtext("scale") or 1.0)
        inner = fn.find("function")
        if inner is None or not len(inner) or m == 0.0:
            raise ModelError(f"{where}: MultiplierFunction without an inner function or with scale 0")
        _affine_function(list(inner)[0], r, b / m, where)
    else:
        raise ModelError(f"{where}: cannot write a scaled {fn.tag}; expected Constant, LinearFunction, "
                         "PolynomialFunction, SimmSpline, NaturalCubicSpline, GCVSpline, "
                         "PiecewiseLinearFunction or MultiplierFunction")


# OpenSim's test for equal factors (SimTK's numerical equality): |a - b| <= eps^(7/8) max(|a|, |b|, 1)
_EQUAL_TOL = float(np.finfo(float).eps) ** 0.875


def _numerically_equal(a: float, b: float) -> bool:
    return abs(a - b) <= _EQUAL_TOL * max(abs(a), abs(b), 1.0)


def _scaled_inertia(inertia: Any, s: Any, mass: float) -> np.ndarray:
    """A body's inertia (6,) ``[Ixx Iyy Izz Ixy Ixz Iyz]`` (about its mass centre, body axes)
    scaled by the factors ``s`` (3,) with the mass scaled by the volume ratio, as OpenSim's
    Scale tool does with ``preserve_mass_distribution`` false and no subject mass (measured on
    OpenSim 4.6, docs/scaling.md, 'Writing the scaled model'). ``mass``: the template's mass.

    With ``V = |s_x s_y s_z|`` (the scaled mass is ``V m``):

    - ``V m <= eps``: ``I' = 0``;
    - equal factors (``|s_i - s_j| <= eps^(7/8) max(|s_i|, |s_j|, 1)``): ``I' = V s² I``;
    - otherwise the body is taken for a solid cylinder ``I_aa = m r²/2``,
      ``I_oo = m (L²/12 + r²/4)``, its axis ``a`` the smallest diagonal entry (the first on a
      tie), ``o`` the first other axis, ``b, c`` the two axes other than ``a``; the length
      scales by ``s_a`` and ``r²`` by ``s_b s_c``:
      ``I'_aa = V s_b s_c I_aa``, ``I'_bb = I'_cc = V (s_a² (I_oo - I_aa/2) + s_b s_c I_aa/2)``
      (the template's ``I_bb``/``I_cc`` difference is lost, as in OpenSim); each product
      ``I'_ij = V s_i s_j I_ij`` (i ≠ j).
    """
    inertia = np.asarray(inertia, float)
    s = np.asarray(s, float)
    V = abs(float(s[0] * s[1] * s[2]))
    if V * float(mass) <= np.finfo(float).eps:
        return np.zeros(6)
    if _numerically_equal(s[0], s[1]) and _numerically_equal(s[1], s[2]):
        return V * float(s[0]) ** 2 * inertia
    out = np.empty(6)
    d = inertia[:3]
    a = int(np.argmin(d))  # argmin: the first on a tie
    b, c = [i for i in range(3) if i != a]
    o = b
    out[a] = V * s[b] * s[c] * d[a]
    out[b] = out[c] = V * (s[a] ** 2 * (d[o] - 0.5 * d[a]) + 0.5 * s[b] * s[c] * d[a])
    for k, (i, j) in enumerate(((0, 1), (0, 2), (1, 2))):
        out[3 + k] = V * s[i] * s[j] * inertia[3 + k]
    return out


def _scale_body(body: ET.Element, s: np.ndarray, where: str) -> None:
    """Scale a ``<Body>`` element in place by ``s`` (3,) as OpenSim's Scale tool does
    (:func:`export_scaled_osim`): geometry ``scale_factors`` and ``mass_center`` times ``s``,
    mass times ``|s_x s_y s_z|``, inertia by :func:`_scaled_inertia`."""
    def vec(el: ET.Element, n: int, tag: str) -> np.ndarray:
        v = np.array([float(t) for t in (el.text or "").split()], float)
        if v.size != n:
            raise ModelError(f"{where}: <{tag}> has {v.size} values, expected {n}")
        return v

    def put(el: ET.Element, v: Any) -> None:
        el.text = " ".join(repr(float(t)) for t in np.atleast_1d(v))

    if not (np.all(np.isfinite(s)) and np.all(s > 0)):
        raise ModelError(f"{where}: scale factors must be positive to scale the body, got {s.tolist()}")
    geoms = body.find("attached_geometry")
    for gm in (list(geoms) if geoms is not None else []):
        if not isinstance(gm.tag, str):
            continue
        sf = gm.find("scale_factors")
        if sf is None:  # OpenSim's default is 1 1 1
            sf = ET.SubElement(gm, "scale_factors")
            sf.text = "1 1 1"
        put(sf, vec(sf, 3, f"{gm.tag} {gm.get('name')!r} scale_factors") * s)
    mc = body.find("mass_center")
    if mc is not None:
        put(mc, vec(mc, 3, "mass_center") * s)
    m_el, i_el = body.find("mass"), body.find("inertia")
    if m_el is None or i_el is None:
        raise ModelError(f"{where}: the body has no <mass> or no <inertia> (an OpenSim 4 body has both); "
                         "cannot scale its mass")
    m = float(vec(m_el, 1, "mass")[0])
    put(i_el, _scaled_inertia(vec(i_el, 6, "inertia"), s, m))
    put(m_el, abs(float(s[0] * s[1] * s[2])) * m)


def export_scaled_osim(fitted: ScaleFit, path: str | Path, *, template: str | Path | None = None,
                       marker_set: str | Path | None = None) -> Path:
    """Write the scaled model as an ``.osim`` (docs/scaling.md, 'Writing the scaled model').

    :func:`~mocap_graph.io.export_osim` writes the template with the scaled joint frames
    (``PhysicalOffsetFrame`` translations ``s ⊙ t0``) and the estimated markers; then every
    non-constant translation function of a joint whose parent body is scaled (gait2354's knee
    splines) is wrapped in a ``MultiplierFunction`` of the parent body's factor ``k`` (its
    axis · s for per-axis factors), as OpenSim's Scale tool writes it, around the function our
    last pass fitted: ``k c + k_fix (f(q) - c)`` (``k_fix`` the previous pass's factor, ``c = f``
    at the coordinate's default) is ``k f'(q)`` with ``f' = r f + (1 - r) c``, ``r = k_fix / k``
    (the spline's values, a polynomial's coefficients: every supported function is affine in
    them), so OpenSim's markers on the file are ours exactly.

    Every scaled body (factors ``s`` (3,): the group's factor three times, or its x, y, z) is
    scaled as OpenSim's Scale tool scales it with ``preserve_mass_distribution`` false and no
    subject mass (compared on every body in ``tests/test_scaling.py``): each attached
    geometry's ``scale_factors`` ``g' = g ⊙ s`` (the body's ``FrameGeometry`` is not), the
    mass centre ``c' = c ⊙ s``, the mass by the volume ratio ``m' = |s_x s_y s_z| m``, and
    the inertia ``I' = |s_x s_y s_z| s² I`` for equal factors (a solid cylinder's rule for
    unequal ones: :func:`_scaled_inertia`). Unscaled bodies are the template's. Muscle paths,
    wrap objects and muscle lengths are not scaled. ``template``: the template ``.osim``
    (default: the import's source); ``marker_set``: as for ``export_osim``. Returns ``path``.
    """
    import tempfile

    from .io import export_osim
    from .io._atomic import atomic_write
    from .io.opensim import _axis_function, _Src

    sm = fitted.scaled
    x = fitted.state()
    group_of = {b: g for g, bs in sm.groups.items() for b in bs}
    src = _Src(Path(template if template is not None else sm.template.source), {})
    with tempfile.TemporaryDirectory() as tmp:
        t_path = Path(tmp) / "scaled.osim"
        export_osim(sm.template, template if template is not None else sm.template.source, t_path,
                    constants=sm.template_state(x), marker_set=marker_set)
        tree = ET.parse(t_path, parser=ET.XMLParser(target=ET.TreeBuilder(insert_comments=True)))
    root = tree.getroot()
    model_el = root.find("Model")
    assert model_el is not None
    for j in model_el.iterfind("./JointSet/objects/*"):
        if not isinstance(j.tag, str) or j.tag != "CustomJoint":
            continue
        pref = (j.findtext("socket_parent_frame") or "").strip().split("/")[-1]
        body = pref
        for fr in j.iterfind("./frames/PhysicalOffsetFrame"):
            if fr.get("name") == pref:
                body = (fr.findtext("socket_parent") or "").strip().rstrip("/").split("/")[-1]
        g = group_of.get(body)
        if g is None:
            continue
        s = np.resize(np.asarray(x[list(sm.scale_index[g])], float), 3)
        s_fix = np.resize(np.asarray(sm.coupled_scale.get(g, 1.0), float), 3)
        for ta in j.iterfind(".//SpatialTransform/TransformAxis"):
            if not str(ta.get("name", "")).startswith("translation"):
                continue
            fn = next((c for c in ta if isinstance(c.tag, str) and c.get("name") == "function"), None)
            cname = (ta.findtext("coordinates") or "").split()
            if fn is None or fn.tag == "Constant" or not cname:
                continue
            axis = np.array([float(v) for v in (ta.findtext("axis") or "0 0 0").split()])
            k = float(axis @ s) if sm.per_axis else float(s[0])
            k_fix = float(axis @ s_fix) if sm.per_axis else float(s_fix[0])
            if k_fix != k:
                # our model's translation is k c + k_fix (f(q) - c), c = f at the default: written
                # as k f'(q) with f' = r f + (1 - r) c, r = k_fix / k (exact: every supported
                # function is affine in its values)
                where = f"{src.name}: joint {j.get('name')!r} {ta.get('name')}"
                c = _axis_function(ta, where, src)(sm.template.coordinate(cname[0]).default)
                _affine_function(fn, k_fix / k, (1.0 - k_fix / k) * c, where)
            i = list(ta).index(fn)
            ta.remove(fn)
            if fn.tag == "MultiplierFunction":
                sc = fn.find("scale")
                assert sc is not None
                sc.text = repr(float(sc.text or 1.0) * k)
                ta.insert(i, fn)
                continue
            del fn.attrib["name"]
            mf = ET.Element("MultiplierFunction", {"name": "function"})
            inner = ET.SubElement(mf, "function")
            inner.append(fn)
            ET.SubElement(mf, "scale").text = repr(k)
            ta.insert(i, mf)
    # scaled bodies: geometry, mass centre, mass and inertia as OpenSim's Scale tool
    for b_el in model_el.iterfind("./BodySet/objects/Body"):
        g = group_of.get(str(b_el.get("name")))
        if g is not None:
            _scale_body(b_el, np.resize(np.asarray(x[list(sm.scale_index[g])], float), 3),
                        f"{src.name}: body {b_el.get('name')!r}")
    text = ET.tostring(root, encoding="unicode")
    return atomic_write(Path(path), '<?xml version="1.0" encoding="UTF-8" ?>\n' + text + "\n")
