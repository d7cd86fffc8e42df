"""Wall segments' end points: corners that push from every side, once per shared vertex.

A segment is one-sided (its face pushes only a centre in front of its line), but its end
points are corners of the wall's body. The CBR test found what happens otherwise: a surcharge
plate sunk below the piston face left a disk under the piston's corner, behind the plate's
line and beyond its end, untouched; the piston pushed it across the line, where the contact
appeared at once with 0.58 radii of overlap and stopped the run (docs/stability.md).
"""

from __future__ import annotations

import numpy as np
import pytest
from builders import disk_mass, material

from gcrflow.engine import Scene, Walls, run

R = 1.0e-3


def _deepest_overlap(scene: Scene) -> float:
    """Largest overlap (in radii) of disk 0 with any wall, from the geometry alone."""
    p = scene.pos[0]
    worst = 0.0
    for a, b in zip(scene.walls.p0, scene.walls.p1, strict=True):
        e = b - a
        t = np.clip(np.dot(p - a, e) / np.dot(e, e), 0.0, 1.0)
        d = np.linalg.norm(p - (a + t * e))
        worst = max(worst, (R - d) / R)
    return worst


def _track(scene: Scene, chunks: int, steps: int, dt: float):
    """Run in chunks; the deepest wall overlap seen at the chunk ends and the last state."""
    worst = 0.0
    for _ in range(chunks):
        scene = run(scene, steps, dt=dt).scene
        worst = max(worst, _deepest_overlap(scene))
    return worst, scene


def test_a_disk_beside_a_segment_end_is_pushed_by_the_end_point():
    """A disk beyond the end of a floor, below its line, moving up past the end: the end point
    deflects it (an elastic corner hit), with the small overlap of a normal impact, instead
    of ignoring it until its centre crosses the line and then finding half a radius overlap."""
    mat = material(friction=0.0)
    # floor (0, 0)-(1, 0), normal +y; the disk half a radius beyond its left end, below it
    walls = Walls.from_segments([[0.0, 0.0, 1.0, 0.0]])
    v = 0.1
    scene = Scene.from_arrays([-0.5 * R], [-0.9 * R], [R], mat, (-0.05, 0.05, -0.05, 0.05),
                              vy=[v], walls=walls)
    t_contact = np.pi * np.sqrt(disk_mass(R) / mat.kn)
    dt = t_contact / 200
    worst, end = _track(scene, 60, 10, dt)  # 3 contact times: the hit and the rebound
    # the contact normal, from the end point to the centre at first touch: (-1, -sqrt 3) / 2;
    # largest overlap that of a head-on impact at the normal speed component
    n = np.array([-0.5, -np.sqrt(0.75)])
    impact = v * abs(n[1]) * np.sqrt(disk_mass(R) / mat.kn) / R
    assert impact * 0.95 < worst <= impact * 1.01
    speed = np.linalg.norm(end.vel[0])
    assert speed == pytest.approx(v, rel=1e-3)  # undamped, frictionless: elastic
    assert end.vel[0, 1] < 0.0 and end.vel[0, 0] < 0.0
    # near the specular reflection of (0, v) about n (the normal turns a little as the disk
    # moves on during the contact)
    expected = np.array([0.0, v]) - 2 * np.dot([0.0, v], n) * n
    turn = np.degrees(np.arccos(np.dot(end.vel[0], expected) / (speed * v)))
    assert turn < 5.0


def test_walls_sharing_a_vertex_push_once_at_the_corner():
    """A piston's face and side meet at its corner; a disk pressed on the corner from below
    and outside touches both segments at that one point and gets one contact, not two."""
    mat = material(friction=0.0)
    # piston left corner at the origin: face (1, 0)-(0, 0), normal -y; side (0, 0)-(0, 1),
    # normal -x; the disk below-left of the corner, 0.1 radii into it
    walls = Walls.from_segments([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
    d = 0.9 * R / np.sqrt(2.0)
    scene = Scene.from_arrays([-d], [-d], [R], mat, (-0.05, 0.05, -0.05, 0.05), walls=walls)
    res = run(scene, 1, dt=1e-9)
    wall = res.contacts.j < 0
    assert np.count_nonzero(wall) == 1
    assert res.contacts.fn[wall][0] == pytest.approx(mat.kn * 0.1 * R, rel=1e-3)


def test_a_piston_pushes_a_disk_past_a_sunk_plate_end_without_a_deep_overlap():
    """The CBR geometry that failed: a surcharge plate 1.2 radii below the piston face, its
    inner end under the piston's corner; a disk under the piston, beside the plate's end and
    above its line, pushed down by the piston. The plate's end point squeezes it out sideways
    with small overlaps (before: none until its centre crossed the plate's line, then about
    half a radius at once)."""
    mat = material(friction=0.3, wall_friction=0.3, damping_ratio=0.3)
    h = 2.2 * R  # the plate's line below the piston face
    piston_v = 0.02
    walls = Walls.from_segments(
        [
            [0.0, 0.0, -0.02, 0.0],  # piston face, normal -y, the piston at x < 0
            [0.0, 0.02, 0.0, 0.0],  # piston right side, normal +x
            [0.02, -h, 0.0, -h],  # right surcharge plate, normal -y, its end at x = 0
        ],
        velocities=[[0.0, -piston_v], [0.0, -piston_v], [0.0, 0.0]],
    )
    scene = Scene.from_arrays([-0.5 * R], [-1.0 * R], [R], mat, (-0.05, 0.05, -0.05, 0.05),
                              walls=walls)
    t_contact = np.pi * np.sqrt(disk_mass(R) / mat.kn)
    dt = t_contact / 100
    travel = 1.6 * R  # the piston face ends 0.6 radii below the plate's line
    steps = int(travel / piston_v / dt)
    worst, end = _track(scene, 100, steps // 100, dt)
    assert worst < 0.1
    # squeezed out under the piston (x < 0), below the face; never through the plate's end
    assert end.pos[0, 0] < -0.5 * R
    assert end.pos[0, 1] < end.walls.p0[0, 1]
