"""bioMod writer: refuses non-finite constants (naming the marker or segment) and writes
atomically (a failed write leaves the previous file whole)."""

from __future__ import annotations

import os

import numpy as np
import pytest

from mocap_graph.errors import ModelError
from mocap_graph.io import _atomic, write_biomod
from mocap_graph.model import KinematicModel, Segment


def _arm():
    segs = [Segment("ground", None),
            Segment("shoulder.offset", "ground", "translation", category="constant"),
            Segment("shoulder", "shoulder.offset", "hinge", axis="z"),
            Segment("hand", "shoulder", "translation", category="constant", sensor="position")]
    m = KinematicModel.from_segments(segs)
    x = np.zeros(m.nX)
    x[m.state_index("hand.offset.x")] = 0.3
    x[m.state_index("shoulder.offset.offset.y")] = 1.2
    return m, x


def test_biomod_refuses_nan_and_inf_naming_marker_or_segment(tmp_path):
    m, x = _arm()
    write_biomod(m, x, tmp_path / "ok.bioMod")  # finite: fine
    bad = x.copy()
    bad[m.state_index("hand.offset.y")] = np.nan
    with pytest.raises(ModelError, match=r"marker 'hand' .*'hand.offset.y'.* not finite"):
        write_biomod(m, bad, tmp_path / "bad.bioMod")
    bad = x.copy()
    bad[m.state_index("shoulder.offset.offset.x")] = np.inf
    with pytest.raises(ModelError, match=r"segment 'shoulder.offset' .* not finite"):
        write_biomod(m, bad)
    assert not (tmp_path / "bad.bioMod").exists()
    # a time-varying entry is not written, so its value does not matter
    tv = x.copy()
    tv[m.state_index("shoulder.angle")] = np.nan
    text = write_biomod(m, tv).text
    assert "nan" not in text.lower() and "inf" not in text.lower()


def test_biomod_write_is_atomic(tmp_path, monkeypatch):
    m, x = _arm()
    p = tmp_path / "arm.bioMod"
    first = write_biomod(m, x, p).text
    assert p.read_text() == first
    x2 = x.copy()
    x2[m.state_index("hand.offset.x")] = 0.5

    def full_disk(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(_atomic.os, "fsync", full_disk)
    with pytest.raises(OSError, match="No space left"):
        write_biomod(m, x2, p)
    assert p.read_text() == first  # the old model is whole
    assert sorted(os.listdir(tmp_path)) == ["arm.bioMod"]  # no temporary file left behind
    monkeypatch.undo()
    second = write_biomod(m, x2, p).text
    assert p.read_text() == second != first


def test_atomic_write_text_and_bytes(tmp_path):
    p = tmp_path / "f.txt"
    _atomic.atomic_write(p, "héllo\n")
    assert p.read_bytes() == "héllo\n".encode()
    _atomic.atomic_write(p, b"\x00\x01")
    assert p.read_bytes() == b"\x00\x01"
    umask = os.umask(0)
    os.umask(umask)
    assert (p.stat().st_mode & 0o777) == (0o666 & ~umask)
