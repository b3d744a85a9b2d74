"""TRC and MOT readers: real files from the gait tutorial and synthetic files with gaps and errors."""

from __future__ import annotations

import numpy as np
import pytest

from mocap_graph.errors import DataShapeError
from mocap_graph.io import FileFormatError, read_mot, read_trc


def _write_trc(path, labels, Y, rate=100.0, units="mm", gaps=()):
    """A TRC file with markers ``labels`` and data ``Y`` (T, 3M); ``gaps``: (frame, marker) left empty;
    the last frame is written short (its last marker omitted) when (T-1, M-1) is in gaps."""
    T, M = Y.shape[0], len(labels)
    lines = [f"PathFileType\t4\t(X/Y/Z)\t{path.name}",
             "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
             f"{rate}\t{rate}\t{T}\t{M}\t{units}\t{rate}\t1\t{T}",
             "Frame#\tTime\t" + "\t\t\t".join(labels) + "\t\t",
             "\t\t" + "\t".join(f"X{i + 1}\tY{i + 1}\tZ{i + 1}" for i in range(M)), ""]
    for t in range(T):
        fields = [str(t + 1), f"{t / rate:.6f}"]
        for m in range(M):
            if (t, m) in gaps:
                if t == T - 1 and m == M - 1:
                    break  # a short row
                fields += ["", "", ""]
            else:
                fields += [f"{v:.6f}" for v in Y[t, 3 * m:3 * m + 3]]
        lines.append("\t".join(fields))
    path.write_text("\n".join(lines) + "\n")


def test_trc_synthetic_roundtrip_with_gaps(tmp_path):
    rng = np.random.default_rng(3)
    labels = ["A", "B.left", "C"]
    Y = rng.normal(0, 500, (7, 9)).round(6)
    gaps = {(2, 1), (6, 2)}
    p = tmp_path / "x.trc"
    _write_trc(p, labels, Y, rate=120.0, units="mm", gaps=gaps)
    d = read_trc(p)
    assert d.labels == tuple(labels)
    assert d.rate == 120.0 and d.units == "mm" and d.n_frames == 7
    expect = Y.copy()
    for t, m in gaps:
        expect[t, 3 * m:3 * m + 3] = np.nan
    np.testing.assert_allclose(d.Y, expect, atol=1e-6)
    np.testing.assert_allclose(d.time, np.arange(7) / 120.0, atol=1e-6)
    # select reorders to a model's measurement order; units convert
    s = d.select(["C", "A"])
    np.testing.assert_allclose(s.Y, np.hstack([expect[:, 6:9], expect[:, 0:3]]), atol=1e-6)
    np.testing.assert_allclose(d.to_units("m").Y, expect / 1000.0, atol=1e-9)
    assert d.positions().shape == (7, 3, 3)
    with pytest.raises(DataShapeError, match="'Z'"):
        d.select(["A", "Z"])


def test_trc_errors_name_line_and_field(tmp_path):
    p = tmp_path / "bad.trc"
    _write_trc(p, ["A", "B"], np.zeros((3, 6)))
    text = p.read_text().splitlines()
    text[7] = text[7].replace("0.000000", "zero", 1)  # frame 2 (line 8), first coordinate
    p.write_text("\n".join(text))
    with pytest.raises(FileFormatError, match=r"bad.trc, line 8: field 3 \(A X\)"):
        read_trc(p)
    _write_trc(p, ["A", "B"], np.zeros((3, 6)))
    text = p.read_text().splitlines()
    text[2] = text[2].replace("\t2\t", "\t3\t", 1)  # NumMarkers 3, two labels
    p.write_text("\n".join(text))
    with pytest.raises(FileFormatError, match="NumMarkers is 3 .* 2 labels"):
        read_trc(p)
    p.write_text("hello\n")
    with pytest.raises(FileFormatError, match="line 1"):
        read_trc(p)


def test_trc_gait_walk(data_dir):
    d = read_trc(data_dir / "opensim_gait2354" / "subject01_walk1.trc")
    # facts stated in the data README: 41 markers, 60 Hz, 151 frames, mm
    assert (d.n_markers, d.rate, d.n_frames, d.units) == (41, 60.0, 151, "mm")
    assert d.Y.shape == (151, 123)
    # the first data row, parsed independently
    raw = (data_dir / "opensim_gait2354" / "subject01_walk1.trc").read_text().splitlines()
    first = [ln for ln in raw[5:] if ln.strip()][0].split("\t")
    np.testing.assert_allclose(d.Y[0, :6], [float(v) for v in first[2:8]])
    assert d.labels[0] == raw[3].split("\t")[2]
    # markers move smoothly: frame-to-frame steps far below the marker spread
    step = np.nanmax(np.abs(np.diff(d.Y, axis=0)))
    assert step < 0.1 * np.nanmax(np.ptp(d.Y, axis=0))


def test_mot_synthetic_and_errors(tmp_path):
    p = tmp_path / "c.mot"
    vals = np.array([[0.0, 10.0, 0.5], [0.01, 20.0, 0.25]])
    p.write_text("Coordinates\nversion=1\nnRows=2\nnColumns=3\ninDegrees=yes\nendheader\n"
                 "time\tknee\tpelvis_tx\n" + "\n".join("\t".join(map(str, r)) for r in vals) + "\n")
    m = read_mot(p)
    assert m.names == ("knee", "pelvis_tx") and m.in_degrees
    np.testing.assert_allclose(m.values, vals[:, 1:])
    np.testing.assert_allclose(m.column("knee"), [10.0, 20.0])
    p.write_text("inDegrees=no\nendheader\ntime\tknee\n0.0\t1.0\n0.1\t2.0\t3.0\n")
    with pytest.raises(FileFormatError, match=r"line 5: 3 fields, expected 2"):
        read_mot(p)
    p.write_text("time\tknee\n0 1\n")
    with pytest.raises(FileFormatError, match="endheader"):
        read_mot(p)


def test_mot_gait_ik(data_dir):
    m = read_mot(data_dir / "opensim_gait2354" / "subject01_walk1_ik.mot")
    assert len(m.names) == 23 and m.in_degrees
    assert m.values.shape == (int(m.header["nRows"]), 23)
    assert "knee_angle_r" in m.names
    # knee flexion during walking: within the model's range (-120..10 degrees) and it moves
    k = m.column("knee_angle_r")
    assert k.min() > -120 and k.max() < 10 and np.ptp(k) > 30
