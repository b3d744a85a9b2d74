"""notebooks/gait_vs_opensim.ipynb runs headless and shows what the issue expects: our hip, knee
and ankle flexion correlate with OpenSim's inverse kinematics (>= 0.95) and our marker
residuals are lower than OpenSim's."""

from __future__ import annotations

import re
from pathlib import Path

import pytest


def test_gait_vs_opensim_notebook_executes(data_dir):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    pytest.importorskip("opensim")
    path = Path(__file__).resolve().parents[1] / "notebooks" / "gait_vs_opensim.ipynb"
    nb = nbformat.read(str(path), as_version=4)
    nbclient.NotebookClient(nb, timeout=900, kernel_name="python3",
                            resources={"metadata": {"path": str(path.parent)}}).execute()
    text = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []))
    corr = float(re.search(r"MIN_CORRELATION (\S+)", text).group(1))
    assert corr >= 0.95, text
    m = re.search(r"OURS_RMS_MM (\S+) OPENSIM_RMS_MM (\S+)", text)
    ours, theirs = float(m.group(1)), float(m.group(2))
    assert 0 < ours < theirs, text
    for name in ("hip_flexion_r", "knee_angle_l", "ankle_angle_r"):
        assert name in text
    assert "wall time: ours" in text
