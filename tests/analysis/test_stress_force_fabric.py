"""The stress-force-fabric relation q/p ~ (a + a_n + a_t)/2 on a sample sheared by the engine.

The relation is an approximation (Rothenburg and Bathurst 1989: first order in the
anisotropies, one mean branch length), so the check is loose: the consistency figure is
produced and the prediction lies within 25 % of the measured stress ratio plus 0.02.
"""

from __future__ import annotations

import pytest

from gcrflow.analysis import analyze_state
from gcrflow.analysis.forces import stress_force_fabric_ratio
from gcrflow.analysis.stress import stress_ratio
from gcrflow.engine import Material, Walls, run
from gcrflow.sample.dense import dense_periodic_packing


@pytest.fixture(scope="module")
def sheared():
    """400 disks between four walls, the lid pushed down 2 % (lateral walls fixed)."""
    packing = dense_periodic_packing(400, 0.8e-3, 1.0e-3, 0.85, 1e5, 0.5, seed=4, threads=1)
    x0, x1, y0, y1 = packing.box
    g = 0.45e-3
    a, b, c, e = x0 - g, x1 + g, y0 - g, y1 + g
    walls = Walls.from_segments([[a, c, b, c], [b, c, b, e], [b, e, a, e], [a, e, a, c]])
    height = y1 - y0 + 2 * g
    scene = packing.copy()
    scene.periodic = (False, False)
    scene.box = (x0 - 2 * g, x1 + 2 * g, y0 - 2 * g, y1 + 2 * g)
    scene.walls = walls
    scene.material = Material(kn=1e5, ks=5e4, friction=0.5, local_damping=0.7)
    speed = 0.02
    scene.walls.vel[2] = (0.0, -speed)
    dt = run(scene, 0).dt_critical * 0.2
    steps = int(0.02 * height / speed / dt)
    res = run(scene, steps, dt=dt)
    res.scene.walls.vel[:] = 0.0
    return run(res.scene, 2000, dt=dt)  # let it settle at the final strain


def test_stress_force_fabric_relation(sheared):
    c = sheared.contacts
    out = analyze_state(c.i, c.j, c.fn, c.ft, c.nx, c.ny, sheared.scene.clump, mu=0.5)
    measured = stress_ratio(sheared.stress)
    predicted = stress_force_fabric_ratio(out["fabric_a"], out["force_a_n"], out["force_a_t"],
                                          out["fabric_theta"], out["force_theta_n"],
                                          out["force_theta_t"])
    assert measured > 0.1  # the lid really sheared the sample
    assert out["force_a_n"] > out["fabric_a"] > 0  # force anisotropy leads under loading
    assert predicted == pytest.approx(measured, rel=0.25, abs=0.02), (predicted, measured)
