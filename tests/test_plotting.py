"""Figures: the right panels, the data actually drawn, files written."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("matplotlib")

import mocap_graph as mg  # noqa: E402
from mocap_graph.plotting import plot_filter_vs_smoother, plot_states  # noqa: E402


@pytest.fixture(scope="module")
def arm_run():
    arm, sim, pr = mg.simulate_three_link(120, seed=2)
    f = mg.gauss_newton_filter(arm.model, sim.Y, pr)
    s = mg.smooth(arm.model, sim.Y, pr).estimate
    return arm.model, sim, f, s


def test_plot_states_draws_each_entry_and_estimate(arm_run, tmp_path):
    m, sim, f, s = arm_run
    names = ["upper_arm.angle", "base.offset.x"]
    out = tmp_path / "states.png"
    fig = plot_states({"filter": f, "smoother": s}, names=names, truth=sim.X_true, path=out)
    axes = [a for a in fig.axes if a.lines]
    assert len(axes) == 2
    for ax, name in zip(axes, names):
        assert name in ax.get_title()
        ys = [ln.get_ydata() for ln in ax.lines]
        # the smoother's line is its estimate of that entry (angles drawn in degrees)
        i = m.state_index(name)
        scale = np.degrees(1.0) if m.state_spatial[i] == 2 else 1.0
        assert any(np.allclose(y, s.X[:, i] * scale) for y in ys)
        assert any(np.allclose(y, sim.X_true[:, i] * scale) for y in ys)
    assert out.stat().st_size > 10_000


def test_plot_filter_vs_smoother_writes_file(arm_run, tmp_path):
    m, sim, f, s = arm_run
    out = tmp_path / "fvs.png"
    fig = plot_filter_vs_smoother(f, s, truth=sim.X_true, path=out)
    assert len([a for a in fig.axes if a.lines]) >= 3
    assert out.stat().st_size > 10_000
