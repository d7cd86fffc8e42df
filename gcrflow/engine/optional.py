"""Compile-time choices between "feature present" and "feature absent" (``None``).

Unused physics reach the kernels as ``None``. Where a function must *produce* an array or
``None`` depending on its input, a plain ``if x is None: return None`` would give an
``Optional`` type when ``x`` is an array, and Optional arrays inside tuples break parallel
kernels (writes land in copies). These overloads pick one implementation per type instead.
"""

from __future__ import annotations

import numpy as np
from numba import types
from numba.extending import overload

from .neighbors import carry_history, carry_values


def _absent(x) -> bool:
    return isinstance(x, (types.NoneType, types.Omitted)) or x is None


def zeros_if(template, shape):
    """Zeros of ``shape`` where ``template`` is an array, None where it is None."""
    return None if template is None else np.zeros(shape)


@overload(zeros_if)
def _zeros_if(template, shape):
    if _absent(template):
        return lambda template, shape: None
    return lambda template, shape: np.zeros(shape)


def carried2(old_start, old_partner, old, new_start, new_partner):
    """History (pairs, 2) carried from an old list to a new one, or None without history."""
    if old is None:
        return None
    return carry_history(old_start, old_partner, old, new_start, new_partner,
                         np.empty((new_partner.shape[0], 2)))


@overload(carried2)
def _carried2(old_start, old_partner, old, new_start, new_partner):
    if _absent(old):
        return lambda old_start, old_partner, old, new_start, new_partner: None

    def impl(old_start, old_partner, old, new_start, new_partner):
        return carry_history(old_start, old_partner, old, new_start, new_partner,
                             np.empty((new_partner.shape[0], 2)))

    return impl


def carried1(old_start, old_partner, old, new_start, new_partner):
    """One history value per pair carried to a new list, or None without history."""
    if old is None:
        return None
    return carry_values(old_start, old_partner, old, new_start, new_partner,
                        np.empty(new_partner.shape[0]))


@overload(carried1)
def _carried1(old_start, old_partner, old, new_start, new_partner):
    if _absent(old):
        return lambda old_start, old_partner, old, new_start, new_partner: None

    def impl(old_start, old_partner, old, new_start, new_partner):
        return carry_values(old_start, old_partner, old, new_start, new_partner,
                            np.empty(new_partner.shape[0]))

    return impl


def clump_centres(clumps):
    """The clumps' centres of mass, or None for a scene without clumps."""
    return None if clumps is None else clumps[2]


@overload(clump_centres)
def _clump_centres(clumps):
    if _absent(clumps):
        return lambda clumps: None
    return lambda clumps: clumps[2]


def bond_broken(bonds):
    """The bonds' broken flags, or None for a scene without bonds."""
    return None if bonds is None else bonds[2]


@overload(bond_broken)
def _bond_broken(bonds):
    if _absent(bonds):
        return lambda bonds: None
    return lambda bonds: bonds[2]


def bond_arrays(bonds):
    """(rest, shear, broken, break_step, break_x, break_y), all None without bonds."""
    return (None,) * 6 if bonds is None else bonds


@overload(bond_arrays)
def _bond_arrays(bonds):
    if _absent(bonds):
        return lambda bonds: (None, None, None, None, None, None)
    return lambda bonds: bonds
