"""Strong network, sliding contacts, broken bonds and force chains on hand-built states."""

from __future__ import annotations

import numpy as np
import pytest

from gcrflow.analysis import (
    broken_bonds,
    force_chains,
    sliding_contacts,
    sliding_fraction,
    strong_contact_fraction,
    strong_contacts,
)


def test_strong_network_above_mean():
    fn = np.array([1.0, 2.0, 3.0, 10.0])  # mean 4
    np.testing.assert_array_equal(strong_contacts(fn), [False, False, False, True])
    assert strong_contact_fraction(fn) == 0.25
    assert strong_contact_fraction(np.full(7, 0.1)) == 0.0  # equal forces are weak
    assert np.isnan(strong_contact_fraction(np.zeros(0)))


def test_sliding_contacts_at_the_coulomb_cap():
    fn = np.array([1.0, 1.0, 1.0, 2.0, 0.0])
    ft = np.array([0.5, -0.4999999, 0.3, -1.0, 0.0])
    np.testing.assert_array_equal(sliding_contacts(fn, ft, 0.5), [True, True, False, True, False])
    assert sliding_fraction(fn, ft, 0.5) == pytest.approx(3 / 4)  # over loaded contacts
    assert sliding_fraction(fn, ft, 0.5, tol=1e-9) == pytest.approx(2 / 4)


def test_broken_bonds_count_modes_positions():
    out = broken_bonds(np.array([0, 1, 2, 0, 1]), np.arange(5.0), 10 + np.arange(5.0))
    assert (out.count, out.n_tension, out.n_shear) == (3, 2, 1)
    np.testing.assert_array_equal(out.x, [1.0, 2.0, 4.0])
    np.testing.assert_array_equal(out.y, [11.0, 12.0, 14.0])
    assert broken_bonds(np.zeros(3, np.int8)).count == 0


def _builder():
    """Unit-diameter disks; contacts built with normals from the centres."""
    pos: list[tuple[float, float]] = []
    con: list[tuple[int, int, float]] = []

    def disk(x, y):
        pos.append((x, y))
        return len(pos) - 1

    def touch(i, j, f):
        con.append((i, j, f))

    def state():
        p = np.array(pos)
        ci = np.array([c[0] for c in con])
        cj = np.array([c[1] for c in con])
        d = p[cj] - p[ci]
        n = d / np.hypot(d[:, 0], d[:, 1])[:, None]
        return dict(x=p[:, 0], y=p[:, 1], radius=np.full(len(pos), 0.5), contact_i=ci,
                    contact_j=cj, fn=np.array([c[2] for c in con]), ft=np.zeros(len(con)),
                    nx=n[:, 0], ny=n[:, 1])

    return disk, touch, state


def _column(with_kink: bool = False, zigzag_deg: float = 0.0):
    """A vertical column of 5 disks with strong contacts (fn = 10) and a weak neighbour
    (fn = 1) on each side of every column disk. With ``with_kink`` the chain turns right after
    4 disks and runs 3 disks horizontally; ``zigzag_deg`` tilts every other branch."""
    disk, touch, state = _builder()
    col = []
    x = 0.0
    for k in range(4 if with_kink else 5):
        col.append(disk(x, float(k)))
        x += np.tan(np.radians(zigzag_deg)) * (1 if k % 2 == 0 else -1)
    for a, b in zip(col[:-1], col[1:], strict=True):
        touch(a, b, 10.0)
    if with_kink:
        prev = col[-1]
        for k in range(1, 4):
            nxt = disk(float(k), 3.0)
            touch(prev, nxt, 10.0)
            prev = nxt
    for c in col[:-1] if with_kink else col:  # the corner has the chain on its right
        xc, yc = state()["x"][c], state()["y"][c]
        touch(disk(xc - 1.0, yc), c, 1.0)
        touch(c, disk(xc + 1.0 + 1e-3, yc), 1.0)
    return state()


def _chains(s, **kw):
    return force_chains(s["x"], s["y"], s["radius"], s["contact_i"], s["contact_j"], s["fn"],
                        s["ft"], s["nx"], s["ny"], **kw)


@pytest.mark.parametrize("criterion", ["peters", "contact"])
def test_straight_column_is_one_chain(criterion):
    s = _column()
    fc = _chains(s, criterion=criterion)
    assert fc.count == 1
    assert fc.n_particles.tolist() == [5]
    assert fc.length[0] == pytest.approx(4.0)
    assert fc.direction[0] == pytest.approx(90.0)
    assert sorted(fc.bodies[0].tolist()) == [0, 1, 2, 3, 4]
    assert (fc.contact_chain[:4] == 0).all() and (fc.contact_chain[4:] == -1).all()


def test_kink_splits_chain_under_angle_criterion():
    s = _column(with_kink=True)
    fc = _chains(s, criterion="contact", max_angle_deg=45.0)
    assert fc.count == 2
    assert fc.n_particles.tolist() == [4, 4]  # the corner disk belongs to both
    np.testing.assert_allclose(fc.length, [3.0, 3.0])
    assert sorted(np.round(fc.direction, 9).tolist()) == [0.0, 90.0]
    joined = _chains(s, criterion="contact", max_angle_deg=95.0)
    assert joined.count == 1 and joined.n_particles.tolist() == [7]


def test_angle_tolerance_is_configurable():
    s = _column(zigzag_deg=10.0)  # branches tilted +-10 deg: 20 deg turns at each disk
    assert _chains(s, criterion="contact", max_angle_deg=30.0).count == 1
    tight = _chains(s, criterion="contact", max_angle_deg=15.0)
    assert tight.count == 0  # every piece is a single contact: 2 disks < min_particles
    two = _chains(s, criterion="contact", max_angle_deg=15.0, min_particles=2)
    assert two.count == 4 and two.n_particles.tolist() == [2, 2, 2, 2]
    assert _chains(s, criterion="peters", max_angle_deg=45.0).count == 1
    assert _chains(s, criterion="peters", max_angle_deg=5.0).count == 0


def test_no_strong_contacts_no_chain():
    s = _column()
    fc = _chains(s, strong=np.zeros(s["fn"].shape[0], bool))
    assert fc.count == 0 and (fc.contact_chain == -1).all() and fc.bodies == []
