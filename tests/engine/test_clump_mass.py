"""Mass properties of disk-union clumps: closed-form cases, a rasterisation and invariances."""

from __future__ import annotations

import numpy as np
import pytest

from gcrflow.engine.clump_mass import clumps_mass_properties, union_mass_properties

RHO = 2650.0


def _props(cx, cy, r, rho=RHO) -> np.ndarray:
    return np.array(union_mass_properties(np.asarray(cx), np.asarray(cy), np.asarray(r), rho))


def _disk(x, y, r, rho=RHO) -> np.ndarray:
    m = rho * np.pi * r * r
    return np.array([m, x, y, 0.5 * m * r * r])


def _assert_props(got, want, rtol=1e-13, length=1.0) -> None:
    """mass and inertia relative, centre of mass absolute on the clump's length scale."""
    got = np.asarray(got)
    want = np.asarray(want)
    np.testing.assert_allclose(got[0], want[0], rtol=rtol, atol=0)
    np.testing.assert_allclose(got[1:3], want[1:3], rtol=0, atol=rtol * length)
    np.testing.assert_allclose(got[3], want[3], rtol=rtol, atol=0)


def test_single_disk():
    _assert_props(_props([0.3], [-1.7], [0.25]), _disk(0.3, -1.7, 0.25), length=1.7)
    m, gx, gy, inertia = _props([0.0], [0.0], [2.0], 3.0)
    assert m == pytest.approx(12.0 * np.pi, rel=1e-15)
    assert inertia == pytest.approx(m * 4.0 / 2.0, rel=1e-15)
    assert gx == 0.0 and gy == 0.0


@pytest.mark.parametrize("copies", [2, 3, 5])
def test_coincident_disks_count_once(copies):
    _assert_props(
        _props([1.0] * copies, [2.0] * copies, [0.5] * copies), _disk(1.0, 2.0, 0.5), length=2.0
    )


def test_coincident_pair_with_a_third_overlapping_disk():
    """The tie-break must keep exactly one of the identical disks, even when a third disk
    cuts both of them."""
    pair = _props([0.0, 0.0, 0.8], [0.0, 0.0, 0.3], [0.5, 0.5, 0.4])
    single = _props([0.0, 0.8], [0.0, 0.3], [0.5, 0.4])
    _assert_props(pair, single)


@pytest.mark.parametrize("offset", [1e-13, 1e-10])
def test_nearly_coincident_disks_are_continuous(offset):
    r = 0.5
    got = _props([0.0, offset], [0.0, 0.0], [r, r])
    # the union grows by about 2 r * offset of area
    _assert_props(got, _disk(0.0, 0.0, r), rtol=2 * offset / r + 1e-13)


@pytest.mark.parametrize(
    "small",
    [
        (0.1, -0.2, 0.3),  # strictly inside
        (0.0, 0.0, 0.5),  # concentric
        (0.7, 0.0, 0.3),  # internally tangent: d + r_small == r_big
    ],
)
def test_disk_inside_another_adds_nothing(small):
    sx, sy, sr = small
    big = _disk(0.0, 0.0, 1.0)
    _assert_props(_props([0.0, sx], [0.0, sy], [1.0, sr]), big)
    _assert_props(_props([sx, 0.0], [sy, 0.0], [sr, 1.0]), big)  # other order, other origin


@pytest.mark.parametrize("gap", [0.0, 0.5, 10.0])  # gap 0: externally tangent
def test_disjoint_disks_parallel_axis(gap):
    r1, r2 = 0.4, 0.7
    d = r1 + r2 + gap
    m1 = RHO * np.pi * r1**2
    m2 = RHO * np.pi * r2**2
    m = m1 + m2
    gx = m2 * d / m  # disk 1 at the origin, disk 2 at (d, 0)
    inertia = 0.5 * m1 * r1**2 + m1 * gx**2 + 0.5 * m2 * r2**2 + m2 * (d - gx) ** 2
    _assert_props(_props([0.0, d], [0.0, 0.0], [r1, r2]), [m, gx, 0.0, inertia], length=d)


@pytest.mark.parametrize("d", [0.1, 0.6, 1.0, 1.5, 1.99, 2.0 - 1e-6])
def test_overlapping_equal_disks_lens(d):
    r = 1.0
    lens = 2 * r * r * np.arccos(d / (2 * r)) - 0.5 * d * np.sqrt(4 * r * r - d * d)
    m, gx, gy, inertia = _props([0.0, d], [0.0, 0.0], [r, r])
    assert m == pytest.approx(RHO * (2 * np.pi * r * r - lens), rel=1e-13)
    assert gx == pytest.approx(0.5 * d, abs=1e-14)
    assert gy == pytest.approx(0.0, abs=1e-14)
    # bounds: between one disk about its centre and two full disks about the midpoint
    m_disk = RHO * np.pi * r * r
    assert 0.5 * m_disk * r * r < inertia < 2 * m_disk * (0.5 * r * r + 0.25 * d * d)


# ---------------------------------------------------------------- rasterisation


def _raster(cx, cy, r, h):
    """Pixel rasterisation of the union of disks on a grid of spacing h.

    Returns the pixel-centre estimate, a rigorous lower and upper bound of the raw moments
    [area, ∫∫x, ∫∫y, ∫∫(x^2+y^2)] about the origin, the number N of "uncertain" cells (cells
    neither fully inside one disk nor clear of every disk) and the moment scales.
    """
    x0 = np.floor((cx - r).min() / h) * h - h
    y0 = np.floor((cy - r).min() / h) * h - h
    xc = np.arange(x0 + h / 2, (cx + r).max() + 2 * h, h)
    yc = np.arange(y0 + h / 2, (cy + r).max() + 2 * h, h)
    centre_in = np.zeros((yc.size, xc.size), dtype=bool)
    cell_in = np.zeros_like(centre_in)  # whole cell inside one disk
    touch = np.zeros_like(centre_in)  # cell meets some disk
    for a, b, rad in zip(cx, cy, r, strict=True):
        i0 = max(int((a - rad - x0) / h) - 1, 0)
        i1 = min(int((a + rad - x0) / h) + 2, xc.size)
        j0 = max(int((b - rad - y0) / h) - 1, 0)
        j1 = min(int((b + rad - y0) / h) + 2, yc.size)
        ax = np.abs(xc[i0:i1] - a)
        by = np.abs(yc[j0:j1] - b)
        r2 = rad * rad
        centre_in[j0:j1, i0:i1] |= by[:, None] ** 2 + ax[None, :] ** 2 < r2
        cell_in[j0:j1, i0:i1] |= (by[:, None] + h / 2) ** 2 + (ax[None, :] + h / 2) ** 2 <= r2
        nx = np.maximum(ax - h / 2, 0.0)
        ny = np.maximum(by - h / 2, 0.0)
        touch[j0:j1, i0:i1] |= ny[:, None] ** 2 + nx[None, :] ** 2 < r2
    unsure = touch & ~cell_in
    h2 = h * h

    def moments(mask):
        col = mask.sum(axis=0)
        row = mask.sum(axis=1)
        k = mask.sum()
        j = (col @ xc**2 + row @ yc**2) * h2 + k * h2 * h2 / 6.0  # exact per full cell
        return np.array([k * h2, (col @ xc) * h2, (row @ yc) * h2, j])

    estimate = moments(centre_in)
    inside = moments(cell_in)
    ucol = unsure.sum(axis=0)
    urow = unsure.sum(axis=1)
    lower = inside + h2 * np.array(
        [0.0, ucol @ np.minimum(0.0, xc - h / 2), urow @ np.minimum(0.0, yc - h / 2), 0.0]
    )
    upper = inside + h2 * np.array(
        [
            unsure.sum(),
            ucol @ np.maximum(0.0, xc + h / 2),
            urow @ np.maximum(0.0, yc + h / 2),
            ucol @ (np.abs(xc) + h / 2) ** 2 + urow @ (np.abs(yc) + h / 2) ** 2,
        ]
    )
    xmax = np.abs(np.concatenate([xc, yc])).max() + h
    scale = np.array([1.0, xmax, xmax, 2 * xmax * xmax])
    return estimate, lower, upper, int(unsure.sum()), scale


def _random_clump(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(5, 31))
    return rng.uniform(-1, 1, n), rng.uniform(-1, 1, n), rng.uniform(0.15, 0.6, n)


def _ring_clump():
    """12 overlapping disks around an enclosed void (inner boundary arcs)."""
    t = np.linspace(0.0, 2 * np.pi, 12, endpoint=False)
    return 1.2 * np.cos(t) + 0.05, 1.2 * np.sin(t) - 0.03, np.full(12, 0.4)


@pytest.mark.parametrize("case", ["seed0", "seed1", "seed2", "seed3", "ring"])
def test_random_clump_against_rasterisation(case):
    """Pixel grid of spacing h = 1e-3 (clump extent about 3).

    * rigorous: the exact raw moments must lie between the grid bounds built from cells
      fully inside one disk and cells touching a disk (bracket width ~ h * perimeter, here
      0.1-0.4 % of the values);
    * pixel-centre estimate: its error is a sum of N (~1.4e4) boundary-cell errors of at most
      h^2 * scale each with cancelling signs (random-sign model: sigma ~ 0.3 h^2 sqrt(N) *
      scale); tolerance 1.0 h^2 sqrt(N) * scale, i.e. ~2e-5 relative on the mass (measured:
      at most 0.31 of it).
    """
    cx, cy, r = _ring_clump() if case == "ring" else _random_clump(int(case[-1]))
    h = 1e-3
    m, gx, gy, inertia = union_mass_properties(cx, cy, r, RHO)
    a = m / RHO
    exact = np.array([a, a * gx, a * gy, inertia / RHO + a * (gx * gx + gy * gy)])
    estimate, lower, upper, n_unsure, scale = _raster(cx, cy, r, h)
    assert np.all(lower <= exact) and np.all(exact <= upper), (lower, exact, upper)
    tol = 1.0 * h * h * np.sqrt(n_unsure) * scale
    assert np.all(np.abs(estimate - exact) <= tol), (estimate - exact, tol)
    # a union is smaller than the sum of its disks when they overlap
    if case == "ring":
        assert a < 12 * np.pi * 0.4**2
        assert estimate[0] == pytest.approx(a, rel=1e-4)


# ---------------------------------------------------------------- invariances


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_translation_and_rotation_invariance(seed):
    cx, cy, r = _random_clump(seed)
    base = _props(cx, cy, r)
    shift = np.array([1.0e3, -7.0e2])
    moved = _props(cx + shift[0], cy + shift[1], r)
    _assert_props(moved, np.r_[base[0], base[1:3] + shift, base[3]], rtol=1e-10, length=1e3)

    theta = 0.3 + seed
    rot = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    pivot = np.array([0.4, -0.9])
    p = (np.stack([cx, cy], axis=1) - pivot) @ rot.T + pivot
    turned = _props(p[:, 0], p[:, 1], r)
    com = rot @ (base[1:3] - pivot) + pivot
    _assert_props(turned, np.r_[base[0], com, base[3]], rtol=1e-12, length=2.0)

    perm = np.random.default_rng(seed).permutation(r.size)  # another first disk / origin
    _assert_props(_props(cx[perm], cy[perm], r[perm]), base, rtol=1e-12, length=2.0)


# ---------------------------------------------------------------- many clumps


def test_clumps_match_single_clump_and_ignore_free_disks():
    xs, ys, rs, ids = [], [], [], []
    for k in range(4):
        cx, cy, r = _random_clump(10 + k)
        xs.append(cx + 5.0 * k)
        ys.append(cy)
        rs.append(r)
        ids.append(np.full(r.size, k))
    xs.append(np.array([-3.0, 40.0]))  # free disks, one overlapping nothing, one far away
    ys.append(np.array([0.0, 0.1]))
    rs.append(np.array([0.5, 2.0]))
    ids.append(np.array([-1, -1]))
    x, y, r, ids = (np.concatenate(v) for v in (xs, ys, rs, ids))
    order = np.random.default_rng(0).permutation(r.size)
    x, y, r, ids = x[order], y[order], r[order], ids[order]
    rho = np.array([1000.0, 2000.0, 2650.0, 3000.0])
    mass, com, inertia = clumps_mass_properties(x, y, r, ids, rho)
    assert mass.shape == (4,) and com.shape == (4, 2) and inertia.shape == (4,)
    for k in range(4):
        s = ids == k
        want = _props(x[s], y[s], r[s], rho[k])
        _assert_props([mass[k], *com[k], inertia[k]], want, rtol=1e-12, length=20.0)
    m1, _, _ = clumps_mass_properties(x, y, r, ids, 2650.0)
    np.testing.assert_allclose(m1 / 2650.0, mass / rho, rtol=1e-14)


def test_no_clumps():
    mass, com, inertia = clumps_mass_properties([0.0], [0.0], [1.0], [-1], RHO)
    assert mass.shape == (0,) and com.shape == (0, 2) and inertia.shape == (0,)


def test_errors():
    with pytest.raises(ValueError, match="clump 1: radius"):
        clumps_mass_properties([0, 1, 2], [0, 0, 0], [1.0, 0.0, 1.0], [0, 1, 1], RHO)
    with pytest.raises(ValueError, match="clump 0: radius"):
        clumps_mass_properties([0, 1], [0, 0], [-1.0, 1.0], [0, 0], RHO)
    with pytest.raises(ValueError, match="clump 1 has no disks"):
        clumps_mass_properties([0, 1], [0, 0], [1.0, 1.0], [0, 2], RHO)
    with pytest.raises(ValueError, match="radius"):
        union_mass_properties([0.0, 1.0], [0.0, 0.0], [1.0, 0.0], RHO)
    with pytest.raises(ValueError, match="density"):
        union_mass_properties([0.0], [0.0], [1.0], 0.0)
