"""Builders of hand-made contact states shared by the analysis tests."""

from __future__ import annotations

import numpy as np
import pytest


def _state(x, y, r, ci, cj, fn, ft, nx, ny, **extra):
    n = len(x)
    out = {
        "x": np.asarray(x, float),
        "y": np.asarray(y, float),
        "radius": np.full(n, r) if np.ndim(r) == 0 else np.asarray(r, float),
        "clump": np.full(n, -1),
        "contact_i": np.asarray(ci, int),
        "contact_j": np.asarray(cj, int),
        "fn": np.asarray(fn, float),
        "ft": np.asarray(ft, float),
        "nx": np.asarray(nx, float),
        "ny": np.asarray(ny, float),
    }
    out.update(extra)
    return out


def _square_lattice(n: int, d: float, fn: float) -> dict:
    """Periodic n x n square lattice of disks of diameter d, every contact carrying fn."""
    ix, iy = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    ix, iy = ix.ravel(), iy.ravel()
    idx = ix * n + iy
    right = ((ix + 1) % n) * n + iy
    top = ix * n + (iy + 1) % n
    ci = np.concatenate([idx, idx])
    cj = np.concatenate([right, top])
    m = ci.shape[0]
    nx = np.concatenate([np.ones(n * n), np.zeros(n * n)])
    ny = np.concatenate([np.zeros(n * n), np.ones(n * n)])
    return _state((ix + 0.5) * d, (iy + 0.5) * d, d / 2, ci, cj, np.full(m, fn), np.zeros(m),
                  nx, ny, period=(n * d, n * d), area=(n * d) ** 2)


def _hex_lattice(ncol: int, nrow: int, d: float, fn: float) -> dict:
    """Periodic hexagonal lattice (nrow even), contacts found by minimum-image distance d."""
    assert nrow % 2 == 0
    ix, iy = np.meshgrid(np.arange(ncol), np.arange(nrow), indexing="ij")
    ix, iy = ix.ravel(), iy.ravel()
    h = np.sqrt(3.0) / 2.0 * d
    x = (ix + 0.5 * (iy % 2) + 0.25) * d
    y = (iy + 0.5) * h
    lx, ly = ncol * d, nrow * h
    dx = x[None, :] - x[:, None]
    dy = y[None, :] - y[:, None]
    dx -= lx * np.round(dx / lx)
    dy -= ly * np.round(dy / ly)
    dist = np.hypot(dx, dy)
    ci, cj = np.nonzero(np.triu(np.abs(dist - d) < 1e-9 * d, k=1))
    m = ci.shape[0]
    nx = dx[ci, cj] / d
    ny = dy[ci, cj] / d
    return _state(x, y, d / 2, ci, cj, np.full(m, fn), np.zeros(m), nx, ny,
                  period=(lx, ly), area=lx * ly)


def _sample_axial(rng: np.random.Generator, m: int, a: float, theta_deg: float) -> np.ndarray:
    """m angles (rad) drawn from E(theta) = (1/2pi)[1 + a cos 2(theta - theta_a)] by rejection,
    each then sent to theta or theta + pi at random (a contact normal's two ends)."""
    out = np.empty(0)
    while out.shape[0] < m:
        th = rng.uniform(0.0, np.pi, 2 * m)
        keep = rng.uniform(0.0, 1.0 + a, 2 * m) < 1.0 + a * np.cos(2 * (th - np.radians(theta_deg)))
        out = np.concatenate([out, th[keep]])
    out = out[:m]
    return out + np.pi * rng.integers(0, 2, m)


@pytest.fixture
def square_lattice():
    """Builder: square_lattice(n, d, fn) -> state dict (periodic)."""
    return _square_lattice


@pytest.fixture
def hex_lattice():
    """Builder: hex_lattice(ncol, nrow, d, fn) -> state dict (periodic)."""
    return _hex_lattice


@pytest.fixture
def sample_axial():
    """Sampler: sample_axial(rng, m, a, theta_deg) -> angles (rad)."""
    return _sample_axial
