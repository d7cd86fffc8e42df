"""Scenes and probes of the numerical stability stress test (issue 8, docs/stability.md).

``probe`` runs a scene through :func:`gcrflow.engine.run` and classifies the outcome: the run
is *refused* (``ValueError``: a step above the critical one), *stopped* by a stability guard
(``SimulationError``) or *stable*; a stable run's output is checked for garbage (NaN, a
particle outside the domain or behind a wall of its box, an overlap past the guard's limit,
energy grown without a source). ``empirical_limit`` finds, by bisection, the largest step at
which a scene's vibration stays bounded, with the engine's refusal and guards bypassed, to
compare it with the critical-step estimate.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "engine"))
from builders import DENSITY, material  # noqa: E402

from gcrflow.engine import (  # noqa: E402
    Bonds,
    Material,
    RunResult,
    Scene,
    SimulationError,
    Walls,
    critical_time_step,
    guards,
    loop,
    run,
    simulation,
)
from gcrflow.sample.prepare import _box_walls  # noqa: E402

R = 1e-3  # base radius (m)


# ---------------------------------------------------------------------------------------------
# outcomes
# ---------------------------------------------------------------------------------------------


@dataclass
class Outcome:
    """What one run did: ``status`` is ``stable``, ``stopped`` (a guard) or ``refused``."""

    status: str
    cause: str = ""
    step: int = 0
    dt: float = float("nan")
    dt_critical: float = float("nan")
    #: final mechanical energy over the initial one (kinetic + elastic + gravity, stable runs)
    energy_ratio: float = float("nan")
    #: dt over the critical step of the output's contacts (stable runs)
    final_ratio: float = float("nan")
    garbage: list[str] = field(default_factory=list)
    result: RunResult | None = None

    @property
    def label(self) -> str:
        if self.status == "stable":
            return "stable"
        if self.status == "refused":
            return "refused"
        short = {
            "a position or velocity became NaN or infinite": "NaN",
            "a particle left the domain": "left domain",
            "an overlap exceeded the allowed fraction of the radius": "overlap",
            "the energy grew without a source": "energy",
            "the time step exceeds the critical step of the current contacts": "step too large",
        }
        return f"stopped ({short.get(self.cause, self.cause)})"


def mechanical_energy(scene: Scene, skin: float | None = None) -> float:
    """Kinetic + spring energy (the engine's own sums) + gravity's potential above the box
    floor (J/m): what a scene without damping or moving walls conserves."""
    prep = simulation.prepare(scene, skin, max_overlap=np.inf)
    e = loop.system_energy(prep.particles, prep.clumps, prep.walls, prep.bonds, prep.nb,
                           prep.wnb, prep.springs, prep.geometry[1])
    mat = scene.material
    m = mat.density * np.pi * scene.radius**2 * (scene.fixed == 0)
    xmin, xmax, ymin, ymax = scene.box
    potential = -mat.gravity_x * (scene.pos[:, 0] - (xmax if mat.gravity_x > 0 else xmin))
    potential -= mat.gravity_y * (scene.pos[:, 1] - (ymax if mat.gravity_y > 0 else ymin))
    return float(e + np.sum(m * potential))


def garbage(result: RunResult, max_overlap: float = 0.5) -> list[str]:
    """Everything wrong with a run's output: non-finite values, particles outside the domain
    (non-periodic axes) or behind a wall of a closed box, overlaps deeper than the limit."""
    s = result.scene
    bad = []
    for name, a in (("pos", s.pos), ("vel", s.vel), ("omega", s.omega), ("stress", result.stress),
                    ("wall_force", result.wall_force), ("fn", result.contacts.fn),
                    ("ft", result.contacts.ft)):
        if not np.isfinite(a).all():
            bad.append(f"{name} not finite")
    xmin, xmax, ymin, ymax = s.box
    for axis, (lo, hi) in enumerate(((xmin, xmax), (ymin, ymax))):
        if not s.periodic[axis]:
            out = (s.pos[:, axis] < lo) | (s.pos[:, axis] > hi)
            if out.any():
                bad.append(f"{int(out.sum())} particles outside the domain in {'xy'[axis]}")
    w = s.walls
    if w.count:
        # behind a wall, within its extent: through the wall of the specimen's box
        e = w.p1 - w.p0
        rel = s.pos[:, None, :] - w.p0[None]
        side = rel[..., 0] * -e[:, 1] + rel[..., 1] * e[:, 0]
        along = (rel * e[None]).sum(-1) / (e * e).sum(-1)
        behind = (side < 0) & (along > 0) & (along < 1)
        if behind.any():
            bad.append(f"{int(behind.any(axis=1).sum())} particles behind a wall")
    c = result.contacts
    pair = c.j >= 0
    if pair.any():
        i, j = c.i[pair], c.j[pair]
        d = s.pos[i] - s.pos[j]
        for axis in (0, 1):
            if s.periodic[axis]:
                length = s.box[2 * axis + 1] - s.box[2 * axis]
                d[:, axis] -= length * np.round(d[:, axis] / length)
        bonded = np.zeros(i.size, bool)
        if s.bonds.count:
            keep = s.bonds.broken == 0
            intact = set(zip(np.minimum(s.bonds.i, s.bonds.j)[keep],
                             np.maximum(s.bonds.i, s.bonds.j)[keep], strict=True))
            bonded = np.array([p in intact for p in zip(np.minimum(i, j), np.maximum(i, j),
                                                        strict=True)])
        ov = (s.radius[i] + s.radius[j] - np.hypot(*d.T)) / np.minimum(s.radius[i], s.radius[j])
        if (ov[~bonded] > max_overlap).any():
            bad.append(f"overlap {ov[~bonded].max():.3g} of a radius > {max_overlap}")
    return bad


def probe(scene: Scene, steps: int, *, dt_factor: float | None = None, dt: float | None = None,
          max_overlap: float = 0.5, **options) -> Outcome:
    """Run ``scene`` and classify the outcome (see the module docstring)."""
    factor = 0.2 if dt_factor is None else dt_factor
    try:
        res = run(scene, steps, dt=dt, dt_factor=factor, max_overlap=max_overlap, **options)
    except SimulationError as exc:
        return Outcome("stopped", exc.cause, exc.step)
    except ValueError as exc:
        return Outcome("refused", str(exc))
    out = Outcome("stable", dt=res.dt, dt_critical=res.dt_critical, result=res,
                  garbage=garbage(res, max_overlap))
    if not out.garbage:
        out.final_ratio = res.dt / simulation.critical_time_step(res.scene)
        e0 = mechanical_energy(scene)
        out.energy_ratio = mechanical_energy(res.scene) / e0 if e0 > 0 else float("nan")
    return out


# ---------------------------------------------------------------------------------------------
# the engine's loop without its refusal and guards, to find where a scene really goes unstable
# ---------------------------------------------------------------------------------------------


def _kinetic(prep) -> float:
    vel, omega, mass, inertia, clump = (prep.particles[k] for k in (1, 2, 4, 5, 8))
    c = prep.clumps
    if c is None:
        return guards.kinetic_energy(vel, omega, mass, inertia, clump, None, None, None, None)
    return guards.kinetic_energy(vel, omega, mass, inertia, clump, c[3], c[5], c[6], c[7])


def unchecked_kinetic(scene: Scene, dt: float, steps: int, chunk: int = 20) -> np.ndarray:
    """Kinetic energy (J/m) at the start and every ``chunk`` steps of velocity Verlet at
    ``dt``, with the critical-step refusal, the rebuild check and the guards off (the last
    value NaN if a position became non-finite or left the domain)."""
    prep = simulation.prepare(scene, None, max_overlap=np.inf)
    n = scene.count
    force = np.zeros((n, 2))
    torque = None if prep.particles[2] is None else np.zeros(n)
    nb, wnb = prep.nb, prep.wnb
    energies = [_kinetic(prep)]
    for k in range(0, steps, chunk):
        status, _, _, _, nb, wnb, _ = loop.advance(
            chunk, k, float(dt), loop.VERLET, int(k > 0), force, torque, prep.particles,
            prep.clumps, prep.walls, prep.bonds, prep.bond_ends, nb, wnb, prep.geometry,
            prep.physics, prep.springs, prep.rotation, np.inf, 0, 0.0,
        )
        if status != guards.OK:
            energies.append(np.nan)
            break
        energies.append(_kinetic(prep))
    return np.asarray(energies)


def bounded(scene: Scene, dt: float, steps: int, cap: float = 100.0) -> bool:
    """True if the kinetic energy stays below ``cap`` times its initial value (a stable
    vibration about equilibrium exchanges it with the springs, times Verlet's bounded
    oscillation ``1 / (1 - (dt omega / 2)^2)``; an unstable mode grows exponentially until
    contacts open). The scenes start with small random velocities about an equilibrium."""
    e = unchecked_kinetic(scene, dt, steps)
    return bool(np.isfinite(e).all() and e.max() <= cap * e[0])


def empirical_limit(scene: Scene, steps: int = 4000, lo: float = 0.5, hi: float = 8.0,
                    tol: float = 0.01) -> tuple[float, float]:
    """(dt_critical, empirical limit / dt_critical): the bisected largest factor of the
    engine's critical step at which the scene stays bounded over ``steps`` steps."""
    dt_c = simulation.critical_time_step(scene)
    if not bounded(scene, lo * dt_c, steps):
        return dt_c, lo  # unstable already at the lower end: the estimate is not conservative
    if bounded(scene, hi * dt_c, steps):
        return dt_c, hi
    while hi - lo > tol * lo:
        mid = 0.5 * (lo + hi)
        if bounded(scene, mid * dt_c, steps):
            lo = mid
        else:
            hi = mid
    return dt_c, lo


# ---------------------------------------------------------------------------------------------
# scenes
# ---------------------------------------------------------------------------------------------


def radii(n: int, size_ratio: float, rmax: float, rng: np.random.Generator) -> np.ndarray:
    """Log-uniform radii in [rmax / size_ratio, rmax], both ends present."""
    r = np.exp(rng.uniform(np.log(rmax / size_ratio), np.log(rmax), n))
    r[:2] = rmax / size_ratio, rmax
    return r


def _grid_scene(r: np.ndarray, mat: Material, rng: np.random.Generator, columns: int) -> Scene:
    """Disks on a jittered grid in a closed box whose domain is the box itself."""
    n = r.size
    a = 2.2 * r.max()
    rows = int(np.ceil(n / columns))
    k = np.arange(n)
    x = (k % columns + 0.5) * a + rng.uniform(-0.05, 0.05, n) * a
    y = (k // columns + 0.5) * a + rng.uniform(-0.05, 0.05, n) * a
    width, height = columns * a, (rows + 1) * a
    return Scene.from_arrays(x, y, r, mat, (0.0, width, 0.0, height),
                             walls=_box_walls(width, height))


@lru_cache(maxsize=16)
def settled_pile(n: int = 120, size_ratio: float = 1.5, seed: int = 0,
                 kn: float = 1e6) -> Scene:
    """A pile of ``n`` polydisperse disks settled under gravity in a closed box (friction 0.5,
    ks/kn 0.5, local damping 0.7 while settling). Cached: copy before changing it."""
    rng = np.random.default_rng(seed)
    mat = Material(kn=kn, ks=0.5 * kn, friction=0.5, wall_friction=0.3, gravity_y=-9.81,
                   local_damping=0.7, density=DENSITY)
    scene = _grid_scene(radii(n, size_ratio, 1.5 * R, rng), mat, rng, int(np.sqrt(n)) + 1)
    # the engine's default factor: 0.5 of the gas's step was refused on jamming at kn 1e4
    res = run(scene, 1)
    # fall time sqrt(2 h / g), then twice as long again to settle
    steps = int(3.0 * np.sqrt(2 * scene.box[3] / 9.81) / res.dt)
    res = run(scene, steps)
    settled = res.scene
    settled.vel[:] = 0.0
    settled.omega[:] = 0.0
    settled.restart = None
    return settled


def with_material(scene: Scene, **changes) -> Scene:
    """A copy of ``scene`` with material parameters changed (the contact history kept)."""
    fields_ = {f: getattr(scene.material, f) for f in scene.material.__dataclass_fields__}
    fields_.update(changes)
    new = Scene(
        pos=scene.pos.copy(), vel=scene.vel.copy(), omega=scene.omega.copy(),
        radius=scene.radius.copy(), clump=scene.clump.copy(), fixed=scene.fixed.copy(),
        material=Material(**fields_), box=scene.box, periodic=scene.periodic,
        walls=Walls(p0=scene.walls.p0.copy(), p1=scene.walls.p1.copy(),
                    vel=scene.walls.vel.copy(), servo=scene.walls.servo.copy(),
                    servo_force=scene.walls.servo_force.copy(),
                    servo_gain=scene.walls.servo_gain.copy(),
                    servo_vmax=scene.walls.servo_vmax.copy()),
        bonds=scene.bonds, history=scene.history, time=scene.time, step=scene.step,
    )
    return new


def shaken(scene: Scene, speed: float, seed: int = 1) -> Scene:
    """``scene`` with random velocities of rms ``speed`` (m/s) on every free disk."""
    new = with_material(scene)
    new.vel[:] = np.random.default_rng(seed).normal(0.0, speed, new.vel.shape)
    return new


def lattice(ks_ratio: float = 0.5, kn: float = 1e5, friction: float = 0.0, nx: int = 6,
            ny: int = 6, squeeze: float = 0.99, speed: float = 5e-3, seed: int = 3) -> Scene:
    """Compressed periodic hexagonal lattice of equal disks (every contact persists): the
    linear system on which the critical step can be compared with the true stability limit."""
    a = 2 * R * squeeze
    h = a * np.sqrt(3) / 2
    x = np.array([(i + 0.5 * (j % 2)) * a for j in range(ny) for i in range(nx)])
    y = np.array([j * h for j in range(ny) for i in range(nx)])
    v = np.random.default_rng(seed).normal(0.0, speed, (x.size, 2))
    v -= v.mean(axis=0)
    mat = material(kn=kn, ks=ks_ratio * kn, friction=friction)
    return Scene.from_arrays(x + 0.25 * a, y + 0.25 * h, np.full(x.size, R), mat,
                             (0, nx * a, 0, ny * h), vx=v[:, 0], vy=v[:, 1],
                             periodic=(True, True))


def bonded_pair(kn: float = 1e5, speed: float = 1e-2) -> Scene:
    """Two equal disks bonded head-on (bond stiffness kn, no shear spring): one normal mode,
    the case where the critical-step estimate is exact."""
    mat = Material(kn=kn, ks=0.0, friction=0.0, bond_kn=kn, bond_tensile_strength=1e30,
                   bond_shear_strength=1e30)
    return Scene.from_arrays([0.0, 2 * R], [0.0, 0.0], [R, R], mat, (-1, 1, -1, 1),
                             vx=[speed, -speed], bonds=Bonds.between([0], [1], [2 * R]))


def bonded_chain(size_ratio: float, kn: float = 1e5, ks_ratio: float = 0.5,
                 speed: float = 1e-2, seed: int = 0) -> Scene:
    """Large - small - large - small ... disks in a row, bonded (bond stiffness = contact
    stiffness, unbreakable): a persistent linear system with a size ratio ``size_ratio``."""
    r = np.where(np.arange(9) % 2 == 0, R, R / size_ratio)
    x = np.concatenate([[0.0], np.cumsum(r[:-1] + r[1:])])
    rng = np.random.default_rng(seed)
    v = rng.normal(0.0, speed, (r.size, 2))
    mat = Material(kn=kn, ks=ks_ratio * kn, friction=0.5, bond_kn=kn, bond_ks=ks_ratio * kn,
                   bond_tensile_strength=1e30, bond_shear_strength=1e30)
    bonds = Bonds.between(np.arange(8), np.arange(1, 9), r[:-1] + r[1:])
    return Scene.from_arrays(x, np.zeros(9), r, mat, (-1, 1, -1, 1), vx=v[:, 0], vy=v[:, 1],
                             bonds=bonds)


def clump_members(big: float, tiny: float, count: int = 6,
                  turn: float = np.pi / 3) -> tuple[np.ndarray, np.ndarray]:
    """Offsets (count + 1, 2) and radii of a clump: a disk of radius ``big`` at the origin with
    ``count`` disks of radius ``tiny`` around its rim (the first at angle ``turn``),
    protruding by half their radius."""
    angle = 2 * np.pi * np.arange(count) / count + turn
    reach = big + 0.5 * tiny
    off = np.vstack([[0.0, 0.0], np.column_stack([reach * np.cos(angle),
                                                   reach * np.sin(angle)])])
    return off, np.concatenate([[big], np.full(count, tiny)])


def clump_pair(tiny_ratio: float, kn: float = 1e5, ks_ratio: float = 0.5,
               friction: float = 0.5, gap: float = 0.0, speed: float = 0.0,
               bonded: bool = False) -> Scene:
    """Two identical clumps (a big disk with six tiny rim members, ``tiny_ratio`` = big /
    tiny radius), the second the first turned by 180 degrees, touching through one tiny
    member each off their line of centres (lever arm ``sin 60`` of the reach), ``gap``
    apart and approaching at ``speed`` (m/s). ``bonded`` bonds the touching members
    (unbreakable, the contact's stiffness): a persistent off-centre contact."""
    off, rr = clump_members(R, R / tiny_ratio)
    tip = 1
    b_com = 2 * off[tip] + np.array([2 * rr[tip] + gap, 0.0])
    pos = np.vstack([off, b_com - off])
    r = np.concatenate([rr, rr])
    clump = np.repeat([0, 1], rr.size)
    strong = 1e30 if bonded else 0.0
    mat = Material(kn=kn, ks=ks_ratio * kn, friction=friction,
                   bond_kn=kn if bonded else 0.0, bond_ks=ks_ratio * kn if bonded else 0.0,
                   bond_tensile_strength=strong, bond_shear_strength=strong)
    bonds = Bonds.between([tip], [rr.size + tip], [2 * rr[tip] + gap]) if bonded else None
    vx = np.where(clump == 0, 0.5 * speed, -0.5 * speed)
    # a little spin each, so that the rotational modes are excited too
    omega = np.where(clump == 0, 1.0, -0.5) * (0.1 if bonded else 0.0)
    return Scene.from_arrays(pos[:, 0], pos[:, 1], r, mat, (-0.05, 0.05, -0.05, 0.05),
                             clump=clump, vx=vx, omega=omega, bonds=bonds)


def clump_rain(tiny_ratio: float, count: int = 12, kn: float = 1e6, speed: float = 0.0,
               seed: int = 0) -> Scene:
    """``count`` clumps (big disk + six tiny rim members) at random angles falling under
    gravity into a closed box, with downward speed ``speed`` (m/s) on top of gravity."""
    rng = np.random.default_rng(seed)
    mat = Material(kn=kn, ks=0.5 * kn, friction=0.5, wall_friction=0.3, gravity_y=-9.81,
                   local_damping=0.1, density=DENSITY)
    pitch = 3.0 * R
    columns = 4
    pos, r, clump = [], [], []
    for c in range(count):
        off, rr = clump_members(R, R / tiny_ratio, turn=rng.uniform(0, 2 * np.pi))
        centre = np.array([(c % columns + 0.5) * pitch, (c // columns + 0.5) * pitch])
        pos.append(centre + off)
        r.append(rr)
        clump.append(np.full(rr.size, c))
    pos, r, clump = np.vstack(pos), np.concatenate(r), np.concatenate(clump)
    width = columns * pitch
    height = (count // columns + 2) * pitch
    return Scene.from_arrays(pos[:, 0], pos[:, 1], r, mat, (0.0, width, 0.0, height),
                             clump=clump, vy=np.full(r.size, -speed),
                             walls=_box_walls(width, height))


def impact(speed: float, kn: float = 1e6, onto: str = "wall", damping_ratio: float = 0.0,
           r: float = R) -> Scene:
    """A disk shot at ``speed`` (m/s) onto the floor of a closed box (``wall``) or onto a
    resting disk on that floor (``disk``), 2 radii away at the start."""
    mat = Material(kn=kn, ks=0.5 * kn, friction=0.5, wall_friction=0.5,
                   damping_ratio=damping_ratio)
    width = 20 * r
    if onto == "wall":
        x, y, vy, rr = [width / 2], [3 * r], [-speed], [r]
    else:
        x, y, vy, rr = [width / 2, width / 2], [r, 5 * r], [0.0, -speed], [r, r]
    return Scene.from_arrays(x, y, rr, mat, (0.0, width, 0.0, width), vy=vy,
                             walls=_box_walls(width, width))


@lru_cache(maxsize=2)
def _preloaded(stress: float, vmax: float) -> Scene:
    """The settled pile with its lid lowered onto it and servo-driven (small gain, local
    damping 0.7) until it holds ``stress`` (Pa). Cached: copy before changing it."""
    from gcrflow.lab.loading import servo_gain

    scene = with_material(settled_pile(), local_damping=0.7)
    walls = scene.walls
    walls.p0[2, 1] = walls.p1[2, 1] = float((scene.pos[:, 1] + scene.radius).max())
    width = float(walls.p1[0, 0] - walls.p0[0, 0])
    walls.servo[2] = 1
    walls.servo_force[2] = stress * width
    walls.servo_vmax[2] = vmax
    res = None
    for _ in range(10):
        dt = 0.2 * critical_time_step(scene)
        walls.servo_gain[2] = servo_gain(res, 2, scene.material.kn, dt, 0.2)
        res = run(scene, 1000, dt=dt)
        scene, walls = res.scene, res.scene.walls
    scene.restart = None
    return scene


def impact_with_margin(speed: float, kn: float, start: float, margin: float = 2.0) -> Scene:
    """:func:`impact` from ``start`` (m) above the floor, in a domain reaching ``margin`` box
    widths beyond the walls (the lab stages keep such a margin): a disk that passes through
    the floor stays inside the domain."""
    scene = impact(speed, kn=kn)
    scene.pos[0, 1] = start
    w = scene.box[1]
    scene.box = (-margin * w, (1 + margin) * w, -margin * w, (1 + margin) * w)
    return scene


def servo_box(alpha: float, stress: float = 2e4, vmax: float = 0.5,
              local_damping: float = 0.7) -> Scene:
    """The settled pile under a servo lid holding ``stress`` (Pa), its gain set to PFC's
    G = alpha / (k_w dt) (``gcrflow.lab.loading.servo_gain``: ``k_w`` the summed normal
    stiffness of the lid's contacts, ``dt`` the engine's default 0.2 dt_c)."""
    from gcrflow.lab.loading import servo_gain

    scene = with_material(_preloaded(stress, vmax), local_damping=local_damping)
    res = run(scene, 0)
    scene.walls.servo_gain[2] = servo_gain(res, 2, scene.material.kn, 0.2 * res.dt_critical,
                                           alpha)
    return scene
