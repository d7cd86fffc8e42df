"""Figures: built on an Agg canvas, returned as Figure objects, content as requested."""

from __future__ import annotations

import io

import numpy as np
import pytest
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure

from gcrflow.analysis import contact_normal_rose, force_chain_map, rose_diagram


def test_rose_diagram_bars_and_fit(sample_axial):
    rng = np.random.default_rng(2)
    th = sample_axial(rng, 2000, 0.3, 45.0)
    centres, pdf = contact_normal_rose(np.cos(th), np.sin(th))
    fig = rose_diagram(centres, pdf, a=0.3, theta_deg=45.0, title="E")
    assert isinstance(fig, Figure)
    ax = fig.axes[0]
    assert ax.name == "polar"
    assert len(ax.patches) == 36
    np.testing.assert_allclose(sorted(p.get_height() for p in ax.patches), np.sort(pdf))
    (line,) = ax.get_lines()
    assert line.get_ydata().max() == pytest.approx(1.3 / (2 * np.pi))
    fig.savefig(io.BytesIO(), format="png")  # renders without a display
    assert len(rose_diagram(centres, pdf).axes[0].get_lines()) == 0


def test_force_chain_map_widths_and_broken_bonds():
    x = np.array([0.0, 1.0, 2.0, 1.0])
    y = np.array([0.0, 0.0, 0.0, 1.0])
    r = np.full(4, 0.5)
    ci = np.array([0, 1, 1, 3, 0])
    cj = np.array([1, 2, 3, -1, -2])  # two wall contacts
    fn = np.array([4.0, 1.0, 2.0, 1.0, 0.0])  # the last one carries no force: not drawn
    nx = np.array([1.0, 1.0, 0.0, 0.0, -1.0])
    ny = np.array([0.0, 0.0, 1.0, 1.0, 0.0])
    fig = force_chain_map(x, y, ci, cj, fn, radius=r, nx=nx, ny=ny,
                          broken_x=[0.5, 1.5], broken_y=[0.0, 0.0], max_linewidth=4.0)
    ax = fig.axes[0]
    (lines,) = [c for c in ax.collections if isinstance(c, LineCollection)]
    segs = lines.get_segments()
    assert len(segs) == 4
    np.testing.assert_allclose(lines.get_linewidths(), [4.0, 1.0, 2.0, 1.0])
    np.testing.assert_allclose(segs[3], [[1.0, 1.0], [1.0, 1.5]])  # wall: centre to surface
    colors = lines.get_colors()
    assert colors[0][0] == pytest.approx(0.6) and colors[1][0] == pytest.approx(0.55)
    (marks,) = ax.get_lines()
    assert len(marks.get_xdata()) == 2 and marks.get_marker() == "x"
    fig.savefig(io.BytesIO(), format="png")


def test_force_chain_map_periodic_segment():
    x = np.array([0.1, 0.9])
    y = np.array([0.5, 0.5])
    fig = force_chain_map(x, y, np.array([0]), np.array([1]), np.array([1.0]),
                          period=(1.0, None))
    (lines,) = [c for c in fig.axes[0].collections if isinstance(c, LineCollection)]
    np.testing.assert_allclose(lines.get_segments()[0], [[0.1, 0.5], [-0.1, 0.5]])
