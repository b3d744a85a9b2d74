"""Writers: round trips through our readers and OpenSim's own adapters, input checks, atomicity."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from mocap_graph.errors import DataShapeError, FileFormatError, OptionError
from mocap_graph.io import (MarkerData, read_markers, read_mot, read_trc, write_csv, write_json, write_mot,
                            write_npz, write_sto, write_trc)


def _table(T=7, C=3, seed=0):
    rng = np.random.default_rng(seed)
    t = 0.25 + np.arange(T) / 120.0
    v = rng.normal(scale=30.0, size=(T, C))
    v[2, -1] = np.nan
    v[4, 0] = 1e-17  # tiny and big numbers keep full precision
    v[5, -1] = 123456789.123456789
    return t, v


def _markers(T=6, M=3, seed=1, units="mm", rate=150.0):
    rng = np.random.default_rng(seed)
    Y = rng.normal(scale=400.0, size=(T, 3 * M))
    Y[1, 0:3] = np.nan  # first marker missing
    Y[3, 3 * M - 3:] = np.nan  # last marker missing: trailing empty fields
    labels = tuple(f"M{i}.x" if i == 0 else f"R ASIS {i}" if i == 1 else f"MK_{i}" for i in range(M))
    return MarkerData(labels, Y, rate, units, 0.1 + np.arange(T) / rate)


# ------------------------------------------------------------------------------ .mot / .sto
@pytest.mark.parametrize("in_degrees", [True, False])
def test_mot_round_trip_ours(tmp_path, in_degrees):
    t, v = _table()
    cols = ["hip_flexion_r", "knee_angle_r", "pelvis_tx"]
    p = write_mot(tmp_path / "a.mot", t, cols, v, in_degrees=in_degrees, name="walk")
    assert p == tmp_path / "a.mot"
    c = read_mot(p)
    assert c.names == tuple(cols) and c.in_degrees is in_degrees
    np.testing.assert_array_equal(c.time, t)  # bit-exact: full float precision
    np.testing.assert_array_equal(c.values, v)  # NaN where NaN
    assert c.header["nRows"] == "7" and c.header["nColumns"] == "4"
    assert p.read_text().splitlines()[0] == "walk"


def test_mot_and_sto_read_by_opensim(tmp_path):
    """``TimeSeriesTable(path)`` reads .mot/.sto through OpenSim's STOFileAdapter (the adapter's
    own ``read`` is not exposed to Python)."""
    opensim = pytest.importorskip("opensim")
    t, v = _table()
    cols = ["hip_flexion_r", "knee_angle_r", "pelvis_tx"]
    for path, kw in ((tmp_path / "a.mot", dict(in_degrees=True)), (tmp_path / "se.sto", dict(in_degrees=False))):
        writer = write_mot if path.suffix == ".mot" else write_sto
        writer(path, t, cols, v, **kw)
        tab = opensim.TimeSeriesTable(str(path))
        assert tuple(tab.getColumnLabels()) == tuple(cols)
        assert tab.getNumRows() == len(t)
        np.testing.assert_array_equal(np.asarray(tab.getIndependentColumn()), t)
        np.testing.assert_array_equal(tab.getMatrix().to_numpy(), v)
        assert tab.getTableMetaDataAsString("inDegrees") == ("yes" if kw["in_degrees"] else "no")


def test_sto_defaults(tmp_path):
    t, v = _table(C=1)
    p = write_sto(tmp_path / "se.sto", t, ["knee_angle_r"], v[:, 0])
    c = read_mot(p)
    assert c.in_degrees is False and c.names == ("knee_angle_r",)
    assert p.read_text().splitlines()[0] == "Storage"
    np.testing.assert_array_equal(c.values[:, 0], v[:, 0])


@pytest.mark.parametrize("bad, exc, words", [
    (dict(columns=["a", "b"]), DataShapeError, "3 columns but 2 column names"),
    (dict(columns=["a", "a", "b"]), OptionError, "given twice"),
    (dict(columns=["a", "b\tc", "d"]), OptionError, "would split"),
    (dict(columns=["a", "b\u2028c", "d"]), OptionError, "would split"),
    (dict(columns=["time", "b", "c"]), OptionError, "'time'"),
    (dict(columns=["a", "", "c"]), OptionError, "columns[1]"),
    (dict(time=np.arange(6.0)), DataShapeError, "6 samples but values have 7 rows"),
    (dict(time=np.r_[0, 1, 1, 2, 3, 4, 5.0]), DataShapeError, "increase strictly"),
    (dict(time=np.r_[0, 1, np.nan, 2, 3, 4, 5.0]), DataShapeError, "time[2] is nan"),
    (dict(values=np.full((7, 3), np.inf)), DataShapeError, "values[0, 0] is inf"),
    (dict(values=np.zeros((7, 3, 1))), DataShapeError, "2-D"),
    (dict(in_degrees="yes"), OptionError, "in_degrees"),
    (dict(name="a\nb"), OptionError, "name"),
])
def test_mot_rejects_bad_input_and_writes_nothing(tmp_path, bad, exc, words):
    t, v = _table()
    kw = dict(time=t, columns=["a", "b", "c"], values=v, in_degrees=True)
    kw.update(bad)
    p = tmp_path / "x.mot"
    with pytest.raises(exc) as info:
        write_mot(p, kw["time"], kw["columns"], kw["values"], in_degrees=kw["in_degrees"], name=kw.get("name", ""))
    assert words in str(info.value)
    assert not p.exists() and os.listdir(tmp_path) == []


# ------------------------------------------------------------------------------ .trc
def test_trc_round_trip_ours_and_dispatcher(tmp_path):
    d = _markers()
    p = write_trc(tmp_path / "g.trc", d)
    for r in (read_trc(p), read_markers(p)):
        assert r.labels == d.labels and r.units == "mm" and r.rate == d.rate
        np.testing.assert_array_equal(r.time, d.time)
        np.testing.assert_array_equal(r.Y, d.Y)
    sel = read_markers(p, markers=["MK_2", "M0.x"])
    np.testing.assert_array_equal(sel.Y, d.select(["MK_2", "M0.x"]).Y)


def test_trc_read_by_opensim(tmp_path):
    opensim = pytest.importorskip("opensim")
    d = _markers(units="m", rate=60.0)
    p = write_trc(tmp_path / "g.trc", d)
    tab = opensim.TimeSeriesTableVec3(str(p))
    assert tuple(tab.getColumnLabels()) == d.labels
    assert tab.getNumRows() == d.n_frames
    assert tab.getTableMetaDataAsString("Units") == "m"
    assert float(tab.getTableMetaDataAsString("DataRate")) == 60.0
    np.testing.assert_array_equal(np.asarray(tab.getIndependentColumn()), d.time)
    m = tab.getMatrix()
    got = np.array([[[m.getElt(i, j)[k] for k in range(3)] for j in range(d.n_markers)]
                    for i in range(d.n_frames)])
    np.testing.assert_array_equal(got, d.positions())  # gaps are NaN in OpenSim too


def test_trc_rejects_bad_input(tmp_path):
    d = _markers()
    cases = [
        (MarkerData(d.labels, d.Y[:, :-1], d.rate, d.units, d.time), DataShapeError, "9 column names"),
        (MarkerData(("a", "a", "b"), d.Y, d.rate, d.units, d.time), OptionError, "given twice"),
        (MarkerData(("a", "b\tc", "d"), d.Y, d.rate, d.units, d.time), OptionError, "would split"),
        (MarkerData(("a", " b", "d"), d.Y, d.rate, d.units, d.time), OptionError, "leading or trailing blanks"),
        (MarkerData(d.labels, d.Y, 0.0, d.units, d.time), OptionError, "data.rate"),
        (MarkerData(d.labels, d.Y, d.rate, "milli metres", d.time), OptionError, "data.units"),
        (MarkerData(d.labels, d.Y, d.rate, d.units, d.time[::-1]), DataShapeError, "increase strictly"),
        (MarkerData(d.labels, np.where(np.arange(9) < 3, 0.0, d.Y), d.rate, d.units, d.time),
         DataShapeError, "(0, 0, 0) in frame 0"),
    ]
    for data, exc, words in cases:
        with pytest.raises(exc) as info:
            write_trc(tmp_path / "x.trc", data)
        assert words in str(info.value)
    with pytest.raises(OptionError, match="MarkerData"):
        write_trc(tmp_path / "x.trc", d.Y)  # type: ignore[arg-type]
    assert os.listdir(tmp_path) == []


# ------------------------------------------------------------------------------ CSV
def test_csv_table_layout(tmp_path):
    t, v = _table(C=2)
    p = write_csv(tmp_path / "a.csv", ["knee_angle_r", "pelvis, tx"], v[:, :2], time=t,
                  units={"knee_angle_r": "deg"})
    import csv

    rows = list(csv.reader(p.read_text().splitlines()))
    assert rows[0] == ["time", "knee_angle_r [deg]", "pelvis, tx"]
    assert len(rows) == 1 + len(t)
    back = np.array([[np.nan if x == "" else float(x) for x in r] for r in rows[1:]])
    np.testing.assert_array_equal(back[:, 0], t)
    np.testing.assert_array_equal(back[:, 1:], v[:, :2])
    with pytest.raises(OptionError, match="not in columns"):
        write_csv(tmp_path / "b.csv", ["a"], v[:, :1], units={"b": "mm"})
    with pytest.raises(OptionError, match="time/frame"):
        write_csv(tmp_path / "b.csv", ["time", "a"], v[:, :2], time=t)
    assert not (tmp_path / "b.csv").exists()


def test_csv_markers_round_trip_through_dispatcher(tmp_path):
    d = _markers()
    cols = [f"{lab}_{ax}" for lab in d.labels for ax in "XYZ"]
    p = write_csv(tmp_path / "m.csv", cols, d.Y, time=d.time, units={c: "mm" for c in cols})
    r = read_markers(p)
    assert r.labels == d.labels and r.units == "mm"
    assert r.rate == pytest.approx(d.rate, rel=1e-9)
    np.testing.assert_array_equal(r.time, d.time)
    np.testing.assert_array_equal(r.Y, d.Y)


# ------------------------------------------------------------------------------ JSON / NPZ
def test_json_converts_numpy_and_nan(tmp_path):
    from dataclasses import dataclass

    @dataclass(frozen=True)
    class C:
        name: str
        se: np.ndarray

    obj = {"a": np.arange(3), "b": np.float32(1.5), "c": [np.nan, np.inf, 2.0], "d": (np.int64(4), True),
           "e": C("x", np.array([[1.0, np.nan]])), 7: np.bool_(False), "f": np.array(["p", "q"])}
    p = write_json(tmp_path / "a.json", obj)
    back = json.loads(p.read_text())
    assert back == {"a": [0, 1, 2], "b": 1.5, "c": [None, None, 2.0], "d": [4, True],
                    "e": {"name": "x", "se": [[1.0, None]]}, "7": False, "f": ["p", "q"]}
    with pytest.raises(OptionError, match=r"obj\['g'\]\[1\] is a object"):
        write_json(tmp_path / "b.json", {"g": [1, object()]})
    with pytest.raises(OptionError, match="key"):
        write_json(tmp_path / "b.json", {(1, 2): 3})
    assert not (tmp_path / "b.json").exists()


def test_npz_round_trip(tmp_path):
    t, v = _table()
    p = write_npz(tmp_path / "all.npz", time=t, values=v, names=np.array(["a", "b", "c"]))
    with np.load(p) as z:
        np.testing.assert_array_equal(z["time"], t)
        np.testing.assert_array_equal(z["values"], v)
        assert list(z["names"]) == ["a", "b", "c"]
    with pytest.raises(OptionError, match="at least one"):
        write_npz(tmp_path / "b.npz")
    with pytest.raises(OptionError, match="pickled"):
        write_npz(tmp_path / "b.npz", x=np.array([{}, 1], dtype=object))


# ------------------------------------------------------------------------------ atomicity
def _writers():
    t, v = _table()
    return {
        "a.mot": lambda p, k: write_mot(p, t, ["a", "b", "c"], v + k, in_degrees=False),
        "a.sto": lambda p, k: write_sto(p, t, ["a", "b", "c"], v + k),
        "a.trc": lambda p, k: write_trc(p, _markers(seed=k + 1)),
        "a.csv": lambda p, k: write_csv(p, ["a", "b", "c"], v + k, time=t),
        "a.json": lambda p, k: write_json(p, {"k": k}),
        "a.npz": lambda p, k: write_npz(p, v=v + k),
    }


@pytest.mark.parametrize("name", list(_writers()))
def test_failed_write_leaves_old_file(tmp_path, monkeypatch, name):
    """Every writer goes through the atomic rename: if it fails, the old file is intact and no
    temporary file is left."""
    write = _writers()[name]
    p = write(tmp_path / name, 0)
    before = p.read_bytes()

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError, match="disk full"):
        write(p, 1)
    assert p.read_bytes() == before
    assert os.listdir(tmp_path) == [name]  # the temporary file is gone
    monkeypatch.undo()
    write(p, 1)
    assert p.read_bytes() != before  # the second content differs: the failure was the rename


# ------------------------------------------------------------------------------ dispatcher
def test_read_markers_unknown_extension_and_options(tmp_path):
    p = tmp_path / "m.xyz"
    p.write_text("x")
    with pytest.raises(FileFormatError) as info:
        read_markers(p)
    msg = str(info.value)
    assert str(p) in msg and all(e in msg for e in (".trc", ".c3d", ".tsv", ".csv"))
    d = _markers()
    q = write_trc(tmp_path / "g.TRC", d)  # extension matched case-insensitively
    assert read_markers(q).labels == d.labels
    with pytest.raises(OptionError, match="units"):
        read_markers(q, units="m")


# ------------------------------------------------------------------------------ real files
def _vec3_table(opensim, path):
    tab = opensim.TimeSeriesTableVec3(str(path))
    m = tab.getMatrix()
    P = np.array([[[m.getElt(i, j)[k] for k in range(3)] for j in range(tab.getNumColumns())]
                  for i in range(tab.getNumRows())])
    return tab, P


def test_real_trc_rewritten_reads_as_opensim_reads_the_original(tmp_path, data_dir):
    opensim = pytest.importorskip("opensim")
    src = data_dir / "opensim_gait2354" / "subject01_walk1.trc"
    d = read_trc(src)
    ours = write_trc(tmp_path / "walk.trc", d)
    tab0, P0 = _vec3_table(opensim, src)
    tab1, P1 = _vec3_table(opensim, ours)
    assert tuple(tab1.getColumnLabels()) == tuple(tab0.getColumnLabels()) == d.labels
    np.testing.assert_array_equal(np.asarray(tab1.getIndependentColumn()), np.asarray(tab0.getIndependentColumn()))
    assert tab1.getTableMetaDataAsString("Units") == tab0.getTableMetaDataAsString("Units") == "mm"
    # OpenSim keeps a (0, 0, 0) "not seen" marker as zeros, we read and write it as a gap (NaN);
    # this trial has none (the synthetic test above covers gaps), so `seen` is all True here
    seen = ~np.all(P0 == 0.0, axis=2)
    np.testing.assert_array_equal(P1[seen], P0[seen])
    assert np.isnan(P1[~seen]).all()
    np.testing.assert_array_equal(read_trc(ours).Y, d.Y)


def test_real_mot_rewritten_reads_as_opensim_reads_the_original(tmp_path, data_dir):
    opensim = pytest.importorskip("opensim")
    src = data_dir / "opensim_gait2354" / "subject01_walk1_ik.mot"
    c = read_mot(src)
    ours = write_mot(tmp_path / "ik.mot", c.time, c.names, c.values, in_degrees=c.in_degrees)
    t0, t1 = opensim.TimeSeriesTable(str(src)), opensim.TimeSeriesTable(str(ours))
    assert tuple(t1.getColumnLabels()) == tuple(t0.getColumnLabels()) == c.names
    np.testing.assert_array_equal(t1.getMatrix().to_numpy(), t0.getMatrix().to_numpy())
    np.testing.assert_array_equal(np.asarray(t1.getIndependentColumn()), np.asarray(t0.getIndependentColumn()))
    assert t1.getTableMetaDataAsString("inDegrees") == t0.getTableMetaDataAsString("inDegrees") == "yes"


# ------------------------------------------------------------------------------ properties
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

_finite_or_nan = st.one_of(st.floats(allow_nan=False, allow_infinity=False), st.just(float("nan")))
_name = st.text(st.characters(blacklist_categories=("Cs",)), min_size=1, max_size=8)


@settings(max_examples=40, deadline=None)
@given(data=st.data())
def test_property_mot_and_csv_round_trip_bit_exact(tmp_path_factory, data):
    """Any finite or NaN values and any names the writers accept come back bit for bit."""
    T = data.draw(st.integers(1, 4))
    C = data.draw(st.integers(1, 3))
    v = np.array(data.draw(st.lists(_finite_or_nan, min_size=T * C, max_size=T * C))).reshape(T, C)
    t = np.cumsum(np.array(data.draw(st.lists(st.floats(1e-6, 1e3), min_size=T, max_size=T)))) - 5.0
    names = data.draw(st.lists(_name, min_size=C, max_size=C, unique=True))
    d = tmp_path_factory.mktemp("p")
    try:
        p = write_mot(d / "a.mot", t, names, v, in_degrees=False)
    except OptionError:  # names the format cannot hold: blanks at the ends, separators, 'time'
        assert any(n != n.strip() or "\t" in n or len(f"a{n}b".splitlines()) > 1 or n.lower() == "time"
                   for n in names)
        return
    c = read_mot(p)
    assert c.names == tuple(names)
    np.testing.assert_array_equal(c.time, t)
    np.testing.assert_array_equal(c.values, v)
    assert np.array_equal(np.signbit(c.values), np.signbit(v))  # -0.0 stays -0.0
    q = write_csv(d / "a.csv", [f"m{j}_{a}" for j in range(C) for a in "XYZ"], np.repeat(v, 3, axis=1), time=t,
                  units={f"m{j}_{a}": "m" for j in range(C) for a in "XYZ"})
    r = read_markers(q, rate=1.0 if T == 1 else None)  # one row: no rate from the times
    exp = np.repeat(v, 3, axis=1).reshape(T, C, 3)
    exp[np.all(exp == 0.0, axis=2)] = np.nan  # the "not seen" rule of every marker reader
    np.testing.assert_array_equal(r.Y, exp.reshape(T, 3 * C))
