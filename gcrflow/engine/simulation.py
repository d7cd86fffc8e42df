"""The engine's Python front: resolve a scene's physics, run the compiled loop, report.

``run(scene, steps)`` never mutates its input; it returns a :class:`RunResult` with the
advanced scene, the contact list, the Love-Weber stress and the wall forces, or raises
:class:`SimulationError` (a stability guard fired) or ``ValueError`` (a bad scene or step).
"""

from __future__ import annotations

import dataclasses
import time as _time
from dataclasses import dataclass

import numba
import numpy as np

from . import guards, loop
from .clump_mass import clumps_mass_properties
from .guards import SimulationError
from .neighbors import csr_from_lists, minimum_image, segment_closest
from .reorder import cell_order, inverse, permuted, restart_order
from .state import Bonds, ContactHistory, RestartState, Scene, state_fingerprint
from .timestep import critical_step_from_bound

INTEGRATORS = {"verlet": loop.VERLET, "leapfrog": loop.LEAPFROG}
#: scenes smaller than this run on one thread unless ``threads`` is given
SERIAL_BELOW = 4096
#: steps between two renumberings of the particles by cell (``reorder``), at multiples of the
#: absolute step count so that a run split in two renumbers at the same steps
CELL_SORT_EVERY = 10_000


@dataclass
class Contacts:
    """Touching contacts (pair, wall and intact bonds), wall contacts with ``j = -1 - wall``.

    n points from i to j and t is n rotated by +90 degrees; the force of i on j is
    ``fn n + ft t`` (fn > 0 in compression), the force on i its opposite.
    """

    i: np.ndarray
    j: np.ndarray
    fn: np.ndarray
    ft: np.ndarray
    nx: np.ndarray
    ny: np.ndarray
    cx: np.ndarray
    cy: np.ndarray

    @property
    def count(self) -> int:
        return self.i.shape[0]


@dataclass
class RunResult:
    scene: Scene
    contacts: Contacts
    stress: np.ndarray  # (2, 2) Love-Weber over scene.area, Pa, compression positive
    wall_force: np.ndarray  # (W, 2) force of the particles on each wall, N per m
    dt: float
    dt_critical: float
    steps: int
    rebuilds: int
    wall_time_s: float
    features: dict


@dataclass
class _Prepared:
    """Arrays in the layout the compiled loop takes, plus what is needed to unpack them."""

    particles: tuple
    clumps: tuple | None
    walls: tuple | None
    bonds: tuple | None
    bond_ends: tuple | None
    nb: tuple
    wnb: tuple | None
    geometry: tuple
    physics: tuple
    springs: tuple
    rotation: bool
    features: dict
    #: the scene's own loop state from the run that produced it, None if absent or stale
    restart: RestartState | None = None


def _f(a, shape=None) -> np.ndarray:
    out = np.ascontiguousarray(a, dtype=np.float64).copy()
    return out if shape is None else out.reshape(shape)


def default_skin(radius: np.ndarray) -> float:
    """Verlet skin: 0.3 of the mean radius (a rebuild when a disk moved 0.15 r)."""
    return 0.3 * float(np.mean(radius)) if radius.size else 0.0


def neighbour_cell_size(radius: np.ndarray, box, skin: float) -> float:
    """Side of the neighbour grid's cells: the largest diameter plus the skin, coarser in a
    sparse scene (at most about 4 disks' share of the area per cell) so the grid stays O(N)."""
    xmin, xmax, ymin, ymax = box
    cell = 2.0 * float(radius.max(initial=0.0)) + skin
    return max(cell, float(np.sqrt((xmax - xmin) * (ymax - ymin) / (4.0 * radius.shape[0]))))


def _unwrap_members(pos: np.ndarray, clump: np.ndarray, period) -> None:
    """Make each periodic clump's members contiguous (minimum image to its first member)."""
    if period is None or clump.size == 0 or clump.max() < 0:
        return
    first: dict[int, int] = {}
    for i in np.flatnonzero(clump >= 0):
        c = int(clump[i])
        if c not in first:
            first[c] = i
            continue
        ref = first[c]
        dx, dy = minimum_image(pos[i, 0] - pos[ref, 0], pos[i, 1] - pos[ref, 1], period)
        pos[i, 0] = pos[ref, 0] + dx
        pos[i, 1] = pos[ref, 1] + dy


def prepare(scene: Scene, skin: float | None = None, max_overlap: float = 0.5,
            specialize: bool = True, damping_flow=None, *, checked: bool = False) -> _Prepared:
    """Copy the scene into loop arrays, choosing the physics it needs (None = compiled out).
    ``damping_flow``: see :func:`run`. ``checked``: the scene's restart state, if any, is
    known to be its own (``run`` checked it once), so its fingerprint is not hashed again.

    ``specialize=False`` compiles every feature in (idle where the scene does not use it):
    the baseline against which the specialised loop's savings are measured.
    """
    scene.validate()
    restart = scene.restart
    if restart is not None and not checked and not restart.valid_for(scene):
        restart = None
    mat = scene.material
    n = scene.count
    pos = _f(scene.pos, (n, 2))
    vel = _f(scene.vel, (n, 2))
    radius = _f(scene.radius)
    clump = np.ascontiguousarray(scene.clump, dtype=np.int64).copy()
    fixed = np.ascontiguousarray(scene.fixed, dtype=np.int64).copy()
    xmin, xmax, ymin, ymax = scene.box
    lx = (xmax - xmin) if scene.periodic[0] else 0.0
    ly = (ymax - ymin) if scene.periodic[1] else 0.0
    period = (lx, ly) if (lx > 0 or ly > 0) else None
    every = not specialize
    has_clumps = scene.clump_count > 0 or every
    has_walls = scene.walls.count > 0 or every
    has_bonds = _intact_bonds(scene) or every
    pair_shear = mat.friction > 0 or every
    rolling = mat.rolling_friction > 0 or every
    wall_shear = has_walls and (mat.wall_friction > 0 or every)
    pair_torque = pair_shear or rolling or has_bonds
    rotation = pair_torque or wall_shear or has_clumps
    features = dict(
        rotation=rotation, shear=pair_shear, rolling=rolling, clumps=has_clumps,
        walls=has_walls, bonds=has_bonds, periodic=period is not None,
        gravity=(mat.gravity_x != 0 or mat.gravity_y != 0) or every,
        viscous_damping=mat.damping_ratio > 0 or every,
        local_damping=mat.local_damping > 0 or every,
    )

    mass = mat.density * np.pi * radius**2
    inertia = 0.5 * mass * radius**2
    inv_mass = np.where(fixed != 0, 0.0, 1.0 / mass)
    inv_inertia = np.where(fixed != 0, 0.0, 1.0 / inertia)
    omega = _f(scene.omega) if rotation else None
    vel[fixed != 0] = 0.0

    clumps = None
    if has_clumps:
        ncl = scene.clump_count
        members = np.flatnonzero(clump >= 0)
        if np.any(fixed[members] != 0):
            raise ValueError("a clump member is marked fixed; fix whole clumps with walls instead")
        counts = np.bincount(clump[members], minlength=ncl)
        if np.any(counts == 0):
            raise ValueError(f"clump {int(np.flatnonzero(counts == 0)[0])} has no member disks")
        order = members[np.argsort(clump[members], kind="stable")]
        cstart = np.zeros(ncl + 1, np.int64)
        np.cumsum(counts, out=cstart[1:])
        if restart is not None and ncl:  # continue the clumps' own integrated state exactly
            cmass, com, cinertia = (_f(restart.clump_mass), _f(restart.clump_com),
                                    _f(restart.clump_inertia))
            cvel, comega, cangle = (_f(restart.clump_vel), _f(restart.clump_omega),
                                    _f(restart.clump_angle))
            offsets = _f(restart.clump_offset)
        else:
            _unwrap_members(pos, clump, period)
            if ncl:
                cmass, com, cinertia = clumps_mass_properties(
                    pos[:, 0], pos[:, 1], radius, clump, mat.density
                )
            else:  # compiled in but idle
                cmass, com, cinertia = np.zeros(0), np.zeros((0, 2)), np.zeros(0)
            cmass = _f(cmass)
            com = _f(com, (ncl, 2))
            cinertia = _f(cinertia)
            offsets = np.zeros((n, 2))
            offsets[members] = pos[members] - com[clump[members]]
            comega = np.zeros(ncl)
            np.add.at(comega, clump[members], scene.omega[members])
            comega /= counts
            rel = offsets[members]
            spin_vel = np.stack([-comega[clump[members]] * rel[:, 1],
                                 comega[clump[members]] * rel[:, 0]], 1)
            cvel = np.zeros((ncl, 2))
            np.add.at(cvel, clump[members], vel[members] - spin_vel)
            cvel /= counts[:, None]
            cangle = np.zeros(ncl)
        inv_mass[members] = 1.0 / cmass[clump[members]]
        inv_inertia[members] = 1.0 / cinertia[clump[members]]
        clumps = (
            cstart, np.ascontiguousarray(order, np.int64), com, cvel, cangle, comega, cmass,
            cinertia, 1.0 / cmass, 1.0 / cinertia, offsets, clump, np.zeros((ncl, 2)),
            np.zeros(ncl),
        )
        loop.place_members(pos, vel, omega, com, cvel, clumps[4], comega, cstart, clumps[1],
                           offsets)
    particles = (pos, vel, omega, radius, mass, inertia, inv_mass, inv_inertia,
                 clump if has_clumps else None, fixed)

    if skin is None:
        skin = default_skin(radius)
    if not (skin >= 0 and np.isfinite(skin)):
        raise ValueError(f"neighbour skin must be >= 0, got {skin!r}")
    cell_size = neighbour_cell_size(radius, scene.box, skin)
    for axis, length in (("x", lx), ("y", ly)):
        if length and length <= 2.0 * cell_size:
            raise ValueError(
                f"periodic {axis} length {length} m must exceed twice the neighbour cutoff "
                f"{cell_size} m (2 x largest diameter + skin)"
            )
    geometry = ((float(xmin), float(xmax), float(ymin), float(ymax)), period, float(skin),
                cell_size)

    zeta = float(mat.damping_ratio) if features["viscous_damping"] else None
    alpha = float(mat.local_damping) if features["local_damping"] else None
    gravity = (float(mat.gravity_x), float(mat.gravity_y)) if features["gravity"] else None
    law = (mat.kn, mat.ks, mat.friction, zeta, mat.rolling_friction, mat.rolling_stiffness,
           mat.bond_kn, mat.bond_ks, mat.bond_tensile_strength, mat.bond_shear_strength)
    wall_law = (mat.kn, mat.ks, mat.wall_friction, zeta, mat.rolling_friction,
                mat.rolling_stiffness)
    physics = (law, wall_law, period, gravity, alpha, float(max_overlap),
               _loop_flow(damping_flow, alpha, period))
    # the springs that act (an idle, compiled-in feature adds no stiffness)
    real_bonds = _intact_bonds(scene)
    springs = (mat.kn, mat.ks, mat.rolling_stiffness if mat.rolling_friction > 0 else 0.0,
               mat.bond_kn if real_bonds else 0.0, mat.bond_ks if real_bonds else 0.0)

    bonds = bond_ends = None
    if has_bonds:
        b = scene.bonds
        bonds = (_f(b.rest), _f(b.shear, (b.count, 2)),
                 np.ascontiguousarray(b.broken, np.int64).copy(),
                 np.ascontiguousarray(b.break_step, np.int64).copy(), _f(b.break_x),
                 _f(b.break_y))
        bond_ends = (np.ascontiguousarray(b.i, np.int64), np.ascontiguousarray(b.j, np.int64))

    # the scene's contact history as "old" lists, carried into the first neighbour lists
    h = scene.history
    hi = np.asarray(h.i, np.int64)
    hj = np.asarray(h.j, np.int64)
    is_pair = hj >= 0
    lo = np.minimum(hi[is_pair], hj[is_pair])
    hi_ = np.maximum(hi[is_pair], hj[is_pair])
    sign = np.where(hi[is_pair] <= hj[is_pair], 1.0, -1.0)[:, None]
    values = np.column_stack([h.shear[is_pair] * sign, h.rolling[is_pair] * sign[:, 0]])
    ps, pj, pv = csr_from_lists(n, lo, hi_, values)
    wall_rows = ~is_pair
    ws, wj, wv = csr_from_lists(
        n, hi[wall_rows], -1 - hj[wall_rows],
        np.column_stack([h.shear[wall_rows], h.rolling[wall_rows]]),
    )
    empty2 = np.zeros((0, 2))
    old_nb = (
        ps, pj, np.zeros(n + 1, np.int64), np.zeros(0, np.int64),
        np.zeros(0, np.int64) if has_bonds else None,
        np.ascontiguousarray(pv[:, :2]) if pair_shear else None,
        np.ascontiguousarray(pv[:, 2]) if rolling else None,
        empty2, empty2.copy() if pair_torque else None, np.zeros(0), np.zeros((n, 2)),
    )
    walls = old_wnb = None
    if has_walls:
        w = scene.walls
        walls = (_f(w.p0, (w.count, 2)), _f(w.p1, (w.count, 2)), _f(w.vel, (w.count, 2)),
                 np.ascontiguousarray(w.servo, np.int64).copy(), _f(w.servo_force),
                 _f(w.servo_gain), _f(w.servo_vmax), np.zeros((w.count, 2)))
        old_wnb = (
            ws, wj, np.ascontiguousarray(wv[:, :2]) if wall_shear else None,
            np.ascontiguousarray(wv[:, 2]) if rolling else None, empty2,
            np.zeros(0) if (wall_shear or rolling) else None, np.zeros(0), np.zeros(w.count),
        )
    nb, wnb = loop.rebuild(particles, clumps, walls, bonds, bond_ends, old_nb, old_wnb, geometry)
    return _Prepared(particles, clumps, walls, bonds, bond_ends, nb, wnb, geometry, physics,
                     springs, rotation, features, restart)


@dataclass
class _Continuation:
    """The loop arrays a run ended with, kept on its result scene's restart state: a run of
    that scene whose walls' controls alone were changed since (a lab stage re-targeting its
    walls between chunks) goes on in them, without copying, re-listing or renumbering the
    scene. The same arithmetic as preparing it again, at a cost independent of its size.
    Used once: the next run advances the arrays."""

    prep: _Prepared
    end: Scene  # the end state in the run's particle order
    order: np.ndarray | None
    key: tuple  # (skin, max_overlap, specialize, cell_sort_every) of the run
    used: bool = False

    def __deepcopy__(self, memo) -> None:
        return None  # a copied scene prepares its own arrays (the same arithmetic)


def _offer_continuation(scene: Scene, continuation: _Continuation) -> None:
    if scene.restart is not None:
        scene.restart.continuation = continuation


def _take_continuation(scene: Scene, key: tuple, damping_flow):
    """(scene in the loop's order, order, prepared arrays) to continue the run that produced
    ``scene`` (its restart state already checked to be the scene's), with the scene's wall
    controls and ``damping_flow``; None where ``prepare`` must run: another skin or option,
    a renumbering step, a bond set compiled out since, or the arrays already advanced."""
    c = None if scene.restart is None else scene.restart.continuation
    if not isinstance(c, _Continuation) or c.used or c.key != key or c.end.step != scene.step:
        return None
    every = key[3]
    if (every and scene.step % every == 0) or (c.prep.bonds is not None) != _intact_bonds(scene):
        return None
    c.used = True
    prep = c.prep
    w = scene.walls
    if prep.walls is not None:
        for k, control in ((2, w.vel), (3, w.servo), (4, w.servo_force), (5, w.servo_gain),
                           (6, w.servo_vmax)):
            prep.walls[k][:] = control
    physics = prep.physics
    prep.physics = physics[:6] + (_loop_flow(damping_flow, physics[4], physics[2]),)
    prep.restart = c.end.restart
    inner = dataclasses.replace(c.end, walls=w, time=scene.time)
    return inner, c.order, prep


def _intact_bonds(scene: Scene) -> bool:
    """Whether the scene has a bond that still holds (the loop then compiles bonds in)."""
    return scene.bonds.count > 0 and bool(np.any(scene.bonds.broken == 0))


def _loop_flow(damping_flow, alpha, period) -> tuple | None:
    """The loop's background flow: ``damping_flow`` checked (:func:`_damping_flow`), None
    without one or without local damping (``alpha`` None: nothing refers to it)."""
    if damping_flow is None:
        return None
    flow = _damping_flow(damping_flow, period)
    return None if alpha is None else flow


def _damping_flow(damping_flow, period) -> tuple:
    """(Lxx, Lxy, Lyx, Lyy, ox, oy) of ``damping_flow`` = (velocity gradient 2 x 2, origin);
    ValueError naming what is wrong."""
    try:
        gradient, origin = damping_flow
        grad = np.asarray(gradient, np.float64)
        orig = np.asarray(origin, np.float64)
    except (TypeError, ValueError):
        raise ValueError("damping_flow must be (velocity gradient 2 x 2 in 1/s, origin (x, y) "
                         f"in m), got {damping_flow!r}") from None
    if grad.shape != (2, 2) or orig.shape != (2,) or not (
            np.all(np.isfinite(grad)) and np.all(np.isfinite(orig))):
        raise ValueError("damping_flow must be (velocity gradient 2 x 2 in 1/s, origin (x, y) "
                         f"in m) of finite numbers, got {damping_flow!r}")
    if period is not None:
        raise ValueError("damping_flow is for bounded specimens: positions in a periodic box "
                         "are wrapped, so a background flow L (x - origin) would jump")
    return (float(grad[0, 0]), float(grad[0, 1]), float(grad[1, 0]), float(grad[1, 1]),
            float(orig[0]), float(orig[1]))


def _critical(prep: _Prepared, damping_ratio: float) -> float:
    lam = loop.critical_bound(prep.particles, prep.clumps, prep.walls, prep.bonds, prep.nb,
                              prep.wnb, prep.springs, prep.geometry[1], prep.rotation)
    return critical_step_from_bound(lam, damping_ratio)


def sort_cell_size(scene: Scene) -> float:
    """Side of the cells :func:`run` sorts the particles by: the largest diameter (about the
    neighbour grid's, but independent of the skin, so the skin never changes the order)."""
    return neighbour_cell_size(scene.radius, scene.box, 0.0)


def entry_order(scene: Scene, cell_sort_every: int = CELL_SORT_EVERY, *,
                checked: bool = False) -> np.ndarray | None:
    """The particle order a run of ``scene`` starts in (new particle k = scene particle
    order[k]): the order the run that produced the scene ended in, if its restart state is
    the scene's and this is not a renumbering step; else the scene sorted by cell. None with
    ``cell_sort_every`` = 0 (the scene's own order). ``checked``: as for :func:`prepare`."""
    if cell_sort_every == 0:
        return None
    kept = restart_order(scene, checked=checked)
    if kept is not None and scene.step % cell_sort_every != 0:
        return kept
    return cell_order(scene.pos, scene.box, sort_cell_size(scene))


def critical_time_step(scene: Scene, skin: float | None = None) -> float:
    """Critical time step (s) of the scene's current contacts (see ``timestep``), summed in
    the order :func:`run` works in, so ``run(scene, dt=critical_time_step(scene))`` is
    accepted to the last bit."""
    order = entry_order(scene)
    inner = scene if order is None else permuted(scene, order)
    return _critical(prepare(inner, skin), scene.material.damping_ratio)


def run(
    scene: Scene,
    steps: int,
    *,
    dt: float | None = None,
    dt_factor: float = 0.2,
    integrator: str = "verlet",
    skin: float | None = None,
    max_overlap: float = 0.5,
    energy_every: int = 100,
    energy_tolerance: float = 0.5,
    threads: int | None = None,
    specialize: bool = True,
    damping_flow=None,
    cell_sort_every: int = CELL_SORT_EVERY,
) -> RunResult:
    """Advance ``scene`` by ``steps`` steps and return the new state and its contacts.

    The step is ``dt`` if given (refused above the critical one), else ``dt_factor`` times
    the critical step. ``max_overlap`` is the overlap (fraction of the smaller radius) that
    stops the run; ``energy_every`` steps the energy balance is checked (0 disables it).
    ``threads`` defaults to Numba's thread count (one thread below ``SERIAL_BELOW`` disks);
    the result is bit-identical whatever the thread count. ``specialize=False`` compiles
    every physics feature in, idle (a benchmark baseline; same results). ``damping_flow`` =
    (L, origin), a velocity gradient L (2 x 2, 1/s: L[a][b] = d v_a / d x_b) about an origin
    (m): local damping then acts on each body's velocity relative to L (x - origin) and its
    spin relative to (L[1][0] - L[0][1]) / 2, so that it does not resist the homogeneous
    deformation imposed by moving walls (None: on the absolute velocities).
    ``cell_sort_every``: the run works on the particles renumbered by cell (``reorder``),
    again every that many steps (at multiples of the absolute step), and returns everything
    in the scene's own numbering; 0 keeps the scene's order (a benchmark baseline: the same
    physics, rounded in another summation order).
    """
    started = _time.perf_counter()
    if int(steps) != steps or steps < 0:
        raise ValueError(f"steps must be a non-negative integer, got {steps!r}")
    if integrator not in INTEGRATORS:
        raise ValueError(f"integrator must be one of {sorted(INTEGRATORS)}, got {integrator!r}")
    if not (max_overlap > 0):
        raise ValueError(f"max_overlap must be > 0, got {max_overlap!r}")
    if int(cell_sort_every) != cell_sort_every or cell_sort_every < 0:
        raise ValueError(f"cell_sort_every must be a non-negative integer, got "
                         f"{cell_sort_every!r}")
    cell_sort_every = int(cell_sort_every)
    previous_threads = numba.get_num_threads()
    if threads is None and scene.count < SERIAL_BELOW:
        threads = 1  # fork-join overhead outweighs the work; results are identical anyway
    if threads is not None:
        if not 1 <= threads <= numba.config.NUMBA_NUM_THREADS:
            raise ValueError(
                f"threads must be in 1..{numba.config.NUMBA_NUM_THREADS}, got {threads!r}"
            )
        numba.set_num_threads(threads)
    try:
        scene.validate()
        if scene.restart is not None and not scene.restart.valid_for(scene):
            scene = dataclasses.replace(scene, restart=None)  # stale: checked once, here
        key = (skin, float(max_overlap), bool(specialize), cell_sort_every)
        taken = _take_continuation(scene, key, damping_flow)
        if taken is not None:
            inner, order, prep = taken
        else:
            order = entry_order(scene, cell_sort_every, checked=True)
            inner = scene if order is None else permuted(scene, order, checked=True)
            prep = prepare(inner, skin, max_overlap, specialize, damping_flow, checked=True)
        zeta = scene.material.damping_ratio
        dt_c = _critical(prep, zeta)
        if dt is None:
            if not 0 < dt_factor <= 1:
                raise ValueError(f"dt_factor must be in (0, 1], got {dt_factor!r}")
            dt = dt_factor * dt_c
        elif not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"time step must be a positive number, got {dt!r}")
        elif dt > dt_c:
            raise ValueError(
                f"time step {dt:.6g} s exceeds the critical step {dt_c:.6g} s of this scene"
            )
        options = (float(dt), integrator, int(energy_every), float(energy_tolerance),
                   max_overlap)
        done = rebuilds = 0
        while True:
            chunk = int(steps) - done
            if order is not None:
                chunk = min(chunk, cell_sort_every - inner.step % cell_sort_every)
            result = _advance(inner, prep, chunk, dt_c, options, order)
            done += chunk
            rebuilds += result.rebuilds
            if done == steps:
                break
            # renumber by cell again: the run goes on as a restart from this state would
            resort = cell_order(result.scene.pos, result.scene.box, sort_cell_size(scene),
                                labels=order)
            inner, order = permuted(result.scene, resort, checked=True), order[resort]
            prep = prepare(inner, skin, max_overlap, specialize, damping_flow, checked=True)
            lam = loop.critical_bound(prep.particles, prep.clumps, prep.walls, prep.bonds,
                                      prep.nb, prep.wnb, prep.springs, prep.geometry[1],
                                      prep.rotation)
            if critical_step_from_bound(lam, zeta) < dt:
                raise SimulationError(guards.STEP_TOO_LARGE, int(inner.step), -1,
                                      _detail(guards.STEP_TOO_LARGE, lam, dt, zeta,
                                              max_overlap, prep, prep.nb, prep.wnb))
        result.rebuilds = rebuilds
        result.dt_critical = dt_c
        result.steps = int(steps)
        end = result.scene
        if order is not None:
            result = _in_scene_numbering(result, order)
        _offer_continuation(result.scene, _Continuation(prep, end, order, key))
    finally:
        numba.set_num_threads(previous_threads)
    result.wall_time_s = _time.perf_counter() - started
    return result


def _advance(scene: Scene, prep: _Prepared, steps: int, dt_c: float, options: tuple,
             order: np.ndarray | None) -> RunResult:
    """Run the compiled loop ``steps`` steps on ``prep`` (``scene`` as prepared) and measure
    the end state. A guard that fires raises SimulationError naming the particle in the
    numbering of the caller's scene (``order``: the loop's particle k is its order[k])."""
    dt, integrator, energy_every, energy_tolerance, max_overlap = options
    zeta = scene.material.damping_ratio
    damp = np.sqrt(1.0 + zeta * zeta) - zeta
    # a relative 1e-9 of slack: at dt = dt_c the unchanged contacts give the bound back
    # within rounding
    lambda_limit = (2.0 * damp / dt) ** 2 * (1.0 + 1e-9)
    energy_allowance = energy_tolerance
    if integrator != "verlet":
        # leapfrog's guard follows the energy itself, which oscillates by up to
        # 1 / (1 - (dt/dt_c)^2) of a stable system's; velocity Verlet's follows its shadow
        # energy (loop.checked_energy), which does not oscillate
        ratio = min(dt / dt_c, 0.999) if np.isfinite(dt_c) else 0.0
        energy_allowance += 1.0 / (1.0 - ratio * ratio) - 1.0
    force, torque, resume = _last_forces(prep, integrator)
    status, step, particle, value, nb, wnb, rebuilds = loop.advance(
        int(steps), int(scene.step), float(dt), INTEGRATORS[integrator], resume, force,
        torque, prep.particles, prep.clumps, prep.walls, prep.bonds, prep.bond_ends, prep.nb,
        prep.wnb, prep.geometry, prep.physics, prep.springs, prep.rotation, lambda_limit,
        int(energy_every), float(energy_allowance),
    )
    if status != guards.OK:
        detail = _detail(status, value, dt, zeta, max_overlap, prep, nb, wnb, order)
        who = int(particle)
        if order is not None and who >= 0:
            who = int(order[who])
        raise SimulationError(status, int(step), who, detail)
    prep.nb, prep.wnb = nb, wnb
    restart = _restart_state(prep, force, torque, integrator)
    return _finish(scene, prep, int(steps), float(dt), dt_c, rebuilds, restart)


def _in_scene_numbering(result: RunResult, order: np.ndarray) -> RunResult:
    """``result`` of a run on the particles renumbered by ``order`` (the run's particle k is
    the scene's order[k]) in the scene's own numbering: the scene, its restart state (which
    keeps the order, so the next run continues in it) and the contact list, pair contacts
    listed i < j by (i, j), then wall contacts by (i, wall), as the loop lists them."""
    scene = permuted(result.scene, inverse(order), checked=True)
    if scene.restart is None:
        scene.restart = RestartState(fingerprint=state_fingerprint(scene))
    scene.restart.order = order.copy()
    c = result.contacts
    i, j = order[c.i], c.j.astype(np.int64)
    pair = j >= 0
    j[pair] = order[j[pair]]
    # a pair listed the other way round: n from i to j turns, t = rot90(n) with it, so
    # ft and fn keep their values
    swap = pair & (j < i)
    i, j = np.where(swap, j, i), np.where(swap, i, j)
    sign = np.where(swap, -1.0, 1.0)
    wall = np.where(pair, -1, -1 - j)
    rank = np.lexsort((j, wall, i, ~pair))
    result.contacts = Contacts(
        i=i[rank].astype(np.int32), j=j[rank].astype(np.int32), fn=c.fn[rank], ft=c.ft[rank],
        nx=(sign * c.nx)[rank], ny=(sign * c.ny)[rank], cx=c.cx[rank], cy=c.cy[rank],
    )
    result.scene = scene
    return result


def _last_forces(prep: _Prepared, integrator: str):
    """The force and torque arrays of the loop, and whether they (and the clumps' net forces)
    already hold the last step of the run that produced the scene (velocity Verlet only)."""
    n = prep.particles[0].shape[0]
    force = np.zeros((n, 2))
    torque = None if prep.particles[2] is None else np.zeros(n)
    r = prep.restart
    if integrator != "verlet" or r is None or r.force is None:
        return force, torque, 0
    force[:] = r.force
    if torque is not None:
        torque[:] = r.torque
    if prep.clumps is not None and r.clump_force is not None:
        prep.clumps[12][:] = r.clump_force
        prep.clumps[13][:] = r.clump_torque
    return force, torque, 1


def _restart_state(prep: _Prepared, force, torque, integrator: str) -> RestartState:
    """The loop state the next run needs to continue this one exactly (fingerprint filled in
    by :func:`_finish` once the new scene exists). Copied before :func:`_measure` runs."""
    verlet = integrator == "verlet"
    n = force.shape[0]
    state = RestartState(
        fingerprint="",
        force=force.copy() if verlet else None,
        torque=(torque.copy() if torque is not None else np.zeros(n)) if verlet else None,
    )
    c = prep.clumps
    if c is not None and c[2].shape[0]:
        state.clump_com, state.clump_vel, state.clump_angle, state.clump_omega = (
            c[2].copy(), c[3].copy(), c[4].copy(), c[5].copy())
        state.clump_mass, state.clump_inertia, state.clump_offset = (
            c[6].copy(), c[7].copy(), c[10].copy())
        if verlet:
            state.clump_force, state.clump_torque = c[12].copy(), c[13].copy()
    return state


def _detail(status, value, dt, zeta, max_overlap, prep, nb, wnb, order=None) -> str:
    if status == guards.STEP_TOO_LARGE:
        dt_now = critical_step_from_bound(value, zeta)
        return f"dt {dt:.6g} s, critical step now {dt_now:.6g} s; use a smaller step factor"
    if status == guards.ENERGY:
        return f"energy {value:.6g} J/m"
    if status == guards.TOO_FAST:
        return (f"travel {value:.3g} of its radius in one step > {guards.MAX_STEP_TRAVEL:g}: "
                f"its contacts cannot be resolved; use a smaller step factor")
    if status == guards.OVERLAP:
        pos, radius = prep.particles[0], prep.particles[3]
        walls = prep.walls
        empty = np.zeros(pos.shape[0] + 1, np.int64)
        who, ratio = guards.deepest_overlap(
            pos, radius, nb[0], nb[1], nb[4], None if prep.bonds is None else prep.bonds[2],
            prep.geometry[1], empty if wnb is None else wnb[0],
            empty if wnb is None else wnb[1],
            np.zeros((0, 2)) if walls is None else walls[0],
            np.zeros((0, 2)) if walls is None else walls[1],
        )
        if order is not None and who >= 0:
            who = int(order[who])
        return f"particle {who}: overlap {ratio:.3g} of its radius > limit {max_overlap:g}"
    return "see the step and particle"


def _copy(a):
    return None if a is None else a.copy()


def _measure(prep: _Prepared, dt: float, step: int):
    """Forces of the final state for the contact list, on copies of everything a force
    evaluation may change (the Coulomb cap rescales shear history, the rolling cap clips it,
    an overloaded bond breaks, the clumps' net forces), so the state handed to the next run is
    exactly the loop's."""
    pos = prep.particles[0]
    force = np.zeros_like(pos)
    torque = None if prep.particles[2] is None else np.zeros(pos.shape[0])
    nb = prep.nb[:5] + (_copy(prep.nb[5]), _copy(prep.nb[6])) + prep.nb[7:]
    wnb = prep.wnb
    if wnb is not None:
        wnb = wnb[:2] + (_copy(wnb[2]), _copy(wnb[3])) + wnb[4:]
    bonds = None if prep.bonds is None else tuple(a.copy() for a in prep.bonds)
    clumps = prep.clumps
    if clumps is not None:
        clumps = clumps[:12] + (clumps[12].copy(), clumps[13].copy())
    loop.compute_forces(prep.particles, clumps, prep.walls, bonds, nb, wnb, force, torque,
                        prep.physics, dt, False, step)


def _finish(scene: Scene, prep: _Prepared, steps: int, dt: float, dt_c: float,
            rebuilds: int, restart: RestartState | None = None) -> RunResult:
    _measure(prep, dt, scene.step + steps)
    pos, vel, omega, radius = prep.particles[:4]
    period = prep.geometry[1]
    nb, wnb = prep.nb, prep.wnb
    row_start, pair_j = nb[0], nb[1]
    n = scene.count
    pi = np.repeat(np.arange(n), np.diff(row_start))
    pj = pair_j
    d = pos[pi] - pos[pj]
    if period is not None:
        for axis, length in enumerate(period):
            if length > 0:
                d[:, axis] -= length * np.floor(d[:, axis] / length + 0.5)
    dist = np.hypot(d[:, 0], d[:, 1])
    radsum = radius[pi] + radius[pj]
    bonded = np.zeros(pj.shape[0], bool)
    if prep.bonds is not None and prep.bonds[2].size:
        bonded = (nb[4] >= 0) & (prep.bonds[2][np.maximum(nb[4], 0)] == 0)
    touching = (dist < radsum) | bonded
    pair_f = nb[7]
    n_hat = -d / dist[:, None]  # from i to j
    fn = nb[9]
    f_i = pair_f
    # ft: tangential component (along t = rot90(n)) of the force of i on j, fn n + ft t
    ft = f_i[:, 0] * n_hat[:, 1] - f_i[:, 1] * n_hat[:, 0]
    ci = pos[pi] + n_hat * (radius[pi] * dist / radsum)[:, None]
    # Love-Weber, sigma_ab = (1/A) sum_c f_a l_b with l the branch between *body* centres
    # (a clump's centre of mass, not its member disks: its internal forces are no contacts)
    centre = pos.copy()
    if prep.clumps is not None:
        members = scene.clump >= 0
        centre[members] = prep.clumps[2][scene.clump[members]]
    branch = centre[pi] - centre[pj]
    if period is not None:
        for axis, length in enumerate(period):
            if length > 0:
                branch[:, axis] -= length * np.floor(branch[:, axis] / length + 0.5)
    stress_sum = np.einsum("ka,kb->ab", f_i[touching], branch[touching])
    sel = touching
    parts = dict(
        i=[pi[sel]], j=[pj[sel]], fn=[fn[sel]], ft=[ft[sel]], nx=[n_hat[sel, 0]],
        ny=[n_hat[sel, 1]], cx=[ci[sel, 0]], cy=[ci[sel, 1]],
    )
    # the history of every pair that carries one (touching at the loop's last force
    # evaluation), whatever this distance test says at the last bit
    keep = touching.copy()
    if nb[5] is not None:
        keep |= (nb[5] != 0.0).any(axis=1)
    if nb[6] is not None:
        keep |= nb[6] != 0.0
    keep &= ~bonded
    hist_i = [pi[keep]]
    hist_j = [pj[keep]]
    shear = nb[5][keep] if nb[5] is not None else np.zeros((hist_i[0].size, 2))
    rolling = nb[6][keep] if nb[6] is not None else np.zeros(hist_i[0].size)
    hist_shear = [shear]
    hist_rolling = [rolling]
    wall_force = np.zeros((scene.walls.count, 2))
    walls = scene.walls
    new_walls = walls
    if prep.walls is not None:
        wrow_start, wall_of, wshear, wrolling, wp_f, wp_t, wp_fn = wnb[:7]
        wi = np.repeat(np.arange(n), np.diff(wrow_start))
        touch_w = wp_fn != 0.0
        p0, p1 = prep.walls[0], prep.walls[1]
        q = np.empty((wi.size, 2))
        for k in range(wi.size):
            a, b = p0[wall_of[k]], p1[wall_of[k]]
            q[k] = segment_closest(pos[wi[k], 0], pos[wi[k], 1], a[0], a[1], b[0], b[1])
        dw = pos[wi] - q
        distw = np.hypot(dw[:, 0], dw[:, 1])
        nw = -dw / np.where(distw > 0, distw, 1.0)[:, None]
        ftw = wp_f[:, 0] * nw[:, 1] - wp_f[:, 1] * nw[:, 0]
        stress_sum += np.einsum("ka,kb->ab", wp_f[touch_w], centre[wi][touch_w] - q[touch_w])
        for key, value in (("i", wi), ("j", -1 - wall_of), ("fn", wp_fn), ("ft", ftw),
                           ("nx", nw[:, 0]), ("ny", nw[:, 1]), ("cx", q[:, 0]),
                           ("cy", q[:, 1])):
            parts[key].append(value[touch_w])
        keep_w = touch_w.copy()
        if wshear is not None:
            keep_w |= (wshear != 0.0).any(axis=1)
        if wrolling is not None:
            keep_w |= wrolling != 0.0
        hist_i.append(wi[keep_w])
        hist_j.append(-1 - wall_of[keep_w])
        hist_shear.append(wshear[keep_w] if wshear is not None else np.zeros((keep_w.sum(), 2)))
        hist_rolling.append(wrolling[keep_w] if wrolling is not None else np.zeros(keep_w.sum()))
        wall_force = prep.walls[7].copy()
        new_walls = type(walls)(
            p0=p0.copy(), p1=p1.copy(), vel=prep.walls[2].copy(), servo=walls.servo.copy(),
            servo_force=walls.servo_force.copy(), servo_gain=walls.servo_gain.copy(),
            servo_vmax=walls.servo_vmax.copy(),
        )
    contacts = Contacts(
        i=np.concatenate(parts["i"]).astype(np.int32),
        j=np.concatenate(parts["j"]).astype(np.int32),
        **{k: np.concatenate(parts[k]).astype(np.float64)
           for k in ("fn", "ft", "nx", "ny", "cx", "cy")},
    )
    history = ContactHistory(
        i=np.concatenate(hist_i).astype(np.int32), j=np.concatenate(hist_j).astype(np.int32),
        shear=np.concatenate(hist_shear).reshape(-1, 2).astype(np.float64),
        rolling=np.concatenate(hist_rolling).astype(np.float64),
    )
    bonds = scene.bonds
    if prep.bonds is not None:
        rest, bshear, broken, break_step, break_x, break_y = prep.bonds
        bonds = Bonds(i=bonds.i.copy(), j=bonds.j.copy(), rest=rest.copy(), shear=bshear.copy(),
                      broken=broken.astype(np.int8), break_step=break_step.copy(),
                      break_x=break_x.copy(), break_y=break_y.copy())
    new = Scene(
        pos=pos.copy(), vel=vel.copy(),
        omega=omega.copy() if omega is not None else scene.omega.copy(),
        radius=scene.radius.copy(), clump=scene.clump.copy(), fixed=scene.fixed.copy(),
        material=scene.material, box=scene.box, periodic=scene.periodic, walls=new_walls,
        bonds=bonds, history=history, time=loop.elapsed(float(scene.time), dt, steps),
        step=scene.step + steps,
    )
    if restart is not None and (restart.force is not None or restart.clump_com is not None):
        restart.fingerprint = state_fingerprint(new)
        new.restart = restart
    stress = stress_sum / scene.area
    return RunResult(scene=new, contacts=contacts, stress=stress, wall_force=wall_force, dt=dt,
                     dt_critical=dt_c, steps=steps, rebuilds=int(rebuilds), wall_time_s=0.0,
                     features=prep.features)

