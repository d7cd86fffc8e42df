"""Stage 1: an isotropic dense sample by radius expansion with friction decrease
(Chareyre and Villard 2005; ``shared/docs/method.md`` stage 1, ``docs/config.md``).

:func:`prepare` (config in, dataset out):

1. A rectangle ``sample.width`` x ``sample.height`` bounded by 4 fixed, frictionless rigid walls,
   no gravity. ``n`` disks whose diameters are uniform in ``d (1 +- p)`` (``d`` =
   ``sample.base_diameter``, ``p`` = ``sample.polydispersity``), ``n`` chosen so that the
   diameters as drawn fill ``1 - prep.target_porosity`` of the rectangle; they are scaled down by
   one common factor to ``prep.initial_fraction`` of that area fraction and placed at random
   without overlap (random sequential addition, largest first).
2. Cycles ("chunks") of ``prep.chunk_steps`` engine steps with local damping
   ``prep.local_damping``. After each chunk (velocities set to zero first while growing, when
   ``prep.quench``) every radius is multiplied by the same factor ``1 + g``, driven by the
   wall stress ``s`` (mean over the 4 walls of the normal force over the wall length) towards
   ``prep.stress``: ``g = gain (target - s) / (2 kn)`` (the response of a
   2D jammed packing is about ``ds = 2 kn g``), capped at ``+- prep.growth_rate``; while the
   packing is loose (``s`` below the target) the growth is at least
   ``growth_rate (1 - s / target)`` so that the gas phase does not take forever.
3. Once the stress is within ``prep.stress_tolerance``, friction steps: the inter-particle
   friction is multiplied by ``prep.friction_factor``, the sample relaxes (at most
   ``prep.relax_chunks`` chunks, the radii still holding the stress) until the stress is back
   within tolerance, and so on until the porosity ``1 - disk area / wall-enclosed area`` is at
   most ``prep.target_porosity``. Below ``prep.min_friction`` the target is out of reach
   (denser than frictionless disks pack): :class:`PrepareError` names the lowest porosity.
4. The test contact law (``contact.*``) is set on the sample. The walls never move.

Output: the scene dataset (``scene_to_dataset`` with the last run's contacts) plus the
attributes of ``shared/docs/datasets.md`` (``porosity``, ``coordination_number``, ...), a time
series over dimension ``prep_cycle`` and provenance.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import replace

import numpy as np
import xarray as xr

from gcrflow.engine import run
from gcrflow.engine.state import Material, Scene, Walls

__all__ = ["PrepareError", "prepare", "requested_diameters", "wall_stresses"]

log = logging.getLogger("gcrflow")

#: the attributes every prepared sample carries (datasets.md, `gcrflow prepare`)
PREPARE_KEYS = (
    "porosity", "coordination_number", "mechanical_coordination_number", "rattlers",
    "fabric_a", "fabric_theta", "stress_xx", "stress_yy", "stress_xy", "final_friction",
)


class PrepareError(ValueError):
    """The preparation cannot reach its targets (porosity out of reach, too many cycles)."""


# --------------------------------------------------------------------------------------------
# sizes and placement
# --------------------------------------------------------------------------------------------


def requested_diameters(config: dict) -> np.ndarray:
    """The diameters the sample is built from (before the common scale factor), drawn from
    ``seed``: uniform in ``d (1 +- p)``, as many as fill ``1 - target_porosity`` of the
    specimen. The prepared radii are these / 2 times one common factor (``radius_scale``)."""
    s, p = config["sample"], config["prep"]
    d, poly = float(s["base_diameter"]), float(s["polydispersity"])
    area = float(s["width"]) * float(s["height"])
    fraction = 1.0 - float(p["target_porosity"])
    mean_area = math.pi * (d / 2) ** 2 * (1.0 + poly**2 / 3.0)
    n = max(2, int(round(fraction * area / mean_area)))
    rng = np.random.default_rng(int(config["seed"]))
    return d * (1.0 + poly * rng.uniform(-1.0, 1.0, n))


def _place(radius: np.ndarray, width: float, height: float, rng, max_tries: int = 2000):
    """Random sequential addition without overlap, largest disk first (cell grid)."""
    n = radius.shape[0]
    order = np.argsort(-radius, kind="stable")
    cell = 2.0 * float(radius.max())
    nx, ny = max(1, int(width / cell)), max(1, int(height / cell))
    cx, cy = width / nx, height / ny
    grid: dict[tuple[int, int], list[int]] = {}
    pos = np.empty((n, 2))
    for k in order:
        r = float(radius[k])
        if 2 * r >= min(width, height):
            raise PrepareError(f"a disk of diameter {2 * r:.4g} m does not fit in the "
                               f"{width:.4g} m x {height:.4g} m specimen")
        for _ in range(max_tries):
            x, y = rng.uniform(r, width - r), rng.uniform(r, height - r)
            gi, gj = min(int(x / cx), nx - 1), min(int(y / cy), ny - 1)
            free = True
            for a in range(gi - 1, gi + 2):
                for b in range(gj - 1, gj + 2):
                    for m in grid.get((a, b), ()):
                        if (pos[m, 0] - x) ** 2 + (pos[m, 1] - y) ** 2 < (radius[m] + r) ** 2:
                            free = False
                            break
                    if not free:
                        break
                if not free:
                    break
            if free:
                pos[k] = (x, y)
                grid.setdefault((gi, gj), []).append(int(k))
                break
        else:
            raise PrepareError(f"random placement failed after {max_tries} tries for disk "
                               f"{k}: lower prep.initial_fraction")
    return pos


def _box_walls(width: float, height: float) -> Walls:
    corners = [(0.0, 0.0), (width, 0.0), (width, height), (0.0, height)]
    return Walls.from_segments([(*corners[k], *corners[(k + 1) % 4]) for k in range(4)])


def wall_stresses(result) -> np.ndarray:
    """Compressive normal stress on each wall (normal force of the particles on it over its
    length, Pa; the walls' normals point into the specimen)."""
    w = result.scene.walls
    force = np.asarray(result.wall_force, np.float64).reshape(w.count, 2)
    length = np.hypot(*(w.p1 - w.p0).T)
    return -np.einsum("ij,ij->i", force, w.normals) / length


# --------------------------------------------------------------------------------------------
# the stage
# --------------------------------------------------------------------------------------------


def _state_attrs(result, width: float, height: float) -> dict:
    from gcrflow.analysis import (
        coordination_number,
        fabric_anisotropy_tensor,
        mechanical_coordination_number,
    )

    scene, c = result.scene, result.contacts
    ci, cj = np.asarray(c.i), np.asarray(c.j)
    mech = mechanical_coordination_number(ci, cj, scene.clump)
    pp = cj >= 0
    fabric = fabric_anisotropy_tensor(np.asarray(c.nx)[pp], np.asarray(c.ny)[pp])
    sw = wall_stresses(result)
    return {
        "porosity": float(1.0 - math.pi * np.sum(scene.radius**2) / (width * height)),
        "coordination_number": float(coordination_number(ci, cj, scene.clump)),
        "mechanical_coordination_number": float(mech.value),
        "rattlers": np.int64(np.count_nonzero(mech.rattler_particles)),
        "fabric_a": float(fabric.a),
        "fabric_theta": float(fabric.theta),
        "wall_stress": float(sw.mean()),
        "wall_stress_x": float(0.5 * (sw[1] + sw[3])),
        "wall_stress_y": float(0.5 * (sw[0] + sw[2])),
    }


def prepare(config: dict, *, command: str | None = None, sources=()) -> xr.Dataset:
    """The prepared sample of ``config`` (resolved, e.g. by :func:`gcrflow.config.load_config`)
    as a scene dataset with the stage's attributes, time series and provenance. ``sources``
    (input file paths, recorded in provenance) is empty: the stage reads no file."""
    from gcrflow.io.provenance import provenance_attrs
    from gcrflow.io.scene import scene_to_dataset

    started = time.perf_counter()
    s, p, c = config["sample"], config["prep"], config["contact"]
    width, height = float(s["width"]), float(s["height"])
    area = width * height
    target_stress = float(p["stress"])
    target_porosity = float(p["target_porosity"])
    tol = float(p["stress_tolerance"])
    kn = float(c["kn"])
    cap, gain = float(p["growth_rate"]), float(p["gain"])
    chunk, dt_factor = int(p["chunk_steps"]), float(p["dt_factor"])
    quench = bool(p["quench"])

    diameters = requested_diameters(config)
    base_radius = diameters / 2.0
    fraction = 1.0 - target_porosity
    scale = math.sqrt(float(p["initial_fraction"]) * fraction * area
                      / (math.pi * np.sum(base_radius**2)))
    rng = np.random.default_rng([int(config["seed"]), 1])
    radius = base_radius * scale
    pos = _place(radius, width, height, rng)
    friction = float(p["initial_friction"])
    material = Material(kn=kn, ks=float(c["ks"]), friction=friction,
                        density=float(c["density"]), wall_friction=0.0,
                        local_damping=float(p["local_damping"]))
    scene = Scene.from_arrays(pos[:, 0], pos[:, 1], radius, material, (0.0, width, 0.0, height),
                              walls=_box_walls(width, height))
    log.info("prepare: %d disks (d = %.4g m +- %.0f %%) in %.4g m x %.4g m, target %.4g Pa, "
             "porosity %.4g", scene.count, s["base_diameter"], 100 * s["polydispersity"],
             width, height, target_stress, target_porosity)

    series: dict[str, list[float]] = {"porosity": [], "stress": [], "friction": [],
                                      "growth": []}
    steps = 0
    phase = "grow"
    relax = 0  # chunks run in the current friction step
    lowest = 1.0
    last_log = time.perf_counter()
    result = None
    for cycle in range(int(p["max_cycles"])):
        result = run(scene, chunk, dt_factor=dt_factor)
        steps += chunk
        scene = result.scene
        if quench and phase == "grow":  # growth collisions would otherwise heat a gas of free disks
            scene.vel[:] = 0.0
            scene.omega[:] = 0.0
        stress = float(wall_stresses(result).mean())
        porosity = 1.0 - math.pi * float(np.sum(scene.radius**2)) / area
        lowest = min(lowest, porosity)
        at_stress = abs(stress - target_stress) <= tol * target_stress
        done = False
        if phase == "grow" and at_stress:
            phase, relax = "friction", 0
        elif phase == "friction":
            relax += 1
        if phase == "friction" and (at_stress or relax >= int(p["relax_chunks"])):
            if at_stress and porosity <= target_porosity:
                done = True
            else:  # next friction step
                friction *= float(p["friction_factor"])
                if friction < float(p["min_friction"]):
                    raise PrepareError(
                        f"prep.target_porosity = {target_porosity:g} is out of reach: the "
                        f"lowest porosity reached is {lowest:.4f} with the friction lowered to "
                        f"{friction / float(p['friction_factor']):.3g} (prep.min_friction = "
                        f"{p['min_friction']:g}); frictionless disks pack no denser")
                scene.material = replace(scene.material, friction=friction)
                relax = 0
        growth = 0.0
        if not done:
            growth = gain * (target_stress - stress) / (2.0 * kn)
            if stress < target_stress:
                growth = max(growth, cap * (1.0 - stress / target_stress))
            growth = float(np.clip(growth, -cap, cap))
            scene.radius = scene.radius * (1.0 + growth)
            scale *= 1.0 + growth
        for key, value in (("porosity", porosity), ("stress", stress), ("friction", friction),
                           ("growth", growth)):
            series[key].append(value)
        now = time.perf_counter()
        if done or now - last_log >= float(p["log_interval"]):
            last_log = now
            log.info("prepare: cycle %d (%s), porosity %.4f (target %.4f), stress %.4g Pa "
                     "(target %.4g), friction %.3g", cycle + 1, phase, porosity,
                     target_porosity, stress, target_stress, friction)
        if done:
            break
    else:
        raise PrepareError(f"prep.max_cycles = {p['max_cycles']} reached ({phase} phase): "
                           f"porosity {porosity:.4f} (target {target_porosity:g}), stress "
                           f"{stress:.4g} Pa (target {target_stress:g})")

    final_friction = friction
    scene.material = Material(
        kn=kn, ks=float(c["ks"]), friction=float(c["friction"]), density=float(c["density"]),
        wall_friction=float(c["wall_friction"]), local_damping=float(c["local_damping"]),
        damping_ratio=float(c["damping_ratio"]), rolling_friction=float(c["rolling_friction"]),
    )
    scene.vel[:] = 0.0
    scene.omega[:] = 0.0
    ds = scene_to_dataset(scene, result)
    ds.attrs.update(_state_attrs(result, width, height))
    ds.attrs.update({
        "final_friction": float(final_friction),
        "radius_scale": float(scale),
        "prep_cycles": np.int64(len(series["porosity"])),
        "geometry": str(s["geometry"]),
        "width": width,
        "height": height,
    })
    units = {"porosity": "1", "stress": "Pa", "friction": "1", "growth": "1"}
    meaning = {"porosity": "porosity after the cycle", "stress": "mean wall stress after the "
               "cycle", "friction": "inter-particle friction of the cycle",
               "growth": "relative radius change applied after the cycle"}
    for key, values in series.items():
        ds[f"prep_{key}"] = xr.Variable(("prep_cycle",), np.asarray(values, np.float64),
                                        attrs={"units": units[key], "long_name": meaning[key]})
    wall_time = time.perf_counter() - started
    ds.attrs.update(provenance_attrs(
        command or "gcrflow.sample.prepare.prepare(config)", config, int(config["seed"]),
        list(sources),
        wall_time, steps,
        title=f"gcrflow prepare: isotropic dense {s['geometry']} sample",
        summary=f"{scene.count} disks prepared by radius expansion with friction decrease "
                f"(Chareyre and Villard 2005) to {target_stress:g} Pa and porosity "
                f"{ds.attrs['porosity']:.4f} in a {width:g} m x {height:g} m box of 4 walls.",
    ))
    log.info("prepare: done in %.3g s, %d steps: porosity %.4f, stress %.4g Pa, Nc %.3g, "
             "a %.3g, friction %.3g", wall_time, steps, ds.attrs["porosity"],
             ds.attrs["wall_stress"], ds.attrs["coordination_number"], ds.attrs["fabric_a"],
             final_friction)
    return ds
