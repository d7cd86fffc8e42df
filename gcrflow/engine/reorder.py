"""Particle order for memory locality: disks renumbered by the neighbour cell they sit in.

The kernels loop over particles and over each particle's Verlet partners. When disks that
are close in space are close in memory, a partner's data is usually already in cache; in a
scene built in random or generation order nearly every partner is a cache miss (measured:
2.9x slower on 2 threads at 22,500 disks, BENCHMARKS.md). ``run`` therefore works on the
disks renumbered by :func:`cell_order` (rows of cells, LAMMPS's atom sort does the same)
and hands the results back in the scene's own numbering (:func:`permuted`).

The order is a function of the positions and the particles' own numbers only (ties broken by
them), so a run and the same run split in two at any step renumber identically.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .state import Bonds, ContactHistory, Scene, state_fingerprint


def cell_order(pos: np.ndarray, box, cell_size: float, labels: np.ndarray | None = None
               ) -> np.ndarray:
    """Indices that sort the particles by cell row, then cell column, then x, y, label.

    ``cell_size`` is the side of the square cells (the neighbour grid's); ``labels`` (default
    the indices) break ties between identical keys, so the order of the same particles given
    in another numbering is the same sequence of labels."""
    xmin, xmax, ymin, ymax = box
    n = pos.shape[0]
    if labels is None:
        labels = np.arange(n)
    ncx = max(int((xmax - xmin) / cell_size), 1)
    ncy = max(int((ymax - ymin) / cell_size), 1)
    cx = np.clip(np.floor((pos[:, 0] - xmin) / cell_size), 0, ncx - 1).astype(np.int64)
    cy = np.clip(np.floor((pos[:, 1] - ymin) / cell_size), 0, ncy - 1).astype(np.int64)
    return np.lexsort((labels, pos[:, 1], pos[:, 0], cx, cy))


def inverse(order: np.ndarray) -> np.ndarray:
    """The permutation that undoes ``order``: ``inverse(order)[order[k]] == k``."""
    inv = np.empty_like(order)
    inv[order] = np.arange(order.shape[0], dtype=order.dtype)
    return inv


def _renumber(index: np.ndarray, new_of_old: np.ndarray) -> np.ndarray:
    return new_of_old[np.asarray(index, np.int64)].astype(np.int32)


def permuted(scene: Scene, order: np.ndarray, *, checked: bool = False) -> Scene:
    """``scene`` with its particles renumbered: new particle k is old particle ``order[k]``.

    Every per-particle array moves with its particle; bond ends and contact-history pairs are
    renumbered (a bond's shear displacement is kept relative to its lower-numbered end, so it
    changes sign where the renumbering swaps which end that is); the restart state's
    per-particle arrays move too and, if it belonged to ``scene``, it belongs to the result
    (its ``order`` is dropped: the caller says which order the new numbering is). Clump
    numbers, walls and everything per clump or per bond stay as they are. Exact: no value
    other than a sign is recomputed. ``checked``: the restart state, if any, is known to be
    the scene's (its fingerprint is not hashed again)."""
    order = np.asarray(order, np.int64)
    new_of_old = inverse(order)
    out = dataclasses.replace(
        scene,
        pos=np.ascontiguousarray(scene.pos[order]),
        vel=np.ascontiguousarray(scene.vel[order]),
        omega=scene.omega[order], radius=scene.radius[order], clump=scene.clump[order],
        fixed=scene.fixed[order], restart=None,
    )
    b = scene.bonds
    if b.count:
        bi, bj = _renumber(b.i, new_of_old), _renumber(b.j, new_of_old)
        swapped = (bi < bj) != (b.i < b.j)
        shear = np.where(swapped[:, None], -b.shear, b.shear)
        out.bonds = Bonds(i=bi, j=bj, rest=b.rest.copy(), shear=shear, broken=b.broken.copy(),
                          break_step=b.break_step.copy(), break_x=b.break_x.copy(),
                          break_y=b.break_y.copy())
    h = scene.history
    if h.i.size:
        pair = h.j >= 0
        hj = h.j.copy()
        hj[pair] = _renumber(h.j[pair], new_of_old)
        out.history = ContactHistory(i=_renumber(h.i, new_of_old), j=hj.astype(np.int32),
                                     shear=h.shear.copy(), rolling=h.rolling.copy())
    r = scene.restart
    if r is not None and (checked or r.valid_for(scene)):
        moved = {name: getattr(r, name)[order] for name in ("force", "torque", "clump_offset")
                 if getattr(r, name) is not None}
        out.restart = dataclasses.replace(r, order=None, continuation=None, **moved)
        out.restart.fingerprint = state_fingerprint(out)
    return out


def restart_order(scene: Scene, *, checked: bool = False) -> np.ndarray | None:
    """The particle order the run that produced ``scene`` ended in, if its restart state is
    still the scene's (None otherwise: the next run sorts afresh). ``checked``: as for
    :func:`permuted`."""
    r = scene.restart
    if r is None or r.order is None or not (checked or r.valid_for(scene)):
        return None
    return np.asarray(r.order, np.int64)

