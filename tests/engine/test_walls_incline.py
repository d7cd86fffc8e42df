"""Disk-wall contacts: oblique impact regimes, rolling on an incline, rolling resistance."""

from __future__ import annotations

import numpy as np
import pytest
from builders import disk_mass, floor_wall, material

from gcrflow.engine import Material, Scene, Walls, run

R = 1.0e-3
G = 9.81


def _impact(vt, vn, mu, ks_ratio):
    """A disk hitting the floor at (vt, -vn), no spin; returns (vt', vn', omega')."""
    mat = material(friction=0.0, wall_friction=mu, ks=1e5 * ks_ratio)
    scene = Scene.from_arrays([0.0], [R], [R], mat, (-1, 1, -1, 1), vx=[vt], vy=[-vn],
                              walls=floor_wall())
    t_contact = np.pi / np.sqrt(mat.kn / disk_mass(R))
    dt = t_contact / 500
    res = run(scene, int(1.3 * t_contact / dt), dt=dt)
    assert res.contacts.count == 0
    return res.scene.vel[0, 0], res.scene.vel[0, 1], res.scene.omega[0]


def test_gross_sliding_impact():
    # slip-to-normal ratio far above 3 mu (1 + e): the disk slides through the whole contact
    vn, mu = 0.1, 0.2
    vt = 10 * 3 * mu * 2 * vn
    vt1, vn1, w1 = _impact(vt, vn, mu, 0.5)
    assert vn1 == pytest.approx(vn, rel=1e-3)  # e = 1 (undamped)
    assert vt1 == pytest.approx(vt - mu * 2 * vn, rel=1e-3)
    assert w1 * R == pytest.approx(-2 * mu * 2 * vn, rel=1e-3)


def test_sticking_impact_elastic_limit():
    # ks = kn / 3 gives the tangential spring the normal one's period: below vt/vn = 3 mu no
    # slip occurs and the contact-point slip reverses exactly (tangential restitution -1),
    # so vt' = vt / 3 and omega' r = -4 vt / 3 from the impulse balance.
    vn, mu = 0.1, 0.5
    vt = 0.5 * 3 * mu * vn
    vt1, vn1, w1 = _impact(vt, vn, mu, 1 / 3)
    assert vt1 == pytest.approx(vt / 3, rel=1e-2)
    assert w1 * R == pytest.approx(-4 * vt / 3, rel=1e-2)
    # angular momentum about the contact point is conserved in any regime
    m = disk_mass(R)
    i = 0.5 * m * R * R
    assert m * vt1 * R - i * w1 == pytest.approx(m * vt * R, rel=1e-6)


def _incline_scene(theta, mu, mu_r=0.0):
    """A disk resting on a plane tilted by ``theta`` (down-slope is +x along the plane)."""
    c, s = np.cos(theta), np.sin(theta)
    # plane through the origin going down to the right: direction (c, -s), normal (s, c)
    walls = Walls.from_segments([[-c, s, 1.0 * c, -s]])
    mat = Material(kn=1e6, ks=5e5, friction=0.0, wall_friction=mu, rolling_friction=mu_r,
                   damping_ratio=0.7, gravity_y=-G)
    m = disk_mass(R)
    static = m * G * c / mat.kn  # overlap in equilibrium
    centre = np.array([s, c]) * (R - static)
    return Scene.from_arrays([centre[0]], [centre[1]], [R], mat, (-2, 2, -2, 2), walls=walls)


def _downslope_speed(scene, theta):
    return scene.vel[0, 0] * np.cos(theta) - scene.vel[0, 1] * np.sin(theta)


@pytest.mark.parametrize("theta_deg", [10.0, 25.0])
def test_rolling_down_incline(theta_deg):
    theta = np.radians(theta_deg)
    scene = _incline_scene(theta, mu=0.5)
    r1 = run(scene, 4000, dt_factor=0.2)
    r2 = run(r1.scene, 4000, dt=r1.dt)
    a = (_downslope_speed(r2.scene, theta) - _downslope_speed(r1.scene, theta)) / (4000 * r1.dt)
    assert a == pytest.approx(2 / 3 * G * np.sin(theta), rel=1e-2)
    # rolling without slip: v = -omega r
    assert -r2.scene.omega[0] * R == pytest.approx(_downslope_speed(r2.scene, theta), rel=1e-2)


def test_rolling_resistance_holds_and_releases():
    mu_r = 0.4
    # below the threshold tan(theta) < mu_r the disk stays at rest
    theta = np.arctan(0.8 * mu_r)
    scene = _incline_scene(theta, mu=0.9, mu_r=mu_r)
    res = run(scene, 20000, dt_factor=0.2)
    travel = np.hypot(*(res.scene.pos[0] - scene.pos[0]))
    assert travel < 1e-3 * R
    assert abs(_downslope_speed(res.scene, theta)) < 1e-4
    # above it the disk rolls with a = 2/3 g (sin - mu_r cos)
    theta = np.arctan(1.5 * mu_r)
    scene = _incline_scene(theta, mu=0.9, mu_r=mu_r)
    r1 = run(scene, 4000, dt_factor=0.2)
    r2 = run(r1.scene, 4000, dt=r1.dt)
    a = (_downslope_speed(r2.scene, theta) - _downslope_speed(r1.scene, theta)) / (4000 * r1.dt)
    assert a == pytest.approx(2 / 3 * G * (np.sin(theta) - mu_r * np.cos(theta)), rel=1e-2)


def test_servo_wall_holds_target_force():
    # a column of three disks between a fixed floor and a servo lid
    mat = Material(kn=1e6, ks=5e5, friction=0.3, wall_friction=0.0, local_damping=0.7)
    walls = Walls.from_segments([[-0.01, 0.0, 0.01, 0.0], [0.01, 6.2e-3, -0.01, 6.2e-3]])
    target = 50.0
    walls.servo[1] = 1
    walls.servo_force[1] = target
    walls.servo_gain[1] = 0.5 * 1.0 / (mat.kn * 1e-6)  # alpha A / (k dt) with A = 1
    walls.servo_vmax[1] = 0.05
    scene = Scene.from_arrays([0, 0, 0], [1e-3, 3e-3, 5e-3], [R, R, R], mat,
                              (-0.02, 0.02, -0.01, 0.02), walls=walls)
    res = run(scene, 30000, dt=1e-6)
    lid_force = -(res.wall_force[1] @ walls.normals[1])
    assert lid_force == pytest.approx(target, rel=1e-2)
    floor_force = -(res.wall_force[0] @ walls.normals[0])
    assert floor_force == pytest.approx(target, rel=1e-2)
