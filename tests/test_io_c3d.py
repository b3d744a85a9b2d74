"""C3D reader: the upper-limb Vicon trial, a C3D written here with known points, and the
clear error when the optional ezc3d is missing."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from mocap_graph.errors import MissingExtraError
from mocap_graph.io import read_c3d


def test_c3d_missing_extra_names_io(monkeypatch, tmp_path):
    p = tmp_path / "x.c3d"
    p.write_bytes(b"\x00" * 16)
    monkeypatch.setitem(sys.modules, "ezc3d", None)  # import ezc3d -> ImportError
    with pytest.raises(MissingExtraError, match=r"mocap_graph\[io\]"):
        read_c3d(p)


def test_c3d_written_roundtrip(tmp_path):
    ezc3d = pytest.importorskip("ezc3d")
    rng = np.random.default_rng(0)
    T, M = 20, 3
    xyz = rng.normal(0, 300, (3, M, T))
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [50.0]
    c["parameters"]["POINT"]["LABELS"]["value"] = ("subj:A", "subj:B", "C")
    pts = np.ones((4, M, T))
    pts[:3] = xyz
    pts[:3, 1, 5] = np.nan  # a gap
    c["data"]["points"] = pts
    p = tmp_path / "w.c3d"
    c.write(str(p))
    d = read_c3d(p, strip_prefix=True)
    assert d.labels == ("A", "B", "C") and d.rate == 50.0 and d.n_frames == T
    expect = np.transpose(xyz, (2, 1, 0)).reshape(T, 3 * M)
    expect[5, 3:6] = np.nan
    np.testing.assert_allclose(d.Y, expect, rtol=1e-5, atol=1e-3)  # C3D stores float32


def test_c3d_upper_limb(data_dir):
    ezc3d = pytest.importorskip("ezc3d")
    p = data_dir / "upper_limb" / "markers_analogs.c3d"
    d = read_c3d(p)
    # data README: 51 markers, 100 Hz, 580 frames, about 1% missing
    assert (d.n_markers, d.rate, d.n_frames) == (51, 100.0, 580)
    miss = np.isnan(d.Y[:, 0::3]).mean()
    assert 0.001 < miss < 0.05
    # values agree with ezc3d's own array where valid; gaps are whole markers
    raw = ezc3d.c3d(str(p))["data"]["points"]
    ok = ~np.isnan(d.Y)
    np.testing.assert_allclose(d.Y[ok], np.transpose(raw[:3], (2, 1, 0)).reshape(580, -1)[ok])
    P = d.positions()
    assert np.all(np.isnan(P).all(axis=2) == np.isnan(P).any(axis=2))
    # stripping the subject prefix gives the model's marker names (wu.osim uses "STER", ...)
    names = read_c3d(p, strip_prefix=True).labels
    assert all(":" not in n for n in names) and "STER" in names
