"""The three example scripts run, write their plots, and their numbers say what they claim.

Each example's ``main(argv)`` returns its results, so the tests assert on numbers (the smoother
beats the filter, the standard errors cover the truth, the hand's undetermined constants are the
two distal marker offsets), not only on "it ran". One test runs a script as a user would.
"""

from __future__ import annotations

import os
import runpy
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("matplotlib")

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


def _main(name: str):
    """The ``main`` function of examples/<name>.py, without running it."""
    return runpy.run_path(str(EXAMPLES / f"{name}.py"), run_name=f"example_{name}")["main"]


def _png_ok(path: Path) -> None:
    assert path.is_file(), f"{path} was not written"
    with open(path, "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n", f"{path} is not a PNG"
    assert path.stat().st_size > 20_000, f"{path} is suspiciously small ({path.stat().st_size} bytes)"


@pytest.mark.parametrize("name", ["example1", "example2", "example3"])
def test_docstring_draws_the_tree(name):
    doc = runpy.run_path(str(EXAMPLES / f"{name}.py"), run_name="doc")["__doc__"]
    assert doc and doc.lstrip().startswith("Example")
    assert "└─" in doc, "the docstring should draw the kinematic tree"


def test_example1(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    res = _main("example1")([])
    out = capsys.readouterr().out
    assert "batch smoother" in out and "quat.angle" in out
    gn, sm, ekf = res["Gauss-Newton filter"], res["batch smoother"], res["EKF"]
    # smoothing uses the future: clearly better motion than either filter
    assert sm["theta_rmse_deg"] < 0.8 * gn["theta_rmse_deg"]
    assert sm["d_rmse"] < 0.8 * gn["d_rmse"]
    assert sm["theta_rmse_deg"] < ekf["theta_rmse_deg"]
    # its bands hold the truth about 95% of the time, and the tilt is found (true 0.3 rad)
    assert 0.9 < sm["coverage"] <= 1.0
    assert abs(sm["tilt"] - 0.3) < 3 * sm["tilt_se"]
    _png_ok(tmp_path / "example1.png")


def test_example2(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    out_png = tmp_path / "sub" / "arm.png"
    out_png.parent.mkdir()
    res = _main("example2")(["--out", str(out_png)])
    out = capsys.readouterr().out
    assert "two-pass" in out and "elbow.length.x" in out
    f, two, sm = res["filter"], res["two_pass"], res["smoother"]
    # the smoother beats the filter, and does in one pass what the paper needed two for
    assert sm["angles_deg"] < 0.8 * f["angles_deg"]
    assert sm["positions"] < 0.8 * f["positions"]
    assert sm["angles_deg"] < 1.1 * two["angles_deg"]
    assert sm["positions"] < 1.1 * two["positions"]
    # calibrated: 95% bands cover about 95%, calibration errors are a few standard errors
    assert 0.9 < sm["coverage"] < 0.99
    z = np.asarray(res["calibration_z"])
    assert z.shape == (9,) and np.sqrt(np.mean(z ** 2)) < 2.5
    _png_ok(out_png)
    assert not (tmp_path / "example2.png").exists()


def test_example3_hand(data_dir, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    res = _main("example3")([])
    out = capsys.readouterr().out
    assert "UNIDENTIFIED" in out and "weakest directions" in out
    # the smoother's joint solution fits the whole recording far better than the filter's
    assert res["smoother"]["objective"] < 0.1 * res["filter"]["objective"]
    assert res["smoother"]["rms_residual"] < res["filter"]["rms_residual"]
    # each distal phalanx has a single marker: its offset about the hinge is not determined
    assert set(res["unidentified"]) == {"seg17.offset.y", "seg22.offset.z"}
    hinge_se = res["smoother"]["hinge_se_deg"]       # hinges at 1-based 7 8 10 12 14 15 17 19
    assert hinge_se.shape == (8,)
    assert hinge_se[3] > 90                           # seg9.angle, traded off against seg17
    assert np.sum(hinge_se < 10) >= 5                 # the others are well determined
    _png_ok(tmp_path / "example3.png")
    _png_ok(tmp_path / "example3_residuals.png")


def test_example3_without_data(tmp_path, monkeypatch, capsys):
    import mocap_graph.data

    monkeypatch.setattr(mocap_graph.data, "_candidates", lambda: [tmp_path / "no_data_here"])
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exc:
        _main("example3")([])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "hand recording" in err and "MOCAP_GRAPH_DATA" in err
    assert not (tmp_path / "example3.png").exists()


def test_example_runs_as_a_script(tmp_path):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
               MPLBACKEND="Agg")
    p = subprocess.run([sys.executable, str(EXAMPLES / "example2.py"), "--frames", "200",
                        "--out", "e2.png"], cwd=tmp_path, env=env, capture_output=True, text=True,
                       timeout=120, check=False)
    assert p.returncode == 0, p.stderr
    assert "3. batch smoother" in p.stdout
    _png_ok(tmp_path / "e2.png")
