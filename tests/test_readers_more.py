"""Qualisys TSV, plain CSV and OpenSim quaternion .sto readers: layouts, gaps, units and rates,
and broken copies (truncated, garbage, wrong counts) raising errors that name the file and line."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from mocap_graph.errors import DataShapeError, FileFormatError, MocapGraphWarning, OptionError
from mocap_graph.io import (read_csv_markers, read_markers, read_sto_quaternions, read_tsv, write_csv,
                            write_trc)

LABELS = ("LASI", "R ASIS", "LPSI")  # a name with a blank: QTM separates by tabs


def _positions(T=5, M=3, seed=3):
    rng = np.random.default_rng(seed)
    P = np.round(rng.normal(scale=500.0, size=(T, M, 3)), 3)
    P[1, 0] = 0.0  # QTM's "not seen"
    P[3, M - 1] = 0.0
    return P


def _tsv_text(P, *, rate="100", header=True, frame_time=True, extra_keys=True, n_frames=None,
              names=LABELS, n_markers=None, eol="\n", closing_tab=False, types=True):
    T, M, _ = P.shape
    lines = []
    if extra_keys:
        lines.append("FILE_VERSION\t2.0.0")
    lines.append(f"NO_OF_FRAMES\t{T if n_frames is None else n_frames}")
    lines += ["NO_OF_CAMERAS\t8", f"NO_OF_MARKERS\t{M if n_markers is None else n_markers}", f"FREQUENCY\t{rate}",
              "NO_OF_ANALOG\t0", "ANALOG_FREQUENCY\t0", "DESCRIPTION\t--",
              "TIME_STAMP\t2024-05-06, 12:34:56.789\t1234.56789", "DATA_INCLUDED\t3D"]
    if extra_keys:
        lines.append("EVENT\theel strike\t2\t0.010")
    lines.append("MARKER_NAMES\t" + "\t".join(names))
    if types:
        lines.append("TRAJECTORY_TYPES\t" + "\t".join(["Measured", "Mixed", "Gap-filled"][:M]))
    if header:
        lines.append("Frame\tTime\t" + "\t".join(f"{n} {a}" for n in names for a in "XYZ"))
    for i in range(T):
        cells = [str(i + 1), f"{i / 100:.5f}"] if frame_time else []
        cells += [f"{x:.3f}" for x in P[i].ravel()]
        lines.append("\t".join(cells) + ("\t" if closing_tab else ""))
    return eol.join(lines) + eol


def _expected(P):
    Q = P.copy()
    Q[np.all(Q == 0.0, axis=2)] = np.nan
    return Q.reshape(P.shape[0], -1)


def _raises_at(path, line, words, fn=None, case="", **kw):
    fn = fn or read_markers
    with pytest.raises(FileFormatError) as info:
        fn(path, **kw)
        print(f"case {case!r} did not raise")
    msg = str(info.value)
    assert str(path) in msg, msg
    if line is not None:
        assert f"line {line}:" in msg, msg
        assert info.value.line == line
    assert words in msg, msg
    return msg


# ============================================================================== TSV
def test_tsv_with_column_header(tmp_path):
    P = _positions()
    p = tmp_path / "walk.tsv"
    p.write_text(_tsv_text(P, eol="\r\n", closing_tab=True))
    d = read_tsv(p)
    assert d.labels == LABELS and d.units == "mm" and d.rate == 100.0
    np.testing.assert_array_equal(d.time, np.arange(5) / 100)
    np.testing.assert_array_equal(d.Y, _expected(P))
    assert np.isnan(d.Y[1, 0:3]).all() and np.isnan(d.Y[3, 6:9]).all() and not np.isnan(d.Y[0]).any()
    d2 = read_markers(p, markers=["LPSI", "LASI"], units="m")
    assert d2.units == "m" and d2.labels == ("LPSI", "LASI")
    np.testing.assert_array_equal(d2.Y, d.select(["LPSI", "LASI"]).Y)


def test_tsv_without_column_header(tmp_path):
    P = _positions()
    p = tmp_path / "a.tsv"
    p.write_text(_tsv_text(P, header=False, extra_keys=False, types=False))  # Frame, Time, coordinates
    d = read_tsv(p)
    np.testing.assert_array_equal(d.Y, _expected(P))
    np.testing.assert_array_equal(d.time, np.arange(5) / 100)
    q = tmp_path / "b.tsv"
    q.write_text(_tsv_text(P, header=False, frame_time=False, rate="250"))  # coordinates only
    d = read_tsv(q)
    assert d.rate == 250.0
    np.testing.assert_array_equal(d.time, np.arange(5) / 250.0)
    np.testing.assert_array_equal(d.Y, _expected(P))


def test_tsv_external_timebase_rate_from_time(tmp_path):
    P = _positions()
    p = tmp_path / "ext.tsv"
    p.write_text(_tsv_text(P, rate="EXT"))
    assert read_tsv(p).rate == pytest.approx(100.0, rel=1e-12)
    q = tmp_path / "ext2.tsv"
    q.write_text(_tsv_text(P, rate="EXT", header=False, frame_time=False))
    _raises_at(q, 5, "EXT and there is no Time column", fn=read_tsv)


def test_tsv_smpte_and_type_columns_ignored(tmp_path):
    P = _positions(M=1)
    lines = ["NO_OF_FRAMES\t5", "NO_OF_MARKERS\t1", "FREQUENCY\t50", "DATA_INCLUDED\t3D", "MARKER_NAMES\tHEAD",
             "Frame\tTime\tSMPTE\tHEAD X\tHEAD Y\tHEAD Z\tHEAD Type"]
    for i in range(5):
        lines.append(f"{i + 1}\t{i / 50:.3f}\t00:00:00:{i:02d}\t" + "\t".join(f"{x:.3f}" for x in P[i, 0])
                     + "\tMeasured")
    p = tmp_path / "s.tsv"
    p.write_text("\n".join(lines) + "\n")
    d = read_tsv(p)
    np.testing.assert_array_equal(d.Y, _expected(P))
    np.testing.assert_array_equal(d.time, np.arange(5) / 50)


def test_tsv_frame_count_mismatch_warns(tmp_path):
    p = tmp_path / "a.tsv"
    p.write_text(_tsv_text(_positions(), n_frames=9))
    with pytest.warns(MocapGraphWarning, match=r"line 2: NO_OF_FRAMES is 9 but 5 data rows"):
        read_tsv(p)


def test_tsv_broken_copies(tmp_path):
    P = _positions()
    good = _tsv_text(P)
    lines = good.splitlines()
    # header layout of `good`: 1 FILE_VERSION, 2 NO_OF_FRAMES, 4 NO_OF_MARKERS, 5 FREQUENCY,
    # 10 DATA_INCLUDED, 11 EVENT, 12 MARKER_NAMES, 13 TRAJECTORY_TYPES, 14 column header, 15-19 rows
    assert lines[11].startswith("MARKER_NAMES") and lines[13].startswith("Frame")
    cases = {
        "truncated": (good[:-5], 19, "cut-off copy"),
        "garbage": (good.replace(lines[15], lines[15].replace("\t", "\tx#", 1).replace("x#", "1.2.3", 1)), 16,
                    "must be a number"),
        "row_short": (good.replace(lines[16], lines[16].rsplit("\t", 1)[0]), 17, "10 fields, expected 11"),
        "row_long": (good.replace(lines[16], lines[16] + "\t1.0"), 17, "12 fields, expected 11"),
        "names_count": (good.replace("NO_OF_MARKERS\t3", "NO_OF_MARKERS\t4"), 12,
                        "NO_OF_MARKERS is 4 (line 4) but MARKER_NAMES has 3 names"),
        "types_count": (good.replace("\tGap-filled", ""), 13, "TRAJECTORY_TYPES has 2 entries"),
        "not_int": (good.replace("NO_OF_MARKERS\t3", "NO_OF_MARKERS\tthree"), 4, "must be one integer"),
        "no_names": ("\n".join(x for x in lines if not x.startswith("MARKER_NAMES")) + "\n", 12,
                     "MARKER_NAMES is missing"),
        "2d": (good.replace("DATA_INCLUDED\t3D", "DATA_INCLUDED\t2D"), 10, "only 3D"),
        "dup_name": (good.replace("LPSI", "LASI"), 12, "'LASI' is given twice"),
        "no_axis": (good.replace("LPSI Z", "LPSI W"), 14, "no ['LPSI Z'] column"),
        "time_back": (good.replace(lines[17], lines[17].replace("\t0.03000\t", "\t0.00500\t")), 18,
                      "time 0.005 does not increase"),
        "bad_rate": (good.replace("FREQUENCY\t100", "FREQUENCY\t-100"), 5, "FREQUENCY must be a positive"),
        "not_tsv": ("hello\tworld\n1\t2\n", 1, "starts with header lines"),
        "no_rows": ("\n".join(lines[:14]) + "\n", 14, "no data rows"),
    }
    inf_line = lines[18].split("\t")
    inf_line[4] = "1e400"
    cases["inf"] = (good.replace(lines[18], "\t".join(inf_line)), 19, "overflows")
    for name, (text, line, words) in cases.items():
        p = tmp_path / f"{name}.tsv"
        p.write_text(text)
        _raises_at(p, line, words, fn=read_tsv, case=name)


# ============================================================================== CSV
@pytest.mark.parametrize("sep", ["_", ".", ":", " "])
def test_csv_axis_name_styles(tmp_path, sep):
    P = _positions()
    names = [f"{lab}{sep}{ax if sep in '_:' else ax.lower()}" for lab in ("RASI", "LASI", "SACR") for ax in "XYZ"]
    rows = ["frame," + ",".join(names)]
    for i in range(5):
        rows.append(f"{i + 10}," + ",".join("" if (i == 2 and j == 4) else f"{x:.3f}"
                                              for j, x in enumerate(P[i].ravel())))
    p = tmp_path / "m.csv"
    p.write_text("\n".join(rows) + "\n")
    d = read_csv_markers(p, units="mm", rate=200.0)
    assert d.labels == ("RASI", "LASI", "SACR") and d.units == "mm" and d.rate == 200.0
    np.testing.assert_array_equal(d.time, np.arange(5) / 200.0)  # from the frame column
    exp = _expected(P)
    exp[2, 3:6] = np.nan  # one blank component: the whole marker is missing
    np.testing.assert_array_equal(d.Y, exp)


def test_csv_units_and_rate_rules(tmp_path):
    P = _positions()
    cols = [f"{lab}_{ax}" for lab in ("A", "B", "C") for ax in "XYZ"]
    t = 0.5 + np.arange(5) / 120.0
    plain = write_csv(tmp_path / "plain.csv", cols, P.reshape(5, -1), time=t)
    with pytest.raises(OptionError, match="pass units="):
        read_csv_markers(plain)
    d = read_markers(plain, units="m")
    assert d.units == "m" and d.rate == pytest.approx(120.0, rel=1e-9)
    np.testing.assert_array_equal(d.time, t)
    stated = write_csv(tmp_path / "stated.csv", cols, P.reshape(5, -1), time=t, units={c: "cm" for c in cols})
    assert read_csv_markers(stated).units == "cm"
    with pytest.raises(OptionError, match="state 'cm'"):
        read_csv_markers(stated, units="mm")
    with pytest.warns(MocapGraphWarning, match="rate=100 Hz was given but the time column gives 120 Hz"):
        assert read_csv_markers(stated, rate=100.0).rate == 100.0
    notime = write_csv(tmp_path / "notime.csv", cols, P.reshape(5, -1), units={c: "mm" for c in cols})
    with pytest.raises(OptionError, match="no time column"):
        read_csv_markers(notime)
    np.testing.assert_array_equal(read_csv_markers(notime, rate=50.0).time, np.arange(5) / 50.0)
    with pytest.raises(OptionError, match="units must be one of"):
        read_csv_markers(notime, units="inch")


def test_csv_semicolon_quoted_and_ms_time(tmp_path):
    p = tmp_path / "s.csv"
    p.write_text('"Time (ms)";"R ASIS X (mm)";"R ASIS Y (mm)";"R ASIS Z (mm)"\n0;1.5;2;3\n10;0;0;0\n20;4;5;6\n')
    d = read_csv_markers(p)
    assert d.labels == ("R ASIS",) and d.units == "mm" and d.rate == pytest.approx(100.0)
    np.testing.assert_allclose(d.time, [0.0, 0.01, 0.02], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(d.Y, [[1.5, 2, 3], [np.nan] * 3, [4, 5, 6]])
    q = tmp_path / "sec.csv"
    q.write_text("Time (sec),A_X,A_Y,A_Z\n0,1,2,3\n0.5,1,2,3\n")
    assert read_csv_markers(q, units="m").rate == 2.0
    q.write_text("Time (min),A_X,A_Y,A_Z\n0,1,2,3\n0.5,1,2,3\n")
    _raises_at(q, 1, "time unit must be one of", fn=read_csv_markers, units="m")


def test_csv_broken_copies(tmp_path):
    P = _positions()
    P[:, 2, 2] = np.floor(P[:, 2, 2]) + 0.125  # the last field of each row has 3 decimals
    cols = [f"{lab}_{ax}" for lab in ("A", "B", "C") for ax in "XYZ"]
    good = write_csv(tmp_path / "g.csv", cols, P.reshape(5, -1), time=np.arange(5) / 100.0,
                     units={c: "mm" for c in cols}).read_text()
    lines = good.splitlines()  # 1 header, 2-6 rows
    cases = {
        "truncated": (good[:-3], 6, "cut-off copy"),
        "truncated_field": (good[:good.rstrip().rfind(",")], 6, "9 fields, expected 10"),
        "garbage": (good.replace(lines[2], lines[2].replace(",", ",abc", 1)), 3, "must be a number"),
        "row_short": (good.replace(lines[3], lines[3].rsplit(",", 1)[0]), 4, "9 fields, expected 10"),
        "row_long": (good.replace(lines[3], lines[3] + ",1"), 4, "11 fields, expected 10"),
        "no_axis": (good.replace("C_Z [mm]", "C_W [mm]"), 1, "neither time, frame nor a marker axis"),
        "missing_axis": (good.replace(",C_Z [mm]", "").replace(lines[1], lines[1].rsplit(",", 1)[0]), 1,
                         "marker 'C' has no Z column"),
        "dup_axis": (good.replace("C_Z [mm]", "C_Y [mm]"), 1, "axis Y is given twice"),
        "mixed_units": (good.replace("C_Z [mm]", "C_Z [m]"), 1, "state different units"),
        "bad_unit": (good.replace("C_Z [mm]", "C_Z [furlong]"), 1, "unit must be one of"),
        "time_back": (good.replace(lines[4], "0.005" + lines[4][len(lines[4].split(",")[0]):]), 5,
                      "time 0.005 does not increase"),
        "no_rows": (lines[0] + "\n", 1, "no data rows"),
    }
    for name, (text, line, words) in cases.items():
        p = tmp_path / f"{name}.csv"
        p.write_text(text)
        _raises_at(p, line, words, case=name)
    e = tmp_path / "empty.csv"
    e.write_text("\n\n")
    _raises_at(e, None, "is empty")


# ============================================================================== quaternion .sto
def _opensim_quaternion_file(path, Qs, time, rate="100"):
    """Write (T, S, 4) quaternions with OpenSim's own STOFileAdapterQuaternion."""
    opensim = pytest.importorskip("opensim")
    T, S, _ = Qs.shape
    tab = opensim.TimeSeriesTableQuaternion()
    tab.setColumnLabels(opensim.StdVectorString([f"s{j}_imu" for j in range(S)]))
    for i in range(T):
        row = opensim.RowVectorQuaternion(S)
        for j in range(S):
            q = row.updElt(0, j)  # a view of the row's element
            for k in range(4):
                q.set(k, float(Qs[i, j, k]))
        tab.appendRow(float(time[i]), row)
    tab.addTableMetaDataString("DataRate", rate)
    opensim.STOFileAdapterQuaternion.write(tab, str(path))
    return path


def _unit_quaternions(T, S, seed=5):
    q = np.random.default_rng(seed).normal(size=(T, S, 4))
    return q / np.linalg.norm(q, axis=2, keepdims=True)


def test_sto_quaternions_written_by_opensim(tmp_path):
    Qs = _unit_quaternions(6, 3)
    time = 1.0 + np.arange(6) / 100.0
    p = _opensim_quaternion_file(tmp_path / "orientations.sto", Qs, time)
    o = read_sto_quaternions(p)
    assert o.labels == ("s0_imu", "s1_imu", "s2_imu") and o.rate == 100.0
    assert o.Q.shape == (6, 12)
    np.testing.assert_array_equal(o.time, time)
    np.testing.assert_allclose(o.quaternions(), Qs, rtol=0, atol=1e-15)  # OpenSim writes 16+ digits
    sel = o.select(["s2_imu", "s0_imu"])
    np.testing.assert_array_equal(sel.quaternions(), o.quaternions()[:, [2, 0]])
    with pytest.raises(DataShapeError, match="s9_imu"):
        o.select(["s9_imu"])


def test_sto_quaternion_gaps_and_norm(tmp_path):
    text = ("DataType=Quaternion\nversion=3\nendheader\ntime\tpelvis_imu\ttibia_imu\n"
            "0\t1,0,0,0\t0.5,0.5,0.5,0.5\n0.02\t0,0,0,0\t\n0.04\tNaN,NaN,NaN,NaN\t0.6,0,0.8,0\n")
    p = tmp_path / "q.sto"
    p.write_text(text)
    o = read_sto_quaternions(p)
    assert o.rate == pytest.approx(50.0)
    Q = o.quaternions()
    np.testing.assert_array_equal(Q[0], [[1, 0, 0, 0], [0.5, 0.5, 0.5, 0.5]])
    assert np.isnan(Q[1]).all() and np.isnan(Q[2, 0]).all()
    np.testing.assert_array_equal(Q[2, 1], [0.6, 0, 0.8, 0])
    q = tmp_path / "n.sto"
    q.write_text(text.replace("0.6,0,0.8,0", "0.6,0,0.9,0"))
    with pytest.warns(MocapGraphWarning, match=r"line 7: sensor 'tibia_imu' has a quaternion of norm 1\.08"):
        read_sto_quaternions(q)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        read_sto_quaternions(p)  # unit quaternions: no warning


def test_sto_quaternion_broken_copies(tmp_path):
    good = ("DataRate=100.000000\nDataType=Quaternion\nversion=3\nOpenSimVersion=4.1\nendheader\n"
            "time\ta_imu\tb_imu\n0\t1,0,0,0\t0,1,0,0\n0.01\t1,0,0,0\t0,0.6,0.8,0\n0.02\t1,0,0,0\t0,0,1,0\n")
    cases = {
        "truncated": (good[:-4], 9, "column 3 (b_imu) must be 'w,x,y,z'"),
        "garbage": (good.replace("0,0.6,0.8,0", "0,0.6,zz,0"), 8, "component y must be a number"),
        "three": (good.replace("0,0.6,0.8,0", "0,0.6,0.8"), 8, "must be 'w,x,y,z' (4 numbers), got 3"),
        "cells": (good.replace("\t0,0,1,0", ""), 9, "2 tab-separated cells, expected 3"),
        "datatype": (good.replace("DataType=Quaternion", "DataType=double"), 2, "expected Quaternion"),
        "rate": (good.replace("DataRate=100.000000", "DataRate=fast"), 1, "DataRate must be a number"),
        "labels": (good.replace("time\ta_imu", "t\ta_imu"), 6, "must be 'time'"),
        "dup": (good.replace("b_imu", "a_imu"), 6, "'a_imu' is given twice"),
        "time_back": (good.replace("0.02\t", "0.005\t"), 9, "time 0.005 does not increase"),
        "no_rows": (good.split("0\t1,0,0,0")[0], 6, "no data rows"),
    }
    for name, (text, line, words) in cases.items():
        p = tmp_path / f"{name}.sto"
        p.write_text(text)
        _raises_at(p, line, words, fn=read_sto_quaternions, case=name)
    p = tmp_path / "noend.sto"
    p.write_text(good.replace("endheader\n", ""))
    _raises_at(p, None, "no 'endheader'", fn=read_sto_quaternions)


# ============================================================================== dispatcher
def test_dispatcher_reads_each_format_the_same(tmp_path, data_dir):
    """The same markers as TRC (ours, from the real walk), TSV and CSV read back identically."""
    src = read_markers(data_dir / "opensim_gait2354" / "subject01_walk1.trc")
    d = src.select(src.labels[:4])
    d = type(d)(d.labels, d.Y[:20], d.rate, d.units, d.time[:20])
    trc = write_trc(tmp_path / "w.trc", d)
    cols = [f"{lab}_{ax}" for lab in d.labels for ax in "XYZ"]
    csvp = write_csv(tmp_path / "w.csv", cols, d.Y, time=d.time, units={c: d.units for c in cols})
    for r in (read_markers(trc), read_markers(csvp)):
        assert r.labels == d.labels and r.units == d.units
        np.testing.assert_array_equal(r.Y, d.Y)
        np.testing.assert_array_equal(r.time, d.time)
    assert read_markers(trc).rate == d.rate
    # a CSV carries no rate: it comes from the time column, whose steps in this file (0.017 s,
    # rounded) are not exactly 1/60 s
    assert read_markers(csvp).rate == pytest.approx(19 / (d.time[-1] - d.time[0]), rel=1e-12)
    assert read_markers(csvp, rate=d.rate).rate == d.rate


def test_dispatcher_c3d_is_read_c3d(data_dir):
    pytest.importorskip("ezc3d")
    from mocap_graph.io import read_c3d

    p = data_dir / "upper_limb" / "markers_analogs.c3d"
    a, b = read_markers(p), read_c3d(p)
    assert a.labels == b.labels and a.units == b.units and a.rate == b.rate
    np.testing.assert_array_equal(a.Y, b.Y)
    with pytest.raises(OptionError, match="rate"):
        read_markers(p, rate=100.0)
