"""Two-disk normal impact against the linear spring-dashpot solution (method.md)."""

from __future__ import annotations

import numpy as np
import pytest
from builders import disk_mass, material, two_disks

from gcrflow.engine import run

R1, R2 = 1.0e-3, 1.6e-3
V0 = 0.2  # approach speed (m/s)


def _meff():
    m1, m2 = disk_mass(R1), disk_mass(R2)
    return m1 * m2 / (m1 + m2)


def _relative(scene):
    gap = scene.pos[1, 0] - scene.pos[0, 0] - R1 - R2
    return gap, scene.vel[1, 0] - scene.vel[0, 0]


@pytest.mark.parametrize("zeta", [0.0, 0.1, 0.3])
def test_restitution_and_contact_time(zeta):
    mat = material(damping_ratio=zeta)
    kn = mat.kn
    w0 = np.sqrt(kn / _meff())
    t_contact = np.pi / (w0 * np.sqrt(1 - zeta**2))
    e_expected = np.exp(-np.pi * zeta / np.sqrt(1 - zeta**2))
    scene = two_disks(R1, R2, V0, mat)
    dt = t_contact / 400
    steps = int(1.5 * t_contact / dt)
    res = run(scene, steps, dt=dt)
    gap, v_sep = _relative(res.scene)
    assert res.contacts.count == 0, "the disks must have separated"
    e = v_sep / V0
    t_end = steps * dt
    # free flight after separation: the gap grows linearly from zero at the contact's end
    t_c = t_end - gap / v_sep
    assert e == pytest.approx(e_expected, rel=1e-2)
    assert t_c == pytest.approx(t_contact, rel=1e-2)
    # restitution does not depend on the impact speed
    res2 = run(two_disks(R1, R2, 3 * V0, mat), steps, dt=dt)
    assert _relative(res2.scene)[1] / (3 * V0) == pytest.approx(e, rel=1e-3)


def test_peak_overlap_undamped():
    mat = material()
    w0 = np.sqrt(mat.kn / _meff())
    t_contact = np.pi / w0
    dt = t_contact / 400
    res = run(two_disks(R1, R2, V0, mat), 200, dt=dt)  # half the contact: the deepest point
    overlap = -_relative(res.scene)[0]
    assert overlap == pytest.approx(V0 * np.sqrt(_meff() / mat.kn), rel=1e-2)
    # the contact force reported is kn * overlap
    assert res.contacts.fn[0] == pytest.approx(mat.kn * overlap, rel=1e-9)


def test_momentum_conserved_in_impact():
    mat = material(damping_ratio=0.2, friction=0.4)
    scene = two_disks(R1, R2, V0, mat)
    scene.vel[0, 1] = 0.05  # oblique: friction and spin
    m = disk_mass(np.array([R1, R2]))
    p0 = (m[:, None] * scene.vel).sum(axis=0)
    res = run(scene, 3000, dt_factor=0.1)
    p1 = (m[:, None] * res.scene.vel).sum(axis=0)
    np.testing.assert_allclose(p1, p0, atol=1e-15 * np.abs(m * V0).sum())
