"""Critical time step from masses, inertias and the summed stiffness of each body's contacts.

With M the mass matrix and K the contact stiffness matrix, explicit central differences are
stable for ``dt < 2 / omega_max`` (times ``sqrt(1 + zeta^2) - zeta`` with viscous damping).
Each contact contributes ``k b b^T`` per spring (normal, shear, rolling); by Cauchy-Schwarz
``omega_max^2 <= max_i Lambda_i`` with ``Lambda_i = sum over the contacts of body i of
k |M^-1/2 b|^2``, the spring's stiffness times the inverse masses and inverse inertias
(lever arm squared) of both its bodies. This is exact for two disks in head-on contact and
conservative otherwise, for disks and clumps alike. A body without contacts counts as touching
one identical body at the worst point (for a clump, a member's far side, lever ``|offset| + r``),
so a loose scene still gets a finite, safe step.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .neighbors import minimum_image, segment_closest


@njit(cache=True, error_model="numpy")
def _levers(i, cx, cy, radius, clump, com):
    """(normal lever^2, shear lever^2) of a contact at (cx, cy) on particle i's body."""
    if clump is not None and clump[i] >= 0:
        c = clump[i]
        a2 = (cx - com[c, 0]) ** 2 + (cy - com[c, 1]) ** 2
        return a2, a2
    return 0.0, radius[i] * radius[i]


@njit(cache=True, error_model="numpy")
def stiffness_bound(
    pos, radius, inv_mass, inv_inertia, clump, com, row_start, pair_j, pair_bond, bond_broken,
    wrow_start, wall_of, wall_p0, wall_p1, springs, period, rotation,
):
    """Largest ``Lambda`` over bodies (1/s^2). ``springs`` = (kn, ks, kr_factor or 0,
    bond_kn, bond_ks); ``rotation`` False drops the shear and rolling springs."""
    kn, ks, kr_factor, kn_b, ks_b = springs
    n = pos.shape[0]
    nclump = 0 if com is None else com.shape[0]
    lam = np.zeros(n + nclump)
    touched = np.zeros(n + nclump, np.bool_)
    for i in range(n):
        bi = i if clump is None or clump[i] < 0 else n + clump[i]
        for k in range(row_start[i], row_start[i + 1]):
            j = pair_j[k]
            bj = j if clump is None or clump[j] < 0 else n + clump[j]
            dx, dy = minimum_image(pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1], period)
            rsq = dx * dx + dy * dy
            radsum = radius[i] + radius[j]
            bonded = pair_bond is not None and pair_bond[k] >= 0 and bond_broken[pair_bond[k]] == 0
            if rsq >= radsum * radsum and not bonded:
                continue
            k_n = max(kn, kn_b) if bonded else kn
            k_s = max(ks, ks_b) if bonded else ks
            w = radius[i] / radsum
            cx = pos[i, 0] - dx * w
            cy = pos[i, 1] - dy * w
            ani, ati = _levers(i, cx, cy, radius, clump, com)
            anj, atj = _levers(j, cx, cy, radius, clump, com)
            contrib = k_n * (
                inv_mass[i] + ani * inv_inertia[i] + inv_mass[j] + anj * inv_inertia[j]
            )
            if rotation:
                contrib += k_s * (
                    inv_mass[i] + ati * inv_inertia[i] + inv_mass[j] + atj * inv_inertia[j]
                )
                r_eff = radius[i] * radius[j] / radsum
                contrib += kr_factor * ks * r_eff * r_eff * (inv_inertia[i] + inv_inertia[j])
            lam[bi] += contrib
            lam[bj] += contrib
            touched[bi] = True
            touched[bj] = True
        for k in range(wrow_start[i], wrow_start[i + 1]):
            wl = wall_of[k]
            qx, qy = segment_closest(
                pos[i, 0], pos[i, 1], wall_p0[wl, 0], wall_p0[wl, 1], wall_p1[wl, 0], wall_p1[wl, 1]
            )
            if (pos[i, 0] - qx) ** 2 + (pos[i, 1] - qy) ** 2 >= radius[i] ** 2:
                continue
            ani, ati = _levers(i, qx, qy, radius, clump, com)
            contrib = kn * (inv_mass[i] + ani * inv_inertia[i])
            if rotation:
                contrib += ks * (inv_mass[i] + ati * inv_inertia[i])
                contrib += kr_factor * ks * radius[i] ** 2 * inv_inertia[i]
            lam[bi] += contrib
            touched[bi] = True
    largest = 0.0
    for i in range(n):
        bi = i if clump is None or clump[i] < 0 else n + clump[i]
        value = lam[bi]
        if not touched[bi] and inv_mass[i] > 0.0:
            # one contact with an identical body, on this disk at its farthest point from
            # the body's centre (a clump member's lever reaches |offset| + r)
            lever = 0.0
            shear_lever = radius[i] ** 2
            if clump is not None and clump[i] >= 0:
                c = clump[i]
                dx, dy = minimum_image(pos[i, 0] - com[c, 0], pos[i, 1] - com[c, 1], period)
                lever = (np.sqrt(dx * dx + dy * dy) + radius[i]) ** 2
                shear_lever = lever
            value = 2.0 * kn * (inv_mass[i] + lever * inv_inertia[i])
            if rotation:
                value += 2.0 * ks * (inv_mass[i] + shear_lever * inv_inertia[i])
                value += 2.0 * kr_factor * ks * (radius[i] / 2) ** 2 * inv_inertia[i]
        largest = max(largest, value)
    return largest


def critical_step_from_bound(largest: float, damping_ratio: float) -> float:
    """dt_c = 2 / sqrt(Lambda_max), reduced for viscous damping."""
    if largest <= 0.0:
        return np.inf
    zeta = damping_ratio
    return 2.0 / np.sqrt(largest) * (np.sqrt(1.0 + zeta * zeta) - zeta)
