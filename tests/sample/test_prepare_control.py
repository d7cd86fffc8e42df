"""The preparation's stress controllers (gcrflow.sample.prepare): the signs and sizes of their
steps on a small square lattice of disks pressed in a box of 4 walls."""

import math

import numpy as np
import pytest

from gcrflow.engine import run
from gcrflow.engine.state import Material, Scene
from gcrflow.sample.prepare import (
    GROWTH_INTEGRAL,
    INTEGRAL_BAND,
    INTEGRAL_LIMIT,
    SETTLE_WALL_GAIN,
    SETTLE_WALL_INTEGRAL,
    UNJAMMED_SHARE,
    PrepareLoop,
    _box_walls,
    _growth_control,
    _jammed_growth,
    _packing_stiffness,
    _settle_control,
)

KN = 1.0e8
N = 6  # disks per side
D = 0.002  # m
OVERLAP = 1.0e-8  # m, between neighbours and with the walls


@pytest.fixture(scope="module")
def lattice():
    """An N x N square lattice of equal disks, each pressed OVERLAP into its neighbours and
    the walls (every contact loaded): the result of a zero-step run."""
    pitch = D - OVERLAP
    centres = D / 2 - OVERLAP + pitch * np.arange(N)
    side = 2.0 * (D / 2 - OVERLAP) + (N - 1) * pitch
    x, y = (c.ravel() for c in np.meshgrid(centres, centres))
    material = Material(kn=KN, ks=KN / 2, friction=0.5, density=2650.0, wall_friction=0.0,
                        local_damping=0.7)
    scene = Scene.from_arrays(x, y, np.full(N * N, D / 2), material, (0.0, side, 0.0, side),
                              walls=_box_walls(side, side))
    return run(scene, 0)


def test_the_lattice_is_loaded_everywhere(lattice):
    k, k_growth = _packing_stiffness(lattice)
    assert np.all(lattice.contacts.fn > 0.0)
    # a homothetic growth of the square lattice strains each pair contact by its branch: the
    # response is kn (analysis' lattice test: K = kn I), up to the wall contacts' share
    assert k[0, 0] == pytest.approx(k[1, 1], rel=1e-9) and abs(k[0, 1]) < 1e-6 * k[0, 0]
    assert 0.5 * KN < k_growth < 2.0 * KN


def test_growth_is_proportional_plus_integral_sized_by_the_stiffness(lattice):
    _, k_growth = _packing_stiffness(lattice)
    st = PrepareLoop()
    error, gain = 100.0, 1.0
    growth = _growth_control(k_growth, error, st, gain=gain, cap=1e-3, target=1e4)
    assert growth == pytest.approx((gain + GROWTH_INTEGRAL) * error / k_growth, rel=1e-12)
    assert st.growth_bias == pytest.approx(GROWTH_INTEGRAL * error)
    # the integral keeps adding while the error stays: a creeping packing is caught up with
    again = _growth_control(k_growth, error, st, gain=gain, cap=1e-3, target=1e4)
    assert again == pytest.approx((gain + 2 * GROWTH_INTEGRAL) * error / k_growth, rel=1e-12)
    # above the stress: the radii shrink
    assert _growth_control(k_growth, -1.0e4, PrepareLoop(), gain=gain, cap=1e-3,
                           target=1e4) < 0.0


def test_growth_is_capped_without_wind_up_and_its_integral_bounded(lattice):
    _, k_growth = _packing_stiffness(lattice)
    st = PrepareLoop()
    cap, target = 1e-6, 1e3
    limit = INTEGRAL_LIMIT * target
    huge = 1.0e3 * cap * k_growth  # Pa: a step far past the cap
    for _ in range(5):
        assert _growth_control(k_growth, huge, st, gain=1.0, cap=cap, target=target) == cap
    assert st.growth_bias == 0.0  # the integral did not grow while at the cap
    # an error the other way unwinds it even at the cap (the step still at +cap)
    st.growth_bias = 0.5 * limit
    assert _growth_control(k_growth, -100.0, st, gain=1.0, cap=cap, target=target) == cap
    assert st.growth_bias == pytest.approx(0.5 * limit - GROWTH_INTEGRAL * 100.0)
    # within the cap the integral stays within INTEGRAL_LIMIT x the target, so a lasting
    # error cannot build a bias that outlives it (225 disks: a 31 kPa jam overshoot then
    # shrank the collapsed packing at the cap for 400 chunks)
    st = PrepareLoop()
    for _ in range(round(3 * INTEGRAL_LIMIT / GROWTH_INTEGRAL)):
        _growth_control(k_growth, -0.9 * INTEGRAL_BAND * target, st, gain=1.0, cap=1.0,
                        target=target)
    assert st.growth_bias == -limit
    # an error of the band or beyond (a transient: a jam's overshoot, the switch to the test's
    # stiffness) is not integrated at all, though the proportional step takes it
    st = PrepareLoop()
    shrink = _growth_control(k_growth, -3.0 * target, st, gain=1.0, cap=1.0, target=target)
    assert st.growth_bias == 0.0
    _growth_control(k_growth, -INTEGRAL_BAND * target, st, gain=1.0, cap=1.0, target=target)
    assert st.growth_bias == 0.0
    assert shrink == pytest.approx(-3.0 * target * (1.0 + GROWTH_INTEGRAL) / k_growth)
    # nothing loaded: the cap towards a jam, nothing if above the stress
    assert _growth_control(0.0, 5.0, PrepareLoop(), gain=1.0, cap=cap, target=target) == cap
    assert _growth_control(0.0, -5.0, PrepareLoop(), gain=1.0, cap=cap, target=target) == 0.0


def test_a_collapsed_packing_grows_by_a_doubling_step(lattice):
    _, k_growth = _packing_stiffness(lattice)
    target = 1000.0
    st = PrepareLoop()
    # jammed: the stiffness is remembered
    _jammed_growth(k_growth, 0.9 * target, target, st, gain=1.0, cap=1.0)
    assert st.jammed_stiffness == k_growth and st.boost == 0.0
    # collapsed below UNJAMMED_SHARE of the target, few contacts left (a hundredth of the
    # stiffness): the step starts from the one that reloads the packing as it last was
    stress = 0.5 * UNJAMMED_SHARE * target
    st.growth_bias = 123.0
    first = _jammed_growth(0.01 * k_growth, stress, target, st, gain=1.0, cap=1.0)
    assert first == pytest.approx((target - stress) / k_growth, rel=1e-12)
    assert st.growth_bias == 0.0  # the integral restarts after a collapse
    second = _jammed_growth(0.01 * k_growth, stress, target, st, gain=1.0, cap=1.0)
    assert second == pytest.approx(2.0 * first, rel=1e-12)
    assert _jammed_growth(0.0, stress, target, st, gain=1.0, cap=1.5 * first) == 1.5 * first
    # back above the collapse threshold: the controller, and the doubling forgotten
    growth = _jammed_growth(k_growth, 0.9 * target, target, st, gain=1.0, cap=1.0)
    assert st.boost == 0.0
    assert growth == pytest.approx((1.0 + GROWTH_INTEGRAL) * 0.1 * target / k_growth)


def test_settling_walls_take_the_difference_between_the_axes(lattice):
    k, k_growth = _packing_stiffness(lattice)
    duration, cap = 1e-3, 1.0
    target = 1000.0
    # isotropic: the walls do not move, the radii take the mean
    st = PrepareLoop()
    growth, vx, vy = _settle_control(lattice, (900.0, 900.0), target, st, gain=1.0, cap=cap,
                                     duration=duration)
    assert vx == 0.0 and vy == 0.0
    assert growth == pytest.approx((1.0 + GROWTH_INTEGRAL) * 100.0 / k_growth, rel=1e-12)
    # x below y: the right wall moves in (compresses x), the top wall out, by the same strain
    st = PrepareLoop()
    growth, vx, vy = _settle_control(lattice, (950.0, 1050.0), target, st, gain=1.0, cap=cap,
                                     duration=duration)
    assert growth == pytest.approx(0.0, abs=1e-15)  # the mean is at the target
    assert vx < 0.0 < vy
    side = lattice.scene.walls.p1[0, 0] - lattice.scene.walls.p0[0, 0]
    shear = (SETTLE_WALL_GAIN + SETTLE_WALL_INTEGRAL) * 50.0
    strain = np.linalg.solve(k, np.array([shear, -shear]))
    half = 0.5 * (strain[0] - strain[1])
    assert -vx * duration / side == pytest.approx(half, rel=1e-9)
    assert vy * duration / side == pytest.approx(half, rel=1e-9)
    assert st.settle_shear_bias == pytest.approx(SETTLE_WALL_INTEGRAL * 50.0)
    assert math.isfinite(vx) and math.isfinite(vy)
    # an axis far off: the walls step at most the strain that shifts the axes by the target
    # stress (a step at the cap would ram the stiff packing), and the integral holds
    st = PrepareLoop()
    big = 1.0e4  # Pa, the target; the axes 6 x that apart (beyond the integral's band)
    growth, vx, vy = _settle_control(lattice, (1000.0, 1000.0 + 6.0 * big), big, st,
                                     gain=1.0, cap=1.0, duration=duration)
    wall_cap = big / (k[0, 0] - k[0, 1])
    assert -vx * duration / side == pytest.approx(wall_cap, rel=1e-9)
    assert vy * duration / side == pytest.approx(wall_cap, rel=1e-9)
    assert st.settle_shear_bias == 0.0
    # a collapsed packing: the walls stay, the radii take the doubling step
    st = PrepareLoop()
    growth, vx, vy = _settle_control(lattice, (10.0, 50.0), target, st, gain=1.0, cap=cap,
                                     duration=duration)
    assert st.boost == growth > 0.0 and vx == 0.0 and vy == 0.0
