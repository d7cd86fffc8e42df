"""Meso-analysis speed: one state of about 100,000 contacts.

A hexagonal lattice of 184 x 184 disks (33,856 disks, 100,833 contacts, every neighbour
touching) with random contact forces: the full ``analyze_state``, the Love-Weber stress and
the force-chain search, each timed as the best of 5 after one warm-up call (Numba compiled).

    python benchmarks/analysis_speed.py
"""

from __future__ import annotations

import time

import numpy as np

from gcrflow.analysis import analyze_state
from gcrflow.analysis.chains import force_chains
from gcrflow.analysis.stress import love_weber_stress


def lattice_state(side: int = 184, seed: int = 0):
    rng = np.random.default_rng(seed)
    d = 1e-3
    h = d * np.sqrt(3) / 2
    j, i = np.divmod(np.arange(side * side), side)
    x = (i + 0.5 * (j % 2)) * d
    y = j * h
    idx = np.arange(side * side)
    pairs = []
    # right, upper-left, upper, upper-right candidates; the distance test keeps the touching ones
    for di, dj in ((1, 0), (-1, 1), (0, 1), (1, 1)):
        ii, jj = i + di, j + dj
        ok = (ii >= 0) & (ii < side) & (jj < side)
        pairs.append(np.stack([idx[ok], (jj * side + ii)[ok]], 1))
    ci, cj = np.concatenate(pairs).T
    dx, dy = x[cj] - x[ci], y[cj] - y[ci]
    dist = np.hypot(dx, dy)
    keep = np.abs(dist - d) < 1e-9
    ci, cj, dx, dy, dist = ci[keep], cj[keep], dx[keep], dy[keep], dist[keep]
    fn = rng.gamma(2.0, 0.5, ci.size)
    ft = rng.uniform(-0.3, 0.3, ci.size) * fn
    return x, y, np.full(x.size, d / 2), ci, cj, fn, ft, dx / dist, dy / dist


def best_of(fn, repeat: int = 5) -> float:
    fn()
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def main() -> None:
    x, y, r, ci, cj, fn, ft, nx, ny = lattice_state()
    clump = np.full(x.size, -1)
    area = (x.max() - x.min() + 1e-3) * (y.max() - y.min() + 1e-3)
    timings = {
        "analyze_state": best_of(lambda: analyze_state(ci, cj, fn, ft, nx, ny, clump, mu=0.5)),
        "love_weber_stress": best_of(
            lambda: love_weber_stress(x, y, r, ci, cj, fn, ft, nx, ny, area)
        ),
        "force_chains": best_of(lambda: force_chains(x, y, r, ci, cj, fn, ft, nx, ny)),
    }
    print(f"{x.size} disks, {ci.size} contacts")
    for name, seconds in timings.items():
        print(f"  {name:18s} {seconds:.3f} s")
    print(f"  {'total':18s} {sum(timings.values()):.3f} s")


if __name__ == "__main__":
    main()
