"""The calibration (`gcrflow calibrate`, gcrflow.lab.calibrate): the search on synthetic
monotone phi(friction, rolling friction) (brackets, bounds, budget, resolution, seeds), the
lab status rules, a real calibration on the tiny test samples (outputs, cache reuse, a seed
recognised on its own sample), bad input, the report section and the workflow rule."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import xarray as xr
from lab_helpers import sets

from gcrflow import cli
from gcrflow.lab.calibrate import bracket_search, calibration_search, lab_status

ROOT = Path(__file__).resolve().parents[2]


class Phi:
    """A saturating phi(mu) plus a linear rolling term (degrees), counting its calls: the
    shape the lead measured (disks ~20 deg, friction saturating)."""

    def __init__(self, base=20.0, gain=25.0, scale=0.3, rolling=40.0):
        self.base, self.gain, self.scale, self.rolling = base, gain, scale, rolling
        self.calls: list[tuple[float, float]] = []

    def __call__(self, mu: float, mr: float) -> float:
        self.calls.append((mu, mr))
        return self.base + self.gain * (1 - math.exp(-mu / self.scale)) + self.rolling * mr


SEARCH = dict(friction=(0.1, 1.0), start=0.5, rolling=(0.0, 0.5), resolution=0.005)


def test_friction_alone_brackets_and_converges():
    phi = Phi()
    target = phi(0.37, 0.0)
    phi.calls.clear()
    path = calibration_search(phi, target=target, tolerance=0.2, budget=8, **SEARCH)
    assert path.stop == "converged" and path.reached and path.rolling is None
    mu, mr, angle = path.chosen
    assert abs(angle - target) <= 0.2 and mr == 0.0 and 0.3 < mu < 0.45
    assert phi.calls[0] == (0.5, 0.0)  # the start: the config's friction
    assert len(phi.calls) <= 6
    assert all(mr == 0.0 for _, mr in phi.calls)


def test_saturated_friction_continues_along_rolling_friction():
    phi = Phi()
    path = calibration_search(phi, target=55.0, tolerance=1.0, budget=6, **SEARCH)
    assert path.stop == "converged" and path.rolling is not None
    mu, mr, angle = path.chosen
    assert mu == 1.0 and 0.0 < mr < 0.5 and abs(angle - 55.0) <= 1.0
    # the friction line went to its upper bound, then the rolling line at that friction
    assert (1.0, 0.0) in phi.calls and all(m == 1.0 for m, r in phi.calls if r > 0)


def test_target_beyond_both_bounds_is_not_reached():
    phi = Phi()
    path = calibration_search(phi, target=80.0, tolerance=1.0, budget=10, **SEARCH)
    assert path.stop == "upper_bound" and not path.reached
    assert path.chosen[:2] == (1.0, 0.5)  # the best evaluated: the far corner
    assert len(phi.calls) == 3  # start, friction bound, rolling bound: nothing more to try
    low = calibration_search(Phi(), target=10.0, tolerance=1.0, budget=10, **SEARCH)
    assert low.stop == "lower_bound" and low.chosen[:2] == (0.1, 0.0)


def test_no_rolling_line_when_its_bounds_are_equal():
    path = calibration_search(Phi(), target=55.0, tolerance=1.0, budget=10,
                              **{**SEARCH, "rolling": (0.0, 0.0)})
    assert path.stop == "upper_bound" and path.rolling is None and not path.reached


def test_budget_stops_the_search_and_a_larger_budget_continues_it():
    phi = Phi()
    short = calibration_search(phi, target=55.0, tolerance=0.01, budget=3, **SEARCH)
    assert short.stop == "budget" and not short.reached and len(phi.calls) == 3
    first = list(phi.calls)
    phi.calls.clear()
    longer = calibration_search(phi, target=55.0, tolerance=0.01, budget=5, **SEARCH)
    assert phi.calls[:3] == first  # deterministic: the same path, continued
    assert abs(longer.chosen[2] - 55.0) <= abs(short.chosen[2] - 55.0)


def test_seeds_are_free_and_bracket_the_search():
    phi = Phi()
    known = {(mu, 0.0): phi(mu, 0.0) for mu in (0.3, 0.5, 0.7)}
    target = phi(0.4, 0.0)
    phi.calls.clear()
    path = calibration_search(phi, target=target, tolerance=0.3, budget=4, known=known,
                              **SEARCH)
    assert path.reached
    assert all(0.3 < mu < 0.5 for mu, _ in phi.calls)  # inside the seeds' bracket
    assert (0.5, 0.0) not in phi.calls
    # a seed already within tolerance: no evaluation at all
    phi.calls.clear()
    path = calibration_search(phi, target=known[0.5, 0.0], tolerance=0.1, budget=4,
                              known=known, **SEARCH)
    assert path.reached and phi.calls == [] and path.chosen[:2] == (0.5, 0.0)


def test_a_step_function_stops_at_the_resolution():
    line = bracket_search(lambda x: 10.0 if x < 0.4321 else 20.0, 0.1, 1.0, start=0.5,
                          target=15.0, tolerance=1.0, resolution=0.01, budget=50)
    assert line.stop == "resolution"
    xs = sorted(line.points)
    crossing = [(a, b) for a, b in zip(xs, xs[1:], strict=False) if a < 0.4321 <= b]
    assert crossing and crossing[0][1] - crossing[0][0] < 0.02 + 1e-12
    assert len(line.evaluated) < 50


def test_a_failed_test_stops_the_search_with_the_best_so_far():
    phi = Phi()

    def unstable(mu, mr):  # the rolling line's tests blow up (an engine guard: NaN)
        return math.nan if mr > 0 else phi(mu, mr)

    path = calibration_search(unstable, target=55.0, tolerance=1.0, budget=6, **SEARCH)
    assert path.stop == "test_failed" and not path.reached
    assert path.rolling.evaluated == [0.5] and path.rolling.points == {0.0: phi(1.0, 0.0)}
    assert path.chosen[:2] == (1.0, 0.0)
    none = calibration_search(lambda mu, mr: math.nan, target=55.0, tolerance=1.0, budget=6,
                              **SEARCH)
    assert none.stop == "test_failed" and none.chosen is None


# --------------------------------------------------------------------------------------------
# lab status
# --------------------------------------------------------------------------------------------


def _lab(rows) -> pd.DataFrame:
    return pd.DataFrame(rows, columns=["quantity", "value", "tolerance", "kind", "units",
                                       "material", "source"])


def test_lab_status_pass_fail_and_not_checked():
    lab = _lab([["peak_friction_angle", 55, 6, "point", "degree", "gravel", "A"],
                ["residual_friction_angle", 41.2, 2, "point", "degree", "soil", "B"],
                ["cbr", 80, np.nan, "min", "percent", "rock", "C"],
                ["cbr", 100, np.nan, "min", "percent", "concrete", "D"],
                ["cbr_2_54", 50, np.nan, "max", "percent", "rock", "E"],
                ["mc_cohesion", 10e3, 5e3, "point", "Pa", "rock", "F"]])
    rows = lab_status({"peak_friction_angle": 50.0, "residual_friction_angle": 44.0,
                       "cbr": 90.0, "cbr_2_54": 40.0, "cbr_5_08": math.nan,
                       "peak_deviator_stress": 1e5}, lab, fitted="peak_friction_angle")
    status = [(r["quantity"], r["source"], r["status"]) for r in rows]
    assert status[:6] == [("peak_friction_angle", "A", "pass"),  # within 6 degrees
                          ("residual_friction_angle", "B", "fail"),  # 2.8 off, tolerance 2
                          ("cbr", "C", "pass"), ("cbr", "D", "fail"),  # floors
                          ("cbr_2_54", "E", "pass"),  # a ceiling
                          ("mc_cohesion", "F", "not checked")]  # not predicted: never a pass
    assert rows[5]["note"] == "not predicted by the calibration"
    extra = {r["quantity"]: r for r in rows[6:]}
    assert set(extra) == {"cbr_5_08", "peak_deviator_stress"}  # predicted, no lab row
    assert all(r["status"] == "not checked" for r in extra.values())
    assert [r["fitted"] for r in rows[:2]] == [True, False]


# --------------------------------------------------------------------------------------------
# a real calibration on the tiny samples of tests/lab/conftest.py
# --------------------------------------------------------------------------------------------

#: short tests: shear to 1 % axial strain, a shallow CBR in a mould fit for the 300 disks
FAST = ["biaxial.max_strain=0.01", "cbr.piston_width=0.02", "cbr.max_penetration=0.006",
        "checkpoint.interval_s=0"]


def _calibrate(biaxial_sample, cbr_sample, out, *overrides) -> int:
    return cli.main(["-q", "calibrate", biaxial_sample, cbr_sample,
                     *sets([*FAST, *overrides]), "--out", str(out)])


@pytest.fixture(scope="module")
def one_evaluation(biaxial_sample, cbr_sample, tmp_path_factory):
    """One evaluation (budget 1) and the CBR, cached in ``cache``; then the same again."""
    tmp = tmp_path_factory.mktemp("calibrate")
    cache = tmp / "cache"
    first, second = tmp / "first.nc", tmp / "second.nc"
    args = ("calibrate.max_evaluations=1", f"calibrate.cache_dir={cache}")
    assert _calibrate(biaxial_sample, cbr_sample, first, *args) == 0
    files = sorted(p.name for p in cache.iterdir())
    assert _calibrate(biaxial_sample, cbr_sample, second, *args) == 0
    return tmp, xr.load_dataset(first), xr.load_dataset(second), files


def test_calibration_dataset_contract(one_evaluation):
    _, ds, _, files = one_evaluation
    assert ds.sizes["evaluation"] == 1
    assert float(ds.friction[0]) == 0.5 and float(ds.rolling_friction[0]) == 0.0
    assert str(ds.evaluation_origin.values[0]) == "run" and int(ds.same_sample[0]) == 1
    a = ds.attrs
    # the tiny disk sample is far below 55 degrees: one evaluation cannot reach it
    assert a["calibration_status"] == "not reached" and a["stop_reason"] == "budget"
    assert a["calibrated_friction"] == 0.5 and a["target_value"] == 55.0
    assert a["calibrated_peak_friction_angle"] == pytest.approx(float(ds.peak_friction_angle[0]))
    assert 10 < a["calibrated_peak_friction_angle"] < 40
    assert a["evaluations_run"] == 1 and a["evaluations_cached"] == 0
    assert np.isfinite(a["cbr"]) and a["cbr"] > 0
    assert ds.cbr_piston_pressure.size == ds.cbr_penetration.size > 2
    status = dict(zip(ds.lab_source.values.tolist(), ds.lab_status.values.tolist(),
                      strict=True))
    assert status["Yunatci and Cetin, Teknik Dergi (scribd copy 642189878)"] == "fail"
    assert set(ds.lab_status.values.tolist()) <= {"pass", "fail", "not checked"}
    for name, var in ds.variables.items():
        assert "units" in var.attrs, name
    for key in ("git_commit", "engine_hash", "config_json", "inputs", "wall_time_s"):
        assert key in a
    assert {e["name"] for e in json.loads(a["inputs"])} == {"biaxial_sample", "cbr_sample",
                                                            "lab"}
    assert files == sorted(files) and len(files) == 2
    assert files[0].startswith("biaxial_friction~0.5_rolling_friction~0_")
    assert files[1].startswith("cbr_friction~0.5_rolling_friction~0_")


def test_second_call_with_the_same_cache_runs_nothing(one_evaluation):
    tmp, first, second, files = one_evaluation
    assert second.attrs["evaluations_run"] == 0 and second.attrs["evaluations_cached"] == 1
    assert str(second.evaluation_origin.values[0]) == "cache"
    assert second.attrs["cbr_origin"] == "cache"
    for key in ("calibrated_friction", "calibrated_peak_friction_angle", "cbr"):
        assert second.attrs[key] == first.attrs[key]
    assert sorted(p.name for p in (tmp / "cache").iterdir()) == files


def test_a_study_run_on_the_same_sample_is_a_seed(one_evaluation, biaxial_sample, cbr_sample,
                                                  tmp_path):
    tmp, first, _, files = one_evaluation
    seed = tmp / "cache" / files[0]  # a biaxial output of this sample at friction 0.5
    out = tmp_path / "seeded.nc"
    assert _calibrate(biaxial_sample, cbr_sample, out, "calibrate.max_evaluations=1",
                      f"calibrate.cache_dir={tmp_path / 'cache'}",
                      f"calibrate.seeds=[{seed}]") == 0
    ds = xr.load_dataset(out)
    origins = ds.evaluation_origin.values.tolist()
    assert origins[0] == "seed" and int(ds.same_sample[0]) == 1
    assert int(ds.evaluation_order[0]) == 0 and int(ds.evaluation_phase[0]) == 1
    # the seed at friction 0.5 is free: the one evaluation of the budget went elsewhere
    assert ds.sizes["evaluation"] == 2 and float(ds.friction[1]) == 1.0
    assert float(ds.peak_friction_angle[0]) == float(first.peak_friction_angle[0])


def test_a_failed_cbr_is_recorded_not_checked(one_evaluation, biaxial_sample, cbr_sample,
                                              tmp_path, monkeypatch):
    """A CBR test stopped by an engine guard (measured: the tiny clumped CBR sample at
    friction 1, rolling friction 0.035, an overlap of half a radius) leaves the calibration
    standing: its CBR rows are not checked, with the error; the failure is cached."""
    from gcrflow.engine import SimulationError
    from gcrflow.engine.guards import OVERLAP
    from gcrflow.lab import cbr as cbr_module

    def blow_up(*args, **kwargs):
        raise SimulationError(OVERLAP, 7, -1, "particle 18: overlap 0.5 of its radius")

    monkeypatch.setattr(cbr_module, "cbr", blow_up)
    tmp, *_ = one_evaluation
    cache = tmp_path / "cache"
    for name in (tmp / "cache").iterdir():  # the biaxial evaluation from the module's cache
        if name.name.startswith("biaxial_"):
            cache.mkdir(exist_ok=True)
            (cache / name.name).write_bytes(name.read_bytes())
    out = tmp_path / "cal.nc"
    assert _calibrate(biaxial_sample, cbr_sample, out, "calibrate.max_evaluations=1",
                      f"calibrate.cache_dir={cache}") == 0
    ds = xr.load_dataset(out)
    assert ds.attrs["evaluations_run"] == 0 and math.isnan(ds.attrs["cbr"])
    assert "overlap exceeded" in ds.attrs["cbr_error"] and ds.sizes["cbr_step"] == 0
    cbr_rows = ds.lab_quantity.values == "cbr"
    assert cbr_rows.sum() == 2 and set(ds.lab_status.values[cbr_rows]) == {"not checked"}
    assert all("the CBR test failed" in n for n in ds.lab_note.values[cbr_rows])
    failed = [p for p in cache.iterdir() if p.name.startswith("cbr_")]
    assert len(failed) == 1
    with xr.open_dataset(failed[0]) as f:
        assert f.attrs["status"] == "failed"


@pytest.mark.slow
def test_a_small_real_calibration_reaches_a_reachable_target(biaxial_sample, cbr_sample,
                                                             tmp_path):
    """Three evaluations at most, towards a target below the angle at friction 0.5 of the
    tiny sample (measured: 23.3 deg when sheared to 5 %): down in friction, then the secant
    inside the bracket."""
    lab = tmp_path / "lab.csv"
    lab.write_text("quantity,value,tolerance,kind,units,material,source\n"
                   "peak_friction_angle,15,3,point,degree,test,tiny test target\n")
    out = tmp_path / "cal.nc"
    assert _calibrate(biaxial_sample, cbr_sample, out, "biaxial.max_strain=0.03",
                      "calibrate.max_evaluations=3", "calibrate.tolerance=1.5",
                      "calibrate.friction_min=0.1", f"calibrate.lab={lab}",
                      f"calibrate.cache_dir={tmp_path / 'cache'}") == 0
    ds = xr.load_dataset(out)
    phi = ds.peak_friction_angle.values
    assert ds.attrs["search_evaluations"] <= 3
    if ds.attrs["calibration_status"] == "reached":
        assert abs(ds.attrs["calibrated_peak_friction_angle"] - 15) <= 1.5
    else:  # never a pretended pass: the best value and the reason
        assert ds.attrs["stop_reason"] in ("budget", "lower_bound", "resolution")
    assert float(ds.friction[0]) == 0.5 and phi[0] > 16.5  # started above the target
    assert (ds.friction.values < 0.5).any()  # and went down in friction only
    assert (ds.rolling_friction.values == 0).all()


# --------------------------------------------------------------------------------------------
# bad input: one line naming the culprit, exit 2, no output (checked before any evaluation)
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("overrides,message", [
    (["calibrate.friction_min=0.8", "calibrate.friction_max=0.5"],
     "calibrate.friction_min = 0.8: must be < calibrate.friction_max = 0.5"),
    (["contact.rolling_friction=0.2", "calibrate.rolling_friction_max=0.1"],
     "calibrate.rolling_friction_max = 0.1: must be >= contact.rolling_friction = 0.2"),
    (["calibrate.target=residual_friction_angle", "calibrate.lab=LAB"],
     "no 'point' row with quantity 'residual_friction_angle'"),
    (["calibrate.lab=/nonexistent/lab.csv"], "calibrate.lab = '/nonexistent/lab.csv'"),
    (["calibrate.seeds=[/nonexistent/b.nc]"], "calibrate.seeds[0] = /nonexistent/b.nc: no such"),
    (["calibrate.max_evaluations=0"], "calibrate.max_evaluations = 0: must be >= 1"),
])
def test_bad_input_is_refused(biaxial_sample, cbr_sample, tmp_path, capsys, overrides,
                              message):
    lab = tmp_path / "lab.csv"
    lab.write_text("quantity,value,tolerance,kind,units,material,source\n"
                   "peak_friction_angle,55,6,point,degree,gravel,A\n")
    out = tmp_path / "cal.nc"
    overrides = [o.replace("LAB", str(lab)) for o in overrides]
    assert _calibrate(biaxial_sample, cbr_sample, out, *overrides,
                      f"calibrate.cache_dir={tmp_path / 'cache'}") == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1, err
    assert not out.exists() and not (tmp_path / "cache").exists()


def test_a_sample_that_is_not_prepared_is_refused(biaxial_sample, cbr_sample, tmp_path,
                                                  capsys):
    out = tmp_path / "cal.nc"
    assert _calibrate(cbr_sample, cbr_sample, out) == 2  # a CBR sample as the biaxial one
    assert "this test needs a sample prepared with sample.geometry=biaxial" in (
        capsys.readouterr().err)
    demo = tmp_path / "demo.nc"
    assert cli.main(["-q", "demo", "--particles", "20", "--steps", "10", "--out",
                     str(demo)]) == 0
    assert _calibrate(biaxial_sample, str(demo), out) == 2
    assert "not a prepared sample" in capsys.readouterr().err
    assert not out.exists()


# --------------------------------------------------------------------------------------------
# the report section and the workflow rule
# --------------------------------------------------------------------------------------------


def test_report_section(one_evaluation):
    from gcrflow.report.calibration import calibration_section

    _, ds, _, _ = one_evaluation
    section = calibration_section(ds, "calibration.nc")
    c = section.context
    assert not c["failed"] and not c["reached"]
    assert [r["status"] for r in c["lab"]][:4] == list(ds.lab_status.values[:4])
    assert len(c["path"]) == 1 and c["path"][0]["origin"] == "run"
    assert set(section.figures) == {"calibration_path"}
    assert calibration_section(None).context is None
    failed = xr.Dataset(attrs={"status": "failed", "failed_stage": "calibrate",
                               "error": "calibrate: boom"})
    assert calibration_section(failed).context["error"] == "calibrate: boom"


def _dry_run(*config: str) -> str:
    proc = subprocess.run([sys.executable, "-m", "snakemake", "-s", str(ROOT / "Snakefile"),
                           "-n", "-p", "--cores", "1", *config], capture_output=True,
                          text=True, timeout=300, check=False, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout


def test_workflow_calibrates_the_paper_study_only(tmp_path):
    paper = _dry_run("-d", str(tmp_path / "p"), "--config", "study={name: paper}")
    assert "rule calibrate:" in paper and "results/paper/calibration.nc" in paper
    command = next(line for line in paper.splitlines() if " calibrate " in line
                   and "python -m gcrflow calibrate" in line)
    assert "bs_ratio~6.0_friction~0.5" in command and "calibrate.seeds=[" in command
    assert "--calibration results/paper/calibration.nc" in paper
    quick = _dry_run("-d", str(tmp_path / "q"))
    assert "rule calibrate:" not in quick


#: a study of two runs differing in friction only (BS 6 in the 30 x 60 mm test specimen)
CAL_TABLE = ("base_diameter\tbs_ratio\tfriction\treplicate\tbiaxial:sample.width"
             "\tbiaxial:sample.height\tcbr:sample.width\tcbr:sample.height"
             "\tprep.target_porosity\n"
             "0.0025\t6\t0.5\t0\t0.03\t0.06\t0.06\t0.046\t0.21\n"
             "0.0025\t6\t0.3\t0\t0.03\t0.06\t0.06\t0.046\t0.21\n")


@pytest.mark.slow
def test_the_calibrate_rule_end_to_end(tmp_path):
    """The workflow with its calibrate job (measured: 4 min on one busy core): the friction
    0.5 run's biaxial test is a seed on the calibration sample; the 0.3 run's 15 mm
    aggregates do not fit its 30 mm specimen (its clumps fail, its seed is skipped as a failed
    run); the report shows the Calibration section."""
    (tmp_path / "study_cal.tsv").write_text(CAL_TABLE)
    overlay = tmp_path / "cal.yaml"
    overlay.write_text(f"study:\n  name: cal\n  table: {tmp_path / 'study_cal.tsv'}\n"
                       "  confining: [100000.0]\nbiaxial:\n  max_strain: 0.02\n"
                       "cbr:\n  piston_width: 0.02\n  max_penetration: 0.006\n"
                       "calibrate:\n  max_evaluations: 2\n")
    proc = subprocess.run([sys.executable, "-m", "snakemake", "-s", str(ROOT / "Snakefile"),
                           "-d", str(tmp_path), "--cores", "2", "--configfile", str(overlay)],
                          capture_output=True, text=True, timeout=3000, check=False)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    ds = xr.load_dataset(tmp_path / "results" / "cal" / "calibration.nc")
    assert ds.attrs.get("status") != "failed", ds.attrs.get("error")
    seeds = ds.evaluation_origin.values == "seed"
    assert seeds.sum() == 1 and int(ds.same_sample.values[seeds][0]) == 1
    assert float(ds.friction.values[seeds][0]) == 0.5
    assert "a failed run" in ds.attrs["skipped_seeds"]
    assert 1 <= ds.attrs["search_evaluations"] <= 2
    assert list((tmp_path / "results" / "cal" / "calibration_cache").glob("biaxial_*.nc"))
    html = next((tmp_path / "reports").glob("*.html")).read_text()
    assert 'id="calibration"' in html and "Predicted against measured" in html
