"""The benchmark suite runs end to end (``bench/run.py --quick``) and writes the expected rows.

No timing assertions: speed is measured by the benchmark, not by tests.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def quick_report(data_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("bench") / "bench.json"
    proc = subprocess.run([sys.executable, str(ROOT / "bench" / "run.py"), "--quick", "--out", str(out)],
                          capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(out.read_text()), out


def _positive(x) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x) and x > 0


def test_every_case_ran(quick_report):
    report, _ = quick_report
    rows = report["results"]
    got = {(r["problem"], r["estimator"]) for r in rows}
    for problem in ("hand_quick_200", "hand_sim_300", "gait_sim_100"):
        for est in ("ekf", "gn", "incremental", "smoother"):
            assert (problem, est) in got, f"missing row {problem} / {est}"
    assert {("example1", "ekf"), ("example1", "gn")} <= got
    for r in rows:
        assert "error" not in r, f"{r['problem']} / {r['estimator']} failed: {r.get('error')}"
        for key in ("seconds", "frames_per_second", "ms_per_frame", "peak_rss_mb", "frames"):
            assert _positive(r[key]), f"{r['problem']} / {r['estimator']}: {key} = {r[key]!r}"
        assert len(r["runs"]) == report["settings"]["repeats"]
        if r["estimator"] == "incremental":
            assert _positive(r["first_ms_per_frame"]) and _positive(r["last_ms_per_frame"])
        if r["estimator"] == "smoother":
            assert set(r["timings"]) >= {"init", "solve", "marginals"}
            assert r["iterations"] >= 1


def test_machine_reference_and_peers(quick_report):
    report, out = quick_report
    m = report["machine"]
    for key in ("cpu_model", "usable_cpus", "ram_gb", "python", "numpy", "numba", "gtsam"):
        assert m.get(key), f"machine.{key} missing"
    oct_rows = {(o["problem"], o["estimator"]): o["seconds"] for o in report["octave_reference"]}
    assert oct_rows[("hand", "gn")] == 160.0 and oct_rows[("hand", "ekf")] == 47.0
    peers = report["peers"]
    assert peers is not None
    # either the peers ran, or each (or the whole comparison) says why it was skipped
    if "skipped" not in peers:
        assert peers["results"]
        for r in peers["results"]:
            assert "skipped" in r or _positive(r["frames_per_second"])
    assert report["acceptance"], "acceptance checks missing"
    assert out.with_suffix(".md").read_text().count("|") > 20
