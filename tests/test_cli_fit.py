"""``mocap-graph fit`` / ``compare`` / ``check MODEL`` through the INSTALLED console script (in a
subprocess), the acceptance runs on the shared gait and upper-limb data, exit codes and the
issue-12 CLI fixes (``hand --frames -995``, ``demo --out DIR``)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mocap_graph.cli import main

ROOT = Path(__file__).resolve().parents[1]


def _script() -> str:
    """The console script installed with the package (pyproject's [project.scripts])."""
    cand = Path(sys.executable).parent / "mocap-graph"
    found = str(cand) if cand.exists() else shutil.which("mocap-graph")
    assert found, "the mocap-graph console script is not installed (pip install -e .)"
    return found


def _env() -> dict:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
               MPLBACKEND="Agg")
    env.pop("MOCAP_GRAPH_DEBUG", None)
    return env


def _run(args, cwd, timeout=600) -> subprocess.CompletedProcess:
    return subprocess.run([_script(), *map(str, args)], cwd=cwd, env=_env(), capture_output=True,
                          text=True, timeout=timeout)


# ------------------------------------------------------------------------------ acceptance
def test_fit_gait_with_static_no_other_option(data_dir, tmp_path):
    """The issue's first acceptance run: marker offsets calibrated on both trials together, a
    .mot that OpenSim's TimeSeriesTable reads back."""
    osim = pytest.importorskip("opensim")
    g = data_dir / "opensim_gait2354"
    p = _run(["fit", g / "subject01_simbody.osim", g / "subject01_walk1.trc",
              "--static", g / "subject01_static.trc"], cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    out = p.stdout
    assert "subject01_static.trc (static): 300 frames" in out and "subject01_walk1.trc: 151 frames" in out
    assert "units converted from mm to the model's m" in out
    assert "marker residual RMS (mm)" in out and "converged" in out
    assert "batch smoother on 2 trial(s), 451 frames" in p.stderr  # plain progress lines (no TTY)
    mot = tmp_path / "fit_out" / "subject01_walk1.mot"
    table = osim.TimeSeriesTable(str(mot))
    assert table.getNumRows() == 151
    labels = list(table.getColumnLabels())
    for c in ("hip_flexion_r", "knee_angle_l", "ankle_angle_r", "pelvis_tx"):
        assert c in labels
    knee = table.getDependentColumn("knee_angle_r").to_numpy()
    assert np.all(np.isfinite(knee)) and -120 < knee.min() < -40 and knee.max() < 15  # degrees: walking
    import json

    cal = json.loads((tmp_path / "fit_out" / "calibration.json").read_text(encoding="utf-8"))
    est = [c for c in cal["constants"] if c["estimated"]]
    assert est and all(".offset." in c["name"] for c in est)
    assert any(c["name"].startswith("R.Knee.Lat") for c in est)  # seen only in the static trial


def test_fit_upper_limb_c3d_lists_ignored_labels(data_dir, tmp_path):
    u = data_dir / "upper_limb"
    p = _run(["fit", u / "wu.osim", u / "markers_analogs.c3d", "--out", tmp_path / "arm"], cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    line = next(ln for ln in p.stdout.splitlines() if "without a model marker, ignored" in ln)
    box = ["boite:gauche_ext", "boite:gauche_int", "boite:droite_int", "boite:droite_ext",
           "boite:avant_gauche", "boite:avant_droit", "boite:arriere_droit", "boite:arriere_gauche"]
    for b in box:
        assert b in line
    assert (tmp_path / "arm" / "markers_analogs.mot").is_file()
    assert "NOT converged" not in p.stdout and "converged" in p.stdout  # the line search's watchdog


def test_compare_prints_filter_vs_smoother(data_dir, tmp_path):
    from mocap_graph.io import read_trc
    from mocap_graph.io.writers import write_trc
    from mocap_graph.io import MarkerData

    g = data_dir / "opensim_gait2354"
    w = read_trc(g / "subject01_walk1.trc")
    short = write_trc(tmp_path / "short.trc", MarkerData(w.labels, w.Y[:40], w.rate, w.units, w.time[:40]))
    p = _run(["compare", g / "subject01_simbody.osim", short], cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert "filter vs smoother" in p.stdout and "knee_angle_r" in p.stdout and "SE smooth" in p.stdout


def test_check_accepts_a_model_file(capsys):
    models = ROOT / "mocap_graph" / "models"
    toml = sorted(models.glob("*.toml"))
    assert toml, "the package ships example model files"
    assert main(["check", str(toml[0])]) == 0
    assert "KinematicModel(" in capsys.readouterr().out


def test_help_has_examples(capsys):
    with pytest.raises(SystemExit) as e:
        main(["fit", "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert "examples:" in out and "--static" in out and "--estimate" in out and "exit codes" in out


# ------------------------------------------------------------------------------ bad input: exit 2
def _bad_cases(data_dir, tmp_path):
    g = data_dir / "opensim_gait2354"
    model, walk = g / "subject01_simbody.osim", g / "subject01_walk1.trc"
    (tmp_path / "afile").write_text("x")
    bad_map = tmp_path / "map.csv"
    bad_map.write_text("NoSuchMarker,R.ASIS\n", encoding="utf-8")
    return [
        (["fit", model, tmp_path / "nope.trc"], "nope.trc"),
        (["fit", model, tmp_path / "afile"], "afile"),
        (["fit", tmp_path / "missing.osim", walk], "missing.osim"),
        (["fit", model, walk, "--out", tmp_path / "afile"], "afile"),
        (["fit", model, walk, "--map", bad_map], "NoSuchMarker"),
        (["compare", model, tmp_path / "nope.c3d"], "nope.c3d"),
        (["fit", model, walk, "--export-osim", tmp_path / "nofolder" / "m.osim"], "nofolder"),
        (["fit", model, walk, "--export-osim", tmp_path / "m.txt"], "m.txt"),
        (["fit", model, walk, "--scale", tmp_path / "nosetup.xml"], "nosetup.xml"),
    ]


def _one_error_line(stderr: str, name: str) -> bool:
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("error:")]
    return len(errors) == 1 and name in errors[0] and "Traceback" not in stderr


def test_bad_input_is_one_error_line_and_exit_2(data_dir, tmp_path, capsys):
    cases = _bad_cases(data_dir, tmp_path)
    for args, name in cases:  # in process (each console-script start costs seconds)
        assert main([str(a) for a in args]) == 2, args
        assert _one_error_line(capsys.readouterr().err, name), args
    for args, name in (cases[0], cases[4]):  # and through the installed script
        p = _run(args, cwd=tmp_path, timeout=300)
        assert p.returncode == 2 and _one_error_line(p.stderr, name), p.stderr


def test_internal_error_is_exit_1_with_please_report(monkeypatch, capsys, tmp_path, data_dir):
    import mocap_graph.fit as fitmod

    def broken(*a, **k):
        raise RuntimeError("boom")

    monkeypatch.setattr(fitmod, "fit", broken)
    monkeypatch.delenv("MOCAP_GRAPH_DEBUG", raising=False)
    g = data_dir / "opensim_gait2354"
    args = ["fit", str(g / "subject01_simbody.osim"), str(g / "subject01_walk1.trc"), "--out", str(tmp_path / "o")]
    assert main(args) == 1
    err = capsys.readouterr().err
    assert "please report" in err and "boom" in err and "Traceback" not in err
    monkeypatch.setenv("MOCAP_GRAPH_DEBUG", "1")
    with pytest.raises(RuntimeError, match="boom"):
        main(args)


# ------------------------------------------------------------------------------ issue 12 bits
def test_hand_negative_frames_is_an_error(capsys, tmp_path):
    assert main(["hand", "--frames", "-995", "--out", str(tmp_path / "h.png")]) == 2
    assert "--frames" in capsys.readouterr().err


def test_demo_out_without_extension_prints_the_file_written(capsys, tmp_path):
    pytest.importorskip("matplotlib")
    out = tmp_path / "demo_plot"
    assert main(["demo", "--frames", "12", "--out", str(out)]) == 0
    printed = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("plot:")]
    assert printed == [f"plot: {out.with_suffix('.png').resolve()}"]
    assert out.with_suffix(".png").is_file() and not out.exists()


def test_fit_plots_are_written(data_dir, tmp_path, capsys):
    pytest.importorskip("matplotlib")
    from mocap_graph.io import MarkerData, read_trc
    from mocap_graph.io.writers import write_trc

    g = data_dir / "opensim_gait2354"
    w = read_trc(g / "subject01_walk1.trc")
    short = write_trc(tmp_path / "short.trc", MarkerData(w.labels, w.Y[:30], w.rate, w.units, w.time[:30]))
    out = tmp_path / "o"
    assert main(["fit", str(g / "subject01_simbody.osim"), str(short), "--out", str(out), "--plots"]) == 0
    for name in ("short_coordinates.png", "short_residuals.png"):
        p = out / name
        assert p.is_file() and p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temporary file left
    assert "short.mot" in capsys.readouterr().out


def test_progress_is_a_bar_on_a_terminal_with_tqdm_and_lines_otherwise(monkeypatch, capsys):
    import types

    from mocap_graph import cli

    updates = []

    class FakeBar:
        def __init__(self, **kw):
            updates.append(("open", kw.get("file")))

        def set_description_str(self, s):
            updates.append(("desc", s))

        def update(self, n):
            updates.append(("update", n))

        def close(self):
            updates.append(("close", None))

    monkeypatch.setitem(sys.modules, "tqdm", types.SimpleNamespace(tqdm=FakeBar))
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True, raising=False)
    bar = cli._Progress()
    bar("reading")
    bar.close()
    assert ("desc", "reading") in updates and ("update", 1) in updates and updates[-1] == ("close", None)
    assert "reading" not in capsys.readouterr().err
    monkeypatch.setattr(sys.stderr, "isatty", lambda: False, raising=False)
    plain = cli._Progress()
    plain("solving")
    assert plain.bar is None and "solving" in capsys.readouterr().err


def test_fit_export_osim_writes_a_model_opensim_loads_with_our_markers(data_dir, tmp_path, capsys):
    osim = pytest.importorskip("opensim")
    from mocap_graph.io import MarkerData, read_trc
    from mocap_graph.io.writers import write_trc

    g = data_dir / "opensim_gait2354"
    w = read_trc(g / "subject01_walk1.trc")
    s = read_trc(g / "subject01_static.trc")
    short = write_trc(tmp_path / "walk.trc", MarkerData(w.labels, w.Y[:40], w.rate, w.units, w.time[:40]))
    static = write_trc(tmp_path / "static.trc", MarkerData(s.labels, s.Y[:20], s.rate, s.units, s.time[:20]))
    target = tmp_path / "calibrated.osim"
    assert main(["fit", str(g / "subject01_simbody.osim"), str(short), "--static", str(static),
                 "--out", str(tmp_path / "o"), "--export-osim", str(target)]) == 0
    out = capsys.readouterr().out
    assert "markers and" in out and "joint frames moved" in out
    model = osim.Model(str(target))
    state = model.initSystem()
    # a calibrated marker sits where the calibration put it (our constants, in metres)
    import json

    cal = {c["name"]: c for c in json.loads((tmp_path / "o" / "calibration.json").read_text(encoding="utf-8"))["constants"]}
    moved = [n[:-len(".offset.x")] for n, c in cal.items() if c["estimated"] and n.endswith(".offset.x")]
    assert moved
    ms = model.getMarkerSet()
    name = moved[0]
    loc = ms.get(name).get_location()
    ours = [cal[f"{name}.offset.{a}"]["value"] for a in "xyz"]
    assert np.allclose([loc.get(0), loc.get(1), loc.get(2)], ours, atol=1e-9)
    assert state is not None


def test_fit_estimate_noise_flag_is_passed_to_fit_and_noise_json_written(monkeypatch, tmp_path, capsys):
    """``fit --estimate-noise [--noise-starts N]`` is ``fit(..., noise="estimate",
    noise_options={"starts": N})`` (the CLI a thin shell; the model here is a Python one, so fit
    is wrapped to use it), and its noise.json is written with EM's N starts."""
    import mocap_graph.fit as fit_module
    from mocap_graph.io.writers import write_trc
    from mocap_graph.priors import physical_priors
    from test_fit import _pelvis_knee

    m, x0, _, data = _pelvis_knee(150, noise_m=0.002, seed=2)
    real, seen = fit_module.fit, []

    def wrapped(model, trials, **kw):
        seen.append((kw["noise"], kw["noise_options"]))
        return real(m, data, priors=physical_priors(m, 0.01, x0=x0), estimate="none", noise=kw["noise"],
                    noise_options=kw["noise_options"])

    monkeypatch.setattr(fit_module, "fit", wrapped)
    trc = tmp_path / "walk.trc"
    write_trc(trc, data)
    model_file = tmp_path / "model.toml"
    model_file.write_text("# stands in: fit is wrapped\n")
    for flag, expect, options in (([], "given", None), (["--estimate-noise", "--noise-starts", "2"], "estimate",
                                                        {"starts": 2})):
        out = tmp_path / f"out_{expect}"
        assert main(["fit", str(model_file), str(trc), "--out", str(out), *flag]) == 0
        assert seen[-1] == (expect, options)
        assert (out / "noise.json").exists() == (expect == "estimate")
    assert "noise estimated by EM" in capsys.readouterr().out
    assert len(json.loads((tmp_path / "out_estimate" / "noise.json").read_text())["starts"]) == 2
    n_runs = len(seen)
    assert main(["fit", str(model_file), str(trc), "--noise-starts", "2", "--out", str(tmp_path / "y")]) == 2
    assert "--noise-starts 2 needs --estimate-noise" in capsys.readouterr().err and len(seen) == n_runs
    assert main(["fit", str(model_file), str(trc), "--estimate-noise", "--noise-starts", "0",
                 "--out", str(tmp_path / "z")]) == 2
    assert "starts must be an integer >= 1, got 0" in capsys.readouterr().err
    osim = tmp_path / "model.osim"  # --scale's own check wants an .osim; refused before it is read
    osim.write_text("<OpenSimDocument/>\n")
    assert main(["fit", str(osim), str(trc), "--estimate-noise", "--scale", "--out", str(tmp_path / "x")]) == 2
    assert "--estimate-noise is not available with --scale" in capsys.readouterr().err
