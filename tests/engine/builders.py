"""Small scene builders shared by the engine verification tests."""

from __future__ import annotations

import numpy as np

from gcrflow.engine import Material, Scene, Walls

DENSITY = 2650.0


def disk_mass(r: float) -> float:
    return DENSITY * np.pi * r * r


def material(**kw) -> Material:
    base = dict(kn=1e5, ks=5e4, friction=0.0, density=DENSITY)
    base.update(kw)
    return Material(**base)


def two_disks(r1, r2, v0, mat, gap=0.0) -> Scene:
    """Two disks on the x axis, just touching (plus ``gap``), approaching at ``v0`` in total."""
    m1, m2 = disk_mass(r1), disk_mass(r2)
    # zero total momentum: v1 m1 = -v2 m2, v1 - v2 = v0
    v1 = v0 * m2 / (m1 + m2)
    v2 = -v0 * m1 / (m1 + m2)
    return Scene.from_arrays(
        [0.0, r1 + r2 + gap], [0.0, 0.0], [r1, r2], mat, (-0.05, 0.05, -0.05, 0.05),
        vx=[v1, v2],
    )


def floor_wall(x0=-1.0, x1=1.0, y=0.0) -> Walls:
    """A horizontal wall whose normal points up (+y)."""
    return Walls.from_segments([[x0, y, x1, y]])


def energy(scene: Scene, contacts=None) -> float:
    """Kinetic energy plus normal spring energy 0.5 fn^2 / kn (frictionless, undamped)."""
    m = scene.material.density * np.pi * scene.radius**2
    e = 0.5 * np.sum(m * (scene.vel**2).sum(axis=1))
    e += 0.5 * np.sum(0.5 * m * scene.radius**2 * scene.omega**2)
    if contacts is not None:
        e += 0.5 * np.sum(contacts.fn**2) / scene.material.kn
    return float(e)
