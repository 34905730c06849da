"""Figures show what they claim: linear map scale, optima visible, axes that fit the car."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hybridlap.studies.gear_opt import figures as gf
from hybridlap.studies.gear_opt import study as gs
from matplotlib.figure import Figure

import hybridlap
from hybridlap import physics as ph


@pytest.fixture
def saved(monkeypatch):
    """Keep every figure the study saves (the axes stay inspectable after close)."""
    figs: list[Figure] = []
    orig = Figure.savefig

    def keep(self, *a, **k):
        figs.append(self)
        return orig(self, *a, **k)

    monkeypatch.setattr(Figure, "savefig", keep)
    return figs


def test_traction_axis_ends_at_the_cars_top_speed(saved, tmp_path):
    veh = hybridlap.load_vehicle("paper")
    gf.fig_traction(tmp_path / "t.png", veh, [(1.0, 2.0, "ours"), (12.0, 2.0, "paper's")])
    [fig] = saved
    for ax, (fd, mr) in zip(fig.axes[:2], [(1.0, 2.0), (12.0, 2.0)], strict=True):
        vtop = gf.gearing_limits(veh, fd, mr)["v_top"]
        assert ax.get_xlim()[1] == pytest.approx(1.1 * vtop)
        assert ax.get_xlim()[1] < 1.2 * ph.top_speed(veh, fd, mr) + 1e-9


def test_legend_lists_only_lines_in_view(tmp_path):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1], label="in view")
    ax.plot([5, 6], [5, 6], label="off view")
    ax.axvline(0.5, label="vline in")
    ax.axvline(9.0, label="vline out")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    gf._legend_in_view(ax)
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    plt.close(fig)
    assert labels == ["in view", "vline in"]


def test_map_is_linear_and_marks_every_optimum(saved, tmp_path):
    from hybridlap.qss.optimize import RatioOptimum

    track = hybridlap.load_track("skidpad")
    veh = hybridlap.load_vehicle("paper")
    fds, mrs = np.array([1.0, 2.0, 4.0]), np.array([1.0, 2.0, 4.0])
    grid = hybridlap.qss.sweep(veh, track, fds, mrs)
    o = hybridlap.qss.optimize_ratios(veh, track, fds, mrs, grid)
    ext = RatioOptimum(True, 1.5, 1.5, o.lap_time - 0.01)
    cases = [gs.Case(track, mode, grid, o, extended=ext) for mode in ("paper", "flying")]
    study = gs.Study(veh, {"hybrid": veh}, [track], fds, mrs, cases, True)
    gf.fig_map(tmp_path / "m.png", study)
    [fig] = saved
    meshes = [c for ax in fig.axes for c in ax.collections if hasattr(c, "get_array")
              and c.get_array() is not None and c.norm is not None and c.get_clim()[0] == 0]
    assert meshes and all(type(m.norm).__name__ == "Normalize" for m in meshes)
    assert all(m.get_clim() == (0.0, gf.MAP_CLIP_PCT) for m in meshes)
    for ax in fig.axes:
        if not ax.get_title():
            continue  # a colorbar
        (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
        for x, y in [(o.final_drive, o.motor_ratio), (ext.final_drive, ext.motor_ratio)]:
            assert x0 < x < x1 and y0 < y < y1, (ax.get_title(), x, y)
        texts = [t.get_text() for t in ax.get_legend().get_texts()]
        assert any("refined" in s for s in texts) and any("below" in s for s in texts)
    assert math.isfinite(o.lap_time)
