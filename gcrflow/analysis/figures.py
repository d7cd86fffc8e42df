"""Figures of the meso-analysis: rose diagrams and force-chain maps.

Each function builds a :class:`matplotlib.figure.Figure` on an Agg canvas (no pyplot, no GUI,
no global backend switch) and returns it; saving is the caller's business (``fig.savefig``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import EllipseCollection, LineCollection
from matplotlib.figure import Figure

from .chains import strong_contacts
from .coordination import _free_if_none, contact_bodies
from .stress import Period, _contact_points, minimum_image

__all__ = ["rose_diagram", "force_chain_map"]


def _new_figure(figsize: tuple[float, float]) -> Figure:
    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    return fig


def rose_diagram(
    bin_center_deg: np.ndarray,
    values: np.ndarray,
    *,
    a: float | None = None,
    theta_deg: float | None = None,
    scale: float = 1.0 / (2.0 * np.pi),
    title: str | None = None,
    label: str = "E(theta) (1/rad)",
) -> Figure:
    """Polar bar chart of a rose (e.g. ``contact_normal_pdf``) with the fitted curve.

    With ``a`` and ``theta_deg`` the curve ``scale [1 + a cos 2 (theta - theta_a)]`` is drawn
    over the bars; the default scale is the normalisation 1 / 2 pi of a probability density
    (use f0 for a mean-force rose). Bars are the bin values (NaN bins are left empty).
    """
    centres = np.radians(np.asarray(bin_center_deg, np.float64).ravel())
    vals = np.nan_to_num(np.asarray(values, np.float64).ravel(), nan=0.0)
    width = 2.0 * np.pi / max(centres.shape[0], 1)
    fig = _new_figure((4.5, 4.5))
    ax = fig.add_subplot(projection="polar")
    ax.bar(centres, vals, width=width, bottom=0.0, color="tab:blue", alpha=0.55,
           edgecolor="k", linewidth=0.5, label=label)
    if a is not None and theta_deg is not None:
        th = np.linspace(0.0, 2.0 * np.pi, 361)
        curve = scale * (1.0 + a * np.cos(2.0 * (th - np.radians(theta_deg))))
        ax.plot(th, curve, color="tab:red", lw=1.5,
                label=f"fit a = {a:.3f}, theta = {theta_deg:.1f} deg")
    ax.legend(loc="lower left", bbox_to_anchor=(-0.1, -0.18), fontsize=8, frameon=False)
    if title:
        ax.set_title(title)
    return fig


def force_chain_map(
    x: np.ndarray,
    y: np.ndarray,
    contact_i: np.ndarray,
    contact_j: np.ndarray,
    fn: np.ndarray,
    *,
    radius: np.ndarray | None = None,
    clump: np.ndarray | None = None,
    nx: np.ndarray | None = None,
    ny: np.ndarray | None = None,
    strong: np.ndarray | None = None,
    broken_x: np.ndarray | None = None,
    broken_y: np.ndarray | None = None,
    period: Period = None,
    max_linewidth: float = 4.0,
    title: str | None = None,
    zone_rects: Sequence[tuple[float, float, float, float]] = (),
) -> Figure:
    """Map of contact forces: segments between disk centres, line width proportional to fn.

    Strong contacts (``strong``, default :func:`~gcrflow.analysis.chains.strong_contacts` of
    the contacts between bodies: fn > mean) are drawn dark red, weak ones grey;
    compressive forces only (fn <= 0 is not drawn). Clump-internal contacts are skipped. Wall
    contacts are drawn from the centre to the disk surface when ``radius``, ``nx``, ``ny`` are
    given. Disks are outlined when ``radius`` is given; broken bonds are marked with black
    crosses at (``broken_x``, ``broken_y``). Segments across a periodic boundary are drawn with
    their minimum-image length from disk i. The segment collection is ``fig.axes[0].collections``
    entry labelled ``"contacts"``. ``zone_rects`` (``(x0, x1, y0, y1)`` each, m; the zone of
    :mod:`gcrflow.analysis.zones`) are outlined dashed blue.
    """
    x = np.asarray(x, np.float64).ravel()
    y = np.asarray(y, np.float64).ravel()
    ci = np.asarray(contact_i, np.int64).ravel()
    cj = np.asarray(contact_j, np.int64).ravel()
    fna = np.asarray(fn, np.float64).ravel()
    _, _, is_wall, internal = contact_bodies(ci, cj, _free_if_none(clump, x.shape[0]))
    if strong is None:
        pair = ~is_wall & ~internal
        strong = np.zeros(ci.shape[0], dtype=bool)
        strong[pair] = strong_contacts(fna[pair])
    strong = np.asarray(strong, dtype=bool).ravel()
    x1 = np.full(ci.shape[0], np.nan)
    y1 = np.full(ci.shape[0], np.nan)
    p = ~is_wall
    dx, dy = minimum_image(x[cj[p]] - x[ci[p]], y[cj[p]] - y[ci[p]], period)
    x1[p], y1[p] = x[ci[p]] + dx, y[ci[p]] + dy
    if radius is not None and nx is not None and ny is not None:
        w = is_wall
        px, py = _contact_points(x, y, radius, ci[w], np.asarray(nx, np.float64).ravel()[w],
                                 np.asarray(ny, np.float64).ravel()[w], None, None)
        x1[w], y1[w] = px, py
    draw = ~internal & np.isfinite(x1) & (fna > 0)
    fmax = fna[draw].max() if draw.any() else 1.0
    segs = np.stack([np.stack([x[ci[draw]], y[ci[draw]]], 1), np.stack([x1[draw], y1[draw]], 1)], 1)
    widths = max_linewidth * fna[draw] / fmax
    colors = np.where(strong[draw][:, None], [[0.6, 0.0, 0.0, 1.0]], [[0.55, 0.55, 0.55, 0.9]])

    fig = _new_figure((6.0, 6.0))
    ax = fig.add_subplot()
    if radius is not None:
        d = 2.0 * np.asarray(radius, np.float64).ravel()
        ax.add_collection(EllipseCollection(
            d, d, np.zeros_like(d), units="xy", offsets=np.stack([x, y], 1),
            offset_transform=ax.transData, facecolors="none", edgecolors="0.75", linewidths=0.4,
        ))
    lines = LineCollection(segs, linewidths=widths, colors=colors, label="contacts",
                           capstyle="round")
    ax.add_collection(lines)
    if broken_x is not None and broken_y is not None and np.size(broken_x):
        ax.plot(np.ravel(broken_x), np.ravel(broken_y), "x", color="k", ms=5, mew=1.2,
                label="broken bonds")
    for k, (zx0, zx1, zy0, zy1) in enumerate(zone_rects):
        ax.plot([zx0, zx1, zx1, zx0, zx0], [zy0, zy0, zy1, zy1, zy0], "--", color="tab:blue",
                lw=1.2, label="zone" if k == 0 else None)
    ax.set_aspect("equal")
    if x.shape[0]:
        px = np.concatenate([x, segs[:, 1, 0]])
        py = np.concatenate([y, segs[:, 1, 1]])
        span = max(float(np.ptp(px)), float(np.ptp(py)))
        pad = float(np.max(radius)) if radius is not None else 0.05 * span
        pad = pad if pad > 0 else 1.0
        ax.set_xlim(px.min() - pad, px.max() + pad)
        ax.set_ylim(py.min() - pad, py.max() + pad)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    if title:
        ax.set_title(title)
    return fig
