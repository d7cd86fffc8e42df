"""`gcrflow cbr` (method.md stage 4, ASTM D1883): the CBR arithmetic on known curves, and the
test on a small mould of about 300 disks (piston 20 mm, 6 mm penetration, a few seconds)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import xarray as xr
from lab_helpers import sets

from gcrflow import cli
from gcrflow.lab.cbr import CBR_SERIES, cbr_values, origin_correction
from gcrflow.lab.loading import quasi_static_rate

SMALL = ["cbr.piston_width=0.02", "cbr.max_penetration=0.006"]
MM = 1e-3


def toe_curve(x, x1=1.0 * MM, a=2e12, x2=3.0 * MM):
    """Concave upward toe a x^2 up to x1, the tangent line on to x2, then concave down."""
    slope = 2 * a * x1
    line = a * x1 * x1 + slope * (x - x1)
    p_at_x2 = a * x1 * x1 + slope * (x2 - x1)
    down = p_at_x2 + slope * 2 * MM * (1 - np.exp(-(x - x2) / (2 * MM)))
    return np.where(x < x1, a * x * x, np.where(x < x2, line, down))


def test_origin_correction_of_a_concave_upward_toe():
    x = np.linspace(0, 12.7 * MM, 2001)
    p = toe_curve(x)
    # the tangent of the straight part a x1^2 + 2 a x1 (x - x1) meets p = 0 at x1 / 2
    assert origin_correction(x, p, 0.5 * MM) == pytest.approx(0.5 * MM, rel=1e-6)
    v = cbr_values(x, p, 0.5 * MM)
    assert v.origin_correction == pytest.approx(0.5 * MM, rel=1e-6)
    exact_254 = float(toe_curve(np.array(3.04 * MM)))
    exact_508 = float(toe_curve(np.array(5.58 * MM)))
    assert v.pressure_2_54 == pytest.approx(exact_254, rel=1e-4)
    assert v.cbr_2_54 == pytest.approx(100 * exact_254 / 6.9e6, rel=1e-4)
    assert v.cbr_5_08 == pytest.approx(100 * exact_508 / 10.3e6, rel=1e-4)
    assert v.cbr == max(v.cbr_2_54, v.cbr_5_08)


def test_no_correction_for_a_curve_concave_downward_from_the_start():
    x = np.linspace(0, 12.7 * MM, 1001)
    p = 8e6 * (1 - np.exp(-x / (3 * MM)))
    v = cbr_values(x, p)
    assert v.origin_correction == 0.0
    p254 = 8e6 * (1 - math.exp(-2.54 / 3))
    p508 = 8e6 * (1 - math.exp(-5.08 / 3))
    assert v.cbr_2_54 == pytest.approx(100 * p254 / 6.9e6, rel=1e-5)
    assert v.cbr_5_08 == pytest.approx(100 * p508 / 10.3e6, rel=1e-5)
    assert v.cbr == pytest.approx(v.cbr_2_54)  # the 2.54 mm value is the larger here


def test_reported_cbr_is_the_larger_and_short_curves_give_nan():
    x = np.linspace(0, 12.7 * MM, 501)
    v = cbr_values(x, 3e9 * x)  # linear: 5.08 mm gives 15.24 MPa / 10.3 > 7.62 / 6.9
    assert v.origin_correction == pytest.approx(0.0, abs=1e-12)
    assert v.cbr == v.cbr_5_08 > v.cbr_2_54
    short = cbr_values(x[x <= 4 * MM], 3e9 * x[x <= 4 * MM])
    assert math.isnan(short.cbr_5_08) and short.cbr == short.cbr_2_54
    with pytest.raises(ValueError, match="increasing"):
        cbr_values(x[::-1], x)


def run_cbr(sample: str, out, overrides=()) -> int:
    return cli.main(["-q", "cbr", sample, *sets([*SMALL, *overrides]), "--out", str(out)])


@pytest.fixture(scope="module")
def test_run(cbr_sample, tmp_path_factory):
    out = tmp_path_factory.mktemp("cbr") / "cbr.nc"
    assert run_cbr(cbr_sample, out) == 0
    names = sorted(p.name for p in out.parent.iterdir())
    assert names == ["cbr.nc", "cbr_state_2.54mm.nc", "cbr_state_5.08mm.nc", "cbr_state_end.nc"]
    states = {}
    for name in ("2.54mm", "5.08mm", "end"):
        with xr.open_dataset(out.with_name(f"cbr_state_{name}.nc")) as ds:
            states[name] = ds.load()
    with xr.open_dataset(out) as ds:
        return ds.load(), states


def test_outputs_follow_the_contract(test_run, cbr_sample):
    ds, states = test_run
    for name in ("penetration", "piston_pressure", "piston_force", *CBR_SERIES):
        assert ds[name].dims == ("step",) and "units" in ds[name].attrs, name
    pen = ds["penetration"].values
    assert pen[0] == 0.0 and np.all(np.diff(pen) > 0) and pen[-1] >= 0.006
    np.testing.assert_allclose(ds["piston_force"], ds["piston_pressure"] * 0.02)
    for key in ("cbr_2_54", "cbr_5_08", "cbr", "origin_correction", "config_json"):
        assert key in ds.attrs, key
    # the attributes are the arithmetic of the recorded curve
    v = cbr_values(pen, ds["piston_pressure"].values)
    assert ds.attrs["cbr"] == v.cbr and ds.attrs["origin_correction"] == v.origin_correction
    assert ds.attrs["cbr"] > 0
    assert states["2.54mm"].attrs["penetration"] >= 2.54 * MM
    assert states["5.08mm"].attrs["penetration"] >= 5.08 * MM
    assert "contact_i" in states["end"]


def test_speed_from_the_target_inertial_number(test_run, cbr_sample):
    ds, _ = test_run
    with xr.open_dataset(cbr_sample) as sample:
        d = 2 * float(sample["radius"].mean())
    expected = 0.02 * quasi_static_rate(1e-3, d, 2650.0, 6.9e6)
    assert ds.attrs["piston_speed"] == pytest.approx(expected)
    pen, t = ds["penetration"].values, ds["time"].values
    np.testing.assert_allclose(np.diff(pen) / np.diff(t), expected, rtol=1e-9)
    assert np.all(np.isfinite(ds["inertial_number"].values))


def test_surcharge_is_held_on_average(test_run):
    # measured with cbr.servo_alpha 0.25: 3245 Pa on average (4112 Pa at 0.1, the value the
    # working tree had for a while; at 0.5 the seating of this sample trips the energy guard)
    ds, _ = test_run
    assert ds["surcharge_pressure"].values[0] == pytest.approx(2730.0, rel=0.02)
    # the plates follow the heave: their mean pressure stays at the surcharge
    assert np.mean(ds["surcharge_pressure"].values[1:]) == pytest.approx(2730.0, rel=0.5)
    assert ds["surcharge_heave"].values[-1] > 0


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="open (issue 6): the CBR is not quasi-static at the "
                   "default speed (I = 1e-3 at 6.9 MPa, achieved 2e-3 to 3e-3): half the speed "
                   "gave 1.49 % against 12.17 % on this mould, 12.3 % against 17.5 % on the "
                   "default mould (docs/cli.md)")
def test_halving_the_speed_keeps_the_cbr(test_run, cbr_sample, tmp_path):
    ds, _ = test_run
    out = tmp_path / "half.nc"
    half = 0.5 * float(ds.attrs["piston_speed"])  # a float's repr, not numpy's
    assert run_cbr(cbr_sample, out, [f"cbr.speed={half!r}"]) == 0
    with xr.open_dataset(out) as slow:
        assert abs(slow.attrs["cbr"] / ds.attrs["cbr"] - 1) < 0.03


@pytest.mark.parametrize("override, culprit", [
    ("cbr.piston_width=0.07", "cbr.piston_width"),
    ("cbr.max_penetration=0.045", "cbr.max_penetration"),
])
def test_refuses_bad_geometry(cbr_sample, tmp_path, capsys, override, culprit):
    assert run_cbr(cbr_sample, tmp_path / "bad.nc", [override]) == 2
    err = capsys.readouterr().err.strip()
    assert culprit in err and "sample.nc" in err and err.count("\n") == 0
    assert list(tmp_path.iterdir()) == []


def test_refuses_a_biaxial_sample(biaxial_sample, tmp_path, capsys):
    assert run_cbr(biaxial_sample, tmp_path / "bad.nc") == 2
    assert "sample.geometry=cbr" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []
