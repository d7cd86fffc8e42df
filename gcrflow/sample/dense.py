"""Dense periodic packings of polydisperse frictional disks, built in O(N).

:func:`dense_periodic_packing` places ``n`` disks at random in a square periodic box sized for
the requested packing fraction (disk area over box area) and removes the overlaps of that
random placement by minimising the elastic energy of the engine's normal spring,
``sum over touching pairs of kn (r_i + r_j - |x_i - x_j|)^2 / 2``, with FIRE (Bitzek et al.
2006, with the corrections of Guenole et al. 2020: semi-implicit Euler, half-step back-off).
This is the jamming protocol of O'Hern et al. (2003): at a packing fraction above the
frictionless jamming point (about 0.84 for these polydisperse disks) the minimum is a jammed,
statically balanced network with about 4 contacts per disk (rattlers included in the count)
and overlaps that grow with the distance to the jamming point; below it the overlaps vanish
and so do the contacts.

The result is a force-balanced :class:`~gcrflow.engine.state.Scene` under the engine's law,
for any friction: the contact history is empty (no shear spring is loaded), so the shear
forces are zero and the frictionless balance holds as it is. Velocities are zero.

The forces are the engine's own kernels at unit stiffness and mass: its cell list and Verlet
half list with a skin (:func:`gcrflow.engine.neighbors.build_pairs`), its contact law per pair
(:func:`gcrflow.engine.pair_forces.pair_forces`) gathered per disk in a fixed order
(:func:`~gcrflow.engine.pair_forces.gather_forces`), so a packing is the same to the bit
whatever the thread count. Cost: O(N) per iteration, Numba-parallel; large packings are tiled
from a relaxed periodic packing of at most 40,000 disks (see the function).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from gcrflow.analysis.stress import minimum_image
from gcrflow.engine.neighbors import bin_particles, build_pairs, transpose_pairs
from gcrflow.engine.pair_forces import gather_forces, pair_forces
from gcrflow.engine.state import Material, Scene

__all__ = ["PackingReport", "dense_periodic_packing", "packing_report"]


# --------------------------------------------------------------------------------------------
# forces: the engine's neighbour half list, contact law and gather (gcrflow.engine), at unit
# stiffness and mass; every sum runs in a fixed order, so the bits do not depend on the threads
# --------------------------------------------------------------------------------------------

#: the engine's contact law (``pair_forces``) reduced to its normal spring, kn = 1: no
#: friction, dashpot, rolling or bonds
_UNIT_SPRING = (1.0, 0.0, 0.0, None, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


@njit(cache=True, error_model="numpy")
def _neighbours(pos, radius, fixed, box, period, skin, cell):
    """The engine's Verlet half list (``row_start``, ``pair_j``) and its transposed index."""
    row_start, pair_j = build_pairs(pos, radius, None, fixed, box, period, skin, cell, None, None)
    tr_start, tr_pair = transpose_pairs(pos.shape[0], row_start, pair_j)
    return row_start, pair_j, tr_start, tr_pair


@njit(cache=True, parallel=True, error_model="numpy")
def _particle_sums(force, vel, per):
    """Per particle, to ``per``: (squared net force, power F . v)."""
    for i in prange(force.shape[0]):
        fx = force[i, 0]
        fy = force[i, 1]
        per[i, 0] = fx * fx + fy * fy
        per[i, 1] = fx * vel[i, 0] + fy * vel[i, 1]


@njit(cache=True, error_model="numpy")
def _overlap_forces(pos, vel, radius, inv_mass, row_start, pair_j, tr_start, tr_pair, period,
                    pair_f, pair_fn, force, per):
    """Net force of unit-stiffness overlaps, written to ``force`` (per pair, then gathered).

    Returns (contacts, total overlap, max F^2, sum F^2, power F . v), summed serially in a
    fixed order: the same bits whatever the thread count. With the overlap limit at 0 the
    engine's count of pairs over the limit is the count of touching pairs.
    """
    touching, _ = pair_forces(
        pos, vel, None, radius, inv_mass, row_start, pair_j, None, None, None, None, None, None,
        None, None, None, _UNIT_SPRING, period, 0.0, False, 0, 0.0, pair_f, None, pair_fn,
    )
    gather_forces(row_start, tr_start, tr_pair, pair_f, None, force, None)
    _particle_sums(force, vel, per)
    total = 0.0
    for k in range(pair_fn.shape[0]):
        total += pair_fn[k]  # 0 for a pair out of contact
    f_max2 = 0.0
    f_sum2 = 0.0
    power = 0.0
    for i in range(per.shape[0]):
        f_max2 = max(f_max2, per[i, 0])
        f_sum2 += per[i, 0]
        power += per[i, 1]
    return touching, total, f_max2, f_sum2, power


@njit(cache=True, parallel=True, error_model="numpy")
def _fire_move(pos, vel, force, ref, dt, alpha, mix, back, max_step, per):
    """One FIRE move: optional half-step back-off and stop, kick, mixing, capped drift.

    Writes per particle (squared velocity, squared travel since ``ref``) to ``per``."""
    n = pos.shape[0]
    for i in prange(n):
        vx = vel[i, 0]
        vy = vel[i, 1]
        if back:
            pos[i, 0] -= 0.5 * dt * vx
            pos[i, 1] -= 0.5 * dt * vy
            vx = 0.0
            vy = 0.0
        vx += dt * force[i, 0]
        vy += dt * force[i, 1]
        vx = (1.0 - alpha) * vx + mix * force[i, 0]
        vy = (1.0 - alpha) * vy + mix * force[i, 1]
        step = dt * np.sqrt(vx * vx + vy * vy)
        if step > max_step:
            vx *= max_step / step
            vy *= max_step / step
        vel[i, 0] = vx
        vel[i, 1] = vy
        pos[i, 0] += dt * vx
        pos[i, 1] += dt * vy
        per[i, 0] = vx * vx + vy * vy
        per[i, 1] = (pos[i, 0] - ref[i, 0]) ** 2 + (pos[i, 1] - ref[i, 1]) ** 2


@njit(cache=True, parallel=True, error_model="numpy")
def _wrap_all(pos, ref, lx, ly):
    for i in prange(pos.shape[0]):
        pos[i, 0] -= lx * np.floor(pos[i, 0] / lx)
        pos[i, 1] -= ly * np.floor(pos[i, 1] / ly)
        # a value a hair below zero wraps to exactly the period
        if pos[i, 0] >= lx:
            pos[i, 0] = 0.0
        if pos[i, 1] >= ly:
            pos[i, 1] = 0.0
        ref[i, 0] = pos[i, 0]
        ref[i, 1] = pos[i, 1]


@njit(cache=True, error_model="numpy")
def _fire(pos, radius, lx, ly, skin, cell, dt0, dt_max, max_step, f_tol, max_iter, log,
          n_delay=5, alpha0=0.1):
    """FIRE minimisation of the overlap energy (unit stiffness and mass); ``pos`` in place.

    Stops when the RMS net force falls below ``f_tol`` times the mean contact force. Every
    ``max_iter // log.shape[0]`` iterations a row (iteration, max force, RMS force, contacts)
    goes to ``log``. Returns (iterations, RMS net force over the mean contact force,
    contacts, rebuilds).
    """
    n = pos.shape[0]
    f_inc = 1.1
    f_dec = 0.5
    f_alpha = 0.99
    dt_min = 0.02 * dt0
    box = (0.0, lx, 0.0, ly)
    period = (lx, ly)
    fixed = np.zeros(n, np.int64)
    inv_mass = np.ones(n)
    vel = np.zeros((n, 2))
    force = np.zeros((n, 2))
    per = np.zeros((n, 2))
    ref = np.empty((n, 2))
    _wrap_all(pos, ref, lx, ly)
    row_start, pair_j, tr_start, tr_pair = _neighbours(pos, radius, fixed, box, period, skin,
                                                       cell)
    pair_f = np.zeros((pair_j.shape[0], 2))
    pair_fn = np.zeros(pair_j.shape[0])
    rebuilds = 1
    dt = dt0
    alpha = alpha0
    n_pos = 0
    it = 0
    v2 = 0.0
    log_every = max(1, max_iter // max(1, log.shape[0]))
    while True:
        touching, total, f_max2, f_sum2, power = _overlap_forces(
            pos, vel, radius, inv_mass, row_start, pair_j, tr_start, tr_pair, period, pair_f,
            pair_fn, force, per,
        )
        f_rms = np.sqrt(f_sum2 / n)
        if it % log_every == 0 and it // log_every < log.shape[0]:
            k = it // log_every
            log[k, 0] = it
            log[k, 1] = np.sqrt(f_max2)
            log[k, 2] = f_rms
            log[k, 3] = touching
        if touching == 0 or f_rms < f_tol * total / touching or it >= max_iter:
            break
        back = False
        if power > 0.0:
            n_pos += 1
            if n_pos > n_delay:
                dt = min(dt * f_inc, dt_max)
                alpha *= f_alpha
        else:
            n_pos = 0
            dt = max(dt * f_dec, dt_min)
            alpha = alpha0
            back = True
            v2 = 0.0
            power = 0.0
        # |v + dt F|^2 from the sums, so the mixing needs no extra pass over the particles
        vk2 = max(v2 + 2.0 * dt * power + dt * dt * f_sum2, 0.0)
        mix = alpha * np.sqrt(vk2 / f_sum2) if f_sum2 > 0.0 else 0.0
        _fire_move(pos, vel, force, ref, dt, alpha, mix, back, max_step, per)
        v2 = 0.0
        travel2 = 0.0
        for i in range(n):
            v2 += per[i, 0]
            travel2 = max(travel2, per[i, 1])
        if travel2 > 0.25 * skin * skin:
            _wrap_all(pos, ref, lx, ly)
            row_start, pair_j, tr_start, tr_pair = _neighbours(pos, radius, fixed, box, period,
                                                               skin, cell)
            pair_f = np.zeros((pair_j.shape[0], 2))
            pair_fn = np.zeros(pair_j.shape[0])
            rebuilds += 1
        it += 1
    _wrap_all(pos, ref, lx, ly)
    ratio = f_rms / (total / touching) if touching else 0.0
    return it, ratio, touching, rebuilds


def _touching_pairs(pos, radius, box, period):
    """Pairs ``i < j`` with centre distance below r_i + r_j, that distance and the contacts
    of every disk, O(N): the engine's half list without skin, minimum image along the
    periodic directions (``period`` as the engine's: None or (Lx, Ly), 0 = not periodic)."""
    n = pos.shape[0]
    row_start, pair_j = build_pairs(pos, radius, None, np.zeros(n, np.int64), box, period, 0.0,
                                    2.0 * float(radius.max()), None, None)
    i = np.repeat(np.arange(n), np.diff(row_start))
    d = pos[i] - pos[pair_j]
    dx, dy = minimum_image(d[:, 0], d[:, 1], period)
    dist = np.hypot(dx, dy)
    touch = dist < radius[i] + radius[pair_j]
    i, j = i[touch], pair_j[touch]
    return i, j, dist[touch], np.bincount(i, minlength=n) + np.bincount(j, minlength=n)


# --------------------------------------------------------------------------------------------
# public API
# --------------------------------------------------------------------------------------------


@dataclass
class PackingReport:
    """Contact statistics of a packing (pairs with centre distance below the radius sum)."""

    contacts: int
    coordination: float  # 2 contacts / disks, rattlers included
    rattlers: int  # disks with fewer than 2 contacts
    mechanical_coordination: float  # rattlers excluded
    max_overlap: float  # largest overlap over the smaller radius
    mean_overlap: float  # mean overlap over the mean radius of the pair
    packing_fraction: float


def packing_report(scene: Scene) -> PackingReport:
    """Coordination and overlaps of a periodic (or bounded) disk scene, O(N)."""
    pos = np.ascontiguousarray(scene.pos, dtype=np.float64)
    radius = np.ascontiguousarray(scene.radius, dtype=np.float64)
    xmin, xmax, ymin, ymax = (float(v) for v in scene.box)
    lx = (xmax - xmin) if scene.periodic[0] else 0.0
    ly = (ymax - ymin) if scene.periodic[1] else 0.0
    period = (lx, ly) if (lx > 0 or ly > 0) else None
    i, j, dist, z = _touching_pairs(pos, radius, (xmin, xmax, ymin, ymax), period)
    overlap = radius[i] + radius[j] - dist
    rattler = z < 2
    n_mech = int(np.count_nonzero(~rattler))
    contacts_mech = int(np.count_nonzero(~rattler[i] & ~rattler[j]))
    return PackingReport(
        contacts=int(i.size),
        coordination=2.0 * i.size / max(pos.shape[0], 1),
        rattlers=int(np.count_nonzero(rattler)),
        mechanical_coordination=2.0 * contacts_mech / max(n_mech, 1),
        max_overlap=float(np.max(overlap / np.minimum(radius[i], radius[j]), initial=0.0)),
        mean_overlap=float(np.mean(2.0 * overlap / (radius[i] + radius[j]))) if i.size else 0.0,
        packing_fraction=float(np.pi * np.sum(radius**2) / scene.area),
    )


def _relax(pos, radius, length, balance, max_iterations):
    """FIRE on ``pos`` in place; returns (iterations, unbalanced ratio, contacts, contacts
    per disk)."""
    d_mean = 2.0 * float(np.mean(radius))
    skin = 0.3 * d_mean
    cell = 2.0 * float(radius.max()) + skin
    box = (0.0, length, 0.0, length)
    period = (length, length)
    # relax the disks in cell order (the engine's binning), so that neighbours are near in
    # memory; they go back to their own order afterwards
    order = bin_particles(pos, box, cell, period)[3]
    moved = np.ascontiguousarray(pos[order])
    # unit mass and stiffness: omega_max^2 <= 2 Z k / m, so dt 0.4 is stable up to Z = 12;
    # FIRE backs off by itself where it is not
    iterations, ratio, contacts, _ = _fire(
        moved, np.ascontiguousarray(radius[order]), length, length, skin, cell, 0.05, 0.4,
        0.05 * float(radius.min()), float(balance), int(max_iterations), np.zeros((0, 4)),
    )
    pos[order] = moved
    per_disk = _touching_pairs(pos, radius, box, period)[3]
    return iterations, ratio, contacts, per_disk


def dense_periodic_packing(
    n: int,
    d_min: float,
    d_max: float,
    packing_fraction: float,
    kn: float,
    friction: float,
    seed: int = 0,
    *,
    ks: float | None = None,
    density: float = 2650.0,
    balance: float = 1e-3,
    max_iterations: int = 100_000,
    tile_above: int | None = 40_000,
    origin: tuple[float, float] = (0.0, 0.0),
    threads: int | None = None,
) -> Scene:
    """A jammed periodic packing of ``n`` disks, diameters uniform in [d_min, d_max].

    The square periodic box has side ``sqrt(sum(pi r^2) / packing_fraction)`` and its lower
    left corner at ``origin``. The random placement is relaxed by FIRE until the RMS net
    force on the disks falls below ``balance`` times the mean contact force (the "mean
    unbalanced force ratio" of PFC practice), or after ``max_iterations`` (with a warning).
    Material: ``kn``, ``ks`` (default kn / 2), ``friction``, ``density``; no damping.
    The returned scene has zero velocities and an empty contact history. Deterministic for
    a given ``seed``, bit for bit whatever the thread count (sums run in a fixed order).
    A packing fraction below jamming (about 0.84) gives a loose packing and a warning.

    Cost. Each FIRE iteration is O(N), but the iterations needed grow like sqrt(N) (the
    slowest modes span the box): on one core, 2,000 disks take 8,000 iterations (1.5 s),
    22,500 disks 10,000 (17 s), 90,000 disks 23,000 (4 min) at the default balance 1e-3;
    ``balance=1e-2`` needs about 4 times fewer. So above ``tile_above`` disks the packing
    is a k x k repeat of a relaxed periodic packing of ceil(n / k^2) <= ``tile_above``
    disks (k = ceil(sqrt(n / tile_above))): exactly balanced as well (every copy sees the
    same neighbours as the original), O(N) in total, but periodic with period L / k; the
    at most k^2 - 1 surplus disks are rattlers (no contact) removed from distinct copies,
    which leaves the balance intact and lowers the packing fraction by the area of those
    few disks (k^2 - 1 of n at most). ``tile_above=None`` always relaxes one random packing.
    """
    if int(n) != n or n < 2:
        raise ValueError(f"n must be an integer >= 2, got {n!r}")
    n = int(n)
    if not (np.isfinite(d_min) and np.isfinite(d_max) and 0 < d_min <= d_max):
        raise ValueError(f"diameters need 0 < d_min <= d_max, got {d_min!r}, {d_max!r}")
    if not (0 < packing_fraction < 0.9069):
        raise ValueError(
            f"packing_fraction must be in (0, 0.9069) (hexagonal limit), got {packing_fraction!r}"
        )
    if not (balance > 0):
        raise ValueError(f"balance must be > 0, got {balance!r}")
    if tile_above is not None and tile_above < 100:
        raise ValueError(f"tile_above must be None or >= 100, got {tile_above!r}")
    ks = kn / 2.0 if ks is None else ks
    material = Material(kn=float(kn), ks=float(ks), friction=float(friction),
                        density=float(density))
    material.validate()

    k = 1 if tile_above is None or n <= tile_above else int(np.ceil(np.sqrt(n / tile_above)))
    n_base = -(-n // (k * k))
    rng = np.random.default_rng(seed)
    radius = 0.5 * rng.uniform(d_min, d_max, n_base)
    if d_min == d_max:
        radius[:] = 0.5 * d_min
    length = float(np.sqrt(np.pi * np.sum(radius**2) / packing_fraction))
    # the engine needs the periodic length above 2 x (largest diameter + skin)
    if length <= 2.0 * (d_max + 0.3 * float(np.mean(radius))):
        raise ValueError(
            f"{n} disks make a box of side {length:.4g} m, too small for periodicity with "
            f"diameters up to {d_max:.4g} m; use more disks"
        )
    pos = np.ascontiguousarray(rng.uniform(0.0, length, (n_base, 2)))

    import numba

    previous = numba.get_num_threads()
    if threads is not None:
        numba.set_num_threads(threads)
    try:
        iterations, ratio, contacts, per_disk = _relax(pos, radius, length, balance,
                                                       max_iterations)
    finally:
        numba.set_num_threads(previous)
    if contacts < n_base:
        warnings.warn(
            f"dense_periodic_packing: {contacts} contacts for {n_base} disks at packing "
            f"fraction {packing_fraction:g}: below jamming (about 0.84 for such disks) the "
            "relaxed packing is loose",
            RuntimeWarning,
            stacklevel=2,
        )
    elif ratio >= balance:
        warnings.warn(
            f"dense_periodic_packing: FIRE stopped after {iterations} iterations with an "
            f"unbalanced force ratio of {ratio:.3g} (asked {balance:g})",
            RuntimeWarning,
            stacklevel=2,
        )
    if k > 1:
        pos, radius, length = _tile(pos, radius, length, k, n, per_disk)
    x0, y0 = origin
    return Scene.from_arrays(
        pos[:, 0] + x0, pos[:, 1] + y0, radius, material,
        (x0, x0 + length, y0, y0 + length), periodic=(True, True),
    )


def _tile(pos, radius, length, k, n, per_disk):
    """k x k copies of a periodic packing, trimmed to ``n`` disks by removing rattlers."""
    n_base = radius.shape[0]
    surplus = k * k * n_base - n
    rattlers = np.flatnonzero(per_disk == 0)
    if surplus > rattlers.size:
        raise ValueError(
            f"cannot trim {surplus} disks from {k}x{k} copies of a packing with only "
            f"{rattlers.size} rattlers; ask for a multiple of {k * k} disks"
        )
    keep = np.ones((k * k, n_base), bool)
    # copy c loses (at most) one rattler, a different one in each copy
    for c in range(surplus):
        keep[c, rattlers[c % rattlers.size]] = False
    shift = np.array([(a, b) for b in range(k) for a in range(k)], np.float64) * length
    tiled = (pos[None, :, :] + shift[:, None, :])[keep]
    radii = np.broadcast_to(radius, (k * k, n_base))[keep]
    return np.ascontiguousarray(tiled), np.ascontiguousarray(radii), k * length
