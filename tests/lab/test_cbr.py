"""`gcrflow cbr` (method.md stage 4, ASTM D1883): the CBR arithmetic on known curves, and the
test on a small mould of about 300 disks (piston 20 mm, 6 mm penetration, a few seconds)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import xarray as xr
from lab_helpers import sets

from gcrflow import cli
from gcrflow.config import load_config
from gcrflow.lab.cbr import CBR_SERIES, cbr_values, mean_pressure, origin_correction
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


def test_reading_window_is_the_mean_of_the_curve_there():
    x = np.linspace(0, 12.7 * MM, 1271)
    # a line plus a sawtooth of period 0.5 mm: the 1 mm window mean is the line's value
    line = 2e9 * x
    saw = 3e5 * ((x / (0.5 * MM)) % 1.0 - 0.5)
    v = cbr_values(x, line + saw, reading_window=1.0 * MM)
    shift = v.origin_correction  # the sawtooth's steepest stretch; the mean is the line's
    assert v.pressure_2_54 == pytest.approx(2e9 * (2.54 * MM + shift), rel=2e-3)
    assert v.pressure_5_08 == pytest.approx(2e9 * (5.08 * MM + shift), rel=2e-3)
    point = cbr_values(x, line + saw)  # the point value carries the sawtooth
    assert abs(point.pressure_2_54 - 2e9 * (2.54 * MM + point.origin_correction)) > 3e4
    # a quadratic: the mean over [c - w/2, c + w/2] of a c'^2 is a (c^2 + w^2 / 12)
    quad = 1e11 * x * x
    w = 2.0 * MM
    assert mean_pressure(x, quad, 5 * MM, w) == pytest.approx(1e11 * (25e-6 + w * w / 12),
                                                              rel=1e-4)
    assert math.isnan(mean_pressure(x, quad, 12.0 * MM, w))  # past the end of the curve
    with pytest.raises(ValueError, match="reading_window"):
        cbr_values(x, quad, reading_window=-1.0)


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
    c = load_config()["cbr"]
    v = cbr_values(pen, ds["piston_pressure"].values, c["slope_window"], c["reading_window"])
    assert ds.attrs["cbr"] == v.cbr and ds.attrs["origin_correction"] == v.origin_correction
    assert ds.attrs["cbr"] > 0
    assert states["2.54mm"].attrs["penetration"] >= 2.54 * MM
    assert states["5.08mm"].attrs["penetration"] >= 5.08 * MM
    assert "contact_i" in states["end"]


def test_speed_from_the_target_inertial_number(test_run, cbr_sample):
    ds, _ = test_run
    with xr.open_dataset(cbr_sample) as sample:
        d = 2 * float(sample["radius"].mean())
    c = load_config()["cbr"]
    expected = 0.02 * quasi_static_rate(c["inertial_number"], d, 2650.0, c["reference_pressure"])
    assert ds.attrs["piston_speed"] == pytest.approx(expected)
    pen, t = ds["penetration"].values, ds["time"].values
    np.testing.assert_allclose(np.diff(pen) / np.diff(t), expected, rtol=1e-9)
    # NaN exactly where the piston has no contact (the quasi-static bearing pressure is ~15 kPa:
    # a contact overlap of about 1 um, which one rearrangement under the piston opens)
    pressure = ds["piston_pressure"].values
    np.testing.assert_array_equal(np.isfinite(ds["inertial_number"].values), pressure > 0)
    assert np.mean(pressure > 0) > 0.7


def test_speed_follows_the_pressure_met(cbr_sample, tmp_path):
    """``cbr.speed_rule=pressure``: each chunk's speed is the quasi-static speed at the mean
    piston pressure of the 10 rows before it (never below the reference pressure's, here set
    below the ~15 kPa this mould bears so that the rule acts), and the piston moves at it."""
    from gcrflow.lab.cbr import SPEED_PRESSURE_ROWS

    out = tmp_path / "follow.nc"
    reference = 2000.0
    args = [*SMALL, "cbr.max_penetration=0.003", "cbr.speed_rule=pressure",
            f"cbr.reference_pressure={reference}", "cbr.save_states=[]"]
    assert run_cbr(cbr_sample, out, args) == 0
    with xr.open_dataset(out) as ds:
        ds = ds.load()
    with xr.open_dataset(cbr_sample) as sample:
        d = 2 * float(sample["radius"].mean())
    c = load_config()["cbr"]
    pressure, speed = ds["piston_pressure"].values, ds["piston_speed"].values
    for row in range(1, pressure.size):
        recent = pressure[max(0, row - SPEED_PRESSURE_ROWS):row]
        expected = 0.02 * quasi_static_rate(c["inertial_number"], d, 2650.0,
                                            max(reference, float(np.mean(recent))))
        assert speed[row] == pytest.approx(expected, rel=1e-12), row
    pen, t = ds["penetration"].values, ds["time"].values
    np.testing.assert_allclose(np.diff(pen) / np.diff(t), speed[1:], rtol=1e-9)
    assert speed.max() > 1.5 * speed[0]  # the rule did act
    assert ds.attrs["max_piston_speed"] == speed.max()


def test_surcharge_is_held_on_average(test_run):
    # measured with cbr.servo_alpha 0.25: 3245 Pa on average (4112 Pa at 0.1, the value the
    # working tree had for a while; at 0.5 the seating of this sample trips the energy guard)
    ds, _ = test_run
    assert ds["surcharge_pressure"].values[0] == pytest.approx(2730.0, rel=0.02)
    # the plates follow the heave: their mean pressure stays at the surcharge
    assert np.mean(ds["surcharge_pressure"].values[1:]) == pytest.approx(2730.0, rel=0.5)
    assert ds["surcharge_heave"].values[-1] > 0


@pytest.fixture(scope="module")
def rate_pair(cbr_sample, tmp_path_factory):
    """The test to the default 12.7 mm at the default speed and at half of it."""
    out = tmp_path_factory.mktemp("cbr_rate")
    runs = []
    half = 0.5 * load_config()["cbr"]["inertial_number"]
    for name, extra in (("fast", []), ("slow", [f"cbr.inertial_number={half!r}"])):
        args = ["cbr.piston_width=0.02", *extra]
        assert cli.main(["-q", "cbr", cbr_sample, *sets(args), "--out",
                         str(out / f"{name}.nc")]) == 0
        with xr.open_dataset(out / f"{name}.nc") as ds:
            runs.append(ds.load())
    assert runs[1].attrs["piston_speed"] == pytest.approx(0.5 * runs[0].attrs["piston_speed"])
    return runs


@pytest.mark.slow
def test_halving_the_speed_keeps_the_bearing_pressure(rate_pair):
    # the rate effect of the absolute local damping (contact.local_damping 0.7 in the
    # penetration): the median piston pressure fell by 37 to 55 % on each halving of the speed
    # (the default 1,993-disk mould from 1/8 to 1/64 of the former default speed, the 216-disk
    # quick mould at the former default). The median, not the mean: one jam under the piston
    # (148 kPa for a millimetre) moved this mould's mean by 71 % in one run. With the servo's
    # anti-windup (2026-12-21) this mould gave 17.5 and 14.7 kPa (-16 %; -31 % before, when
    # the surcharge plates' wound-up integral made them leave the surface and slam back)
    fast, slow = (float(np.median(ds["piston_pressure"].values[1:])) for ds in rate_pair)
    assert abs(slow / fast - 1) < 0.2


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="open (issue 6): the quasi-static curve is a sawtooth of "
                   "+-30 % over 1 mm and the ASTM origin correction moves with it: on this "
                   "306-disk mould CBR 0.148 % (2.54 mm: 0.121 %, correction 0.70 mm) against "
                   "0.237 % (0.149 %, 0.74 mm) at half the speed (+60 %) with the servo's "
                   "anti-windup (2026-12-21; 0.165 against 0.102 % before); -12 % / -18 % at "
                   "2.54 / 5.08 mm on the 1,993-disk mould before it (docs/cli.md)")
def test_halving_the_speed_keeps_the_cbr(rate_pair):
    fast, slow = rate_pair
    assert abs(slow.attrs["cbr"] / fast.attrs["cbr"] - 1) < 0.03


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


def test_a_face_out_of_contact_with_a_wound_down_integral_comes_down(cbr_sample, tmp_path,
                                                                      monkeypatch):
    """The piston face's integral term wound down to -target (the face pressed harder than
    its target while it rose) and the face lifted off the sample: it must come down again
    and seat, not hang at 0 Pa for cbr.seating_max_chunks."""
    import gcrflow.lab.cbr as stage

    original = stage.CBRTest.update

    def update(self, state, result):
        if state.phase == "seat" and state.chunks == 2:
            state.marks[f"servo_bias_{stage.PISTON}"] = -state.marks[
                f"servo_target_{stage.PISTON}"]
            for wall in stage.PISTON_WALLS:  # lift the piston clear of the surface
                result.scene.walls.p0[wall, 1] += 1e-4
                result.scene.walls.p1[wall, 1] += 1e-4
        return original(self, state, result)

    monkeypatch.setattr(stage.CBRTest, "update", update)
    out = tmp_path / "cbr.nc"
    assert run_cbr(cbr_sample, out, ["cbr.seating_max_chunks=40", "cbr.save_states=[]",
                                     "cbr.max_penetration=0.001"]) == 0
    with xr.open_dataset(out) as ds:
        assert 2 < ds.attrs["seating_chunks"] <= 40
