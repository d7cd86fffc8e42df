"""Where strong contacts, force chains and broken bonds lie in a test specimen (method.md stage
5: "where they lie relative to the piston or the shear band"; the paper's finding that fractures
and force chains concentrate in the area of action, limited by the force size and the side
boundaries).

A *zone* is a set of axis-aligned rectangles inside the *specimen* rectangle. For each kind of
item (all contacts between bodies, strong contacts, force-chain contacts, broken bonds, the
normal force) :func:`zone_shares` gives the fraction lying in the zone, by contact point (break
point for a bond), to compare with the zone's area fraction: a fraction above the area fraction
means the items concentrate in the zone. Two zones of the study's tests (:func:`specimen_zone`):

* CBR (``"piston"``): the rectangle under the piston face, the piston's width wide and
  ``piston_depth`` piston widths deep (default 1: the square under the piston, where a strip
  load's vertical stress stays above about half the applied pressure); the specimen is the
  mould's width from its bottom to the surface (the surcharge plates' level).
* biaxial (``"side_walls"``): two bands along the lateral walls, each ``wall_band`` of the
  specimen width wide (default 0.1); the specimen is the box between the four walls. What is
  not in the bands is the interior (1 - the fractions).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .chains import strong_contacts
from .coordination import contact_bodies
from .stress import _contact_points

__all__ = ["PISTON_DEPTH", "WALL_BAND", "Zone", "ZoneShares", "specimen_zone", "zone_shares",
           "in_zone"]

#: default depth of the CBR zone under the piston, in piston widths
PISTON_DEPTH = 1.0
#: default width of each biaxial side-wall band, as a fraction of the specimen width
WALL_BAND = 0.1


@dataclass(frozen=True)
class Zone:
    """A zone: ``kind`` (``"piston"``, ``"side_walls"``), its rectangles and the specimen's,
    each ``(x0, x1, y0, y1)`` in m, and its size (``width``: piston width or band width,
    ``depth``: zone depth or specimen height)."""

    kind: str
    rects: tuple[tuple[float, float, float, float], ...]
    specimen: tuple[float, float, float, float]
    width: float
    depth: float

    @property
    def area_fraction(self) -> float:
        """Zone area over specimen area (rectangles clipped to the specimen)."""
        sx0, sx1, sy0, sy1 = self.specimen
        total = (sx1 - sx0) * (sy1 - sy0)
        inside = sum(max(0.0, min(x1, sx1) - max(x0, sx0)) * max(0.0, min(y1, sy1) - max(y0, sy0))
                     for x0, x1, y0, y1 in self.rects)
        return inside / total if total > 0 else float("nan")


class ZoneShares(dict):
    """The zone measures, keyed as the ``gcrflow analyze`` attributes (``zone_*``)."""


def in_zone(zone: Zone, px: np.ndarray, py: np.ndarray) -> np.ndarray:
    """Mask of the points ``(px, py)`` inside any rectangle of ``zone`` (edges included)."""
    px, py = np.asarray(px, np.float64), np.asarray(py, np.float64)
    mask = np.zeros(px.shape, dtype=bool)
    for x0, x1, y0, y1 in zone.rects:
        mask |= (px >= x0) & (px <= x1) & (py >= y0) & (py <= y1)
    return mask


def _fraction(inside: np.ndarray, weight: np.ndarray | None = None) -> float:
    if inside.shape[0] == 0:
        return float("nan")
    if weight is None:
        return float(np.count_nonzero(inside) / inside.shape[0])
    total = float(weight.sum())
    return float(weight[inside].sum() / total) if total > 0 else float("nan")


def zone_shares(zone: Zone | None, x: np.ndarray, y: np.ndarray, radius: np.ndarray,
                contact_i: np.ndarray, contact_j: np.ndarray, fn: np.ndarray, nx: np.ndarray,
                ny: np.ndarray, clump: np.ndarray, *, contact_chain: np.ndarray | None = None,
                bond_broken: np.ndarray | None = None, break_x: np.ndarray | None = None,
                break_y: np.ndarray | None = None, cx: np.ndarray | None = None,
                cy: np.ndarray | None = None) -> ZoneShares:
    """The share of each item in ``zone`` (module notes), over the contacts between bodies (no
    wall or clump-internal contacts; strong: ``fn`` above their mean, as
    :func:`gcrflow.analysis.chains.strong_contacts`; chain: ``contact_chain >= 0`` of
    :func:`gcrflow.analysis.chains.force_chains`). NaN where a set is empty (no broken bond, no
    zone); ``zone_broken_bonds`` counts the broken bonds in the zone."""
    nan = float("nan")
    out = ZoneShares(zone_area_fraction=nan, zone_contact_fraction=nan, zone_strong_fraction=nan,
                     zone_chain_fraction=nan, zone_force_fraction=nan,
                     zone_broken_bond_fraction=nan, zone_broken_bonds=0, zone_width=nan,
                     zone_depth=nan)
    if zone is None:
        return out
    x, y = np.asarray(x, np.float64).ravel(), np.asarray(y, np.float64).ravel()
    fn = np.asarray(fn, np.float64).ravel()
    ci = np.asarray(contact_i, np.int64).ravel()
    _, _, is_wall, internal = contact_bodies(contact_i, contact_j, clump)
    pair = ~is_wall & ~internal
    px, py = _contact_points(x, y, radius, ci, np.asarray(nx, np.float64).ravel(),
                             np.asarray(ny, np.float64).ravel(), cx, cy)
    inside = in_zone(zone, px[pair], py[pair])
    strong = strong_contacts(fn[pair])
    out.update(zone_area_fraction=zone.area_fraction, zone_contact_fraction=_fraction(inside),
               zone_strong_fraction=_fraction(inside[strong]),
               zone_force_fraction=_fraction(inside, np.clip(fn[pair], 0.0, None)),
               zone_width=zone.width, zone_depth=zone.depth)
    if contact_chain is not None:
        chain = np.asarray(contact_chain).ravel()[pair] >= 0
        out["zone_chain_fraction"] = _fraction(inside[chain])
    if bond_broken is not None and break_x is not None and break_y is not None:
        broken = np.asarray(bond_broken).ravel() != 0
        b_in = in_zone(zone, np.asarray(break_x)[broken], np.asarray(break_y)[broken])
        out["zone_broken_bond_fraction"] = _fraction(b_in)
        out["zone_broken_bonds"] = int(np.count_nonzero(b_in))
    return out


def _segments(walls) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(walls.p0, np.float64).reshape(-1, 2), np.asarray(walls.p1,
                                                                       np.float64).reshape(-1, 2)


def specimen_zone(walls, attrs: dict, *, piston_depth: float = PISTON_DEPTH,
              wall_band: float = WALL_BAND) -> Zone | None:
    """The zone of a saved test state from its walls and attributes: a CBR state (attribute
    ``piston_width``, as ``gcrflow cbr`` writes) gives the ``"piston"`` zone, a biaxial state
    (attribute ``confining``) the ``"side_walls"`` zone; None for any other state or when the
    walls are not the test's (no piston face of that width, fewer than two lateral walls)."""
    if not piston_depth > 0:
        raise ValueError(f"piston_depth (--piston-depth) = {piston_depth!r}: must be > 0 "
                         "(piston widths)")
    if not 0 < wall_band < 0.5:
        raise ValueError(f"wall_band (--wall-band) = {wall_band!r}: must be in (0, 0.5) "
                         "(fraction of the specimen width)")
    p0, p1 = _segments(walls)
    if p0.shape[0] == 0:
        return None
    dx, dy = p1[:, 0] - p0[:, 0], p1[:, 1] - p0[:, 1]
    length = np.hypot(dx, dy)
    with np.errstate(invalid="ignore", divide="ignore"):
        ny_ = dx / length  # y component of the normal (dx, dy) rotated +90 deg
    vertical = np.abs(dx) <= 1e-9 * np.maximum(length, 1e-300)
    horizontal = np.abs(dy) <= 1e-9 * np.maximum(length, 1e-300)
    if not vertical.any():
        return None
    xs = p0[vertical, 0]
    xl, xr = float(xs.min()), float(xs.max())
    up = horizontal & (ny_ > 0)
    down = horizontal & (ny_ < 0)
    if not up.any() or not down.any() or xr <= xl:
        return None
    yb = float(p0[up, 1].min())
    if "piston_width" in attrs:
        width = float(np.asarray(attrs["piston_width"]).ravel()[0])
        face = np.flatnonzero(down & (np.abs(length - width) <= 1e-6 * max(width, 1e-12)))
        if face.size == 0:
            return None
        mid = 0.5 * (p0[face, 0] + p1[face, 0])
        k = int(face[np.argmin(np.abs(mid - 0.5 * (xl + xr)))])  # the centred one
        fx0, fx1 = sorted((float(p0[k, 0]), float(p1[k, 0])))
        fy = float(p0[k, 1])
        plates = np.flatnonzero(down & (np.arange(p0.shape[0]) != k))
        surface = float(np.mean(p0[plates, 1])) if plates.size else fy
        depth = piston_depth * width
        return Zone("piston", ((fx0, fx1, fy - depth, fy),), (xl, xr, yb, max(surface, fy)),
                    width, depth)
    if "confining" in attrs:
        yt = float(p0[down, 1].max())
        band = wall_band * (xr - xl)
        return Zone("side_walls", ((xl, xl + band, yb, yt), (xr - band, xr, yb, yt)),
                    (xl, xr, yb, yt), band, yt - yb)
    return None
