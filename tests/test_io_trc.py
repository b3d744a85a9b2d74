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
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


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


# ----------------------------------------------------------------------------- hostile TRC / MOT cases
import warnings  # noqa: E402

from mocap_graph.errors import DataNotFoundError, MocapGraphWarning  # noqa: E402


def _trc_lines(tmp_path, T=4, labels=("A", "B")):
    """A clean TRC (``_write_trc``) as a list of lines, and the data written into it."""
    Y = np.arange(1.0, 1.0 + T * 3 * len(labels)).reshape(T, -1) / 7.0
    p = tmp_path / "h.trc"
    _write_trc(p, list(labels), Y.round(6))
    return p, p.read_text().splitlines(), Y.round(6)


def _put(p, lines, newline=True):
    p.write_text("\n".join(lines) + ("\n" if newline else ""))
    return p


def test_trc_header_with_repeated_tabs_and_spaces_reads_like_tabs(tmp_path):
    p, lines, Y = _trc_lines(tmp_path)
    ref = read_trc(p)
    # two tabs between header fields (OpenSim reads it), blank trailing fields
    two_tabs = list(lines)
    two_tabs[1] = lines[1].replace("\t", "\t\t") + "\t\t"
    two_tabs[2] = lines[2].replace("\t", "\t\t") + "\t"
    d = read_trc(_put(p, two_tabs))
    np.testing.assert_array_equal(d.Y, ref.Y)
    assert (d.rate, d.units, d.labels) == (ref.rate, ref.units, ref.labels)
    # an all-space-separated TRC
    spaced = [" ".join(ln.split()) for ln in lines]
    d = read_trc(_put(p, spaced))
    np.testing.assert_array_equal(d.Y, ref.Y)
    np.testing.assert_array_equal(d.time, ref.time)
    assert d.labels == ("A", "B")


def test_trc_numframes_mismatch_warns_with_both_counts(tmp_path):
    p, lines, Y = _trc_lines(tmp_path, T=4)
    lines[2] = lines[2].replace("\t4\t", "\t9\t", 1)  # NumFrames 9, 4 rows
    with pytest.warns(MocapGraphWarning, match=r"line 3: NumFrames is 9 but 4 data rows"):
        d = read_trc(_put(p, lines))
    assert d.n_frames == 4


@pytest.mark.parametrize("cell", ["inf", "-inf", "1e400", "Infinity", "1,5", "0x1F"])
def test_trc_nonfinite_or_overflowing_cell_names_line_and_column(tmp_path, cell):
    p, lines, Y = _trc_lines(tmp_path)
    f = lines[7].split("\t")  # frame 2 (line 8)
    f[5] = cell  # field 6 = marker B, X (fields count from 1: Frame#, Time, A X, A Y, A Z, B X)
    lines[7] = "\t".join(f)
    with pytest.raises(FileFormatError, match=r"h.trc, line 8: field 6 \(B X\)"):
        read_trc(_put(p, lines))


def test_trc_nan_and_blank_cells_stay_missing(tmp_path):
    p, lines, Y = _trc_lines(tmp_path)
    f = lines[7].split("\t")
    f[3] = "NaN"  # marker A, Y of frame 2
    g = lines[8].split("\t")
    g[5] = ""  # marker B, X of frame 3
    lines[7], lines[8] = "\t".join(f), "\t".join(g)
    d = read_trc(_put(p, lines))
    assert np.isnan(d.Y[1, 0:3]).all() and np.isnan(d.Y[2, 3:6]).all()
    assert np.isfinite(np.delete(d.Y, [1, 2], axis=0)).all()


def test_trc_duplicate_label_is_error(tmp_path):
    p, lines, Y = _trc_lines(tmp_path, labels=("A", "B", "A"))
    with pytest.raises(FileFormatError, match=r"line 4: label 'A' is given twice \(markers 1 and 3\)"):
        read_trc(p)


def test_trc_non_monotonic_time_is_error(tmp_path):
    p, lines, Y = _trc_lines(tmp_path, T=5)
    lines.insert(8, lines[7])  # frame 2 duplicated: its copy is line 9
    with pytest.raises(FileFormatError, match=r"line 9: time 0.01 does not increase"):
        read_trc(_put(p, lines))


def test_trc_truncated_last_line_is_error_not_a_shorter_number(tmp_path):
    p, lines, Y = _trc_lines(tmp_path, T=4)
    last = len(lines)
    cut = lines[:-1] + [lines[-1][:-3]]  # "...0.285714" -> "...0.285" and no line end
    with pytest.raises(FileFormatError, match=rf"line {last}: the file ends in this row"):
        read_trc(_put(p, cut, newline=False))
    cut = lines[:-1] + [lines[-1][:len(lines[-1]) // 2].rstrip("\t")]  # cut mid-row
    with pytest.raises(FileFormatError, match=rf"line {last}: the file ends in this row"):
        read_trc(_put(p, cut, newline=False))
    # a complete last row without a line end is fine
    d = read_trc(_put(p, lines, newline=False))
    np.testing.assert_allclose(d.Y, Y)


def test_trc_latin1_names_decoded_with_warning(tmp_path):
    p, lines, Y = _trc_lines(tmp_path, labels=("Épaule", "Coude"))
    p.write_bytes(("\n".join(lines) + "\n").encode("latin-1"))
    with pytest.warns(MocapGraphWarning, match=r"line 4: not UTF-8 .* decoded as latin-1"):
        d = read_trc(p)
    assert d.labels == ("Épaule", "Coude")
    # the same names in UTF-8: no warning
    p.write_text("\n".join(lines) + "\n", encoding="utf-8")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert read_trc(p).labels == ("Épaule", "Coude")


def test_trc_all_three_zero_means_missing(tmp_path):
    p, lines, Y = _trc_lines(tmp_path)
    f = lines[6].split("\t")  # frame 1
    f[2:5] = ["0.000000", "0", "0.0"]  # marker A all exactly zero -> missing
    g = lines[7].split("\t")
    g[5:8] = ["0", "0", "0.5"]  # marker B (fields 6-8)  # marker B with one non-zero component is a real position
    lines[6], lines[7] = "\t".join(f), "\t".join(g)
    d = read_trc(_put(p, lines))
    assert np.isnan(d.Y[0, 0:3]).all()
    np.testing.assert_array_equal(d.Y[1, 3:6], [0.0, 0.0, 0.5])


def test_trc_directory_and_missing_file(tmp_path):
    with pytest.raises(FileFormatError, match="is a directory"):
        read_trc(tmp_path)
    with pytest.raises(DataNotFoundError, match="nope.trc"):
        read_trc(tmp_path / "nope.trc")


def _mot(p, body, header="version=1\nnRows=2\nnColumns=3\ninDegrees=yes\n"):
    p.write_text("Coordinates\n" + header + "endheader\n" + body)
    return p


def test_mot_cells_header_and_time_are_checked(tmp_path):
    p = tmp_path / "c.mot"
    ok = "time\tknee\thip\n0.0\t1.0\t2.0\n0.01\t3.0\t4.0\n"
    assert read_mot(_mot(p, ok)).values.shape == (2, 2)
    # space-separated labels and cells read the same
    m = read_mot(_mot(p, "time knee  hip\n0.0 1.0 2.0\n0.01  3.0 4.0\n"))
    np.testing.assert_array_equal(m.values, [[1.0, 2.0], [3.0, 4.0]])
    # lines: 1 title, 2-5 header, 6 endheader, 7 labels, 8 and 9 rows
    with pytest.raises(FileFormatError, match=r"c.mot, line 9: column 3 \(hip\) is '1e400'"):
        read_mot(_mot(p, "time\tknee\thip\n0.0\t1.0\t2.0\n0.01\t3.0\t1e400\n"))
    with pytest.raises(FileFormatError, match=r"line 9: column 2 \(knee\) must be a number, got 'inf'"):
        read_mot(_mot(p, "time\tknee\thip\n0.0\t1.0\t2.0\n0.01\tinf\t4\n"))
    with pytest.raises(FileFormatError, match=r"line 7: column label 'knee' is given twice"):
        read_mot(_mot(p, "time\tknee\tknee\n0.0\t1.0\t2.0\n0.01\t3.0\t4.0\n"))
    with pytest.raises(FileFormatError, match=r"line 9: time 0 does not increase"):
        read_mot(_mot(p, "time\tknee\thip\n0.0\t1.0\t2.0\n0.0\t3.0\t4.0\n"))
    with pytest.raises(FileFormatError, match=r"line 9: the file ends in this row"):
        read_mot(_mot(p, "time\tknee\thip\n0.0\t1.25\t2.25\n0.01\t3.25\t4.2"))  # cut: no line end
    with pytest.warns(MocapGraphWarning, match=r"line 2: nRows is 5 but 2 data rows"):
        read_mot(_mot(p, ok, header="nRows=5\ninDegrees=no\n"))
    with pytest.raises(FileFormatError, match=r"line 2: nRows must be an integer, got 'two'"):
        read_mot(_mot(p, ok, header="nRows=two\n"))
    with pytest.raises(FileFormatError, match=r"line 2: inDegrees must be yes or no"):
        read_mot(_mot(p, ok, header="inDegrees=maybe\n"))


def test_mot_rate_and_units(tmp_path):
    m = read_mot(_mot(tmp_path / "r.mot", "time\tknee\n0.0\t1\n0.01\t2\n0.02\t3\n", header="inDegrees=yes\n"))
    assert m.rate == pytest.approx(100.0) and m.units == "deg"
