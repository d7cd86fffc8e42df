"""Love-Weber stress from contact forces (method.md, stage 5), compression positive.

    sigma_ab = (1 / A) sum_c F_a l_b

over the contacts between bodies, with F = fn n + ft t the force exerted by i on j (see
:mod:`gcrflow.analysis.forces`) and l the branch vector from the centre of i's body to the centre
of j's body. For a free disk the centre is its own; for a clump it is the area-weighted mean of its
member disks' centres (overlaps counted twice). The choice of a body's reference point does not
change the sum when the body is in force equilibrium. Contacts inside one clump are internal
forces of a rigid body and are left out.

Wall contacts (``contact_j = -1 - wall``) have no second body: their term is F (l = x_c - c_i),
with F = fn n + ft t the force of the particle on the wall (n from the particle to the wall) and
x_c the contact point. Pass the contact points as ``cx``, ``cy`` (m, one per contact; only wall
contacts use them here); without them x_c = x_i + r_i n is taken (the disk surface, exact up to
half the overlap). With wall contacts included, the stress is the average stress in the particle
assembly; in equilibrium it equals the stress the walls apply, measured over the same area.

Periodic directions: ``period = (Lx, Ly)`` with ``None`` (or 0) for a direction that is not
periodic applies the minimum image to branch vectors, so contacts across the boundary count with
their true length.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .coordination import body_ids, contact_bodies

__all__ = [
    "PrincipalStress",
    "minimum_image",
    "body_centres",
    "contact_forces",
    "love_weber_stress",
    "body_stress",
    "principal_stresses",
    "stress_ratio",
]

Period = tuple[float | None, float | None] | None


def minimum_image(
    dx: np.ndarray, dy: np.ndarray, period: Period = None
) -> tuple[np.ndarray, np.ndarray]:
    """Shift separations by whole periods into [-L/2, L/2] along periodic directions."""
    dx = np.asarray(dx, np.float64).copy()
    dy = np.asarray(dy, np.float64).copy()
    if period is None:
        return dx, dy
    for d, length in ((dx, period[0]), (dy, period[1])):
        if length:
            d -= length * np.round(d / length)
    return dx, dy


def body_centres(
    x: np.ndarray,
    y: np.ndarray,
    radius: np.ndarray,
    clump: np.ndarray,
    period: Period = None,
) -> np.ndarray:
    """Centre of every body, shape ``(n_bodies, 2)``: disk centre, or r^2-weighted mean of a
    clump's member centres (members unwrapped around the first one in periodic directions)."""
    x = np.asarray(x, np.float64).ravel()
    y = np.asarray(y, np.float64).ravel()
    w = np.asarray(radius, np.float64).ravel() ** 2
    body, n_bodies = body_ids(clump)
    _, first = np.unique(body, return_index=True)
    ref = first[body]
    dx, dy = minimum_image(x - x[ref], y - y[ref], period)
    wsum = np.bincount(body, weights=w, minlength=n_bodies)
    cx = x[first] + np.bincount(body, weights=w * dx, minlength=n_bodies) / wsum
    cy = y[first] + np.bincount(body, weights=w * dy, minlength=n_bodies) / wsum
    return np.stack([cx, cy], axis=1)


def contact_forces(
    fn: np.ndarray, ft: np.ndarray, nx: np.ndarray, ny: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Force F = fn n + ft t (t = n rotated +90 deg) exerted by i on j, as ``(Fx, Fy)``."""
    fn = np.asarray(fn, np.float64).ravel()
    ft = np.asarray(ft, np.float64).ravel()
    nx = np.asarray(nx, np.float64).ravel()
    ny = np.asarray(ny, np.float64).ravel()
    return fn * nx - ft * ny, fn * ny + ft * nx


def _contact_points(x, y, radius, ci, nx, ny, cx, cy):
    if cx is not None and cy is not None:
        return np.asarray(cx, np.float64).ravel(), np.asarray(cy, np.float64).ravel()
    r = np.asarray(radius, np.float64).ravel()[ci]
    return x[ci] + r * nx, y[ci] + r * ny


def love_weber_stress(
    x: np.ndarray,
    y: np.ndarray,
    radius: np.ndarray,
    contact_i: np.ndarray,
    contact_j: np.ndarray,
    fn: np.ndarray,
    ft: np.ndarray,
    nx: np.ndarray,
    ny: np.ndarray,
    area: float,
    *,
    clump: np.ndarray | None = None,
    cx: np.ndarray | None = None,
    cy: np.ndarray | None = None,
    period: Period = None,
    include_walls: bool = True,
) -> np.ndarray:
    """Love-Weber stress tensor (Pa per unit thickness, 2x2, compression positive).

    ``sigma[a, b] = (1/area) sum F_a l_b`` (module notes); not symmetrised, so its
    antisymmetric part shows any moment imbalance. ``clump=None`` means free disks.
    """
    x = np.asarray(x, np.float64).ravel()
    y = np.asarray(y, np.float64).ravel()
    ci = np.asarray(contact_i, np.int64).ravel()
    cj = np.asarray(contact_j, np.int64).ravel()
    nxa = np.asarray(nx, np.float64).ravel()
    nya = np.asarray(ny, np.float64).ravel()
    clump = np.full(x.shape[0], -1) if clump is None else clump
    bi, bj, is_wall, internal = contact_bodies(ci, cj, clump)
    centre = body_centres(x, y, radius, clump, period)
    fx, fy = contact_forces(fn, ft, nxa, nya)
    lx = np.zeros(ci.shape[0])
    ly = np.zeros(ci.shape[0])
    pair = ~is_wall & ~internal
    dx, dy = minimum_image(
        centre[bj[pair], 0] - centre[bi[pair], 0], centre[bj[pair], 1] - centre[bi[pair], 1], period
    )
    lx[pair], ly[pair] = dx, dy
    use = pair.copy()
    if include_walls and is_wall.any():
        px, py = _contact_points(x, y, radius, ci, nxa, nya, cx, cy)
        dx, dy = minimum_image(
            px[is_wall] - centre[bi[is_wall], 0], py[is_wall] - centre[bi[is_wall], 1], period
        )
        lx[is_wall], ly[is_wall] = dx, dy
        use |= is_wall
    f = np.stack([fx[use], fy[use]], axis=1)
    l_vec = np.stack([lx[use], ly[use]], axis=1)
    return f.T @ l_vec / float(area)


def body_stress(
    x: np.ndarray,
    y: np.ndarray,
    radius: np.ndarray,
    contact_i: np.ndarray,
    contact_j: np.ndarray,
    fn: np.ndarray,
    ft: np.ndarray,
    nx: np.ndarray,
    ny: np.ndarray,
    *,
    clump: np.ndarray | None = None,
    cx: np.ndarray | None = None,
    cy: np.ndarray | None = None,
    period: Period = None,
) -> np.ndarray:
    """Average stress in every body, shape ``(n_bodies, 2, 2)``, compression positive.

    ``sigma_B = -(1 / A_B) sum_c f_c ⊗ (x_c - c_B)`` over the contacts on body B (walls
    included, clump-internal contacts excluded), with f_c the force on B, A_B the summed area of
    its disks and x_c the contact point (``cx``, ``cy`` or the disk surface along the normal:
    x_i + r_i n on i's side, x_j - r_j n on j's side). Used for the particle principal stress
    of the force-chain criterion of Peters et al. (2005).
    """
    x = np.asarray(x, np.float64).ravel()
    y = np.asarray(y, np.float64).ravel()
    r = np.asarray(radius, np.float64).ravel()
    ci = np.asarray(contact_i, np.int64).ravel()
    cj = np.asarray(contact_j, np.int64).ravel()
    nxa = np.asarray(nx, np.float64).ravel()
    nya = np.asarray(ny, np.float64).ravel()
    clump = np.full(x.shape[0], -1) if clump is None else clump
    body, n_bodies = body_ids(clump)
    bi, bj, is_wall, internal = contact_bodies(ci, cj, clump)
    centre = body_centres(x, y, r, clump, period)
    fx, fy = contact_forces(fn, ft, nxa, nya)
    keep = ~internal
    out = np.zeros((n_bodies, 2, 2))
    # i's side: force -F on i, arm x_c - c_i -> contribution +F ⊗ arm
    pxi, pyi = _contact_points(x, y, r, ci, nxa, nya, cx, cy)
    ax, ay = minimum_image(pxi - centre[bi, 0], pyi - centre[bi, 1], period)
    _accumulate(out, bi[keep], fx[keep], fy[keep], ax[keep], ay[keep])
    # j's side: force +F on j, arm x_c - c_j -> contribution -F ⊗ arm
    pair = keep & ~is_wall
    cjs = np.where(pair, cj, 0)
    if cx is not None and cy is not None:
        pxj, pyj = pxi, pyi
    else:
        pxj, pyj = x[cjs] - r[cjs] * nxa, y[cjs] - r[cjs] * nya
    bjs = np.where(pair, bj, 0)
    ax, ay = minimum_image(pxj - centre[bjs, 0], pyj - centre[bjs, 1], period)
    _accumulate(out, bj[pair], -fx[pair], -fy[pair], ax[pair], ay[pair])
    area = np.bincount(body, weights=np.pi * r**2, minlength=n_bodies)
    return out / area[:, None, None]


def _accumulate(out, b, fx, fy, ax, ay):
    for a_idx, fa in ((0, fx), (1, fy)):
        for b_idx, lb in ((0, ax), (1, ay)):
            out[:, a_idx, b_idx] += np.bincount(b, weights=fa * lb, minlength=out.shape[0])


class PrincipalStress(NamedTuple):
    """Principal stresses (s1 >= s2, compression positive) and the major direction (deg)."""

    s1: float
    s2: float
    theta: float  # direction of s1 in degrees, [0, 180)


def principal_stresses(sigma: np.ndarray) -> PrincipalStress:
    """Eigenvalues and major direction of the symmetric part of a 2x2 stress tensor."""
    s = 0.5 * (np.asarray(sigma, np.float64) + np.asarray(sigma, np.float64).T)
    centre = 0.5 * (s[0, 0] + s[1, 1])
    radius = float(np.hypot(0.5 * (s[0, 0] - s[1, 1]), s[0, 1]))
    theta = np.mod(np.degrees(0.5 * np.arctan2(2.0 * s[0, 1], s[0, 0] - s[1, 1])), 180.0)
    return PrincipalStress(float(centre + radius), float(centre - radius), float(theta))


def stress_ratio(sigma: np.ndarray) -> float:
    """``(s1 - s2) / (s1 + s2)``: q / p with q, p the 2D half-difference and mean."""
    p = principal_stresses(sigma)
    return float((p.s1 - p.s2) / (p.s1 + p.s2))
