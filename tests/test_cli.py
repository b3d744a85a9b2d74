"""The command line: ``demo`` prints its table and writes a plot (or says how to get one),
``hand`` and ``check`` fail with messages a user can act on."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mocap_graph.cli import main

ROOT = Path(__file__).resolve().parents[1]
ESTIMATORS = ("EKF", "Gauss-Newton filter", "incremental (online)", "incremental (final)",
              "batch smoother")


def _env() -> dict:
    return dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
                MPLBACKEND="Agg")


def _table(out: str) -> dict[str, list[float]]:
    """{estimator: [angles, positions, const len, const ang, coverage, time]} from the demo."""
    rows = {}
    for line in out.splitlines():
        for name in ESTIMATORS:
            if line.startswith(name + " "):
                rows[name] = [float(v) for v in line[len(name):].split()]
    return rows


def test_demo_prints_table_and_writes_plot(tmp_path, capsys):
    pytest.importorskip("matplotlib")
    png = tmp_path / "demo.png"
    assert main(["demo", "--frames", "200", "--seed", "3", "--out", str(png)]) == 0
    cap = capsys.readouterr()
    rows = _table(cap.out)
    assert set(rows) == set(ESTIMATORS), cap.out
    assert all(len(v) == 6 for v in rows.values())
    gn, inc, sm = rows["Gauss-Newton filter"], rows["incremental (online)"], rows["batch smoother"]
    # the incremental solver with lag 0 is the Gauss-Newton filter in factor-graph form
    assert inc[:5] == pytest.approx(gn[:5], rel=1e-2, abs=2e-3)
    # the smoother's motion is better than the filter's and its bands hold ~95%
    assert sm[0] < gn[0] and sm[1] < gn[1]
    assert 0.88 < sm[4] <= 1.0
    # the calibration table: every constant with its standard error and the truth
    for name in ("elbow.length.x", "upper_marker.length.x", "hand_marker.length.x",
                 "hand_imu.rotvec.z"):
        assert any(line.startswith(name) for line in cap.out.splitlines()), name
    assert "error/SE" in cap.out
    # progress goes to stderr, not into the table
    assert "simulating" in cap.err and "simulating" not in cap.out
    assert png.is_file() and png.stat().st_size > 20_000


def test_python_m_mocap_graph_demo(tmp_path):
    p = subprocess.run([sys.executable, "-m", "mocap_graph", "demo", "--frames", "80"],
                       cwd=tmp_path, env=_env(), capture_output=True, text=True, timeout=180, check=False)
    assert p.returncode == 0, p.stderr
    assert set(_table(p.stdout)) == set(ESTIMATORS)
    if "no plot written" not in p.stdout:
        assert (tmp_path / "mocap_graph_demo.png").stat().st_size > 0


def test_demo_without_matplotlib_still_prints_the_table(tmp_path):
    code = ("import sys; sys.modules['matplotlib'] = None; sys.modules['matplotlib.pyplot'] = None\n"
            "from mocap_graph.cli import main; sys.exit(main(['demo', '--frames', '60']))")
    p = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=_env(), capture_output=True,
                       text=True, timeout=180, check=False)
    assert p.returncode == 0, p.stderr
    assert set(_table(p.stdout)) == set(ESTIMATORS)
    assert "mocap_graph[plot]" in p.stderr and "mocap_graph[plot]" in p.stdout
    assert not (tmp_path / "mocap_graph_demo.png").exists()


def test_demo_rejects_too_few_frames(capsys):
    assert main(["demo", "--frames", "3"]) == 2
    assert "--frames" in capsys.readouterr().err


def test_no_command_prints_help(capsys):
    assert main([]) == 2
    assert "demo" in capsys.readouterr().out


# ----------------------------------------------------------------------------- hand
def test_hand_missing_file_is_a_clear_error(tmp_path, capsys):
    missing = tmp_path / "nope.mat"
    assert main(["hand", "--file", str(missing)]) == 2
    err = capsys.readouterr().err
    assert "hand recording is not available" in err
    assert "MOCAP_GRAPH_DATA" in err


def test_hand_without_data_folder(tmp_path, monkeypatch, capsys):
    import mocap_graph.data

    monkeypatch.setattr(mocap_graph.data, "_candidates", lambda: [tmp_path / "no_data_here"])
    assert main(["hand"]) == 2
    err = capsys.readouterr().err
    assert "not available" in err and "no_data_here" in err


def test_hand_runs(data_dir, tmp_path, capsys):
    pytest.importorskip("matplotlib")
    png = tmp_path / "hand.png"
    assert main(["hand", "--frames", "300", "--out", str(png)]) == 0
    out = capsys.readouterr().out
    assert "Gauss-Newton filter" in out and "batch smoother" in out
    assert "seg17.offset.y" in out and "undetermined" in out
    assert png.is_file() and png.stat().st_size > 20_000


# ----------------------------------------------------------------------------- check
EXAMPLE1 = "0 0 0 0 0\n1 3 0 3 1\n2 1 2 1 1\n3 3 4 2 2\n"


def test_check_good_file(tmp_path, capsys):
    f = tmp_path / "seg.txt"
    f.write_text("# the seed's example 1\n" + EXAMPLE1)
    assert main(["check", str(f)]) == 0
    out = capsys.readouterr().out
    assert "Estimation OK" in out and "1-sample SysID OK" in out and "Full SysID OK" in out


def test_check_names_the_bad_row(tmp_path, capsys):
    f = tmp_path / "seg.txt"
    f.write_text("0 0 0 0 0\n1 3 0 3 1\n5 1 2 1 1\n")  # row 3: parent 5 is not an earlier row
    assert main(["check", str(f)]) == 2
    err = capsys.readouterr().err
    assert "segment row 3" in err and "parent 5" in err


@pytest.mark.parametrize("text, expected", [
    ("0 0 0 0 0\n1 3 0 3\n", "line 2 (segment row 2): expected 5 values"),
    ("0 0 0 0 0\n\n# comment\n1 3 x 3 1\n", "line 4 (segment row 2): not numbers"),
    ("0 0 0 0 0\n1 9 0 3 1\n", "segment row 2: unknown joint type 9"),
    ("0 0 0 0 0\n1 3 0 0 1\n", "segment row 2: a hinge joint needs an axis"),
])
def test_check_bad_files(tmp_path, capsys, text, expected):
    f = tmp_path / "seg.txt"
    f.write_text(text)
    assert main(["check", str(f)]) == 2
    assert expected in capsys.readouterr().err


def test_check_missing_file(tmp_path, capsys):
    assert main(["check", str(tmp_path / "none.txt")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_check_hand_names_the_null_space(data_dir, tmp_path, capsys):
    import scipy.io

    seg = scipy.io.loadmat(str(data_dir / "reference" / "ref_hand.mat"))["segment"]
    f = tmp_path / "hand.txt"
    np.savetxt(f, seg, fmt="%d")
    assert main(["check", str(f)]) == 0
    out = capsys.readouterr().out
    assert "Estimation OK" in out
    assert "1-sample SysID FAILED (null space dim 5)" in out
    assert "Full SysID FAILED (null space dim 2)" in out   # the original wrongly says OK here
    assert "seg9.angle" in out and "seg16.angle" in out     # the distal hinges that absorb it


def test_unreadable_inputs_are_one_line_and_exit_2(tmp_path, capsys):
    """A directory, a binary file and a missing output folder: one 'error:' line naming the
    path, exit code 2, no traceback."""
    from mocap_graph.cli import main

    binary = tmp_path / "model.bin"
    binary.write_bytes(bytes(range(256)))
    for argv, name in ((["check", str(tmp_path)], str(tmp_path)), (["check", str(binary)], str(binary))):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: ") and name in err and "Traceback" not in err
        assert len(err.strip().splitlines()) == 1


def test_demo_out_into_missing_folder_fails_before_work(tmp_path, capsys):
    from mocap_graph.cli import main

    out = tmp_path / "nope" / "demo.png"
    assert main(["demo", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --out") and "does not exist" in err and "simulating" not in err
