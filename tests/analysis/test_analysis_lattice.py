"""Square and hexagonal lattices of equal disks under isotropic pressure P (periodic).

Hand derivation. With M_p contacts each carrying fn along its branch vector of length d,
sigma = (1/A) sum fn d n n, so p = tr(sigma) / 2 = M_p fn d / (2 A); with Nc = 2 M_p / N,
p = Nc N fn d / (4 A).
* square: Nc = 4, A = N d^2, p = fn / d; the normals are x and y, so sigma = (fn / d) I.
  Equilibrium check: a row of disks carries P d per contact, so fn = P d.
* hexagonal: Nc = 6, A = N (sqrt 3 / 2) d^2, p = sqrt(3) fn / d; the three contact directions
  120 deg apart give sum n n = (3/2) I per disk, so sigma is isotropic: fn = P d / sqrt(3).
"""

from __future__ import annotations

import numpy as np
import pytest

from gcrflow.analysis import (
    affine_stiffness,
    coordination_number,
    fabric_anisotropy_bins,
    fabric_anisotropy_tensor,
    love_weber_stress,
    mechanical_coordination_number,
    principal_stresses,
)

P = 1.0e5  # Pa
D = 2.0e-3  # m


def _stress(s):
    return love_weber_stress(
        s["x"], s["y"], s["radius"], s["contact_i"], s["contact_j"], s["fn"], s["ft"],
        s["nx"], s["ny"], s["area"], period=s["period"],
    )


@pytest.mark.parametrize(
    ("kind", "nc", "fn"),
    [("square", 4.0, P * D), ("hex", 6.0, P * D / np.sqrt(3.0))],
)
def test_lattice_coordination_fabric_stress(square_lattice, hex_lattice, kind, nc, fn):
    s = square_lattice(6, D, fn) if kind == "square" else hex_lattice(6, 8, D, fn)
    n = s["x"].shape[0]
    assert coordination_number(s["contact_i"], s["contact_j"], s["clump"]) == nc
    mech = mechanical_coordination_number(s["contact_i"], s["contact_j"], s["clump"])
    assert mech.value == nc and not mech.rattler_particles.any()
    assert abs(fabric_anisotropy_tensor(s["nx"], s["ny"]).a) < 1e-12
    assert abs(fabric_anisotropy_bins(s["nx"], s["ny"]).a) < 1e-12
    sigma = _stress(s)
    # the hand formula p = Nc N fn d / (4 A) gives back P
    assert nc * n * fn * D / (4.0 * s["area"]) == pytest.approx(P, rel=1e-12)
    np.testing.assert_allclose(sigma, P * np.eye(2), rtol=1e-12, atol=1e-9 * P)
    ps = principal_stresses(sigma)
    assert ps.s1 == pytest.approx(P, rel=1e-12) and ps.s2 == pytest.approx(P, rel=1e-12)


def test_periodic_branch_needs_minimum_image(square_lattice):
    s = square_lattice(4, D, P * D)
    wrong = love_weber_stress(
        s["x"], s["y"], s["radius"], s["contact_i"], s["contact_j"], s["fn"], s["ft"],
        s["nx"], s["ny"], s["area"],
    )
    # without the period the 2 n wrap-around contacts get a branch of -(n - 1) d
    assert wrong[0, 0] == pytest.approx(P * (4 - 1 - 3) / 4, abs=1e-6)
    np.testing.assert_allclose(_stress(s), P * np.eye(2), rtol=1e-12)


def _walled_square(n: int, d: float, fn: float, with_points: bool):
    """n x n block of disks in a box of side n d with four walls; every contact carries fn."""
    ix, iy = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    ix, iy = ix.ravel(), iy.ravel()
    x, y = (ix + 0.5) * d, (iy + 0.5) * d
    idx = ix * n + iy
    ci, cj, nx, ny = [], [], [], []
    for mask, other, ex, ey in (
        (ix < n - 1, idx + n, 1.0, 0.0),
        (iy < n - 1, idx + 1, 0.0, 1.0),
    ):
        ci.append(idx[mask])
        cj.append(other[mask])
        nx.append(np.full(mask.sum(), ex))
        ny.append(np.full(mask.sum(), ey))
    # walls 0..3: left, right, bottom, top; normals from the disk to the wall
    sides = (
        (ix == 0, -1.0, 0.0), (ix == n - 1, 1.0, 0.0), (iy == 0, 0.0, -1.0), (iy == n - 1, 0.0, 1.0)
    )
    for w, (mask, ex, ey) in enumerate(sides):
        ci.append(idx[mask])
        cj.append(np.full(mask.sum(), -1 - w))
        nx.append(np.full(mask.sum(), ex))
        ny.append(np.full(mask.sum(), ey))
    ci, cj, nx, ny = (np.concatenate(v) for v in (ci, cj, nx, ny))
    r = np.full(n * n, d / 2)
    cx = cy = None
    if with_points:
        cx, cy = x[ci] + r[ci] * nx, y[ci] + r[ci] * ny
    return x, y, r, ci, cj, np.full(ci.shape[0], fn), np.zeros(ci.shape[0]), nx, ny, cx, cy


@pytest.mark.parametrize("with_points", [False, True])
def test_walled_square_block_stress_equals_wall_pressure(with_points):
    """Branch sums: interior n (n - 1) fn d + walls 2 n fn d / 2 = n^2 fn d per direction,
    over the box area n^2 d^2: sigma = (fn / d) I = P I, the pressure on the walls."""
    n = 5
    x, y, r, ci, cj, fn, ft, nx, ny, cx, cy = _walled_square(n, D, P * D, with_points)
    sigma = love_weber_stress(x, y, r, ci, cj, fn, ft, nx, ny, (n * D) ** 2, cx=cx, cy=cy)
    np.testing.assert_allclose(sigma, P * np.eye(2), rtol=1e-12, atol=1e-9 * P)
    inner = love_weber_stress(x, y, r, ci, cj, fn, ft, nx, ny, (n * D) ** 2, include_walls=False)
    assert inner[0, 0] == pytest.approx(P * (n - 1) / n, rel=1e-12)
    clump = np.full(n * n, -1)
    assert coordination_number(ci, cj, clump) == pytest.approx(2 * 2 * n * (n - 1) / n**2)
    assert coordination_number(ci, cj, clump, include_walls=True) == pytest.approx(4.0)


def test_affine_stiffness_of_the_square_lattice(square_lattice):
    """Normals along x and y: a strain along x loads only the x contacts, by kn eps d each,
    so d sigma_xx / d eps_xx = kn d^2 / d^2 = kn (one x contact per disk, A = N d^2) and
    nothing couples the axes."""
    s = square_lattice(6, D, P * D)
    k = affine_stiffness(s["x"], s["y"], s["contact_i"], s["contact_j"], s["fn"], s["nx"],
                         s["ny"], 1.0e8, 5.0e7, s["area"], period=s["period"])
    np.testing.assert_allclose(k, 1.0e8 * np.eye(2), rtol=1e-12, atol=1e-6)


def test_affine_stiffness_sums_the_contact_law_over_an_affine_strain():
    """Against the definition: each contact's relative displacement E l under a small
    compressive strain E = -diag(ex, ey), split into normal (kn) and tangential (ks) force
    increments, summed into the Love-Weber stress (1/A) sum dF l."""
    rng = np.random.default_rng(5)
    m, area, kn, ks = 400, 0.01, 1.0e8, 3.0e7
    theta = rng.uniform(0.0, 2.0 * np.pi, m)
    length = rng.uniform(1e-3, 2e-3, m)
    nx, ny = np.cos(theta), np.sin(theta)
    x = np.zeros(2 * m)
    y = np.zeros(2 * m)
    x[1::2], y[1::2] = length * nx, length * ny  # pair k: disk 2k at 0, 2k+1 along n
    ci, cj = np.arange(0, 2 * m, 2), np.arange(1, 2 * m, 2)
    k = affine_stiffness(x, y, ci, cj, np.ones(m), nx, ny, kn, ks, area)
    for ex, ey in ((1e-6, 0.0), (0.0, 1e-6), (2e-6, -1e-6)):
        du = -np.stack([ex * length * nx, ey * length * ny], axis=1)  # E l, E = -diag
        n = np.stack([nx, ny], axis=1)
        t = np.stack([-ny, nx], axis=1)
        dfn = -kn * np.sum(du * n, axis=1)  # repulsion grows as j approaches i
        dft = -ks * np.sum(du * t, axis=1)  # the shear spring opposes the slip of j
        df = dfn[:, None] * n + dft[:, None] * t  # force of i on j
        dsigma = np.einsum("ca,cb->ab", df, length[:, None] * n) / area  # compression +
        np.testing.assert_allclose([dsigma[0, 0], dsigma[1, 1]], k @ [ex, ey], rtol=1e-12)
