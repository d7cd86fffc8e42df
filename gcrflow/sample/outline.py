"""Random irregular grain outlines and the plane geometry the clumps stage needs.

An outline is a star-shaped simple polygon (``(n, 2)`` array of vertices, counter-clockwise)
built by :func:`random_outline`: ``n`` vertices at jittered, sorted polar angles around the
origin, radial distances ``1 + angularity * U(-1, 1)`` (radial roughness: 0 gives a regular
polygon, 0.3 a markedly angular grain), stretched by ``elongation`` along x. Its size is the
**minor Feret width** (:func:`feret`, the smallest distance between two parallel lines that
enclose it: the narrowest slot, i.e. the smallest sieve opening the grain passes in 2D), its
aspect ratio the major Feret diameter over that width, and its long axis the major principal
axis of its second moment of area (:func:`polygon_moments`).

Orientations are axial (an axis at theta and theta + 180 deg is one axis): uniform, or
``theta = theta0 + phi / 2`` with ``phi`` von Mises(0, kappa), whose orientation anisotropy
``a = 2 <cos 2 (theta - theta0)>`` is ``2 I1(kappa) / I0(kappa)``
(:func:`expected_orientation_a`).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "disk_union_feret",
    "draw_orientations",
    "expected_orientation_a",
    "feret",
    "points_in_polygon",
    "polygon_moments",
    "polygons_overlap",
    "random_outline",
    "rotate",
]


def random_outline(rng: np.random.Generator, vertices: int, elongation: float,
                   angularity: float) -> np.ndarray:
    """A random star-shaped polygon with ``vertices`` corners, stretched ``elongation`` times
    along x, radial roughness ``angularity`` (0 <= angularity < 1); centred on its centroid,
    counter-clockwise, unscaled (radius about 1)."""
    n = int(vertices)
    step = 2.0 * np.pi / n
    theta = step * (np.arange(n) + rng.uniform(-0.35, 0.35, n)) + rng.uniform(0, step)
    theta = np.sort(theta)
    rad = 1.0 + angularity * rng.uniform(-1.0, 1.0, n)
    poly = np.column_stack([elongation * rad * np.cos(theta), rad * np.sin(theta)])
    _, cx, cy, _ = polygon_moments(poly)
    return poly - [cx, cy]


def rotate(poly: np.ndarray, angle: float) -> np.ndarray:
    """``poly`` rotated counter-clockwise by ``angle`` (rad) about the origin."""
    c, s = np.cos(angle), np.sin(angle)
    return poly @ np.array([[c, s], [-s, c]])


def polygon_moments(poly: np.ndarray) -> tuple[float, float, float, float]:
    """Area, centroid (x, y) and the direction (rad, [0, pi)) of the major principal axis of
    the second moment of area of a simple polygon (exact, Green's theorem)."""
    x, y = poly[:, 0], poly[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    area = 0.5 * cross.sum()
    cx = ((x + xn) * cross).sum() / (6.0 * area)
    cy = ((y + yn) * cross).sum() / (6.0 * area)
    ixx = ((x * x + x * xn + xn * xn) * cross).sum() / 12.0 - area * cx * cx
    iyy = ((y * y + y * yn + yn * yn) * cross).sum() / 12.0 - area * cy * cy
    ixy = ((x * yn + 2 * x * y + 2 * xn * yn + xn * y) * cross).sum() / 24.0 - area * cx * cy
    axis = np.mod(0.5 * np.arctan2(2.0 * ixy, ixx - iyy), np.pi)
    return float(area), float(cx), float(cy), float(axis)


def _hull(points: np.ndarray) -> np.ndarray:
    """Convex hull (Andrew's monotone chain), counter-clockwise, no repeated end point."""
    pts = np.unique(points, axis=0)
    if pts.shape[0] < 3:
        return pts

    def half(seq):
        out: list[np.ndarray] = []
        for p in seq:
            while len(out) >= 2 and ((out[-1][0] - out[-2][0]) * (p[1] - out[-2][1])
                                     - (out[-1][1] - out[-2][1]) * (p[0] - out[-2][0])) <= 0:
                out.pop()
            out.append(p)
        return out[:-1]

    return np.array(half(pts) + half(pts[::-1]))


def feret(poly: np.ndarray) -> tuple[float, float]:
    """Minor Feret width and major Feret diameter of a polygon (exact: the width is smallest
    with a side of the convex hull flush on one of the two lines)."""
    hull = _hull(poly)
    edge = np.roll(hull, -1, axis=0) - hull
    normal = np.column_stack([-edge[:, 1], edge[:, 0]]) / np.hypot(*edge.T)[:, None]
    # distance of every hull vertex from each edge's line: the width across that edge
    dist = np.einsum("ekd,ed->ek", hull[None, :, :] - hull[:, None, :], normal)
    width = float(np.abs(dist).max(axis=1).min())
    diff = hull[:, None, :] - hull[None, :, :]
    length = float(np.sqrt((diff**2).sum(-1)).max())
    return width, length


def disk_union_feret(x: np.ndarray, y: np.ndarray, radius: np.ndarray,
                     directions: int = 1800) -> float:
    """Minor Feret width of a union of disks: the smallest over ``directions`` directions
    in [0, pi) of ``max(c.u + r) - min(c.u - r)`` (accurate to about 1e-6 of the length
    for 1800 directions)."""
    t = np.linspace(0.0, np.pi, directions, endpoint=False)
    proj = np.outer(x, np.cos(t)) + np.outer(y, np.sin(t))
    r = np.asarray(radius)[:, None]
    return float(((proj + r).max(axis=0) - (proj - r).min(axis=0)).min())


def points_in_polygon(px: np.ndarray, py: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Boolean mask of the points inside a simple polygon (even-odd rule, vectorised over
    points and edges)."""
    x0, y0 = poly[:, 0], poly[:, 1]
    x1, y1 = np.roll(x0, -1), np.roll(y0, -1)
    px = np.asarray(px, np.float64)[:, None]
    py = np.asarray(py, np.float64)[:, None]
    straddle = (y0 > py) != (y1 > py)
    with np.errstate(divide="ignore", invalid="ignore"):
        xcross = x0 + (py - y0) * (x1 - x0) / (y1 - y0)
    return np.count_nonzero(straddle & (px < xcross), axis=1) % 2 == 1


def polygons_overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two simple polygons overlap: an edge of one crosses an edge of the other, or
    one holds a vertex of the other."""
    a0, a1 = a, np.roll(a, -1, axis=0)
    b0, b1 = b, np.roll(b, -1, axis=0)

    def orient(p, q, r):  # sign of (q - p) x (r - p), broadcast over edges
        return np.sign((q[..., 0] - p[..., 0]) * (r[..., 1] - p[..., 1])
                       - (q[..., 1] - p[..., 1]) * (r[..., 0] - p[..., 0]))

    A0, A1 = a0[:, None, :], a1[:, None, :]
    B0, B1 = b0[None, :, :], b1[None, :, :]
    cross = ((orient(A0, A1, B0) * orient(A0, A1, B1) < 0)
             & (orient(B0, B1, A0) * orient(B0, B1, A1) < 0))
    if cross.any():
        return True
    return bool(points_in_polygon(a[:1, 0], a[:1, 1], b)[0]
                or points_in_polygon(b[:1, 0], b[:1, 1], a)[0])


def draw_orientations(rng: np.random.Generator, n: int, distribution: str, direction: float,
                      concentration: float) -> np.ndarray:
    """``n`` long-axis angles (rad, [0, pi)): ``uniform``, or ``von_mises`` about
    ``direction`` (rad) with ``concentration`` kappa on the doubled angle."""
    if distribution == "uniform":
        return rng.uniform(0.0, np.pi, n)
    if distribution == "von_mises":
        return np.mod(direction + 0.5 * rng.vonmises(0.0, concentration, n), np.pi)
    raise ValueError(f"orientation distribution {distribution!r}: expected uniform or von_mises")


def expected_orientation_a(distribution: str, concentration: float) -> float:
    """Expected orientation anisotropy ``a = 2 <cos 2 (theta - theta0)>`` of
    :func:`draw_orientations`: 0 for ``uniform``, ``2 I1(kappa) / I0(kappa)`` for
    ``von_mises`` (periodic trapezoidal rule on ``exp(kappa (cos phi - 1))``, exact to
    round-off with 4096 points for kappa up to 1e3)."""
    if distribution == "uniform" or concentration == 0:
        return 0.0
    phi = np.linspace(-np.pi, np.pi, 4096, endpoint=False)
    w = np.exp(concentration * (np.cos(phi) - 1.0))
    return float(2.0 * np.sum(np.cos(phi) * w) / np.sum(w))
