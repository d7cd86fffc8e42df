"""Energy and momentum: no damping and no friction conserve energy to O(dt^2); a free clump
hitting a disk conserves linear and angular momentum."""

from __future__ import annotations

import numpy as np
import pytest
from builders import energy, material

from gcrflow.engine import Scene, run
from gcrflow.engine.clump_mass import clumps_mass_properties


def _gas(seed=7, n=40, box=0.02):
    rng = np.random.default_rng(seed)
    side = int(np.ceil(np.sqrt(n)))
    grid = (np.arange(side) + 0.5) * box / side
    gx, gy = np.meshgrid(grid, grid)
    x, y = gx.ravel()[:n], gy.ravel()[:n]
    r = rng.uniform(0.8e-3, 1.0e-3, n)
    v = rng.normal(0.0, 0.1, (n, 2))
    v -= v.mean(axis=0)
    return Scene.from_arrays(x, y, r, material(), (0, box, 0, box), vx=v[:, 0], vy=v[:, 1],
                             periodic=(True, True))


def _max_energy_drift(scene, dt, total_time, chunks=25):
    e0 = energy(scene, run(scene, 0).contacts)
    steps = int(round(total_time / dt / chunks))
    worst = 0.0
    for _ in range(chunks):
        res = run(scene, steps, dt=dt)
        scene = res.scene
        worst = max(worst, abs(energy(scene, res.contacts) - e0) / e0)
    return worst, res


def _compressed_lattice(seed=3, nx=6, ny=6, r=1e-3, squeeze=0.99):
    """Hexagonal lattice of equal disks, 1 % overlap, small random velocities: every contact
    persists, so the dynamics is smooth and the Verlet energy error a clean O(dt^2)."""
    a = 2 * r * squeeze
    h = a * np.sqrt(3) / 2
    x = np.array([(i + 0.5 * (j % 2)) * a for j in range(ny) for i in range(nx)])
    y = np.array([j * h for j in range(ny) for i in range(nx)])
    rng = np.random.default_rng(seed)
    v = rng.normal(0.0, 5e-3, (x.size, 2))
    v -= v.mean(axis=0)
    return Scene.from_arrays(x + 0.25 * a, y + 0.25 * h, np.full(x.size, r), material(),
                             (0, nx * a, 0, ny * h), vx=v[:, 0], vy=v[:, 1],
                             periodic=(True, True))


def test_energy_conserved_to_second_order():
    scene = _compressed_lattice()
    dt_c = run(scene, 0).dt_critical
    total = 300 * dt_c
    drifts = []
    for factor in (0.4, 0.2, 0.1):
        worst, res = _max_energy_drift(scene, factor * dt_c, total)
        assert res.contacts.count == 3 * scene.count  # hexagonal: 6 contacts per disk
        drifts.append(worst)
    assert drifts[0] < 1e-2
    order = np.polyfit(np.log([0.4, 0.2, 0.1]), np.log(drifts), 1)[0]
    assert 1.8 < order < 2.2, (drifts, order)


def test_gas_conserves_energy_and_momentum():
    scene = _gas()
    dt_c = run(scene, 0).dt_critical
    worst, res = _max_energy_drift(scene, 0.1 * dt_c, 400 * dt_c)
    assert worst < 5e-3
    m = scene.material.density * np.pi * scene.radius**2
    p0 = (m[:, None] * scene.vel).sum(axis=0)
    p1 = (m[:, None] * res.scene.vel).sum(axis=0)
    assert np.abs(p1 - p0).max() < 1e-13 * (m * np.abs(scene.vel).max()).sum()


def test_periodic_wrapping_and_contact_across_the_boundary():
    box = 0.02
    mat = material()
    # one disk crossing the right boundary, two disks touching through the left/right edge
    scene = Scene.from_arrays(
        [0.019, 0.0009, 0.0191], [0.005, 0.015, 0.015], [1e-3, 1e-3, 1e-3], mat,
        (0, box, 0, box), vx=[0.5, 0.0, 0.0], periodic=(True, True),
    )
    scene.vel[1:] = 0.0
    res = run(scene, 4000, dt=1e-6)
    x_expected = (0.019 + 0.5 * 4000 * 1e-6) % box
    assert res.scene.pos[0, 0] == pytest.approx(x_expected, abs=1e-12)
    assert 0 <= res.scene.pos[0, 0] < box
    # disks 1 and 2 overlap by 0.2 mm through the x boundary: they are pushed apart
    assert res.scene.vel[1, 0] > 0 and res.scene.vel[2, 0] < 0
    assert res.scene.vel[1, 0] == pytest.approx(-res.scene.vel[2, 0], rel=1e-9)


def _clump_scene():
    mat = material(friction=0.0)
    # an L-shaped clump of three overlapping disks and a disk coming at it off-centre
    x = [0.0, 1.5e-3, 0.0, 6e-3]
    y = [0.0, 0.0, 1.5e-3, 0.8e-3]
    r = [1e-3, 1e-3, 1e-3, 1e-3]
    return Scene.from_arrays(x, y, r, mat, (-0.05, 0.05, -0.05, 0.05), vx=[0, 0, 0, -0.3],
                             clump=[0, 0, 0, -1])


def _cross(a, b):
    return a[0] * b[1] - a[1] * b[0]


def _momenta(scene):
    """Linear and angular momentum (about the origin) of the clump plus the free disk."""
    rho = scene.material.density
    mass, com, inertia = clumps_mass_properties(scene.pos[:, 0], scene.pos[:, 1], scene.radius,
                                                scene.clump, rho)
    members = scene.clump == 0
    w = scene.omega[members][0]
    rel = scene.pos[members] - com[0]
    v_c = (scene.vel[members] - w * np.stack([-rel[:, 1], rel[:, 0]], 1)).mean(axis=0)
    m_d = rho * np.pi * scene.radius[3] ** 2
    p = mass[0] * v_c + m_d * scene.vel[3]
    lz = mass[0] * _cross(com[0], v_c) + inertia[0] * w
    lz += m_d * _cross(scene.pos[3], scene.vel[3])
    lz += 0.5 * m_d * scene.radius[3] ** 2 * scene.omega[3]
    return p, lz, v_c, w


def test_clump_collision_conserves_momentum():
    scene = _clump_scene()
    p0, l0, _, _ = _momenta(scene)
    res = run(scene, 6000, dt_factor=0.1)
    p1, l1, v_c, w = _momenta(res.scene)
    assert res.contacts.count == 0  # the collision is over
    assert abs(w) > 1.0  # the off-centre hit spun the clump
    np.testing.assert_allclose(p1, p0, rtol=0, atol=1e-12 * np.abs(p0).max())
    assert l1 == pytest.approx(l0, rel=1e-9)
    # members still form the same rigid body
    d01 = np.hypot(*(res.scene.pos[0] - res.scene.pos[1]))
    assert d01 == pytest.approx(1.5e-3, rel=1e-12)


def test_leapfrog_and_verlet_share_trajectories():
    """Without velocity-dependent forces both integrators give the same positions; leapfrog
    reports the half-step velocity v(t - dt/2), Verlet the full-step one."""
    scene = _compressed_lattice()
    a = run(scene, 500, dt_factor=0.2, integrator="verlet")
    b = run(scene, 500, dt=a.dt, integrator="leapfrog")
    np.testing.assert_allclose(b.scene.pos, a.scene.pos, rtol=0, atol=1e-12 * 2e-3)
    m = scene.material.density * np.pi * scene.radius**2
    # the full-step velocity is the half-step one plus dt/2 of the final force
    force = np.zeros_like(scene.pos)
    np.add.at(force, a.contacts.i, -(a.contacts.fn[:, None] * np.c_[a.contacts.nx, a.contacts.ny]))
    np.add.at(force, a.contacts.j, a.contacts.fn[:, None] * np.c_[a.contacts.nx, a.contacts.ny])
    v_half_to_full = b.scene.vel + 0.5 * a.dt * force / m[:, None]
    # leapfrog's stored velocity is v(t - dt/2) of its last step: one more half step ahead
    np.testing.assert_allclose(v_half_to_full, a.scene.vel, rtol=0,
                               atol=1e-9 * np.abs(a.scene.vel).max())
