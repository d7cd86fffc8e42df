"""The particle order runs work in (``engine.reorder``): disks renumbered by cell inside
``run``, every result handed back in the scene's own numbering, so how a scene numbers its
particles changes nothing but the labels."""

from __future__ import annotations

import numpy as np
import pytest

from gcrflow.engine import run
from gcrflow.engine.reorder import cell_order, inverse, permuted

from .scenes import differences, periodic_gas, pile, scene_bits


def _contact_rows(contacts, labels=None) -> list[tuple]:
    """The contact list as sorted rows (i < j for pairs, n turned with them), in the
    numbering ``labels`` maps to (identity by default): a list order free comparison."""
    i, j = contacts.i.astype(np.int64), contacts.j.astype(np.int64)
    nx, ny = contacts.nx.copy(), contacts.ny.copy()
    if labels is not None:
        i = labels[i]
        pair = j >= 0
        j[pair] = labels[j[pair]]
    swap = (j >= 0) & (j < i)
    i, j = np.where(swap, j, i), np.where(swap, i, j)
    nx[swap], ny[swap] = -nx[swap], -ny[swap]
    rows = zip(i.tolist(), j.tolist(), contacts.fn.tolist(), contacts.ft.tolist(),
               nx.tolist(), ny.tolist(), contacts.cx.tolist(), contacts.cy.tolist(),
               strict=True)
    return sorted(rows)


@pytest.fixture(scope="module", params=["disks", "clumps_bonds", "periodic"])
def moving(request):
    """A scene in mid-run (shear history, bond shear, broken bonds), without restart state."""
    if request.param == "periodic":
        scene = periodic_gas()
    else:
        scene = pile(seed=3, clumps=True, bonds=True) if request.param == "clumps_bonds" \
            else pile(seed=4)
    mid = run(scene, 300).scene
    mid.restart = None
    return mid


def test_the_result_does_not_depend_on_the_scenes_numbering(moving):
    """The same scene with its particles shuffled runs bit for bit the same physics: the run
    works in the cell order of the positions either way and maps back."""
    shuffle = np.random.default_rng(5).permutation(moving.count)
    shuffled = permuted(moving, shuffle)
    assert not np.array_equal(shuffled.pos, moving.pos)
    a = run(moving, 400, cell_sort_every=150)
    b = run(shuffled, 400, cell_sort_every=150)
    back = permuted(b.scene, inverse(shuffle))  # b in the numbering of ``moving``
    assert np.array_equal(shuffle[b.scene.restart.order], a.scene.restart.order)
    bits_a, bits_back = scene_bits(a.scene), scene_bits(back)
    bits_a.pop("restart.order")
    bits_back.pop("restart.order")
    assert differences(bits_back, bits_a) == []
    assert _contact_rows(b.contacts, shuffle) == _contact_rows(a.contacts)
    assert np.array_equal(a.stress, b.stress) and np.array_equal(a.wall_force, b.wall_force)
    if moving.bonds.count:  # the bonds' shear history went through the renumbering
        assert np.any(moving.bonds.shear != 0) and np.any(a.scene.bonds.broken != 0)


def test_the_cell_order_is_the_same_physics_as_the_scene_order(moving):
    """Renumbering changes only the summation order: a short run agrees with the run in the
    scene's own order to rounding, with the same contacts listed the same way."""
    a = run(moving, 100)
    b = run(moving, 100, cell_sort_every=0)
    scale = np.abs(moving.pos).max()
    assert np.abs(a.scene.pos - b.scene.pos).max() < 1e-9 * scale
    assert np.array_equal(a.contacts.i, b.contacts.i) and np.array_equal(a.contacts.j,
                                                                         b.contacts.j)
    assert np.allclose(a.contacts.fn, b.contacts.fn, rtol=1e-6, atol=1e-9 * a.contacts.fn.max())
    assert np.allclose(a.contacts.nx, b.contacts.nx, atol=1e-9)
    assert np.allclose(a.stress, b.stress, rtol=1e-6, atol=1e-9 * np.abs(a.stress).max())


def test_cell_order_puts_neighbours_in_space_next_to_each_other_in_memory():
    """A shuffled lattice sorted by cell: consecutive disks are about a spacing apart."""
    side = 60
    g = (np.arange(side) + 0.5) * 1e-3
    x, y = np.meshgrid(g, g)
    pos = np.column_stack([x.ravel(), y.ravel()])
    rng = np.random.default_rng(0)
    pos = pos[rng.permutation(pos.shape[0])]
    box = (0.0, side * 1e-3, 0.0, side * 1e-3)
    order = cell_order(pos, box, 1e-3)
    step = np.hypot(*np.diff(pos[order], axis=0).T)
    assert np.median(step) == pytest.approx(1e-3, rel=1e-9)
    assert np.median(np.hypot(*np.diff(pos, axis=0).T)) > 10e-3  # shuffled: far apart
    # ties in every key but the label follow the labels given
    same = np.zeros((4, 2))
    assert np.array_equal(cell_order(same, box, 1e-3, labels=np.array([2, 0, 3, 1])),
                          [1, 3, 0, 2])
