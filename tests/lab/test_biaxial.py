"""`gcrflow biaxial` (method.md stage 3) on a specimen of about 290 disks.

One test runs once per module through the CLI (about 20 s on one core): consolidation to
100 kPa, shear to 5 % axial strain at the default (quasi-static) rate.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import xarray as xr
from lab_helpers import sets

from gcrflow import cli
from gcrflow.lab.biaxial import BIAXIAL_ATTRS, BIAXIAL_SERIES
from gcrflow.lab.loading import quasi_static_rate

SHEAR = ["biaxial.max_strain=0.05"]
#: names of datasets.md, `gcrflow biaxial`
CONTRACT_SERIES = ("axial_strain", "volumetric_strain", "sigma1", "sigma3", "deviator_stress",
                   "mobilized_friction_angle", "inertial_number", "coordination_number",
                   "fabric_a", "fabric_theta", "force_a_n", "force_a_t", "sliding_fraction")
CONTRACT_ATTRS = ("peak_deviator_stress", "peak_friction_angle", "residual_friction_angle",
                  "peak_axial_strain")


def run_biaxial(sample: str, out, overrides=()) -> int:
    return cli.main(["-q", "biaxial", sample, *sets([*SHEAR, *overrides]), "--out", str(out)])


@pytest.fixture(scope="module")
def test_run(biaxial_sample, tmp_path_factory):
    out = tmp_path_factory.mktemp("biaxial") / "biaxial.nc"
    assert run_biaxial(biaxial_sample, out) == 0
    states = {}
    for name in ("start", "peak", "end"):
        with xr.open_dataset(out.with_name(f"biaxial_state_{name}.nc")) as ds:
            states[name] = ds.load()
    with xr.open_dataset(out) as ds:
        return ds.load(), states


def test_outputs_follow_the_contract(test_run):
    ds, states = test_run
    for name in CONTRACT_SERIES:
        assert ds[name].dims == ("step",), name
        assert ds[name].attrs["units"] == BIAXIAL_SERIES[name][0]
    for key in (*CONTRACT_ATTRS, *BIAXIAL_ATTRS, "config_json", "git_commit", "inputs"):
        assert key in ds.attrs, key
    assert ds["axial_strain"][0] == 0.0 and ds["axial_strain"][-1] >= 0.05
    assert np.all(np.diff(ds["axial_strain"].values) > 0)
    peak = int(np.argmax(ds["deviator_stress"].values))
    assert ds.attrs["peak_deviator_stress"] == ds["deviator_stress"][peak]
    assert ds.attrs["peak_axial_strain"] == ds["axial_strain"][peak]
    assert states["peak"].attrs["axial_strain"] == ds.attrs["peak_axial_strain"]
    # the saved states are scenes with contacts that `gcrflow analyze` reads
    for st in states.values():
        assert "contact_i" in st and "x" in st and st.attrs["friction"] == 0.5


def test_deviator_and_friction_angle_arithmetic(test_run):
    ds, _ = test_run
    s1, s3 = ds["sigma1"].values, ds["sigma3"].values
    np.testing.assert_allclose(ds["deviator_stress"], s1 - s3)
    np.testing.assert_allclose(np.sin(np.radians(ds["mobilized_friction_angle"])),
                               (s1 - s3) / (s1 + s3), rtol=1e-12)


def test_servo_holds_the_confining_stress(test_run):
    ds, _ = test_run
    target = 100e3
    assert ds.attrs["confining"] == target
    err = np.abs(ds["sigma3"].values[1:] / target - 1)
    assert err.max() <= 0.02
    assert ds.attrs["servo_max_error"] == pytest.approx(err.max())


def test_wall_and_contact_stress_agree_at_saved_states(test_run):
    _, states = test_run
    for name, st in states.items():
        # independently of the stage: the engine's Love-Weber stress over the domain box,
        # brought to the wall-enclosed area, against the wall forces in the file
        x0, x1 = st["wall_x0"].values, st["wall_x1"].values
        y0 = st["wall_y0"].values
        width, height = x0[1] - x0[3], y0[2] - y0[0]
        box = (st.attrs["xmax"] - st.attrs["xmin"]) * (st.attrs["ymax"] - st.attrs["ymin"])
        contact = np.array([st.attrs["stress_xx"], st.attrs["stress_yy"]]) * box / (width * height)
        fy, fx = st["wall_fy"].values, st["wall_fx"].values
        wall = np.array([0.5 * (fx[1] - fx[3]) / height, 0.5 * (fy[2] - fy[0]) / width])
        assert x1[1] == x0[1]  # the lateral walls are vertical
        mismatch = np.abs(contact / wall - 1)
        # the 3 %. Measured: 0.37 % at most on the sample of before 2026-12-21; on the
        # sample of the stiffness-sized preparation controller 0.03-0.62 % at nine states
        # (peak and every 0.5 % of strain from 1 % to 4.5 %) and 2.47 % (x, the servo walls)
        # at the end (one snapshot, cause not looked into); 2.0 % with
        # biaxial.damp_fluctuations=false, whose damping drag on the affine motion the walls
        # carry and the contacts do not (docs/cli.md)
        assert mismatch.max() <= 0.03, (name, mismatch)
        assert st.attrs["stress_mismatch"] == pytest.approx(mismatch.max(), rel=1e-6)


def test_rate_from_the_target_inertial_number(test_run, biaxial_sample):
    ds, _ = test_run
    with xr.open_dataset(biaxial_sample) as sample:
        d = 2 * float(sample["radius"].mean())
    target = ds.attrs["target_inertial_number"]
    assert ds.attrs["strain_rate"] == pytest.approx(quasi_static_rate(target, d, 2650.0, 100e3))
    inertial = ds["inertial_number"].values
    assert math.isnan(inertial[0]) and np.all(np.isfinite(inertial[1:]))
    # the achieved inertial number, at p = (s1 + s3) / 2 >= s3, stays at or below the target
    assert np.all(inertial[1:] <= 1.1 * target) and np.all(inertial[1:] > 0.3 * target)


def test_mobilized_friction_of_disks_in_the_known_range(test_run):
    # 2D assemblies of frictional disks (mu = 0.5, no rolling resistance) give a
    # steady-state sin(phi) of about 0.25-0.45 (Estrada et al. 2008, PRE 78 021301: q/p ~0.3;
    # Kruyt and Rothenburg 2006, about 22 degrees), i.e. 14 to 27 degrees
    ds, _ = test_run
    assert 14.0 <= ds.attrs["residual_friction_angle"] <= 27.0
    assert ds.attrs["peak_friction_angle"] >= ds.attrs["residual_friction_angle"]
    # a dense enough sample contracts, then dilates: by 5 % strain it has given back more than
    # half of its largest contraction (whether the net change is past zero by then is a knife
    # edge on these 288 disks: -5e-5 and +3.6e-4 for two summation orders of the same test)
    ev = ds["volumetric_strain"].values
    top = int(np.argmax(ev))
    assert ev[top] > 0 and 0 < top < ev.size - 1
    assert ev[-1] < 0.5 * ev[top]


#: a dense specimen of the test's disks: 521 disks at porosity 0.195 (0.19 in the 30 x 60 mm
#: box of lab_helpers.BIAXIAL_SAMPLE is out of reach for some seeds: the walls' loosening)
DENSE_SAMPLE = ["sample.width=0.04", "sample.height=0.08", "sample.base_diameter=0.0025",
                "prep.target_porosity=0.195"]


@pytest.mark.slow
def test_peak_friction_of_dense_disks_in_the_known_range(tmp_path):
    # the peak of a dense 2D disk packing (mu = 0.5) is about 20 to 26 degrees; measured
    # (2026-12-21): seeds 1-4 21.7, 20.9, 24.2, 23.2 (mean 22.5). The medium-dense test sample
    # (porosity 0.21) gave 22.7, 17.8, 18.7, 18.5, 17.9 on seeds 0-4: not dense, below the band
    peaks = []
    for seed in (1, 2, 3, 4):
        sample, out = tmp_path / f"sample{seed}.nc", tmp_path / f"biaxial{seed}.nc"
        assert cli.main(["-q", "prepare", *sets([*DENSE_SAMPLE, f"seed={seed}"]),
                         "--out", str(sample)]) == 0
        assert run_biaxial(str(sample), out) == 0
        with xr.open_dataset(out) as ds:
            peaks.append(ds.attrs["peak_friction_angle"])
    assert 20.0 <= float(np.mean(peaks)) <= 26.0


@pytest.mark.slow
def test_rolling_resistance_raises_the_friction(test_run, biaxial_sample, tmp_path):
    # measured: mu_r = 0.3 gives 36.0 / 34.2 degrees (peak / residual) against 23.3 / 20.9
    # (about 90 s under load: the rolling springs lower the time step)
    ds, _ = test_run
    out = tmp_path / "rolling.nc"
    assert run_biaxial(biaxial_sample, out, ["contact.rolling_friction=0.3"]) == 0
    with xr.open_dataset(out) as rolling:
        for key in ("peak_friction_angle", "residual_friction_angle"):
            assert rolling.attrs[key] > ds.attrs[key] + 5.0, key


@pytest.fixture(scope="module")
def clumped_sample(biaxial_sample, tmp_path_factory) -> str:
    """The test sample with coarse aggregates of 5 to 15 mm (BS = 2 d) as rigid clumps: a
    gradation of this small specimen's own, 60 % coarse."""
    root = tmp_path_factory.mktemp("clumped")
    gradation = root / "gradation.csv"
    gradation.write_text("sieve_mm,passing_percent\n15,100\n10,75\n5,40\n2,0\n")
    out = root / "clumped.nc"
    assert cli.main(["-q", "clumps", biaxial_sample, *sets([f"clumps.gradation={gradation}",
                     "clumps.bs_ratio=2"]), "--out", str(out)]) == 0
    return str(out)


@pytest.mark.slow
def test_clumps_raise_the_friction(test_run, clumped_sample, tmp_path):
    # measured: 16 clumps (59 % coarse, 135 bodies of 288 disks) give 43.0 / 29.9 degrees
    # (peak / residual) against 23.3 / 20.9 for the disks alone
    ds, _ = test_run
    with xr.open_dataset(clumped_sample) as sample:
        assert int(sample.attrs["clumps"]) >= 10 and sample.attrs["coarse_fraction"] > 0.4
    out = tmp_path / "clumped_biaxial.nc"
    assert run_biaxial(clumped_sample, out) == 0
    with xr.open_dataset(out) as clumped:
        assert clumped.attrs["bodies"] < clumped.attrs["particles"]
        for key in ("peak_friction_angle", "residual_friction_angle"):
            assert clumped.attrs[key] > ds.attrs[key] + 2.0, key


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="open (issue 6): one run's peak is not reproducible "
                   "to 3 % at 2,247 disks (the default specimen's moved by -10.0 % at the "
                   "engine's cell order, -0.1 % before); over 128 paired 562-disk specimens "
                   "halving the rate lowers the peak by 2.55 +- 0.57 % (standard error) and "
                   "the hardening curve by 3.3 to 4.1 % (BENCHMARKS.md, 'Halving the loading "
                   "rate'): under 3 % not shown")
def test_halving_the_strain_rate_keeps_the_peak(tmp_path):
    """On the default specimen (2,247 disks): at 290 disks one sample's peak is noise (the
    test sample moved by +0.85 %, -7.3 % and -9.0 % from one preparation to another as only
    the rounding changed; docs/cli.md), which no rate check can see through."""
    sample = tmp_path / "sample.nc"
    assert cli.main(["-q", "prepare", "--out", str(sample)]) == 0
    peaks = {}
    for name, inertial in (("default", None), ("half", 1.25e-4)):
        out = tmp_path / f"{name}.nc"
        extra = [] if inertial is None else [f"biaxial.inertial_number={inertial}"]
        assert run_biaxial(str(sample), out, extra) == 0
        with xr.open_dataset(out) as ds:
            peaks[name] = (ds.attrs["peak_deviator_stress"], ds.attrs["strain_rate"],
                           ds.attrs["target_inertial_number"])
    assert peaks["default"][2] == 2.5e-4  # the default rate, halved
    assert peaks["half"][1] == pytest.approx(0.5 * peaks["default"][1])
    assert abs(peaks["half"][0] / peaks["default"][0] - 1) < 0.03


@pytest.mark.parametrize("value", ["0", "-100000"])
def test_refuses_a_confining_stress_that_is_not_positive(biaxial_sample, tmp_path, capsys,
                                                          value):
    out = tmp_path / "bad.nc"
    assert run_biaxial(biaxial_sample, out, [f"biaxial.confining={value}"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "biaxial.confining" in err and value in err
    assert list(tmp_path.iterdir()) == []


def test_refuses_an_input_that_is_not_a_prepared_sample(tmp_path, capsys):
    scene = tmp_path / "demo.nc"
    assert cli.main(["-q", "demo", "--particles", "20", "--steps", "10", "--out",
                     str(scene)]) == 0
    out = tmp_path / "bad.nc"
    assert run_biaxial(str(scene), out) == 2
    err = capsys.readouterr().err.strip()
    assert "demo.nc" in err and "not a prepared sample" in err and err.count("\n") == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demo.nc"]


def test_refuses_a_cbr_sample(cbr_sample, tmp_path, capsys):
    assert run_biaxial(cbr_sample, tmp_path / "bad.nc") == 2
    assert "geometry" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []
