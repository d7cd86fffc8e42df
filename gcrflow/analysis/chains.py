"""Strong and weak networks, force chains, sliding contacts and broken bonds (method.md, stage 5).

Strong contacts carry more than the mean normal force (Radjai et al. 1998), weak ones the rest;
equal forces are weak (the mean is raised by a relative ``rtol`` so that round-off cannot flip a
uniform network). Sliding contacts sit on the Coulomb cap, ``|ft| >= (1 - tol) mu fn``.

Force chains are built on bodies (a clump is one node, at its centre) from strong contacts
between bodies, with one of two documented criteria:

* ``"peters"`` (default; Peters, Muthuswamy, Wibowo and Tordesillas 2005): a strong contact is a
  chain link when both bodies are highly stressed (major principal stress of the body stress,
  :func:`gcrflow.analysis.stress.body_stress`, above its mean over the bodies that have
  contacts) and the direction from each body's centre to the contact point lies within
  ``max_angle_deg`` (45 deg) of that body's major principal direction. Links sharing a body
  belong to one chain.
* ``"contact"`` (a simpler angular criterion): every strong contact is a link; two links
  meeting at a body are joined only when the forces they put on that body are nearly opposite
  (the chain goes straight through it): the angle between f1 and -f2 at most ``max_angle_deg``.
  A body where the chain bends more than that splits it, and may belong to two chains.

Chains with fewer than ``min_particles`` (3) bodies are dropped. Length is the summed length of
the chain's branch vectors (body centre to body centre); direction the major axis of the
length-weighted tensor sum l l^T / |l| of its branches, degrees in [0, 180).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numba
import numpy as np

from .fabric import _axial_deg
from .stress import (
    Period,
    _body_stress,
    _branches,
    _contact_arms,
    _contact_set,
    _principal,
)

__all__ = [
    "BrokenBonds",
    "ForceChains",
    "strong_contacts",
    "strong_contact_fraction",
    "sliding_contacts",
    "sliding_fraction",
    "force_chains",
    "broken_bonds",
]


def strong_contacts(fn: np.ndarray, rtol: float = 1e-9) -> np.ndarray:
    """Mask of contacts with ``fn > mean(fn) * (1 + rtol)`` (the strong network)."""
    fn = np.asarray(fn, np.float64).ravel()
    if fn.shape[0] == 0:
        return np.zeros(0, dtype=bool)
    mean = fn.mean()
    return fn > mean + rtol * abs(mean)


def strong_contact_fraction(fn: np.ndarray, rtol: float = 1e-9) -> float:
    """Fraction of contacts in the strong network; NaN without contacts."""
    mask = strong_contacts(fn, rtol)
    return float(mask.mean()) if mask.shape[0] else float("nan")


def sliding_contacts(fn: np.ndarray, ft: np.ndarray, mu: float, tol: float = 1e-3) -> np.ndarray:
    """Mask of contacts at the Coulomb cap: ``fn > 0`` and ``|ft| >= (1 - tol) mu fn``.

    ``tol`` absorbs round-off of the engine's cap; with ``mu = 0`` every loaded contact is
    sliding, so leave frictionless (wall) contacts out of the set.
    """
    fn = np.asarray(fn, np.float64).ravel()
    ft = np.asarray(ft, np.float64).ravel()
    return (fn > 0) & (np.abs(ft) >= (1.0 - tol) * mu * fn)


def sliding_fraction(fn: np.ndarray, ft: np.ndarray, mu: float, tol: float = 1e-3) -> float:
    """Sliding contacts over loaded contacts (``fn > 0``); NaN when none is loaded."""
    loaded = np.count_nonzero(np.asarray(fn) > 0)
    if not loaded:
        return float("nan")
    return float(np.count_nonzero(sliding_contacts(fn, ft, mu, tol)) / loaded)


class BrokenBonds(NamedTuple):
    """Broken bonds: how many, by mode, and where they broke (m)."""

    count: int
    n_tension: int
    n_shear: int
    x: np.ndarray
    y: np.ndarray


def broken_bonds(
    broken: np.ndarray, break_x: np.ndarray | None = None, break_y: np.ndarray | None = None
) -> BrokenBonds:
    """Summarise the engine's bond arrays (``broken``: 0 intact, 1 tension, 2 shear).

    Positions are ``break_x``/``break_y`` of the broken bonds (empty when not given).
    """
    broken = np.asarray(broken).ravel()
    mask = broken != 0
    bx = np.zeros(0) if break_x is None else np.asarray(break_x, np.float64).ravel()[mask]
    by = np.zeros(0) if break_y is None else np.asarray(break_y, np.float64).ravel()[mask]
    return BrokenBonds(
        int(mask.sum()), int(np.count_nonzero(broken == 1)), int(np.count_nonzero(broken == 2)),
        bx, by,
    )


@numba.njit(cache=True)
def _find(parent, k):
    root = k
    while parent[root] != root:
        root = parent[root]
    while parent[k] != root:
        nxt = parent[k]
        parent[k] = root
        k = nxt
    return root


@numba.njit(cache=True)
def _join_links(order, end_body, end_link, gx, gy, join_all, cos_alpha, n_links):
    """Union-find over links: links meeting at a body are joined (always, or when aligned)."""
    parent = np.arange(n_links)
    m = order.shape[0]
    start = 0
    while start < m:
        b = end_body[order[start]]
        stop = start + 1
        while stop < m and end_body[order[stop]] == b:
            stop += 1
        for u in range(start, stop):
            eu = order[u]
            nu = np.sqrt(gx[eu] * gx[eu] + gy[eu] * gy[eu])
            for v in range(u + 1, stop):
                ev = order[v]
                ok = join_all
                if not ok:
                    nv = np.sqrt(gx[ev] * gx[ev] + gy[ev] * gy[ev])
                    dot = -(gx[eu] * gx[ev] + gy[eu] * gy[ev])
                    ok = dot >= cos_alpha * nu * nv
                if ok:
                    ru = _find(parent, end_link[eu])
                    rv = _find(parent, end_link[ev])
                    if ru != rv:
                        parent[max(ru, rv)] = min(ru, rv)
        start = stop
    roots = np.empty(n_links, np.int64)
    for k in range(n_links):
        roots[k] = _find(parent, k)
    return roots


@dataclass(frozen=True)
class ForceChains:
    """Force chains found by :func:`force_chains` (chains sorted by size, largest first)."""

    count: int
    contact_chain: np.ndarray  # chain of every input contact, -1 if in none
    n_particles: np.ndarray  # bodies per chain
    length: np.ndarray  # summed branch length per chain (m)
    direction: np.ndarray  # degrees [0, 180) per chain
    bodies: list[np.ndarray]  # body ids of every chain (numbering of body_ids)
    body: np.ndarray  # body id of every disk, to map bodies back to disks


def force_chains(
    x: np.ndarray,
    y: np.ndarray,
    radius: np.ndarray,
    contact_i: np.ndarray,
    contact_j: np.ndarray,
    fn: np.ndarray,
    ft: np.ndarray,
    nx: np.ndarray,
    ny: np.ndarray,
    *,
    clump: np.ndarray | None = None,
    strong: np.ndarray | None = None,
    criterion: str = "peters",
    max_angle_deg: float = 45.0,
    min_particles: int = 3,
    cx: np.ndarray | None = None,
    cy: np.ndarray | None = None,
    period: Period = None,
) -> ForceChains:
    """Find force chains (module notes). ``strong`` defaults to :func:`strong_contacts` over the
    contacts between bodies (walls and clump-internal contacts excluded)."""
    if criterion not in ("peters", "contact"):
        raise ValueError(f"criterion must be 'peters' or 'contact', got {criterion!r}")
    c = _contact_set(x, y, radius, contact_i, contact_j, fn, ft, nx, ny, clump, period)
    bi, bj, pair = c.bi, c.bj, c.pair
    n_contacts = bi.shape[0]
    if strong is None:
        strong = np.zeros(n_contacts, dtype=bool)
        strong[pair] = strong_contacts(c.fn[pair])
    link = np.asarray(strong, dtype=bool).ravel() & pair
    cos_alpha = float(np.cos(np.radians(max_angle_deg)))

    if criterion == "peters":
        arms = _contact_arms(c, cx, cy, period)
        aix, aiy, ajx, ajy, bjs = arms
        sig = _body_stress(c, arms)
        s1, _, phi = _principal(sig[:, 0, 0], sig[:, 1, 1], 0.5 * (sig[:, 0, 1] + sig[:, 1, 0]))
        ex, ey = np.cos(phi), np.sin(phi)
        has = np.zeros(c.n_bodies, dtype=bool)
        has[bi[~c.internal]] = True
        has[bj[pair]] = True
        high = has & (s1 > (s1[has].mean() if has.any() else 0.0))
        ok = link & high[bi] & high[bjs]
        for bb, dx, dy in ((bi, aix, aiy), (bjs, ajx, ajy)):
            norm = np.hypot(dx, dy)
            with np.errstate(invalid="ignore", divide="ignore"):
                ok &= np.abs(dx * ex[bb] + dy * ey[bb]) >= cos_alpha * norm
        link = ok

    idx = np.flatnonzero(link)
    n_links = idx.shape[0]
    # two ends per link: on i's body the force is -F, on j's body +F
    end_body = np.concatenate([bi[idx], bj[idx]])
    end_link = np.concatenate([np.arange(n_links), np.arange(n_links)])
    gx = np.concatenate([-c.fx[idx], c.fx[idx]])
    gy = np.concatenate([-c.fy[idx], c.fy[idx]])
    order = np.argsort(end_body, kind="stable")
    roots = _join_links(
        order, end_body, end_link, gx, gy, criterion == "peters", cos_alpha, n_links
    )

    _, comp = np.unique(roots, return_inverse=True)
    n_comp = int(comp.max()) + 1 if n_links else 0
    pairs = np.unique(np.stack([np.concatenate([comp, comp]), end_body], axis=1), axis=0)
    n_particles = np.bincount(pairs[:, 0], minlength=n_comp) if n_links else np.zeros(0, np.int64)
    lx, ly = _branches(c, idx, period)
    blen = np.hypot(lx, ly)
    length = np.bincount(comp, weights=blen, minlength=n_comp)
    with np.errstate(invalid="ignore", divide="ignore"):
        wl = np.where(blen > 0, 1.0 / blen, 0.0)
    txx = np.bincount(comp, weights=wl * lx * lx, minlength=n_comp)
    tyy = np.bincount(comp, weights=wl * ly * ly, minlength=n_comp)
    txy = np.bincount(comp, weights=wl * lx * ly, minlength=n_comp)
    direction = _axial_deg(_principal(txx, tyy, txy)[2])

    keep = np.flatnonzero(n_particles >= min_particles)
    keep = keep[np.lexsort((-length[keep], -n_particles[keep]))]
    new_label = np.full(n_comp, -1, np.int64)
    new_label[keep] = np.arange(keep.shape[0])
    contact_chain = np.full(n_contacts, -1, np.int64)
    contact_chain[idx] = new_label[comp] if n_links else np.zeros(0, np.int64)
    bodies = [pairs[pairs[:, 0] == k, 1] for k in keep]
    return ForceChains(
        count=int(keep.shape[0]),
        contact_chain=contact_chain,
        n_particles=n_particles[keep],
        length=length[keep],
        direction=direction[keep],
        bodies=bodies,
        body=c.body,
    )
