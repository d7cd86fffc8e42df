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

Cost: cell list and Verlet list with a skin, O(N) per iteration, Numba-parallel; large
packings are tiled from a relaxed periodic packing of at most 40,000 disks (see the function).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from gcrflow.engine.state import Material, Scene

__all__ = ["PackingReport", "dense_periodic_packing", "packing_report"]


# --------------------------------------------------------------------------------------------
# neighbour search: square cells, full Verlet list (each pair listed from both ends, so the
# force loop writes only its own particle and runs in parallel without atomics)
# --------------------------------------------------------------------------------------------


@njit(cache=True, error_model="numpy")
def _wrap(d, length):
    return d - length * np.floor(d / length + 0.5)


@njit(cache=True, error_model="numpy")
def _bin(pos, lx, ly, cell):
    ncx = max(1, int(lx / cell))
    ncy = max(1, int(ly / cell))
    sx = lx / ncx
    sy = ly / ncy
    n = pos.shape[0]
    cell_of = np.empty(n, np.int64)
    counts = np.zeros(ncx * ncy + 1, np.int64)
    for i in range(n):
        cx = int(np.floor(pos[i, 0] / sx)) % ncx
        cy = int(np.floor(pos[i, 1] / sy)) % ncy
        c = cy * ncx + cx
        cell_of[i] = c
        counts[c + 1] += 1
    start = np.cumsum(counts)
    fill = start[:-1].copy()
    items = np.empty(n, np.int64)
    for i in range(n):
        c = cell_of[i]
        items[fill[c]] = i
        fill[c] += 1
    return ncx, ncy, start, items, cell_of


@njit(cache=True, error_model="numpy")
def _scan(i, pos, radius, lx, ly, skin, grid, out, base, write):
    ncx, ncy, start, items, cell_of = grid
    cx0 = cell_of[i] % ncx
    cy0 = cell_of[i] // ncx
    cells = np.empty(9, np.int64)
    m = 0
    for oy in range(-1, 2):
        for ox in range(-1, 2):
            c = ((cy0 + oy) % ncy) * ncx + (cx0 + ox) % ncx
            seen = False
            for q in range(m):
                if cells[q] == c:
                    seen = True
            if not seen:
                cells[m] = c
                m += 1
    k = 0
    for q in range(m):
        c = cells[q]
        for t in range(start[c], start[c + 1]):
            j = items[t]
            if j == i:
                continue
            dx = _wrap(pos[i, 0] - pos[j, 0], lx)
            dy = _wrap(pos[i, 1] - pos[j, 1], ly)
            cut = radius[i] + radius[j] + skin
            if dx * dx + dy * dy < cut * cut:
                if write:
                    out[base + k] = j
                k += 1
    return k


@njit(cache=True, parallel=True, error_model="numpy")
def _full_list(pos, radius, lx, ly, skin, cell):
    n = pos.shape[0]
    grid = _bin(pos, lx, ly, cell)
    counts = np.zeros(n + 1, np.int64)
    dummy = np.empty(0, np.int64)
    for i in prange(n):
        counts[i + 1] = _scan(i, pos, radius, lx, ly, skin, grid, dummy, 0, False)
    row = np.cumsum(counts)
    nbr = np.empty(row[n], np.int64)
    for i in prange(n):
        _scan(i, pos, radius, lx, ly, skin, grid, nbr, row[i], True)
    return row, nbr


@njit(cache=True, error_model="numpy")
def _near(d, length):
    """Minimum image of a separation known to be shorter than 1.5 periods."""
    if d > 0.5 * length:
        return d - length
    if d < -0.5 * length:
        return d + length
    return d


@njit(cache=True, parallel=True, error_model="numpy")
def _overlap_forces(pos, vel, radius, row, nbr, lx, ly, force, per):
    """Net force of unit-stiffness overlaps, written to ``force``; per particle, ``per``
    receives (touching pairs, sum of their overlaps, largest overlap / smaller radius,
    squared net force, power F . v), reduced by :func:`_reduce` in a fixed order."""
    n = pos.shape[0]
    for i in prange(n):
        fx = 0.0
        fy = 0.0
        touching = 0.0
        total = 0.0
        worst = 0.0
        for k in range(row[i], row[i + 1]):
            j = nbr[k]
            dx = _near(pos[i, 0] - pos[j, 0], lx)
            dy = _near(pos[i, 1] - pos[j, 1], ly)
            rs = radius[i] + radius[j]
            d2 = dx * dx + dy * dy
            if d2 < rs * rs:
                r = np.sqrt(d2)
                ov = rs - r
                if r > 0.0:
                    fx += ov * dx / r
                    fy += ov * dy / r
                worst = max(worst, ov / min(radius[i], radius[j]))
                touching += 1.0
                total += ov
        force[i, 0] = fx
        force[i, 1] = fy
        per[i, 0] = touching
        per[i, 1] = total
        per[i, 2] = worst
        per[i, 3] = fx * fx + fy * fy
        per[i, 4] = fx * vel[i, 0] + fy * vel[i, 1]


@njit(cache=True, error_model="numpy")
def _reduce(per):
    """Serial sums (and maxima) of the per-particle columns: the same bits whatever the
    thread count. Returns (touching, total overlap, worst, max F^2, sum F^2, power)."""
    touching = 0.0
    total = 0.0
    worst = 0.0
    f_max2 = 0.0
    f_sum2 = 0.0
    power = 0.0
    for i in range(per.shape[0]):
        touching += per[i, 0]
        total += per[i, 1]
        worst = max(worst, per[i, 2])
        f_max2 = max(f_max2, per[i, 3])
        f_sum2 += per[i, 3]
        power += per[i, 4]
    return int(touching), total, worst, f_max2, f_sum2, power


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
    goes to ``log``. Returns (iterations, RMS net force over the mean contact force, largest
    overlap ratio, contacts, rebuilds).
    """
    n = pos.shape[0]
    f_inc = 1.1
    f_dec = 0.5
    f_alpha = 0.99
    dt_min = 0.02 * dt0
    vel = np.zeros((n, 2))
    force = np.zeros((n, 2))
    per = np.zeros((n, 5))
    ref = np.empty((n, 2))
    _wrap_all(pos, ref, lx, ly)
    row, nbr = _full_list(pos, radius, lx, ly, skin, cell)
    rebuilds = 1
    dt = dt0
    alpha = alpha0
    n_pos = 0
    it = 0
    v2 = 0.0
    log_every = max(1, max_iter // max(1, log.shape[0]))
    while True:
        _overlap_forces(pos, vel, radius, row, nbr, lx, ly, force, per)
        touching, total, worst, f_max2, f_sum2, power = _reduce(per)
        f_rms = np.sqrt(f_sum2 / n)
        if it % log_every == 0 and it // log_every < log.shape[0]:
            k = it // log_every
            log[k, 0] = it
            log[k, 1] = np.sqrt(f_max2)
            log[k, 2] = f_rms
            log[k, 3] = touching // 2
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
            row, nbr = _full_list(pos, radius, lx, ly, skin, cell)
            rebuilds += 1
        it += 1
    _wrap_all(pos, ref, lx, ly)
    mean_force = total / touching if touching else 0.0
    ratio = f_rms / mean_force if touching else 0.0
    return it, ratio, worst, touching // 2, rebuilds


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
    xmin, xmax, ymin, ymax = scene.box
    lx = (xmax - xmin) if scene.periodic[0] else 4.0 * (xmax - xmin + radius.max())
    ly = (ymax - ymin) if scene.periodic[1] else 4.0 * (ymax - ymin + radius.max())
    shifted = pos - np.array([xmin, ymin])
    row, nbr = _full_list(shifted, radius, lx, ly, 0.0, 2.0 * float(radius.max()))
    i = np.repeat(np.arange(pos.shape[0]), np.diff(row))
    keep = i < nbr
    i, j = i[keep], nbr[keep]
    d = shifted[i] - shifted[j]
    d[:, 0] -= lx * np.floor(d[:, 0] / lx + 0.5)
    d[:, 1] -= ly * np.floor(d[:, 1] / ly + 0.5)
    dist = np.hypot(d[:, 0], d[:, 1])
    touch = dist < radius[i] + radius[j]
    i, j, dist = i[touch], j[touch], dist[touch]
    overlap = radius[i] + radius[j] - dist
    z = np.bincount(i, minlength=pos.shape[0]) + np.bincount(j, minlength=pos.shape[0])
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
    # unit mass and stiffness: omega_max^2 <= 2 Z k / m, so dt 0.4 is stable up to Z = 12;
    # FIRE backs off by itself where it is not
    iterations, ratio, _, contacts, _ = _fire(
        pos, radius, length, length, skin, cell, 0.05, 0.4, 0.05 * float(radius.min()),
        float(balance), int(max_iterations), np.zeros((0, 4)),
    )
    row, nbr = _full_list(pos, radius, length, length, 0.0, cell)
    per = np.zeros((radius.shape[0], 5))
    _overlap_forces(pos, np.zeros_like(pos), radius, row, nbr, length, length,
                    np.zeros_like(pos), per)
    return iterations, ratio, contacts, per[:, 0].astype(np.int64)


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
