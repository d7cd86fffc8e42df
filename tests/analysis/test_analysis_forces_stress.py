"""Force anisotropies, Love-Weber stress and the stress-force-fabric relation."""

from __future__ import annotations

import numpy as np
import pytest

from gcrflow.analysis import (
    fabric_anisotropy_tensor,
    force_anisotropy,
    force_anisotropy_bins,
    force_anisotropy_tensor,
    love_weber_stress,
    mean_force_by_bin,
    net_contact_forces,
    principal_stresses,
    stress_force_fabric_ratio,
    stress_ratio,
    unbalanced_force_ratio,
)


def _axial_diff(t1: float, t2: float) -> float:
    return abs((t1 - t2 + 90.0) % 180.0 - 90.0)


def _star(theta_deg, fn, ft, d=1.0):
    """Disk 0 at the origin touching disks 1..k at distance d in the directions theta."""
    th = np.radians(np.asarray(theta_deg, float))
    k = th.shape[0]
    x = np.concatenate([[0.0], d * np.cos(th)])
    y = np.concatenate([[0.0], d * np.sin(th)])
    return dict(
        x=x, y=y, radius=np.full(k + 1, d / 2), contact_i=np.zeros(k, int),
        contact_j=np.arange(1, k + 1), fn=np.asarray(fn, float), ft=np.asarray(ft, float),
        nx=np.cos(th), ny=np.sin(th),
    )


@pytest.mark.parametrize("rot", [0.0, 30.0])
def test_hand_built_four_contacts(rot):
    """Contacts at 0, 45, 90, 135 deg (+ rot), fn = 3, 2, 1, 2 and ft = 0, -0.5, 0, 0.5.

    By hand (rot = 0): phi = I / 2, so a = 0 and all weights are 1;
    F^n = (1/4)[3 xx + 1 yy + 2 I] = diag(1.25, 0.75): f0 = 2, a_n = 4 (0.25) / 2 = 0.5,
    theta_n = 0;
    F^t = (1/4) sum ft t n^T = diag(0.125, -0.125): a_t = 4 (0.125) / 2 = 0.25, theta_t = 0
    (indeed fn = 2 [1 + 0.5 cos 2 th], ft = -2 (0.25) sin 2 th at the four angles).
    Stress with d = 1, A = 1: sum fn n n = diag(5, 3), sum ft t n^T = diag(0.5, -0.5), so
    sigma = diag(5.5, 2.5), (s1 - s2) / (s1 + s2) = 3 / 8 = (a + a_n + a_t) / 2.
    Rotating everything by rot turns every direction by rot and nothing else.
    """
    s = _star(np.array([0.0, 45.0, 90.0, 135.0]) + rot, [3, 2, 1, 2], [0, -0.5, 0, 0.5])
    assert fabric_anisotropy_tensor(s["nx"], s["ny"]).a == pytest.approx(0.0, abs=1e-12)
    fa = force_anisotropy_tensor(s["nx"], s["ny"], s["fn"], s["ft"])
    assert fa.f0 == pytest.approx(2.0)
    assert fa.a_n == pytest.approx(0.5)
    assert fa.a_t == pytest.approx(0.25)
    assert _axial_diff(fa.theta_n, rot) < 1e-9 and _axial_diff(fa.theta_t, rot) < 1e-9
    sigma = love_weber_stress(s["x"], s["y"], s["radius"], s["contact_i"], s["contact_j"],
                              s["fn"], s["ft"], s["nx"], s["ny"], 1.0)
    ps = principal_stresses(sigma)
    assert (ps.s1, ps.s2) == (pytest.approx(5.5), pytest.approx(2.5))
    assert _axial_diff(ps.theta, rot) < 1e-9
    if rot == 0.0:
        np.testing.assert_allclose(sigma, np.diag([5.5, 2.5]), atol=1e-12)
    assert stress_ratio(sigma) == pytest.approx(0.375)
    assert stress_force_fabric_ratio(0.0, fa.a_n, fa.a_t) == pytest.approx(0.375)


def test_bins_fit_exact_on_bin_centres():
    """18 contacts at the bin centres 5..175 deg carrying exactly the model forces
    f0 = 3, a_n = 0.4, theta_n = 20, a_t = 0.2, theta_t = 70: the bin fit is exact, and so is
    the tensor estimate (18 equally spaced normals: phi = I / 2 exactly)."""
    th = np.radians(np.arange(5.0, 180.0, 10.0))
    fn = 3.0 * (1 + 0.4 * np.cos(2 * (th - np.radians(20.0))))
    ft = -3.0 * 0.2 * np.sin(2 * (th - np.radians(70.0)))
    nx, ny = np.cos(th), np.sin(th)
    centres, mfn, mft = mean_force_by_bin(nx, ny, fn, ft)
    np.testing.assert_allclose(mfn[:18], fn)
    np.testing.assert_allclose(mfn[18:], fn)  # -n carries the same forces
    np.testing.assert_allclose(mft[18:], ft)
    for est in (force_anisotropy_bins(centres, mfn, mft), force_anisotropy_tensor(nx, ny, fn, ft)):
        assert est.f0 == pytest.approx(3.0)
        assert est.a_n == pytest.approx(0.4)
        assert est.theta_n == pytest.approx(20.0)
        assert est.a_t == pytest.approx(0.2)
        assert est.theta_t == pytest.approx(70.0)


def test_empty_bins_are_nan_and_skipped():
    th = np.radians([5.0, 45.0, 95.0, 135.0])
    centres, mfn, mft = mean_force_by_bin(np.cos(th), np.sin(th), [3, 2, 1, 2], [0, 0, 0, 0])
    assert np.isnan(mfn).sum() == 36 - 8
    est = force_anisotropy_bins(centres, mfn, mft)
    assert np.isfinite(est.a_n) and est.a_t == pytest.approx(0.0, abs=1e-12)


# Synthetic sample: normals from E with a = 0.3 at 30 deg, fn = f0 [1 + a_n cos 2(th - 40)]
# with 30 % multiplicative noise, ft = -f0 a_t sin 2(th - 20) + 0.2 f0 noise. Over 40 seeds the
# estimates scatter with sd 0.002 (a_n), 0.0016 (a_t), 0.15 deg (theta_n), 0.18 deg (theta_t)
# for either estimator; tolerances are 5 sd, plus for the bin fit the 0.5 % sinc bias of a_n.
F0, A, TA, AN, TN, AT, TT = 2.0, 0.3, 30.0, 0.4, 40.0, 0.15, 20.0


def _synthetic(sample_axial, m=50_000, seed=3):
    rng = np.random.default_rng(seed)
    th = sample_axial(rng, m, A, TA)
    fn = F0 * (1 + AN * np.cos(2 * (th - np.radians(TN)))) * (1 + 0.3 * rng.standard_normal(m))
    ft = -F0 * AT * np.sin(2 * (th - np.radians(TT))) + 0.2 * F0 * rng.standard_normal(m)
    return th, np.cos(th), np.sin(th), fn, ft


@pytest.mark.parametrize("method", ["tensor", "bins"])
def test_force_anisotropy_recovered_from_sample(sample_axial, method):
    _, nx, ny, fn, ft = _synthetic(sample_axial)
    est = force_anisotropy(nx, ny, fn, ft, method=method)
    bias = 0.006 * AN if method == "bins" else 0.0
    assert abs(est.a_n - AN) < 0.010 + bias
    assert abs(est.a_t - AT) < 0.008
    assert _axial_diff(est.theta_n, TN) < 0.75
    assert _axial_diff(est.theta_t, TT) < 0.9
    assert est.f0 == pytest.approx(F0, rel=0.01)


def test_tensor_weighting_removes_the_fabric(sample_axial):
    """Without the 1 / (1 + a_ij n_i n_j) weights the fabric leaks into a_n; with them not."""
    _, nx, ny, fn, ft = _synthetic(sample_axial)
    est = force_anisotropy_tensor(nx, ny, fn, ft)
    fnt = np.array([[np.mean(fn * nx * nx), np.mean(fn * nx * ny)],
                    [np.mean(fn * nx * ny), np.mean(fn * ny * ny)]])
    lam = np.linalg.eigvalsh(fnt)
    naive = 2 * (lam[1] - lam[0]) / np.trace(fnt)  # a_n from 4 dev(F) / tr(F), no weights
    assert abs(naive - AN) > 0.1  # the naive <fn n n> mixes a and a_n
    assert abs(est.a_n - AN) < 0.01


def test_stress_force_fabric_relation_on_sample(sample_axial):
    """sigma from contacts with one branch length d equals, for the continuous model,
    (s1 - s2) / (s1 + s2) = |a + a_n + a_t| / 2 / (1 + a a_n cos 2(theta_a - theta_n) / 2),
    the anisotropies added as tensors (directions differ here)."""
    th, nx, ny, fn, ft = _synthetic(sample_axial, seed=5)
    m = th.shape[0]
    d = 1.0e-3
    rng = np.random.default_rng(9)
    xi, yi = rng.uniform(0, 1, m), rng.uniform(0, 1, m)
    x = np.concatenate([xi, xi + d * nx])
    y = np.concatenate([yi, yi + d * ny])
    sigma = love_weber_stress(x, y, np.full(2 * m, d / 2), np.arange(m), np.arange(m, 2 * m),
                              fn, ft, nx, ny, 1.0)
    measured = stress_ratio(sigma)
    exact = stress_force_fabric_ratio(A, AN, AT, TA, TN, TT, second_order=True)
    first = stress_force_fabric_ratio(A, AN, AT, TA, TN, TT)
    assert measured == pytest.approx(exact, abs=0.01)
    assert first == pytest.approx(exact * (1 + 0.5 * A * AN * np.cos(np.radians(2 * (TA - TN)))))
    fab = fabric_anisotropy_tensor(nx, ny)
    est = force_anisotropy_tensor(nx, ny, fn, ft)
    from_estimates = stress_force_fabric_ratio(
        fab.a, est.a_n, est.a_t, fab.theta, est.theta_n, est.theta_t, second_order=True
    )
    assert measured == pytest.approx(from_estimates, abs=0.01)
    # coaxial shorthand equals the tensor sum when the directions agree
    assert stress_force_fabric_ratio(0.2, 0.3, 0.1) == pytest.approx(
        stress_force_fabric_ratio(0.2, 0.3, 0.1, 50.0, 50.0, 50.0)
    )
    with pytest.raises(ValueError):
        stress_force_fabric_ratio(0.2, 0.3, 0.1, 50.0)


def test_net_contact_forces_and_unbalanced_ratio_by_hand():
    """Three disks in a row, 1-2 one clump: disk 0 pushes 1 with 2 N along +x, 1 pushes 2 with
    2 N, a wall pushes disk 2 back with 1 N. Per disk: -2, 0, +1 (N); the clump contact cancels
    in the per-body sum: body {0} -2, clump {1, 2} +1; ratio mean(2, 1) / mean(2, 1) = 1."""
    ci = np.array([0, 1, 2])
    cj = np.array([1, 2, -1])
    fn = np.array([2.0, 2.0, 1.0])  # disk 2 presses the wall (+x) with 1 N
    ft = np.zeros(3)
    nx, ny = np.ones(3), np.zeros(3)
    fx, fy = fn * nx, fn * ny
    net_x, net_y = net_contact_forces(ci, cj, fx, fy, 3)
    np.testing.assert_array_equal(net_x, [-2.0, 0.0, 1.0])
    np.testing.assert_array_equal(net_y, 0.0)
    clump = np.array([-1, 7, 7])
    assert unbalanced_force_ratio(ci, cj, fn, ft, nx, ny, 3, clump) == pytest.approx(1.0)
    # free disks: disk 1 is balanced but carries contacts: mean(2, 0, 1) / mean(2, 2, 1)
    assert unbalanced_force_ratio(ci, cj, fn, ft, nx, ny, 3) == pytest.approx(1.0 / (5.0 / 3.0))
