"""Write a :class:`~mocap_graph.model.KinematicModel` as a biorbd ``.bioMod`` text model.

Used to run biorbd's estimators (``KalmanReconsMarkers``) on exactly our tree (bench/bench_peers.py).

A bioMod segment is ``RT`` (a constant transform from its parent) followed by its degrees of
freedom: ``translations`` (along the axes of the frame left by RT), then ``rotations`` (a
body-fixed sequence). Our segments are grouped greedily into bioMod segments in that pattern:
a run of constants becomes one RT (4 x 4 matrix, values from ``x``), then time-varying slides /
translations, then time-varying hinges. A group is closed where the tree branches or a marker
is attached, since only a bioMod segment's final frame can be a parent. Constant hinges and
slides (locked coordinates) fold into the RT at their value in ``x``. Position sensors that are
constant translations from their parent become bioMod markers.

Time-varying angle-axis rotation joints have no bioMod equivalent (biorbd uses Euler
sequences or quaternions), nor do quaternion or goniometer sensors: both are rejected.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ModelError
from ..model import Category, JointType, KinematicModel, SensorType
from ._atomic import atomic_write

__all__ = ["BiomodExport", "write_biomod"]


@dataclass(frozen=True)
class BiomodExport:
    """``text``: the .bioMod; ``q_state_indices`` (nQ,): our state index of each biorbd
    generalised coordinate; ``marker_names``: biorbd's markers, in our measurement order."""

    text: str
    q_state_indices: np.ndarray
    marker_names: tuple[str, ...]
    segment_names: tuple[str, ...]


def _fmt(v: float) -> str:
    v = float(v)
    # The inputs are checked in write_biomod; this catches a product of finite constants that
    # overflowed, so a bioMod never holds "nan" or "inf".
    if not np.isfinite(v):
        raise ModelError(f"a bioMod value is {v!r}: the model's constants overflow when composed")
    return repr(v)


def write_biomod(model: KinematicModel, x, path: str | Path | None = None) -> BiomodExport:
    """bioMod text of ``model`` with constants at their values in ``x`` (nX,); written to ``path``
    if given, atomically (a temporary file in the same folder, then a rename: a failed write
    leaves any existing file untouched).

    Raises :class:`ModelError` naming the segment biorbd cannot represent, or the segment (or
    marker) and state entry whose written value in ``x`` is NaN or infinite: such a value would
    be written as ``nan``/``inf`` and silently break the model. Time-varying entries are not
    written, so they may be anything.
    """
    x = np.asarray(x, float).ravel()
    if x.size != model.nX:
        raise ModelError(f"x has {x.size} entries, the model has nX = {model.nX}")
    n = model.n_segments
    for k in range(1, n):
        if model.category[k] == Category.TIME_VARYING:
            continue
        s, m = int(model.x_start[k]), int(model.x_size[k])
        bad = [i for i in range(s, s + m) if not np.isfinite(x[i])]
        if bad:
            what = "marker" if model.sensor[k] == SensorType.POSITION else "segment"
            raise ModelError(f"{what} {model.names[k]!r} (segment {k}): its constant value(s) "
                             f"{[model.state_names[i] for i in bad]} = {x[bad].tolist()} are not finite; "
                             f"a bioMod file needs finite numbers")
    children: list[list[int]] = [[] for _ in range(n)]
    for k in range(1, n):
        children[model.parent[k]].append(k)
    is_marker = np.zeros(n, bool)
    for k in model.sensor_segments:
        st, jt = SensorType(model.sensor[k]), JointType(model.joint[k])
        if st != SensorType.POSITION:
            raise ModelError(f"segment {k} ({model.names[k]!r}): {st.name.lower()} sensors have no bioMod "
                             f"equivalent here (only position markers)")
        if jt != JointType.TRANSLATION or model.category[k] != Category.CONSTANT or children[k]:
            raise ModelError(f"segment {k} ({model.names[k]!r}): a position sensor must be a leaf with a "
                             f"constant translation to become a bioMod marker")
        is_marker[k] = True

    def tv(k: int) -> bool:
        return model.category[k] == Category.TIME_VARYING

    def const_transform(k: int) -> np.ndarray:
        """4 x 4 transform of segment k's joint at its value in x (parent -> child)."""
        from scipy.spatial.transform import Rotation  # lazy: scipy.spatial's import is slow

        T = np.eye(4)
        j, a, s = JointType(model.joint[k]), int(model.axis[k]), int(model.x_start[k])
        if j == JointType.TRANSLATION:
            T[:3, 3] = x[s:s + 3]
        elif j == JointType.SLIDE:
            T[a, 3] = x[s]
        elif j == JointType.ROTATION:
            T[:3, :3] = Rotation.from_rotvec(x[s:s + 3]).as_matrix()
        elif j == JointType.HINGE:
            e = np.zeros(3)
            e[a] = x[s]
            T[:3, :3] = Rotation.from_rotvec(e).as_matrix()
        return T

    # group[k] = index of the bioMod segment whose final frame is segment k's frame
    groups: list[dict] = []
    group_of = np.full(n, -1)
    groups.append(dict(name=model.names[0], parent=None, RT=np.eye(4), trans="", rots="", q=[], last=0))
    group_of[0] = 0
    for k in range(1, n):
        if is_marker[k]:
            continue
        p = int(model.parent[k])
        j = JointType(model.joint[k])
        g = groups[group_of[p]]
        non_marker_children = [c for c in children[p] if not is_marker[c]]
        markers_on_p = any(is_marker[c] for c in children[p])
        can_extend = (g["last"] == p and p != 0 and len(non_marker_children) == 1 and not markers_on_p)
        kind = ("const" if not tv(k) else
                "trans" if j in (JointType.SLIDE, JointType.TRANSLATION) else
                "rot" if j == JointType.HINGE else None)
        if kind is None:
            raise ModelError(f"segment {k} ({model.names[k]!r}): a time-varying angle-axis rotation joint "
                             f"has no bioMod equivalent; use three hinges")
        if can_extend:
            has_dof = bool(g["trans"] or g["rots"])
            axis_name = "xyz"[model.axis[k]] if j in (JointType.SLIDE, JointType.HINGE) else "xyz"
            ok = ((kind == "const" and not has_dof)
                  or (kind == "trans" and not g["rots"] and not set(axis_name) & set(g["trans"]))
                  or (kind == "rot" and axis_name not in g["rots"][-1:]))
        else:
            ok = False
        if ok:
            group_of[k] = group_of[p]
        else:
            g = dict(name=model.names[k], parent=groups[group_of[p]]["name"], RT=np.eye(4), trans="",
                     rots="", q=[], last=k)
            groups.append(g)
            group_of[k] = len(groups) - 1
        s = int(model.x_start[k])
        if kind == "const":
            g["RT"] = g["RT"] @ const_transform(k)
        elif kind == "trans":
            if j == JointType.TRANSLATION:
                g["trans"] += "xyz"
                g["q"] += [s, s + 1, s + 2]
            else:
                g["trans"] += "xyz"[model.axis[k]]
                g["q"].append(s)
        else:
            g["rots"] += "xyz"[model.axis[k]]
            g["q"].append(s)
        g["last"] = k

    def seg_id(name: str) -> str:
        return name.replace(" ", "_")

    lines = ["version 4", "", "// written by mocap_graph.io.biomod from a KinematicModel", ""]
    q_idx: list[int] = []
    for g in groups:
        lines.append(f"segment {seg_id(g['name'])}")
        if g["parent"] is not None:
            lines.append(f"\tparent {seg_id(g['parent'])}")
        if not np.allclose(g["RT"], np.eye(4), atol=0, rtol=0):
            lines.append("\tRTinMatrix 1")
            lines.append("\tRT")
            for row in g["RT"]:
                lines.append("\t\t" + " ".join(_fmt(v) for v in row))
        if g["trans"]:
            lines.append(f"\ttranslations {g['trans']}")
        if g["rots"]:
            lines.append(f"\trotations {g['rots']}")
        lines.append("endsegment")
        lines.append("")
        # biorbd orders a segment's q as its translations, then its rotations; so do we, because
        # a group's entries were appended in that order and groups are in segment order.
        q_idx += g["q"]
    marker_names = []
    for k in model.sensor_segments:
        p = int(model.parent[k])
        g = groups[group_of[p]]
        assert g["last"] == p, "a marker's parent must end its bioMod segment"
        s = int(model.x_start[k])
        lines += [f"marker {seg_id(model.names[k])}", f"\tparent {seg_id(g['name'])}",
                  "\tposition " + " ".join(_fmt(v) for v in x[s:s + 3]), "endmarker", ""]
        marker_names.append(model.names[k])
    text = "\n".join(lines)
    if path is not None:
        atomic_write(Path(path), text)
    return BiomodExport(text, np.asarray(q_idx, dtype=int), tuple(marker_names),
                        tuple(g["name"] for g in groups))
