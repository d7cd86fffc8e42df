"""Mohr-Coulomb envelope by least squares (method.md stage 3) on exact failure states."""

from __future__ import annotations

import math

import numpy as np
import pytest
import xarray as xr

from gcrflow.lab.mohr_coulomb import mohr_coulomb, mohr_coulomb_from_tests


def failure_sigma1(sigma3, c, phi_deg):
    """s1 at failure: s3 tan^2(45 + phi/2) + 2 c tan(45 + phi/2)."""
    k = math.tan(math.radians(45 + phi_deg / 2))
    return np.asarray(sigma3) * k * k + 2 * c * k


def test_recovers_cohesion_and_angle():
    s3 = np.array([100e3, 200e3, 300e3])
    fit = mohr_coulomb(s3, failure_sigma1(s3, 12e3, 38.0))
    assert fit.cohesion == pytest.approx(12e3, rel=1e-9)
    assert fit.friction_angle == pytest.approx(38.0, rel=1e-12)
    assert fit.r_squared == pytest.approx(1.0, abs=1e-12)
    assert fit.tests == 3


def test_least_squares_with_scatter():
    s3 = np.array([100e3, 200e3, 300e3, 400e3])
    s1 = failure_sigma1(s3, 0.0, 30.0) * np.array([1.02, 0.98, 1.01, 0.99])
    fit = mohr_coulomb(s3, s1)
    assert abs(fit.friction_angle - 30.0) < 1.0
    assert fit.r_squared < 1.0


def test_from_biaxial_outputs_peak_and_residual():
    s3 = [100e3, 200e3, 300e3]
    tests = [xr.Dataset(attrs={"peak_sigma3": v, "peak_sigma1": failure_sigma1(v, 5e3, 35.0),
                               "residual_sigma3": v,
                               "residual_sigma1": failure_sigma1(v, 0.0, 28.0)}) for v in s3]
    fits = mohr_coulomb_from_tests(tests)
    assert fits["peak"].friction_angle == pytest.approx(35.0)
    assert fits["peak"].cohesion == pytest.approx(5e3)
    assert fits["residual"].friction_angle == pytest.approx(28.0)
    assert abs(fits["residual"].cohesion) < 1e-6


def test_refuses_one_confinement_and_foreign_data():
    with pytest.raises(ValueError, match="2 distinct confinements"):
        mohr_coulomb([100e3, 100e3], [300e3, 310e3])
    with pytest.raises(ValueError, match="peak_sigma3"):
        mohr_coulomb_from_tests([xr.Dataset(attrs={"porosity": 0.2})])
