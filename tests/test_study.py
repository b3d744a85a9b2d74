"""Whole studies (mocap_graph.study): manifest errors, serial vs a real dask.distributed local
cluster bit for bit, contained failures, a killed worker, resume."""

from __future__ import annotations

import os
import shutil
import threading
from pathlib import Path

import numpy as np
import pytest

from mocap_graph.errors import FileFormatError, OptionError
from mocap_graph.study import COLUMNS, read_manifest, run_study, write_synthetic_study


@pytest.fixture(scope="module")
def study(tmp_path_factory) -> Path:
    return write_synthetic_study(tmp_path_factory.mktemp("study"), n_subjects=6, n_trials=3, frames=150, seed=3)


@pytest.fixture(scope="module")
def serial(study, tmp_path_factory):
    out = tmp_path_factory.mktemp("serial")
    return run_study(study, out, client="serial", report=True)


async def _die() -> None:
    """Run on a worker's event loop: the worker process dies at once (as if killed)."""
    os._exit(1)


def _npz(path: Path) -> dict[str, np.ndarray]:
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def test_serial_study_writes_every_output(serial, study):
    man = read_manifest(study)
    assert [s.subject for s in man.subjects] == [f"S{i:02d}" for i in range(1, 7)]
    assert serial.failed == () and serial.skipped == ()
    assert len(serial.rows) == 18 and all(r["status"] == "ok" for r in serial.rows)
    assert set(serial.rows[0]) == set(COLUMNS)
    for s in man.subjects:
        d = serial.out / "subjects" / s.subject
        for k in (1, 2, 3):
            for suffix in (".mot", "_stderr.sto", "_stderr.csv", "_markers.trc"):
                assert (d / f"trial{k}{suffix}").is_file()
        for f in ("calibration.csv", "calibration.json", "fit.npz", "task.json", "summary.txt"):
            assert (d / f).is_file()
    for f in ("study.csv", "study.parquet", "summary.html", "summary.png"):
        assert (serial.out / f).is_file()
    # the fit is good: 1 mm marker noise -> residual RMS about 1.4 mm (3D) on every marker, the
    # upper-arm markers (placed 5 mm off in the model files) included: the calibration found them
    worst = np.array(serial.column("rms_max_mm"), float)
    assert np.all(worst < 2.5) and np.all(np.array(serial.column("rms_median_mm"), float) > 0.5)
    assert all(serial.column("converged"))
    import pyarrow.parquet as pq

    t = pq.read_table(serial.out / "study.parquet")
    assert t.column_names == list(COLUMNS) and t.num_rows == 18


def test_rerun_does_no_work_and_a_changed_input_reruns(serial, study, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(serial.out, out)
    again = run_study(study, out, client="serial")
    assert again.ran == () and set(again.skipped) == {f"S{i:02d}" for i in range(1, 7)}
    assert again.rows == serial.rows
    # change one sample of one trial of S02 (a copy of the study): only S02 runs again
    work = tmp_path / "copy"
    shutil.copytree(study.parent, work)
    trc = work / "S02" / "trial1.trc"
    lines = trc.read_text(encoding="utf-8").splitlines()
    fields = lines[-1].split("\t")
    fields[2] = repr(float(fields[2]) + 0.5)
    lines[-1] = "\t".join(fields)
    trc.write_text("\n".join(lines) + "\n", encoding="utf-8")
    third = run_study(work / "study.toml", out, client="serial")
    assert third.ran == ("S02",) and len(third.skipped) == 5


def test_local_cluster_same_bits_contained_failures_and_a_killed_worker(serial, study, tmp_path):
    import distributed
    work = tmp_path / "study"
    shutil.copytree(study.parent, work)
    # S04's second trial is corrupt (a cut-off TRC)
    bad = work / "S04" / "trial2.trc"
    bad.write_bytes(bad.read_bytes()[: len(bad.read_bytes()) // 2])
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                       dashboard_address=None, env={"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"})
    client = distributed.Client(cluster)
    try:
        # S05 raises inside the worker: its model path makes fit() raise an internal error
        target = str((work / "S05" / "model.toml").resolve())

        def sabotage(target=target):
            import mocap_graph.fit as F

            real = F.fit

            def broken(model, *a, **k):
                if str(model) == target:
                    raise RuntimeError("deliberate failure inside the worker")
                return real(model, *a, **k)

            F.fit = broken

        client.run(sabotage)
        res = run_study(work / "study.toml", tmp_path / "dask", client=client, retries=1)
        by = {r["subject"]: r for r in res.rows if r["status"] != "ok"}
        assert set(res.failed) == {"S04", "S05"}
        assert "trial2.trc" in by["S04"]["error"] and "FileFormatError" in by["S04"]["error"]
        assert "deliberate failure" in by["S05"]["error"]
        ok = [s for s in (f"S{i:02d}" for i in range(1, 7)) if s not in ("S04", "S05")]
        for s in ok:
            a = _npz(tmp_path / "dask" / "subjects" / s / "fit.npz")
            b = _npz(serial.out / "subjects" / s / "fit.npz")
            assert a.keys() == b.keys()
            for k in a:
                assert np.array_equal(a[k], b[k], equal_nan=a[k].dtype.kind == "f"), (s, k)
            for f in ("trial1.mot", "calibration.csv"):
                assert (tmp_path / "dask" / "subjects" / s / f).read_bytes() == (serial.out / "subjects" / s / f).read_bytes()
        assert not (tmp_path / "dask" / "subjects" / "S05").exists()

        # a worker killed while the study runs: the study still completes, same numbers
        client.restart()
        killed = threading.Event()

        def kill_one(msg: str) -> None:
            if killed.is_set() or not msg.startswith("["):
                return
            busy = [w for w, tasks in client.processing().items() if tasks]
            if busy:
                killed.set()
                client.run(_die, workers=busy[:1], wait=False)

        res2 = run_study(study, tmp_path / "dask2", client=client, retries=2, progress=kill_one)
        assert killed.is_set()
        assert res2.failed == () and len(res2.rows) == 18
        for s in (f"S{i:02d}" for i in range(1, 7)):
            a = _npz(tmp_path / "dask2" / "subjects" / s / "fit.npz")
            b = _npz(serial.out / "subjects" / s / "fit.npz")
            for k in a:
                assert np.array_equal(a[k], b[k], equal_nan=a[k].dtype.kind == "f"), (s, k)
    finally:
        client.close()
        cluster.close()


def test_manifest_errors_name_file_line_and_subject(tmp_path, study):
    def bad(text: str) -> str:
        p = tmp_path / "m.toml"
        p.write_text(text, encoding="utf-8")
        with pytest.raises(FileFormatError) as e:
            read_manifest(p)
        return str(e.value)

    trial = (study.parent / "S01" / "trial1.trc").as_posix()
    model = (study.parent / "S01" / "model.toml").as_posix()
    assert "no [[subject]]" in bad("[study]\nname='x'\n")
    msg = bad(f'[[subject]]\nid = "A"\nmodel = "{model}"\n')
    assert "'trials' is required" in msg and "subject 'A'" in msg and "line 2" in msg
    msg = bad(f'[[subject]]\nid = "A"\nmodel = "{model}"\ntrials = ["{trial}"]\n[[subject]]\nid = "A"\nmodel = "{model}"\ntrials = ["{trial}"]\n')
    assert "duplicate subject id" in msg
    msg = bad(f'[[subject]]\nid = "A"\nmodel = "{model}"\ntrials = ["nope.trc"]\n')
    assert "'nope.trc' does not exist" in msg and "line 4" in msg
    msg = bad(f'[defaults]\nsmoothness = 3\n[[subject]]\nid = "A"\nmodel = "{model}"\ntrials = ["{trial}"]\n')
    assert "unknown option 'smoothness'" in msg and "line 2" in msg
    msg = bad(f'[[subject]]\nid = "A"\nmodel = "{model}"\ntrial = ["{trial}"]\n')
    assert "unknown key 'trial'" in msg
    assert "not valid TOML" in bad("[[subject]\n")
    with pytest.raises(OptionError, match="retries"):
        run_study(study, tmp_path / "o", client="serial", retries=-1)


def test_cli_batch_runs_resumes_and_reports_bad_manifests(tmp_path):
    import subprocess
    import sys

    exe = Path(sys.executable).parent / "mocap-graph"
    found = str(exe) if exe.exists() else shutil.which("mocap-graph")
    assert found, "the mocap-graph console script is not installed"
    man = write_synthetic_study(tmp_path / "s", n_subjects=2, n_trials=1, frames=60, seed=5)

    def run(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([found, "batch", *args], capture_output=True, text=True, timeout=900)

    r = run(str(man), "--out", str(tmp_path / "o"), "--serial")
    assert r.returncode == 0, r.stderr
    assert "2 trials: 2 ok, 0 failed; ran 2, skipped 0" in r.stdout
    assert (tmp_path / "o" / "study.csv").read_text(encoding="utf-8").startswith(",".join(COLUMNS))
    r = run(str(man), "--out", str(tmp_path / "o"), "--serial")
    assert r.returncode == 0 and "ran 0, skipped 2" in r.stdout
    bad = tmp_path / "bad.toml"
    bad.write_text('[[subject]]\nid = "A"\nmodel = "missing.toml"\ntrials = ["t.trc"]\n', encoding="utf-8")
    r = run(str(bad), "--out", str(tmp_path / "o2"), "--serial")
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and "bad.toml, line 3" in lines[0]
    assert not (tmp_path / "o2").exists()  # checked before any work
