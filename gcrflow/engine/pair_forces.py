"""Particle-particle forces over the Verlet list, and their gather onto particles.

Each pair writes its own slot (force on i, torques on i and j), so the pair loop runs in
parallel without atomics; ``gather_forces`` then sums per particle in a fixed order, which
makes a run bit-identical whatever the thread count. Unused physics arrive as ``None`` and
Numba compiles their branches away (no rotation, no shear history, no rolling, no bonds).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from .contact_law import (
    bond_forces,
    coulomb_shear,
    dashpot,
    normal_force_over_r,
    relative_tangential_velocity,
    rolling_moment,
)
from .neighbors import minimum_image

BOND_TENSION = 1
BOND_SHEAR = 2


@njit(cache=True, parallel=True, error_model="numpy")
def pair_forces(
    pos, vel, omega, radius, inv_mass, row_start, pair_j, shear, rolling, pair_bond, rest,
    shear_b, broken, break_step, break_x, break_y, law, period, dt, update, step, max_overlap,
    pair_f, pair_t, pair_fn,
):
    """Forces of every listed pair; returns (pairs over the overlap limit, bonds broken).

    ``law`` = (kn, ks, mu, zeta or None, mu_r, kr_factor, bond_kn, bond_ks, bond_tensile,
    bond_shear); the bond arrays (rest ... break_y) are all None in a scene without bonds.
    Arrays are separate arguments, not a tuple unpacked in the parallel loop: Numba's parfor
    lowering loses writes made through such unpacked arrays.
    """
    kn, ks, mu, zeta, mu_r, kr_factor, kn_b, ks_b, t_b, s_b = law
    n = pos.shape[0]
    too_deep = 0
    broke = 0
    for i in prange(n):
        radi = radius[i]
        for k in range(row_start[i], row_start[i + 1]):
            j = pair_j[k]
            radj = radius[j]
            dx, dy = minimum_image(pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1], period)
            rsq = dx * dx + dy * dy
            radsum = radi + radj
            vrx = vel[i, 0] - vel[j, 0]
            vry = vel[i, 1] - vel[j, 1]
            omi = 0.0
            omj = 0.0
            if omega is not None:
                omi = omega[i]
                omj = omega[j]
            meff = 1.0 / (inv_mass[i] + inv_mass[j])
            if rest is not None and pair_bond[k] >= 0 and broken[pair_bond[k]] == 0:
                b = pair_bond[k]
                r = np.sqrt(rsq)
                rinv = 1.0 / r
                rsqinv = rinv * rinv
                vtrx, vtry = relative_tangential_velocity(
                    dx, dy, rinv, rsqinv, vrx, vry, radi, radj, omi, omj
                )
                fnb, fs1, fs2 = bond_forces(
                    dx, dy, r, rsqinv, rest[b], vtrx, vtry, kn_b, ks_b, shear_b, b, update, dt
                )
                fnb -= dashpot(zeta, kn_b, meff) * (vrx * dx + vry * dy) * rinv
                mode = 0
                if -fnb > t_b:
                    mode = BOND_TENSION
                elif np.sqrt(fs1 * fs1 + fs2 * fs2) > s_b:
                    mode = BOND_SHEAR
                if mode == 0:
                    pair_fn[k] = fnb
                    pair_f[k, 0] = dx * rinv * fnb + fs1
                    pair_f[k, 1] = dy * rinv * fnb + fs2
                    tor3 = rinv * (dx * fs2 - dy * fs1)
                    if pair_t is not None:
                        pair_t[k, 0] = -radi * tor3
                        pair_t[k, 1] = -radj * tor3
                    if shear is not None:
                        shear[k, 0] = 0.0
                        shear[k, 1] = 0.0
                    continue
                broken[b] = mode
                break_step[b] = step
                # contact point on the line of centres, split by the radii
                w = radj / radsum
                break_x[b] = pos[i, 0] - dx * (1.0 - w)
                break_y[b] = pos[i, 1] - dy * (1.0 - w)
                broke += 1
            if rsq >= radsum * radsum:
                pair_fn[k] = 0.0
                pair_f[k, 0] = 0.0
                pair_f[k, 1] = 0.0
                if pair_t is not None:
                    pair_t[k, 0] = 0.0
                    pair_t[k, 1] = 0.0
                if shear is not None:
                    shear[k, 0] = 0.0
                    shear[k, 1] = 0.0
                if rolling is not None:
                    rolling[k] = 0.0
                continue
            r = np.sqrt(rsq)
            rinv = 1.0 / r
            rsqinv = rinv * rinv
            if radsum - r > max_overlap * min(radi, radj):
                too_deep += 1
            ccel = normal_force_over_r(dx, dy, r, rinv, rsqinv, radsum, vrx, vry, meff, kn, zeta)
            fn = ccel * r
            fs1 = 0.0
            fs2 = 0.0
            if shear is not None:
                vtrx, vtry = relative_tangential_velocity(
                    dx, dy, rinv, rsqinv, vrx, vry, radi, radj, omi, omj
                )
                fs1, fs2 = coulomb_shear(
                    dx, dy, rsqinv, vtrx, vtry, ks, mu * abs(fn), shear, k, update, dt
                )
            pair_fn[k] = fn
            pair_f[k, 0] = dx * ccel + fs1
            pair_f[k, 1] = dy * ccel + fs2
            if pair_t is not None:
                tor3 = rinv * (dx * fs2 - dy * fs1)
                ti = -radi * tor3
                tj = -radj * tor3
                if rolling is not None:
                    r_eff = radi * radj / radsum
                    m = rolling_moment(
                        rolling, k, omi - omj, fn, r_eff, kr_factor, ks, mu_r, update, dt
                    )
                    ti += m
                    tj -= m
                pair_t[k, 0] = ti
                pair_t[k, 1] = tj
    return too_deep, broke


@njit(cache=True, parallel=True, error_model="numpy")
def gather_forces(row_start, tr_start, tr_pair, pair_f, pair_t, force, torque):
    """Sum pair forces and torques onto particles (forces on j are minus those on i)."""
    n = force.shape[0]
    for i in prange(n):
        fx = 0.0
        fy = 0.0
        t = 0.0
        for k in range(row_start[i], row_start[i + 1]):
            fx += pair_f[k, 0]
            fy += pair_f[k, 1]
            if pair_t is not None:
                t += pair_t[k, 0]
        for q in range(tr_start[i], tr_start[i + 1]):
            k = tr_pair[q]
            fx -= pair_f[k, 0]
            fy -= pair_f[k, 1]
            if pair_t is not None:
                t += pair_t[k, 1]
        force[i, 0] = fx
        force[i, 1] = fy
        if torque is not None:
            torque[i] = t


@njit(cache=True, error_model="numpy")
def bond_of_pairs(row_start, pair_j, bond_start, bond_partner, bond_id):
    """For each listed pair, the index of its intact bond or -1."""
    n = row_start.shape[0] - 1
    out = np.full(pair_j.shape[0], -1, np.int64)
    for i in range(n):
        for k in range(row_start[i], row_start[i + 1]):
            j = pair_j[k]
            for b in range(bond_start[i], bond_start[i + 1]):
                if bond_partner[b] == j:
                    out[k] = bond_id[b]
                    break
    return out
