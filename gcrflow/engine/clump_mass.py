"""Exact mass properties of rigid clumps made of (possibly overlapping) disks.

A clump is the UNION of its disks (2D, unit thickness): overlaps count once, coincident disks
count once, a disk inside another adds nothing. The area, first moments and polar second
moment of the union come from Green's theorem on its boundary, which is made of the arcs of
each circle that no other disk covers:

    A = 1/2 ∮ (x dy - y dx),   ∫∫x dA = ∮ x^2/2 dy,   ∫∫y dA = -∮ y^2/2 dx,
    ∫∫(x^2 + y^2) dA = ∮ (x^3/3 dy - y^3/3 dx),

integrated in closed form on each circular arc, so the result is exact to round-off. Enclosed
voids (a ring of disks) are handled automatically: the arcs bounding a void are traversed
clockwise around it. A clump whose disks form disjoint pieces is NOT an error: the union is
simply the sum of the pieces, which is what a rigid body made of them has.

Everything is computed in coordinates relative to the clump's first disk, then shifted.
This runs once per scene (plain numpy, vectorised over clumps of equal disk count).
"""

from __future__ import annotations

import numpy as np

TWO_PI = 2.0 * np.pi
#: cap on the size of the dense (clumps, n, n) pair arrays of one batch
_MAX_PAIR_ELEMENTS = 2_000_000


def _antiderivative(t: np.ndarray, a: np.ndarray, b: np.ndarray, rad: np.ndarray) -> np.ndarray:
    """Antiderivatives in t of the four Green integrands on the circle centre (a, b), radius
    rad, parametrised x = a + rad cos t, y = b + rad sin t. Returns shape (..., 4):
    area, ∫∫x, ∫∫y, ∫∫(x^2 + y^2)."""
    c = np.cos(t)
    s = np.sin(t)
    r2 = rad * rad
    tpsc = t + s * c  # 2 ∫cos^2
    tmsc = t - s * c  # 2 ∫sin^2
    icos3 = s - s * s * s / 3.0  # ∫cos^3
    isin3 = -c + c * c * c / 3.0  # ∫sin^3
    area = 0.5 * (r2 * t + a * rad * s - b * rad * c)
    sx = 0.5 * rad * (a * a * s + a * rad * tpsc + r2 * icos3)
    sy = 0.5 * rad * (-b * b * c + b * rad * tmsc + r2 * isin3)
    sin4t = 4.0 * s * c * (c * c - s * s)
    jj = rad / 3.0 * (
        a * a * a * s
        + 1.5 * a * a * rad * tpsc
        + 3.0 * a * r2 * icos3
        - b * b * b * c
        + 1.5 * b * b * rad * tmsc
        + 3.0 * b * r2 * isin3
    ) + r2 * r2 / 3.0 * (0.75 * t + sin4t / 16.0)
    return np.stack([area, sx, sy, jj], axis=-1)


def _raw_moments(cx: np.ndarray, cy: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Area, ∫∫x, ∫∫y and ∫∫(x^2 + y^2) of the union of the disks of each row of (G, n)
    arrays, about the coordinate origin (density 1). Returns (G, 4)."""
    n_clumps, n = cx.shape
    dx = cx[:, None, :] - cx[:, :, None]  # [g, i, j] = centre j - centre i
    dy = cy[:, None, :] - cy[:, :, None]
    d = np.hypot(dx, dy)
    ri = r[:, :, None]
    rj = r[:, None, :]
    # disk i entirely covered by disk j (identical disks: only the later one is covered)
    same = (d == 0.0) & (ri == rj)
    earlier = np.tri(n, k=-1, dtype=bool)  # [i, j] is True where j < i
    full = np.where(same, earlier, d + ri <= rj)
    hidden = full.any(axis=-1)  # (G, n): disk i adds nothing to the boundary
    # circles i and j cross at two points (tangency and containment cover no arc of i)
    partial = (d < ri + rj) & (d > np.abs(ri - rj)) & ~hidden[:, :, None]

    cxf = cx.reshape(-1)
    cyf = cy.reshape(-1)
    rf = r.reshape(-1)
    visible = ~hidden.reshape(-1)
    pi_r2 = np.pi * rf * rf
    full_disk = (
        np.stack(
            [pi_r2, pi_r2 * cxf, pi_r2 * cyf, pi_r2 * (cxf * cxf + cyf * cyf + 0.5 * rf * rf)],
            axis=-1,
        )
        * visible[:, None]
    )
    total = full_disk.reshape(n_clumps, n, 4).sum(axis=1)

    g, i, j = np.nonzero(partial)
    if g.size == 0:
        return total
    dd = d[g, i, j]
    rad_i = r[g, i]
    rad_j = r[g, j]
    ell = 0.5 * (dd + (rad_i - rad_j) * (rad_i + rad_j) / dd)  # foot of the chord from i
    half = np.sqrt(np.maximum((rad_i - ell) * (rad_i + ell), 0.0))  # half chord
    alpha = np.arctan2(half, ell)  # half angle of the arc of circle i inside disk j
    phi = np.arctan2(dy[g, i, j], dx[g, i, j])
    phi = np.where(phi < 0.0, phi + TWO_PI, phi)
    lo = phi - alpha
    hi = phi + alpha
    # covered interval split at the 0 / 2 pi seam into a primary and a secondary piece
    s1 = np.maximum(lo, 0.0)
    e1 = np.minimum(hi, TWO_PI)
    s2 = np.where(lo < 0.0, lo + TWO_PI, 0.0)
    e2 = np.where(lo < 0.0, TWO_PI, np.where(hi > TWO_PI, hi - TWO_PI, 0.0))

    # pack the intervals of each disk into a row of a (disks, 2K) array; padding is [0, 0]
    row = g * n + i  # nondecreasing (np.nonzero is in C order)
    disks, first, count = np.unique(row, return_index=True, return_counts=True)
    slot = np.arange(row.size) - np.repeat(first, count)
    which = np.repeat(np.arange(disks.size), count)
    k = int(count.max())
    starts = np.zeros((disks.size, 2 * k))
    ends = np.zeros((disks.size, 2 * k))
    starts[which, slot] = s1
    ends[which, slot] = e1
    starts[which, k + slot] = s2
    ends[which, k + slot] = e2

    # union of the intervals of each row: with starts sorted and M the running max of the
    # ends, interval k adds exactly [max(start_k, M_{k-1}), M_k] when that is non-empty
    order = np.argsort(starts, axis=1)
    starts = np.take_along_axis(starts, order, axis=1)
    ends = np.take_along_axis(ends, order, axis=1)
    run = np.maximum.accumulate(ends, axis=1)
    prev = np.concatenate([np.zeros((disks.size, 1)), run[:, :-1]], axis=1)
    seg_lo = np.maximum(starts, prev)
    keep = run > seg_lo
    rr, kk = np.nonzero(keep)
    disk = disks[rr]
    a = cxf[disk]
    b = cyf[disk]
    rad = rf[disk]
    covered = _antiderivative(run[rr, kk], a, b, rad) - _antiderivative(seg_lo[rr, kk], a, b, rad)
    clump_of = disk // n
    for q in range(4):
        total[:, q] -= np.bincount(clump_of, weights=covered[:, q], minlength=n_clumps)
    return total


def _check_disks(x: np.ndarray, y: np.ndarray, r: np.ndarray, what: str) -> None:
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise ValueError(f"{what}: disk centres must be finite")
    bad = ~(np.isfinite(r) & (r > 0))
    if np.any(bad):
        raise ValueError(
            f"{what}: radius must be finite and > 0, got {r[bad][0]!r} "
            f"(disk {int(np.flatnonzero(bad)[0])} of the clump)"
        )


def _check_density(density: np.ndarray) -> None:
    if not np.all(np.isfinite(density) & (density > 0)):
        raise ValueError(f"density must be finite and > 0, got {density!r}")


def union_mass_properties(
    cx: np.ndarray, cy: np.ndarray, r: np.ndarray, density: float
) -> tuple[float, float, float, float]:
    """Mass, centre of mass (x, y) and polar moment of inertia about the centre of mass of
    ONE rigid clump: the union of disks (cx[k], cy[k], r[k]) with the given areal density
    (unit thickness). Disjoint pieces are allowed (they are simply added)."""
    cx = np.asarray(cx, dtype=np.float64).reshape(-1)
    cy = np.asarray(cy, dtype=np.float64).reshape(-1)
    r = np.asarray(r, dtype=np.float64).reshape(-1)
    if not (cx.size == cy.size == r.size) or cx.size == 0:
        raise ValueError("cx, cy and r must be non-empty and of equal length")
    _check_disks(cx, cy, r, "clump")
    rho = float(density)
    _check_density(np.asarray(rho))
    x0, y0 = cx[0], cy[0]
    area, sx, sy, jj = _raw_moments((cx - x0)[None, :], (cy - y0)[None, :], r[None, :])[0]
    gx = sx / area
    gy = sy / area
    inertia = rho * (jj - area * (gx * gx + gy * gy))
    return float(rho * area), float(x0 + gx), float(y0 + gy), float(inertia)


def clumps_mass_properties(
    x: np.ndarray,
    y: np.ndarray,
    radius: np.ndarray,
    clump: np.ndarray,
    density: float | np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mass (M,), centre of mass (M, 2) and polar inertia about it (M,) of every clump.

    ``clump[k]`` is the clump id of disk k: -1 for a free disk (ignored), else 0..M-1 with
    M = clump.max() + 1; every id in that range must own at least one disk. ``density`` is
    a scalar or one value per clump. The "first disk" of a clump (the round-off reference
    origin) is its lowest-index disk.
    """
    x = np.asarray(x, dtype=np.float64).reshape(-1)
    y = np.asarray(y, dtype=np.float64).reshape(-1)
    radius = np.asarray(radius, dtype=np.float64).reshape(-1)
    clump = np.asarray(clump).reshape(-1)
    if not (x.size == y.size == radius.size == clump.size):
        raise ValueError("x, y, radius and clump must have equal length")
    if not np.issubdtype(clump.dtype, np.integer) and not np.all(clump == np.round(clump)):
        raise ValueError("clump ids must be integers")
    clump = clump.astype(np.int64)
    if np.any(clump < -1):
        raise ValueError(f"clump ids must be >= -1, got {int(clump.min())}")
    n_clumps = int(clump.max()) + 1 if clump.size else 0
    rho = np.broadcast_to(np.asarray(density, dtype=np.float64), (n_clumps,))
    _check_density(rho)
    mass = np.zeros(n_clumps)
    com = np.zeros((n_clumps, 2))
    inertia = np.zeros(n_clumps)
    if n_clumps == 0:
        return mass, com, inertia

    members = np.flatnonzero(clump >= 0)
    members = members[np.argsort(clump[members], kind="stable")]
    counts = np.bincount(clump[members], minlength=n_clumps)
    if np.any(counts == 0):
        raise ValueError(f"clump {int(np.flatnonzero(counts == 0)[0])} has no disks")
    first = np.cumsum(counts) - counts
    bad = ~(np.isfinite(x[members]) & np.isfinite(y[members]))
    if np.any(bad):
        q = members[np.flatnonzero(bad)[0]]
        raise ValueError(f"clump {int(clump[q])}: disk centres must be finite (disk {int(q)})")
    bad = ~(np.isfinite(radius[members]) & (radius[members] > 0))
    if np.any(bad):
        q = members[np.flatnonzero(bad)[0]]
        raise ValueError(
            f"clump {int(clump[q])}: radius must be finite and > 0, "
            f"got {radius[q]!r} (disk {int(q)})"
        )

    raw = np.zeros((n_clumps, 4))
    origin = np.zeros((n_clumps, 2))
    for n in np.unique(counts):
        ids = np.flatnonzero(counts == n)
        step = max(1, _MAX_PAIR_ELEMENTS // (int(n) * int(n)))
        for lo in range(0, ids.size, step):
            sel = ids[lo : lo + step]
            disks = members[first[sel][:, None] + np.arange(n)]  # (G, n) global indices
            ox = x[disks[:, 0]]
            oy = y[disks[:, 0]]
            raw[sel] = _raw_moments(x[disks] - ox[:, None], y[disks] - oy[:, None], radius[disks])
            origin[sel, 0] = ox
            origin[sel, 1] = oy

    area = raw[:, 0]
    gx = raw[:, 1] / area
    gy = raw[:, 2] / area
    mass = rho * area
    com[:, 0] = origin[:, 0] + gx
    com[:, 1] = origin[:, 1] + gy
    inertia = rho * (raw[:, 3] - area * (gx * gx + gy * gy))
    return mass, com, inertia
