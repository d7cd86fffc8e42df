"""Physics of the preparation (method.md stage 1 and its jamming check).

Frictionless bidisperse disks (1 : 1.4, equal numbers) grown by radius expansion alone jam at a
packing fraction near 0.84 with an isostatic mechanical coordination number near 4 (O'Hern et
al. 2003), measured away from the walls (the wall layer is looser); with friction the packing
jams looser with fewer contacts. About 390 disks in a 50 mm box, about 10 s each.
"""

from __future__ import annotations

import numpy as np
import pytest

from gcrflow.analysis import find_rattlers
from gcrflow.config import load_config
from gcrflow.sample.prepare import PrepareError, prepare

WIDTH = 0.05
D = 0.002
#: the interior window starts this many base diameters from the walls
WALL_LAYER = 3


def _jammed(friction: float) -> dict:
    config = load_config(overrides=[
        f"sample.width={WIDTH}", f"sample.height={WIDTH}", f"sample.base_diameter={D}",
        "sample.distribution=bidisperse", "sample.size_ratio=1.4",
        f"prep.initial_friction={friction}",
        f"contact.friction={friction}",  # the settling runs at the test friction
        # above any jammed porosity: expansion alone, no friction steps; the slack and the
        # bound let the settling run on to equilibrium (isostaticity is a property of a
        # packing at rest: the state at the first jam, still moving, measured Z 3.6 to 3.9 as
        # rounding went). Frictionless disks jam first at porosity 0.192 here and creep on to
        # 0.183 under the settling's 1 kPa: at rest after 536 chunks (299 with friction 0.5)
        "prep.target_porosity=0.25", "prep.settle_porosity_slack=0.1",
        "prep.settle_max_chunks=1500",
    ])
    return prepare(config)


def interior_packing_fraction(x, y, r, lo: float, hi: float, samples: int = 600) -> float:
    """Area fraction covered by disks inside the square window [lo, hi]^2 (disks rasterised on
    a regular grid of points, error ~ 1e-3)."""
    step = (hi - lo) / samples
    g = lo + (np.arange(samples) + 0.5) * step
    covered = np.zeros((samples, samples), bool)
    for xc, yc, rc in zip(x, y, r, strict=True):
        i0, i1 = np.searchsorted(g, [xc - rc, xc + rc])
        j0, j1 = np.searchsorted(g, [yc - rc, yc + rc])
        if i0 >= i1 or j0 >= j1:
            continue
        dx = g[i0:i1, None] - xc
        dy = g[None, j0:j1] - yc
        covered[i0:i1, j0:j1] |= dx**2 + dy**2 < rc**2
    return float(covered.mean())


def interior_coordination(ds, lo: float, hi: float) -> float:
    """Mean number of contacts (wall contacts included: they are constraints too) of the
    non-rattler disks whose centres lie in the window, counting only contacts between
    non-rattlers; a frictionless disk is stable with 3 contacts or more (d + 1)."""
    x, y = ds["x"].values, ds["y"].values
    ci, cj = ds["contact_i"].values, ds["contact_j"].values
    clump = np.full(x.shape[0], -1)
    rattler = find_rattlers(ci, cj, clump, min_contacts_disk=3)
    alive = ~rattler
    pp = cj >= 0
    keep = alive[ci] & np.where(pp, alive[np.where(pp, cj, 0)], True)
    degree = np.bincount(ci[keep], minlength=x.shape[0])
    degree += np.bincount(cj[keep & pp], minlength=x.shape[0])
    inside = (x > lo) & (x < hi) & (y > lo) & (y < hi) & alive
    return float(degree[inside].mean())


@pytest.fixture(scope="module")
def frictionless():
    return _jammed(0.0)


@pytest.fixture(scope="module")
def frictional():
    return _jammed(0.5)


def _window():
    return WALL_LAYER * D, WIDTH - WALL_LAYER * D


def test_frictionless_bidisperse_jams_near_0_84_and_isostatic(frictionless):
    ds = frictionless
    lo, hi = _window()
    phi = interior_packing_fraction(ds["x"].values, ds["y"].values, ds["radius"].values, lo, hi)
    z = interior_coordination(ds, lo, hi)
    # O'Hern et al. 2003: phi_J = 0.842 in the thermodynamic limit (measured here 0.832 and
    # 0.835 in two summation orders)
    assert 0.825 <= phi <= 0.855, phi
    # isostatic: 2 d = 4 contacts per non-rattler disk (measured 3.91 and 3.88; finite N,
    # p / kn ~ 1e-5)
    assert ds.attrs["settle_converged"] == 1
    assert 3.8 <= z <= 4.1, z
    assert ds.attrs["wall_stress"] == pytest.approx(1000.0, rel=0.05)
    assert ds.attrs["final_friction"] == 0.0


def test_friction_jams_looser_with_fewer_contacts(frictionless, frictional):
    lo, hi = _window()
    phi = {}
    z = {}
    for name, ds in (("frictionless", frictionless), ("frictional", frictional)):
        phi[name] = interior_packing_fraction(ds["x"].values, ds["y"].values,
                                              ds["radius"].values, lo, hi)
        z[name] = ds.attrs["mechanical_coordination_number"]
    assert phi["frictional"] < phi["frictionless"] - 0.01, phi
    # method.md: with high friction the coordination number falls towards 3 (measured: 3.00
    # at friction 0.5 against 3.70 without, both over all non-rattlers, walls included)
    assert z["frictional"] < z["frictionless"] - 0.3, z
    assert z["frictional"] < 3.3, z


def test_base_diameter_larger_than_the_specimen_is_refused():
    config = load_config(overrides=["sample.width=0.01", "sample.height=0.01",
                                    "sample.base_diameter=0.006"])
    with pytest.raises(PrepareError, match=r"sample\.base_diameter = 0\.006 m is too large"):
        prepare(config)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_prepared_sample_is_isotropic_over_seeds(seed):
    """method.md's isotropy check at its own tolerances (fabric a < 0.05, wall stresses within
    5 %), on a sample large enough for them: about 1,100 disks (~2,000 contacts, so an isotropic
    sample's a is below 0.05 with probability ~0.99)."""
    config = load_config(overrides=["sample.width=0.06", "sample.height=0.06",
                                    "sample.base_diameter=0.0016", "prep.target_porosity=0.2",
                                    f"seed={seed}"])
    ds = prepare(config)
    a = ds.attrs
    assert a["settle_converged"] == 1, (a["settle_chunks"], a["porosity"])
    assert a["fabric_a"] < 0.05
    sx, sy = a["wall_stress_x"], a["wall_stress_y"]
    assert abs(sx - sy) / (0.5 * (sx + sy)) < 0.05
    assert abs(a["stress_xx"] - a["stress_yy"]) / (0.5 * (a["stress_xx"] + a["stress_yy"])) < 0.05
