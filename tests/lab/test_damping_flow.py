"""Local damping relative to a background flow (`gcrflow.engine.run(..., damping_flow=...)`),
the engine option the biaxial shear uses (`biaxial.damp_fluctuations`), on one falling disk
whose acceleration is known in closed form."""

from __future__ import annotations

import numpy as np
import pytest

from gcrflow.engine import Material, Scene, run

G, ALPHA = 10.0, 0.7


def falling_disk(vy: float, periodic: bool = False) -> Scene:
    mat = Material(kn=1e5, ks=5e4, friction=0.0, gravity_y=-G, local_damping=ALPHA)
    return Scene.from_arrays([0.0], [0.0], [1e-3], mat, (-1.0, 1.0, -1.0, 1.0), vy=[vy],
                             periodic=(periodic, periodic))


def acceleration(scene: Scene, flow) -> float:
    dt, steps = 1e-5, 50
    result = run(scene, steps, dt=dt, damping_flow=flow)
    return (float(result.scene.vel[0, 1]) - float(scene.vel[0, 1])) / (dt * steps)


def test_damping_acts_on_the_velocity_relative_to_the_flow():
    scene = falling_disk(-0.1)  # falling: absolute damping takes ALPHA of gravity away
    assert acceleration(scene, None) == pytest.approx(-(1 - ALPHA) * G, rel=1e-9)
    # a flow v_y = -2 (y + 0.25), -0.5 m/s at the disk: faster down than the disk, which
    # moves up relative to it, so damping pulls it down and adds to gravity
    down = (((0.0, 0.0), (0.0, -2.0)), (0.0, -0.25))
    assert acceleration(falling_disk(-0.1), down) == pytest.approx(-(1 + ALPHA) * G, rel=1e-9)
    # a flow at rest is the absolute damping; so is one moving up (+0.2 m/s at the disk),
    # relative to which the disk falls too
    rest = (((0.0, 0.0), (0.0, 0.0)), (0.0, 0.0))
    assert acceleration(falling_disk(-0.1), rest) == pytest.approx(-(1 - ALPHA) * G, rel=1e-9)
    up = (((0.0, 0.0), (0.0, -2.0)), (0.0, 0.1))
    assert acceleration(falling_disk(-0.1), up) == pytest.approx(-(1 - ALPHA) * G, rel=1e-9)


def test_without_a_flow_argument_the_run_is_unchanged():
    a = run(falling_disk(-0.1), 30, dt=1e-5)
    b = run(falling_disk(-0.1), 30, dt=1e-5, damping_flow=None)
    np.testing.assert_array_equal(a.scene.vel, b.scene.vel)


@pytest.mark.parametrize("flow, match", [
    ((((0.0, 1.0),), (0.0, 0.0)), "2 x 2"),
    ((((0.0, 0.0), (0.0, np.nan)), (0.0, 0.0)), "finite"),
    ("shear", "velocity gradient"),
])
def test_refuses_a_malformed_flow(flow, match):
    with pytest.raises(ValueError, match=match):
        run(falling_disk(-0.1), 1, dt=1e-5, damping_flow=flow)


def test_refuses_a_flow_in_a_periodic_box():
    with pytest.raises(ValueError, match="periodic"):
        run(falling_disk(-0.1, periodic=True), 1, dt=1e-5,
            damping_flow=(((0.0, 0.0), (0.0, -1.0)), (0.0, 0.0)))
