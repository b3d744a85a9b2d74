"""C3D reader: the upper-limb Vicon trial, a C3D written here with known points, and the
clear error when the optional ezc3d is missing."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from mocap_graph.errors import MissingExtraError
from mocap_graph.io import read_c3d

from helpers import write_c3d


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
    pts = np.ones((4, M, T))
    pts[:3] = xyz
    pts[:3, 1, 5] = np.nan  # a gap
    p = tmp_path / "w.c3d"
    write_c3d(p, pts, 50.0, ("subj:A", "subj:B", "C"))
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


# ----------------------------------------------------------------------------- hostile C3D cases
import subprocess  # noqa: E402
import warnings  # noqa: E402

from mocap_graph.errors import FileFormatError, MocapGraphWarning, OptionError  # noqa: E402
from mocap_graph.io import c3d as c3d_module  # noqa: E402
from mocap_graph.io._c3d_check import check_c3d  # noqa: E402


def _real(data_dir):
    return data_dir / "upper_limb" / "markers_analogs.c3d"


def _read_in_subprocess(path, tmp_path):
    """read_c3d(path) in a fresh interpreter: (returncode, last stdout line). A crash of the
    reader shows as a negative return code instead of killing pytest."""
    code = ("import sys\nfrom mocap_graph.errors import MocapGraphError\nfrom mocap_graph.io import read_c3d\n"
            "try:\n    d = read_c3d(sys.argv[1], isolate='never')\n    print('OK', d.n_frames)\n"
            "except MocapGraphError as e:\n    print('ERR', type(e).__name__, e)\n")
    r = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, timeout=300)
    return r.returncode, (r.stdout.strip().splitlines() or [""])[-1]


@pytest.mark.parametrize("byte", [1018, 731])
def test_c3d_flipped_description_length_is_error_not_segfault(data_dir, tmp_path, byte):
    pytest.importorskip("ezc3d")
    b = bytearray(_real(data_dir).read_bytes())
    b[byte] = 0xFF  # a parameter's description length: ezc3d alone dies with SIGSEGV here
    p = tmp_path / f"flip{byte}.c3d"
    p.write_bytes(bytes(b))
    rc, out = _read_in_subprocess(p, tmp_path)
    assert rc == 0, f"the reader's process died (return code {rc})"
    assert out.startswith("ERR FileFormatError") and f"byte {byte + 1}" in out and "description" in out, out
    with pytest.raises(FileFormatError, match=rf"flip{byte}.c3d, byte {byte + 1}: parameter '\w+' description"):
        read_c3d(p)


def test_c3d_directory_is_immediate_error(tmp_path):
    pytest.importorskip("ezc3d")
    (tmp_path / "trial.c3d").mkdir()
    with pytest.raises(FileFormatError, match=r"trial.c3d: is a directory"):
        read_c3d(tmp_path / "trial.c3d")


def test_c3d_cut_in_half_warns_frames_read_vs_expected(data_dir, tmp_path):
    pytest.importorskip("ezc3d")
    full = _real(data_dir).read_bytes()
    p = tmp_path / "half.c3d"
    p.write_bytes(full[:len(full) // 2])
    with pytest.warns(MocapGraphWarning, match=r"read 288 of the 580 frames"):
        d = read_c3d(p)
    ref = read_c3d(_real(data_dir))
    assert d.n_frames == 288
    np.testing.assert_array_equal(d.Y, ref.Y[:288])
    # a file holding no complete frame is an error, not an empty recording
    lay = check_c3d(_real(data_dir))
    p.write_bytes(full[:lay.data_start + lay.frame_bytes - 1])
    with pytest.raises(FileFormatError, match="holds no complete frame"):
        read_c3d(p)


def test_c3d_header_and_parameters_must_agree(data_dir, tmp_path):
    full = _real(data_dir).read_bytes()
    lay = check_c3d(_real(data_dir))
    assert (lay.processor, lay.n_points, lay.n_frames_expected, lay.n_frames_complete) == ("Intel", 51, 580, 580)
    assert lay.frame_bytes == (4 * 51 + 760) * 4 and lay.risks == ()
    p = tmp_path / "x.c3d"

    def patched(at, value):
        b = bytearray(full)
        b[at:at + len(value)] = value
        p.write_bytes(bytes(b))
        return p

    with pytest.raises(FileFormatError, match=r"POINT:USED is 51 but the header \(word 2\) says 52"):
        check_c3d(patched(2, (52).to_bytes(2, "little")))
    with pytest.raises(FileFormatError, match=r"POINT:FRAMES is 581 but the header's frame range 1..580"):
        check_c3d(patched(lay.offsets["POINT:FRAMES"], (581).to_bytes(2, "little")))
    with pytest.raises(FileFormatError, match=r"byte 515: processor type must be 84"):
        check_c3d(patched(512 + 3, b"\x07"))
    with pytest.raises(FileFormatError, match=r"byte 1: the C3D key"):
        check_c3d(patched(1, b"\x00"))


def test_c3d_isolated_child_reads_the_same(data_dir):
    pytest.importorskip("ezc3d")
    a = read_c3d(_real(data_dir), isolate="never")
    b = read_c3d(_real(data_dir), isolate="always")
    assert a.labels == b.labels and a.rate == b.rate and a.units == b.units
    np.testing.assert_array_equal(a.Y, b.Y)
    np.testing.assert_array_equal(a.time, b.time)
    with pytest.raises(OptionError, match="isolate"):
        read_c3d(_real(data_dir), isolate="sometimes")


def test_c3d_child_crash_becomes_file_format_error(data_dir, tmp_path, monkeypatch):
    pytest.importorskip("ezc3d")
    crash = tmp_path / "crash.py"
    crash.write_text("import os, signal\nos.kill(os.getpid(), signal.SIGSEGV)\n")
    monkeypatch.setattr(c3d_module, "_CHILD_SCRIPT", crash)
    with pytest.raises(FileFormatError, match=r"ezc3d crashed with signal SIGSEGV"):
        read_c3d(_real(data_dir), isolate="always")
    hang = tmp_path / "hang.py"
    hang.write_text("import time\ntime.sleep(60)\n")
    monkeypatch.setattr(c3d_module, "_CHILD_SCRIPT", hang)
    with pytest.raises(FileFormatError, match=r"did not finish reading it within 1 s"):
        read_c3d(_real(data_dir), isolate="always", timeout=1.0)


def test_c3d_clean_file_reads_without_warning(data_dir):
    pytest.importorskip("ezc3d")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert read_c3d(_real(data_dir)).n_frames == 580


def test_c3d_all_zero_point_is_missing(tmp_path):
    ezc3d = pytest.importorskip("ezc3d")
    pts = np.ones((4, 2, 6))
    pts[:3] = np.arange(1.0, 37.0).reshape(3, 2, 6)
    pts[:3, 0, 2] = 0.0  # A at frame 2: all three exactly zero -> missing
    pts[:3, 1, 3] = [0.0, 0.0, 5.0]  # B at frame 3: a real position with two zeros
    p = tmp_path / "z.c3d"
    write_c3d(p, pts, 100.0, ("A", "B"))
    d = read_c3d(p)
    assert np.isnan(d.Y[2, 0:3]).all()
    np.testing.assert_allclose(d.Y[3, 3:6], [0.0, 0.0, 5.0])
    assert np.isfinite(np.delete(d.Y, 2, axis=0)).all()
