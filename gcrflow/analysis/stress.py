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

from .coordination import _free_if_none, body_ids, contact_bodies
from .fabric import _axial_deg

__all__ = [
    "affine_stiffness",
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
    """Contact points ``(cx, cy)`` when given, else the surface of disks ``ci`` along n."""
    if cx is not None and cy is not None:
        return np.asarray(cx, np.float64).ravel(), np.asarray(cy, np.float64).ravel()
    r = np.asarray(radius, np.float64).ravel()[ci]
    return x[ci] + r * nx, y[ci] + r * ny


class _ContactSet(NamedTuple):
    """A state as 1-D arrays, its contacts classified by body (``contact_bodies``; ``pair``:
    between two bodies), the body centres and the forces F = (fx, fy) of i on j."""

    x: np.ndarray
    y: np.ndarray
    r: np.ndarray
    ci: np.ndarray
    cj: np.ndarray
    fn: np.ndarray
    nx: np.ndarray
    ny: np.ndarray
    body: np.ndarray
    n_bodies: int
    bi: np.ndarray
    bj: np.ndarray
    is_wall: np.ndarray
    internal: np.ndarray
    pair: np.ndarray
    centre: np.ndarray
    fx: np.ndarray
    fy: np.ndarray


def _contact_set(x, y, radius, contact_i, contact_j, fn, ft, nx, ny, clump, period):
    """The :class:`_ContactSet` of a state (``clump=None``: free disks)."""
    x = np.asarray(x, np.float64).ravel()
    y = np.asarray(y, np.float64).ravel()
    r = np.asarray(radius, np.float64).ravel()
    fn = np.asarray(fn, np.float64).ravel()
    nx = np.asarray(nx, np.float64).ravel()
    ny = np.asarray(ny, np.float64).ravel()
    clump = _free_if_none(clump, x.shape[0])
    body, n_bodies = body_ids(clump)
    bi, bj, is_wall, internal = contact_bodies(contact_i, contact_j, clump)
    fx, fy = contact_forces(fn, ft, nx, ny)
    return _ContactSet(
        x, y, r, np.asarray(contact_i, np.int64).ravel(), np.asarray(contact_j, np.int64).ravel(),
        fn, nx, ny, body, n_bodies, bi, bj, is_wall, internal, ~is_wall & ~internal,
        body_centres(x, y, r, clump, period), fx, fy,
    )


def _branches(c: _ContactSet, sel, period):
    """Branch vectors (minimum image) from i's body centre to j's, of the contacts ``sel``."""
    return minimum_image(
        c.centre[c.bj[sel], 0] - c.centre[c.bi[sel], 0],
        c.centre[c.bj[sel], 1] - c.centre[c.bi[sel], 1],
        period,
    )


def _contact_arms(c: _ContactSet, cx, cy, period):
    """Arms x_c - c_B (minimum image) from the body centres to the contact points
    (:func:`_contact_points`; on j's side x_j - r_j n): ``(aix, aiy, ajx, ajy, bjs)``, with
    ``bjs`` j's body, 0 where the contact is no pair (j's arm is meaningless there)."""
    cjs = np.where(c.pair, c.cj, 0)
    bjs = np.where(c.pair, c.bj, 0)
    pxi, pyi = _contact_points(c.x, c.y, c.r, c.ci, c.nx, c.ny, cx, cy)
    pxj, pyj = _contact_points(c.x, c.y, c.r, cjs, -c.nx, -c.ny, cx, cy)
    aix, aiy = minimum_image(pxi - c.centre[c.bi, 0], pyi - c.centre[c.bi, 1], period)
    ajx, ajy = minimum_image(pxj - c.centre[bjs, 0], pyj - c.centre[bjs, 1], period)
    return aix, aiy, ajx, ajy, bjs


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
    c = _contact_set(x, y, radius, contact_i, contact_j, fn, ft, nx, ny, clump, period)
    lx = np.zeros(c.ci.shape[0])
    ly = np.zeros(c.ci.shape[0])
    lx[c.pair], ly[c.pair] = _branches(c, c.pair, period)
    use = c.pair.copy()
    if include_walls and c.is_wall.any():
        aix, aiy = _contact_arms(c, cx, cy, period)[:2]
        lx[c.is_wall], ly[c.is_wall] = aix[c.is_wall], aiy[c.is_wall]
        use |= c.is_wall
    f = np.stack([c.fx[use], c.fy[use]], axis=1)
    l_vec = np.stack([lx[use], ly[use]], axis=1)
    return f.T @ l_vec / float(area)


def affine_stiffness(
    x: np.ndarray,
    y: np.ndarray,
    contact_i: np.ndarray,
    contact_j: np.ndarray,
    fn: np.ndarray,
    nx: np.ndarray,
    ny: np.ndarray,
    kn: float,
    ks: float,
    area: float,
    *,
    period: Period = None,
) -> np.ndarray:
    """Stress response of free disks to a homogeneous strain if every loaded pair contact
    followed it (affine): ``K[a, b] = d sigma_aa / d eps_bb`` (Pa, 2x2, compression and
    compressive strain positive), from the normal (kn) and tangential (ks) springs,

        K_xx = (1/A) sum L^2 (kn nx^4 + ks nx^2 ny^2),  K_yy likewise with ny,
        K_xy = (1/A) sum L^2 (kn - ks) nx^2 ny^2,

    L the branch length. An upper bound of the real response: a packing relaxes
    non-affinely, and sliding contacts carry no tangential increment. The isotropic part
    ``(K_xx + 2 K_xy + K_yy) / 2 = kn sum L^2 / (2 A)`` is the response of the mean stress to
    a homothetic radius growth of the same relative size."""
    ci = np.asarray(contact_i)
    cj = np.asarray(contact_j)
    use = (cj >= 0) & (np.asarray(fn) > 0.0)
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    lx, ly = minimum_image(x[cj[use]] - x[ci[use]], y[cj[use]] - y[ci[use]], period)
    l2 = lx**2 + ly**2
    n2x, n2y = np.asarray(nx)[use] ** 2, np.asarray(ny)[use] ** 2
    cross = float(np.sum(l2 * n2x * n2y))
    kxx = kn * float(np.sum(l2 * n2x**2)) + ks * cross
    kyy = kn * float(np.sum(l2 * n2y**2)) + ks * cross
    kxy = (kn - ks) * cross
    return np.array([[kxx, kxy], [kxy, kyy]]) / area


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
    c = _contact_set(x, y, radius, contact_i, contact_j, fn, ft, nx, ny, clump, period)
    return _body_stress(c, _contact_arms(c, cx, cy, period))


def _body_stress(c: _ContactSet, arms) -> np.ndarray:
    """:func:`body_stress` of a contact set, given its :func:`_contact_arms`."""
    aix, aiy, ajx, ajy, _ = arms
    keep = ~c.internal
    p = c.pair
    out = np.zeros((c.n_bodies, 2, 2))
    # i's side: force -F on i, arm x_c - c_i -> contribution +F ⊗ arm
    _accumulate(out, c.bi[keep], c.fx[keep], c.fy[keep], aix[keep], aiy[keep])
    # j's side: force +F on j, arm x_c - c_j -> contribution -F ⊗ arm
    _accumulate(out, c.bj[p], -c.fx[p], -c.fy[p], ajx[p], ajy[p])
    area = np.bincount(c.body, weights=np.pi * c.r**2, minlength=c.n_bodies)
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


def _principal(sxx, syy, sxy):
    """``(s1, s2, major direction in rad)`` of symmetric 2x2 tensors given by their
    components (scalars or arrays), s1 >= s2."""
    centre = 0.5 * (sxx + syy)
    radius = np.hypot(0.5 * (sxx - syy), sxy)
    return centre + radius, centre - radius, 0.5 * np.arctan2(2.0 * sxy, sxx - syy)


def principal_stresses(sigma: np.ndarray) -> PrincipalStress:
    """Eigenvalues and major direction of the symmetric part of a 2x2 stress tensor."""
    s = 0.5 * (np.asarray(sigma, np.float64) + np.asarray(sigma, np.float64).T)
    s1, s2, phi = _principal(s[0, 0], s[1, 1], s[0, 1])
    return PrincipalStress(float(s1), float(s2), float(_axial_deg(phi)))


def stress_ratio(sigma: np.ndarray) -> float:
    """``(s1 - s2) / (s1 + s2)``: q / p with q, p the 2D half-difference and mean."""
    p = principal_stresses(sigma)
    return float((p.s1 - p.s2) / (p.s1 + p.s2))
