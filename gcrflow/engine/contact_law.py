"""Contact laws: small Numba functions of one contact's geometry and kinematics.

Split as in YADE: the caller (``pair_forces``, ``wall_forces``) supplies the geometry
(separation ``d = x_i - x_j`` and radii) and the relative motion; these functions turn it into
forces and update the history they own. The linear law follows LAMMPS ``gran/hooke/history``
term by term (2D), so a scene can be run in both engines and compared: normal force
``kn * overlap - c * v_n``, incremental shear displacement projected on the contact plane,
shear force ``-ks * xi`` capped at ``mu * |fn|`` by rescaling the history.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, error_model="numpy")
def relative_tangential_velocity(dx, dy, rinv, rsqinv, vrx, vry, radi, radj, omi, omj):
    """Tangential slip velocity at the contact, rotation included (LAMMPS convention)."""
    vnnr = vrx * dx + vry * dy
    vtx = vrx - dx * vnnr * rsqinv
    vty = vry - dy * vnnr * rsqinv
    wr3 = (radi * omi + radj * omj) * rinv
    return vtx + dy * wr3, vty - dx * wr3


@njit(cache=True, error_model="numpy")
def normal_force_over_r(dx, dy, r, rinv, rsqinv, radsum, vrx, vry, meff, kn, zeta):
    """``ccel`` of LAMMPS: the normal force divided by the distance (force = d * ccel),
    multiplied by ``rinv`` = 1 / r as LAMMPS does (no second division).

    With ``zeta`` None there is no dashpot; otherwise c = 2 zeta sqrt(kn meff).
    """
    ccel = kn * (radsum - r) * rinv
    if zeta is None:
        return ccel
    return ccel - dashpot(zeta, kn, meff) * (vrx * dx + vry * dy) * rsqinv


@njit(cache=True, error_model="numpy")
def dashpot(zeta, kn, meff):
    """Viscous coefficient c = 2 zeta sqrt(kn m*) of a spring kn; 0 when ``zeta`` is None."""
    if zeta is None:
        return 0.0
    return 2.0 * zeta * np.sqrt(kn * meff)


@njit(cache=True, error_model="numpy")
def coulomb_shear(dx, dy, rsqinv, vtrx, vtry, ks, fn_cap, shear, k, update, dt):
    """Incremental shear spring with Coulomb cap; updates ``shear[k]`` and returns (fs1, fs2)."""
    if update:
        shear[k, 0] += vtrx * dt
        shear[k, 1] += vtry * dt
    # LAMMPS takes |shear| here only to test it for zero
    has_shear = shear[k, 0] != 0.0 or shear[k, 1] != 0.0
    if update:
        rsht = (shear[k, 0] * dx + shear[k, 1] * dy) * rsqinv
        shear[k, 0] -= rsht * dx
        shear[k, 1] -= rsht * dy
    fs1 = -ks * shear[k, 0]
    fs2 = -ks * shear[k, 1]
    fs = np.sqrt(fs1 * fs1 + fs2 * fs2)
    if fs > fn_cap:
        if has_shear:
            scale = fn_cap / fs
            shear[k, 0] *= scale
            shear[k, 1] *= scale
            fs1 *= scale
            fs2 *= scale
        else:
            fs1 = 0.0
            fs2 = 0.0
    return fs1, fs2


@njit(cache=True, error_model="numpy")
def rolling_moment(rolling, k, w_rel, fn, r_eff, kr_factor, ks, mu_r, update, dt):
    """Spring-slider rolling resistance on the relative rotation (Iwashita-Oda type).

    The moment on i grows by ``-kr * w_rel * dt`` with kr = kr_factor * ks * r_eff^2 and is
    capped at ``mu_r * r_eff * |fn|``; j receives the opposite moment.
    """
    if update:
        rolling[k] -= kr_factor * ks * r_eff * r_eff * w_rel * dt
    cap = mu_r * r_eff * abs(fn)
    if rolling[k] > cap:
        rolling[k] = cap
    elif rolling[k] < -cap:
        rolling[k] = -cap
    return rolling[k]


@njit(cache=True, error_model="numpy")
def bond_forces(dx, dy, r, rsqinv, rest, vtrx, vtry, kn_b, ks_b, shear_b, b, update, dt):
    """Linear contact bond: normal ``kn_b * (rest - r)`` (tension negative) and an
    uncapped incremental shear spring. Returns (fn, fs1, fs2)."""
    fn = kn_b * (rest - r)
    if update:
        shear_b[b, 0] += vtrx * dt
        shear_b[b, 1] += vtry * dt
        rsht = (shear_b[b, 0] * dx + shear_b[b, 1] * dy) * rsqinv
        shear_b[b, 0] -= rsht * dx
        shear_b[b, 1] -= rsht * dy
    return fn, -ks_b * shear_b[b, 0], -ks_b * shear_b[b, 1]
