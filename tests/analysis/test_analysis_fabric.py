"""Contact-normal and orientation fabric: recovery of known a, theta_a from seeded samples."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcrflow.analysis import (
    contact_normal_rose,
    fabric_anisotropy_bins,
    fabric_anisotropy_tensor,
    fabric_tensor,
    orientation_fabric,
)

M = 50_000
# Sampling error of both estimators: a_hat = 2 |(<cos 2 th>, <sin 2 th>)| and each mean has
# variance <= 1 / (2 M), so sd(a_hat) <= sqrt(2 / M) = 0.0063 (for a = 0, a_hat is Rayleigh with
# that scale). The direction error is sd(theta) ~ sqrt(1 / (2 M)) / a rad. Tolerances are 4.5 sd
# (a false failure below 1e-4 per check); the bin fit also carries the documented 0.5 % sinc
# bias of 10 degree bins, allowed as 0.006 a.
TOL_A = 4.5 * np.sqrt(2.0 / M)


def _tol_theta(a: float) -> float:
    return 4.5 * np.degrees(np.sqrt(1.0 / (2.0 * M)) / a)


def _axial_diff(t1: float, t2: float) -> float:
    return abs((t1 - t2 + 90.0) % 180.0 - 90.0)


@pytest.mark.parametrize("a", [0.0, 0.2, 0.5])
@pytest.mark.parametrize("theta", [0.0, 30.0, 120.0])
def test_estimators_recover_known_fabric(sample_axial, a, theta):
    rng = np.random.default_rng(1000 + int(10 * a) * 7 + int(theta))
    th = sample_axial(rng, M, a, theta)
    nx, ny = np.cos(th), np.sin(th)
    tens = fabric_anisotropy_tensor(nx, ny)
    bins = fabric_anisotropy_bins(nx, ny)
    assert abs(tens.a - a) < TOL_A
    assert abs(bins.a - a) < TOL_A + 0.006 * a
    # the two estimators see the same contacts: they differ only by binning
    assert abs(bins.a - tens.a) < 0.01
    if a > 0:
        assert _axial_diff(tens.theta, theta) < _tol_theta(a)
        assert _axial_diff(bins.theta, theta) < _tol_theta(a)
        assert 0.0 <= tens.theta < 180.0 and 0.0 <= bins.theta < 180.0


def test_rose_is_a_density_and_symmetric(sample_axial):
    rng = np.random.default_rng(7)
    th = sample_axial(rng, 5000, 0.4, 60.0)
    centres, pdf = contact_normal_rose(np.cos(th), np.sin(th))
    assert centres.shape == (36,) and pdf.shape == (36,)
    np.testing.assert_allclose(centres[:3], [5.0, 15.0, 25.0])
    assert np.sum(pdf) * np.radians(10.0) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_array_equal(pdf[:18], pdf[18:])  # n and -n both counted


def test_fabric_tensor_of_two_directions():
    # half the normals along x, half along y: phi = I / 2, a = 0; all along x: a = 2
    phi = fabric_tensor(np.array([1.0, 0.0]), np.array([0.0, 1.0]))
    np.testing.assert_allclose(phi, 0.5 * np.eye(2))
    assert fabric_anisotropy_tensor(np.array([1.0, 0.0]), np.array([0.0, 1.0])).a == 0.0
    one = fabric_anisotropy_tensor(np.array([0.0, 0.0]), np.array([1.0, -1.0]))
    assert one.a == pytest.approx(2.0) and one.theta == pytest.approx(90.0)


@pytest.mark.parametrize("degrees", [False, True])
def test_orientation_fabric_of_long_axes(sample_axial, degrees):
    rng = np.random.default_rng(11)
    m = 20_000
    th = sample_axial(rng, m, 0.35, 150.0)
    # axial data: flipping some axes by 180 deg changes nothing
    flipped = th + np.pi * (np.arange(m) % 3 == 0)
    ang = np.degrees(flipped) if degrees else flipped
    fab = orientation_fabric(ang, degrees=degrees)
    tol_a = 4.5 * np.sqrt(2.0 / m)
    tol_t = 4.5 * np.degrees(np.sqrt(1.0 / (2.0 * m)) / 0.35)
    assert abs(fab.a - 0.35) < tol_a
    assert abs(fab.a_bins - 0.35) < tol_a + 0.006 * 0.35
    assert _axial_diff(fab.theta, 150.0) < tol_t
    assert _axial_diff(fab.theta_bins, 150.0) < tol_t
    assert np.sum(fab.pdf) * np.radians(10.0) == pytest.approx(1.0, abs=1e-12)
    same = orientation_fabric(np.mod(ang, 180.0 if degrees else np.pi), degrees=degrees)
    assert same.a == pytest.approx(fab.a, abs=1e-12)
    np.testing.assert_allclose(same.pdf, fab.pdf, atol=1e-12)


@settings(max_examples=40, deadline=None, database=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    rot=st.floats(-360.0, 360.0, allow_nan=False),
    m=st.integers(3, 200),
)
def test_tensor_fabric_rotates_with_the_sample(seed, rot, m):
    """Rotating every normal by rot keeps a and turns theta_a by rot; flipping n -> -n on any
    subset changes nothing (axial data)."""
    rng = np.random.default_rng(seed)
    th = rng.uniform(0, 2 * np.pi, m)
    base = fabric_anisotropy_tensor(np.cos(th), np.sin(th))
    turned = fabric_anisotropy_tensor(np.cos(th + np.radians(rot)), np.sin(th + np.radians(rot)))
    flip = np.where(rng.integers(0, 2, m) == 1, np.pi, 0.0)
    flipped = fabric_anisotropy_tensor(np.cos(th + flip), np.sin(th + flip))
    assert turned.a == pytest.approx(base.a, abs=1e-9)
    assert flipped.a == pytest.approx(base.a, abs=1e-9)
    assert 0.0 <= base.a <= 2.0 + 1e-12
    if base.a > 1e-6:
        assert _axial_diff(turned.theta, base.theta + rot) < 1e-5 / base.a
        assert _axial_diff(flipped.theta, base.theta) < 1e-5 / base.a
