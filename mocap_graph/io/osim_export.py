"""Write a calibrated model back as an OpenSim ``.osim`` file: :func:`export_osim`.

The importer (:mod:`mocap_graph.io.opensim`) turns each OpenSim joint into a chain of our
segments between the parent body's segment and the child body's segment::

    parent body ──[G_lead]── dof ── [G_mid] ── dof ... dof ──[G_trail]── child body

where the ``G`` are runs of constant translations / rotations (``4 x 4`` transforms composed
from our constants) and the dofs are the segments that hold a coordinate (time-varying, or a
locked coordinate kept as a constant). In OpenSim terms ``G_lead = P · S_lead`` and
``G_trail = S_trail · C⁻¹``: ``P`` and ``C`` are the joint's parent and child frames (the
``PhysicalOffsetFrame`` poses in their bodies) and the ``S`` are fixed parts of the joint's own
spatial transform (an axis alignment, a translation frozen at the coordinate's default). A
calibration changes our constants, never the ``S``, so with the template's groups ``G`` and the
calibrated ones ``G'``::

    P' = G'_lead · G_lead⁻¹ · P            C' = G'_trail⁻¹ · G_trail · C

(a joint without dofs, e.g. a WeldJoint, has one group ``G = P · C⁻¹``: ``P' = G' G⁻¹ P``).
The new frame pose is written as the frame's ``translation`` (metres) and body-fixed x-y-z
``orientation`` relative to the frame's own parent. A constant *between* two dofs of a joint
(``G_mid``) is part of the joint's spatial transform; a calibrated value there has no place
in the file and is an error naming the constants.

Markers: a marker is a constant translation ``t`` (our length unit) from its body's segment;
its ``location`` in its parent frame ``(R0, t0)`` is ``R0ᵀ (t / L - t0)`` (``L`` the length
unit per metre). A locked coordinate whose constant was calibrated gets that value as its
``default_value``. Everything else is copied from the template (comments included). When the
model's markers came from a separate marker-set XML (e.g. ``gait2354_Scale_MarkerSet.xml``,
OpenSim 2.x/3.x ``<body>`` format), the written model carries them in its own ``MarkerSet`` in
the 4.0 form (``socket_parent_frame``, ``location``, ``fixed``).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import DataNotFoundError, ModelError, OptionError
from ..model import Category, JointType, SensorType
from ._atomic import atomic_write
from .opensim import _LENGTH, OsimImport, import_osim

__all__ = ["OsimExport", "export_model_file", "export_osim"]


@dataclass(frozen=True)
class OsimExport:
    """What :func:`export_osim` wrote: ``path``; ``markers_moved`` (markers whose ``location``
    changed); ``frames_moved`` (``"joint/frame"`` of every ``PhysicalOffsetFrame`` rewritten);
    ``coordinates_changed`` (locked coordinates whose ``default_value`` was rewritten);
    ``marker_set`` (the marker-set XML the markers were copied from, or None); ``x`` (nX,) the
    state whose constants were written (our length unit)."""

    path: Path
    markers_moved: tuple[str, ...]
    frames_moved: tuple[str, ...]
    coordinates_changed: tuple[str, ...]
    marker_set: Path | None
    x: np.ndarray


# ------------------------------------------------------------------------------ inputs
def _source_state(result_or_model: Any, constants: Any) -> tuple[OsimImport, np.ndarray, str]:
    """(import, x (nX,) with the calibrated constants, description) from a FitResult or an
    OsimImport (+ ``constants``)."""
    if isinstance(result_or_model, OsimImport):
        imp, x, what = result_or_model, result_or_model.x0.copy(), "the imported model"
    elif hasattr(result_or_model, "W") and hasattr(result_or_model, "constants") and hasattr(result_or_model, "model"):
        osim_import = getattr(result_or_model.model, "osim", None)
        if not isinstance(osim_import, OsimImport):
            raise OptionError(f"export_osim: the result was fitted with {result_or_model.model.source or 'a model'!r}, "
                              f"not an OpenSim .osim model: there is no template to write it into")
        imp = osim_import
        ci = imp.model.constant_indices
        W = np.asarray(result_or_model.W, float).ravel()
        names = tuple(result_or_model.constants)
        if W.size != ci.size or names != tuple(imp.model.state_names[i] for i in ci):
            raise ModelError(f"export_osim: the result has {W.size} constants, its model {ci.size}; the result "
                             f"does not belong to the model it carries")
        x = imp.x0.copy()
        x[ci] = W
        what = "the model the result was fitted with"
    else:
        raise OptionError(f"export_osim: expected a FitResult (mocap_graph.fit) or an OsimImport "
                          f"(mocap_graph.io.import_osim), got {type(result_or_model).__name__}")
    if constants is not None:
        ci = imp.model.constant_indices
        c = np.asarray(constants, float).ravel()
        if c.size == ci.size:
            x[ci] = c
        elif c.size == imp.model.nX:
            x[ci] = c[ci]
        else:
            raise ModelError(f"export_osim: constants has {c.size} entries; expected {ci.size} (the model's "
                             f"constants, in model.constant_indices order) or nX = {imp.model.nX} (a full state)")
    bad = [imp.model.state_names[i] for i in imp.model.constant_indices if not np.isfinite(x[i])]
    if bad:
        raise ModelError(f"export_osim: constants {bad[:6]}{' ...' if len(bad) > 6 else ''} are not finite; "
                         f"an .osim file needs finite numbers")
    return imp, x, what


def _marker_set_beside(path: Path) -> Path | None:
    """A marker-set XML (``*Marker*.xml``) next to ``path``, the one named after the model's stem
    first (the rule :func:`mocap_graph.fit.load_model` uses)."""
    cands = sorted(p for p in path.parent.glob("*.xml") if "marker" in p.name.lower())
    stem = path.stem.split("_")[0].lower()
    cands.sort(key=lambda p: (not p.name.lower().startswith(stem), p.name))
    return cands[0] if cands else None


def _model_markers(root: ET.Element) -> list[str]:
    return [str(m.get("name")) for m in root.iterfind("./Model/MarkerSet/objects/Marker")]


def _same_names(ours: Sequence[str], theirs: Sequence[str], what_names: str, template: Path, what: str,
                imp: OsimImport) -> None:
    """ModelError naming the counts and the first difference when the two name lists differ."""
    a, b = list(ours), list(theirs)
    if a == b:
        return
    k = next((i for i, (u, v) in enumerate(zip(a, b)) if u != v), min(len(a), len(b)))
    raise ModelError(f"export_osim: template {template} is not {what} ({imp.source}): it has {len(b)} "
                     f"{what_names}, the model {len(a)}; first difference at position {k}: "
                     f"{a[k] if k < len(a) else '(none)'!r} in the model, "
                     f"{b[k] if k < len(b) else '(none)'!r} in the template")


def _import_template(imp: OsimImport, template: Path, marker_set: Path | None, what: str
                     ) -> tuple[OsimImport, Path | None]:
    """The template imported as ``imp`` was (same unit, same markers, a marker set when the
    template's own MarkerSet lacks them), checked to have exactly ``imp``'s tree."""
    if not template.exists():
        raise DataNotFoundError(f"export_osim: template {template} does not exist")
    if marker_set is None and imp.marker_names:
        try:
            own = set(_model_markers(ET.parse(template).getroot()))
        except ET.ParseError:
            own = set()  # import_osim names the line below
        if not set(imp.marker_names) <= own:
            marker_set = _marker_set_beside(template)
    # the tree first (a marker-less import), so a wrong template is named by its tree
    n_tree = imp.model.n_segments - len(imp.marker_names)
    keep = False
    bare = import_osim(template, length_unit=imp.length_unit, markers=[])
    if list(imp.model.names[:n_tree]) != list(bare.model.names):
        # imported with keep_identity_constants=True?
        kept = import_osim(template, length_unit=imp.length_unit, markers=[], keep_identity_constants=True)
        if list(imp.model.names[:n_tree]) == list(kept.model.names):
            bare, keep = kept, True
    _same_names(imp.model.names[:n_tree], bare.model.names, "segments", template, what, imp)
    _same_names(imp.model.state_names[:bare.model.nX], bare.model.state_names, "state entries", template, what, imp)
    try:
        tm = import_osim(template, length_unit=imp.length_unit, markers=list(imp.marker_names),
                         marker_set=marker_set, keep_identity_constants=keep)
    except ModelError as exc:
        raise ModelError(f"export_osim: template {template} is not {what} ({imp.source}): {exc}") from None
    a, b = imp.model, tm.model
    _same_names(a.names, b.names, "segments", template, what, imp)
    _same_names(a.state_names, b.state_names, "state entries", template, what, imp)
    same = (np.array_equal(a.parent, b.parent) and np.array_equal(a.joint, b.joint) and np.array_equal(a.axis, b.axis)
            and np.array_equal(a.category, b.category) and np.array_equal(a.sensor, b.sensor))
    if not same or [c.name for c in imp.coordinates] != [c.name for c in tm.coordinates]:
        raise ModelError(f"export_osim: template {template} has the same names as {what} "
                         f"({imp.source}) but another tree (parents, joints, axes, categories, sensors or "
                         f"coordinates differ)")
    # the same tree with other values (gait2354's generic model for subject01's scaled one) is
    # another model too: its joint functions and every constant it does not recalibrate differ
    tol = 1e-12 * (1.0 + np.abs(imp.x0))
    diff = np.flatnonzero(np.abs(imp.x0 - tm.x0) > tol)
    if diff.size:
        i = int(diff[0])
        raise ModelError(f"export_osim: template {template} is not {what} ({imp.source}): same tree, but "
                         f"{diff.size} of its {a.nX} default values differ (first: {a.state_names[i]} = "
                         f"{float(tm.x0[i])!r} in the template, {float(imp.x0[i])!r} in the model)")
    if _couplings_key(a) != _couplings_key(b):
        raise ModelError(f"export_osim: template {template} is not {what} ({imp.source}): same tree, but "
                         f"its coupled coordinates (joint functions) differ")
    return tm, marker_set


def _couplings_key(m: Any) -> list:
    """The coupled entries of a model (dependent, independent, maps, function tables), comparable."""
    out = []
    for c in getattr(m, "couplings", ()):
        f = c.function
        out.append((int(c.dependent), int(c.independent), c.in_scale, c.in_offset, c.out_scale, c.out_offset,
                    f.lo.tobytes(), f.ref.tobytes(), f.coef.shape, f.coef.tobytes()))
    return out


# ------------------------------------------------------------------------------ transforms
def _T(R: np.ndarray | None = None, t: np.ndarray | None = None) -> np.ndarray:
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    if t is not None:
        T[:3, 3] = t
    return T


def _inv(T: np.ndarray) -> np.ndarray:
    R, t = T[:3, :3], T[:3, 3]
    return _T(R.T, -R.T @ t)


def _segment_T(kind: int, v: np.ndarray, L: float) -> np.ndarray:
    """A constant segment's transform from its parent, translation in metres."""
    if kind == JointType.TRANSLATION:
        return _T(t=v / L)
    return _T(R=Rotation.from_rotvec(v).as_matrix())


def _vec_text(v: Sequence[float] | np.ndarray) -> str:
    return " ".join(repr(float(a)) for a in v)


def _floats3(text: str | None) -> np.ndarray:
    v = np.array([float(s) for s in (text or "0 0 0").split()])
    if v.size != 3:
        raise ModelError(f"export_osim: expected 3 numbers, got {text!r}")
    return v


def _local_T(fr: ET.Element) -> np.ndarray:
    R = Rotation.from_euler("XYZ", _floats3(fr.findtext("orientation"))).as_matrix()
    return _T(R, _floats3(fr.findtext("translation")))


def _socket(el: ET.Element, name: str) -> ET.Element | None:
    for tag in (f"socket_{name}", f"socket_{name}_connectee_name"):
        c = el.find(tag)
        if c is not None:
            return c
    return None


# ------------------------------------------------------------------------------ export
def export_osim(result_or_model: Any, template: str | Path | None, path: str | Path, *, constants: Any = None,
                marker_set: str | Path | None = None) -> OsimExport:
    """Write the calibrated model as an ``.osim`` that OpenSim loads (module docstring).

    ``result_or_model``: a :class:`~mocap_graph.fit.FitResult` of an ``.osim`` model (its
    constants ``W``), or an :class:`~mocap_graph.io.OsimImport` (its ``x0``'s constants).
    ``template``: the ``.osim`` the model was imported from (None: the import's ``source``).
    ``path``: the file to write (atomically). ``constants``: overrides the constants, (n_constants,) in
    ``model.constant_indices`` order or a full state (nX,), in the model's length unit.
    ``marker_set``: the marker-set XML the model's markers came from; by default the template's
    own markers, else a ``*Marker*.xml`` beside the template.

    At the calibrated constants, OpenSim's markers on the written model at coordinates ``q``
    are our markers at the state ``imp.coordinates_to_state(names, q)`` with those constants
    (exactly where the importer is exact), and importing the written file gives back the
    constants.

    Raises :class:`~mocap_graph.errors.OptionError` for an input that has no ``.osim`` model,
    :class:`~mocap_graph.errors.ModelError` when the template is not the model (names, counts,
    tree, markers), when a constant inside a joint's spatial transform was changed, or when a
    constant is not finite.
    """
    imp, x, what = _source_state(result_or_model, constants)
    template, path = Path(imp.source if template is None else template), Path(path)
    ms_path = Path(marker_set) if marker_set is not None else None
    tm, ms_path = _import_template(imp, template, ms_path, what)
    m = imp.model
    L = _LENGTH[imp.length_unit]
    x_t = tm.x0

    tree = ET.parse(template, parser=ET.XMLParser(target=ET.TreeBuilder(insert_comments=True)))
    root = tree.getroot()
    model_el = root.find("Model")
    assert model_el is not None  # import_osim checked it
    ground_el = model_el.find("Ground")
    ground = ground_el.get("name", "ground") if ground_el is not None else "ground"
    bodies = {str(b.get("name")) for b in model_el.iterfind("./BodySet/objects/Body")}

    def body_of(ref: str, jframes: dict[str, ET.Element]) -> tuple[str, ET.Element | None, np.ndarray]:
        """(body, the offset frame named by ``ref`` or None, pose of that frame's parent in the body)."""
        name = ref.strip().rstrip("/").split("/")[-1]
        if name in jframes and "/bodyset/" not in ref:
            fr = jframes[name]
            par = _socket(fr, "parent")
            assert par is not None and par.text is not None  # import_osim checked it
            b, inner, T_par = body_of(par.text, {k: v for k, v in jframes.items() if k != name})
            return b, fr, (T_par @ _local_T(inner) if inner is not None else T_par)
        return (ground if name == ground and name not in bodies else name), None, np.eye(4)

    seg_index = {n: k for k, n in enumerate(m.names)}
    coord_entries = {c.state_index for c in imp.coordinates if c.state_index is not None}
    # entries that are functions of a coordinate (coupled, e.g. a knee translation spline) are
    # part of the joint's motion, not of a constant offset
    coord_entries |= {int(i) for i in np.flatnonzero(getattr(m, "coupled", np.zeros(m.nX, bool)))}

    def is_plain_constant(k: int) -> bool:
        lo, n = int(m.x_start[k]), int(m.x_size[k])
        return (m.category[k] == Category.CONSTANT and int(m.joint[k]) in (JointType.TRANSLATION, JointType.ROTATION)
                and not m.sensor[k] and not any(i in coord_entries for i in range(lo, lo + n)))

    def group_T(segs: list[int], xs: np.ndarray) -> np.ndarray:
        T = np.eye(4)
        for k in segs:
            lo, n = int(m.x_start[k]), int(m.x_size[k])
            T = T @ _segment_T(int(m.joint[k]), xs[lo:lo + n], L)
        return T

    def changed(segs: list[int]) -> bool:
        idx = [i for k in segs for i in range(int(m.x_start[k]), int(m.x_start[k] + m.x_size[k]))]
        return bool(np.any(x[idx] != x_t[idx]))

    frames_moved: list[str] = []

    def set_frame(j: ET.Element, sock: ET.Element, body: str, fr: ET.Element | None, T_par: np.ndarray,
                  T_new: np.ndarray) -> None:
        """Write the pose ``T_new`` (in ``body``) of the frame ``fr`` whose parent is at ``T_par``;
        a joint socket naming the body itself gets a new PhysicalOffsetFrame."""
        jname = str(j.get("name"))
        if fr is None:
            fr = _new_frame(j, sock, body, ground)
        local = _inv(T_par) @ T_new
        old = _local_T(fr)
        tr = fr.find("translation")
        if tr is None:
            tr = ET.SubElement(fr, "translation")
        tr.text = _vec_text(local[:3, 3])
        if np.max(np.abs(local[:3, :3] - old[:3, :3])) > 1e-15:
            orient = fr.find("orientation")
            if orient is None:
                orient = ET.SubElement(fr, "orientation")
            orient.text = _vec_text(Rotation.from_matrix(local[:3, :3]).as_euler("XYZ"))
        frames_moved.append(f"{jname}/{fr.get('name')}")

    for j in [j for j in (model_el.find("./JointSet/objects") or []) if isinstance(j.tag, str)]:
        jname = str(j.get("name"))
        jframes = {str(f.get("name")): f for f in j.iterfind("./frames/PhysicalOffsetFrame")}
        ps, cs = _socket(j, "parent_frame"), _socket(j, "child_frame")
        assert ps is not None and cs is not None and ps.text is not None and cs.text is not None
        pb, pfr, pT = body_of(ps.text, jframes)
        cb, cfr, cT = body_of(cs.text, jframes)
        if cb not in imp.body_segments or pb not in imp.body_segments:
            continue  # left out by the importer (noted there)
        top, k = seg_index[imp.body_segments[pb]], seg_index[imp.body_segments[cb]]
        chain: list[int] = []
        while k != top:
            chain.append(k)
            k = int(m.parent[k])
        chain.reverse()
        dofs = [i for i, s in enumerate(chain) if not is_plain_constant(s)]
        P = pT @ (_local_T(pfr) if pfr is not None else np.eye(4))
        C = cT @ (_local_T(cfr) if cfr is not None else np.eye(4))
        if not dofs:
            if changed(chain):
                set_frame(j, ps, pb, pfr, pT, group_T(chain, x) @ _inv(group_T(chain, x_t)) @ P)
            continue
        lead, trail = chain[:dofs[0]], chain[dofs[-1] + 1:]
        mid = [s for s in chain[dofs[0]:dofs[-1] + 1] if is_plain_constant(s)]
        if changed(mid):
            names = [m.state_names[i] for s in mid for i in range(int(m.x_start[s]), int(m.x_start[s] + m.x_size[s]))
                     if x[i] != x_t[i]]
            raise ModelError(f"export_osim: joint {jname!r}: constants {names} lie between the joint's "
                             f"coordinates (inside its SpatialTransform); their calibrated values cannot be "
                             f"written to a PhysicalOffsetFrame (keep them known)")
        if changed(lead):
            set_frame(j, ps, pb, pfr, pT, group_T(lead, x) @ _inv(group_T(lead, x_t)) @ P)
        if changed(trail):
            set_frame(j, cs, cb, cfr, cT, _inv(group_T(trail, x)) @ group_T(trail, x_t) @ C)

    # locked coordinates kept as constants
    coords_changed: list[str] = []
    for c in imp.coordinates:
        if c.locked and c.state_index is not None and x[c.state_index] != x_t[c.state_index]:
            el = model_el.find(f".//Coordinate[@name='{c.name}']")
            assert el is not None
            dv = el.find("default_value")
            if dv is None:
                dv = ET.SubElement(el, "default_value")
            dv.text = repr(float(c.from_state(x[c.state_index])))
            coords_changed.append(c.name)

    # markers
    objects = _marker_objects(model_el, ms_path, imp, ground, int(_version(root)))
    mk_el = {str(e.get("name")): e for e in objects if e.tag == "Marker"}
    moved: list[str] = []
    for mname, s in zip(imp.marker_names, m.sensor_segments):
        k = int(s)
        assert m.sensor[k] == SensorType.POSITION
        lo = int(m.x_start[k])
        if np.array_equal(x[lo:lo + 3], x_t[lo:lo + 3]):
            continue
        e = mk_el[mname]
        ref = _socket(e, "parent_frame")
        b = (ref.text if ref is not None and ref.text else e.findtext("body") or "").strip()
        bname = b.rstrip("/").split("/")[-1]
        if bname not in bodies and bname != ground:
            raise ModelError(f"export_osim: marker {mname!r} is on frame {b!r}, not on a body: its location "
                             f"cannot be written")
        loc = e.find("location")
        if loc is None:
            loc = ET.SubElement(e, "location")
        loc.text = _vec_text(x[lo:lo + 3] / L)
        moved.append(mname)

    text = ET.tostring(root, encoding="unicode")
    atomic_write(path, '<?xml version="1.0" encoding="UTF-8" ?>\n' + text + "\n")
    return OsimExport(path, tuple(moved), tuple(frames_moved), tuple(coords_changed), ms_path, x)


def _new_frame(j: ET.Element, sock: ET.Element, body: str, ground: str) -> ET.Element:
    """A PhysicalOffsetFrame ``<body>_offset`` (identity) on ``body`` in joint ``j``'s ``<frames>``,
    written in the joint's own socket style (OpenSim 4.0 absolute paths, or the 4.0 pre-release
    ``_connectee_name`` sockets with relative paths); the joint socket ``sock`` now names it."""
    frames = j.find("frames")
    if frames is None:
        frames = ET.SubElement(j, "frames")
    taken = {str(f.get("name")) for f in frames}
    name, k = f"{body}_offset", 2
    while name in taken:
        name, k = f"{body}_offset{k}", k + 1
    fr = ET.SubElement(frames, "PhysicalOffsetFrame", name=name)
    if sock.tag.endswith("_connectee_name"):
        ET.SubElement(fr, "socket_parent_connectee_name").text = f"../../{body}"
    else:
        ET.SubElement(fr, "socket_parent").text = "/ground" if body == ground else f"/bodyset/{body}"
    ET.SubElement(fr, "translation").text = "0 0 0"
    ET.SubElement(fr, "orientation").text = "0 0 0"
    sock.text = name
    return fr


def _version(root: ET.Element) -> int:
    v = (root.get("Version") or "40000").strip()
    return int(v) if v.isdigit() else 40000


def _marker_objects(model_el: ET.Element, ms_path: Path | None, imp: OsimImport, ground: str,
                    version: int) -> ET.Element:
    """The ``<MarkerSet><objects>`` of the written model: the template's, or (when the markers
    came from a separate marker-set file) a copy of that file's markers in the model's format."""
    if ms_path is None:
        objects = model_el.find("./MarkerSet/objects")
        if objects is None:
            if imp.marker_names:
                raise ModelError("export_osim: the template has no <MarkerSet><objects>")
            return ET.Element("objects")
        return objects
    ms_root = ET.parse(ms_path, parser=ET.XMLParser(target=ET.TreeBuilder(insert_comments=True))).getroot()
    src = ms_root.find(".//MarkerSet/objects")
    if src is None and ms_root.tag == "MarkerSet":
        src = ms_root.find("objects")
    assert src is not None  # import_osim checked it
    if version < 40000:
        raise ModelError(f"export_osim: copying the markers of {ms_path} into a model of document Version "
                         f"{version} (before 4.0) is not supported; open and re-save the model in OpenSim 4")
    ms = model_el.find("MarkerSet")
    if ms is None:
        ms = ET.SubElement(model_el, "MarkerSet", name="markerset")
    objects = ms.find("objects")
    if objects is None:
        objects = ET.SubElement(ms, "objects")
    for old in list(objects):
        objects.remove(old)
    objects.text = "\n"
    for e in src:
        if e.tag != "Marker":
            continue
        new = ET.SubElement(objects, "Marker", name=str(e.get("name")))
        ref = _socket(e, "parent_frame")
        if ref is not None and ref.text:
            path = ref.text.strip()
        else:
            b = (e.findtext("body") or "").strip()
            path = "/ground" if b == ground else f"/bodyset/{b}"
        ET.SubElement(new, "socket_parent_frame").text = path
        ET.SubElement(new, "location").text = " ".join((e.findtext("location") or "0 0 0").split())
        ET.SubElement(new, "fixed").text = (e.findtext("fixed") or "false").strip()
        new.tail = "\n"
    return objects


def export_model_file(result_or_model: Any, path: str | Path, *, constants: Any = None) -> Path:
    """The calibrated model as a model file (:func:`mocap_graph.modelfile.write_model_file`):
    the imported tree with ``initial`` values at the calibrated constants (and the default
    pose), in the model's length unit (``"m"`` or ``"mm"``)."""
    from ..modelfile import write_model_file

    imp, x, _ = _source_state(result_or_model, constants)
    return write_model_file(imp.model, path, x0=x, units=imp.length_unit,
                            description=f"calibrated from {imp.source}")
