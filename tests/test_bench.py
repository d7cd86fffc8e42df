"""Smoke test of the benchmark harness (``gcrflow bench``, ``gcrflow.bench``) on a tiny size.

No timing is asserted: only that every piece runs, the JSON has its fields, LAMMPS (when
installed) agrees with the engine, and bad options give one error line and exit status 2.
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from gcrflow import bench, cli

HAVE_LMP = shutil.which("lmp") is not None
TINY = 300


def test_sizes_and_tolerances():
    assert bench.parse_sizes("5000, 22_500,360000:200", 1000) == [
        (5000, 1000), (22500, 1000), (360000, 200)]
    for bad in ("", "abc", "100", "5000:0"):
        with pytest.raises(ValueError):
            bench.parse_sizes(bad, 10)
    assert bench.tolerances(200) == dict(stress=1e-10, grazing=1e-9)
    assert bench.tolerances(50)["stress"] == 1e-10
    assert bench.tolerances(400)["stress"] == pytest.approx(1e-9)


def test_lammps_log_parser():
    text = "\n".join([
        "  1 by 2 by 1 MPI processor grid",
        "Per MPI rank memory allocation (min/avg/max) = 5.5 | 5.75 | 6 Mbytes",
        "   Step   Atoms   c_pvir[1]   c_pvir[2]   c_pvir[4]   c_csum",
        "       0     300         1.5           2        0.25      600",
        "      10     300         1.0           3        0.5       598",
        "Loop time of 0.125 on 2 procs for 10 steps with 300 atoms",
        "Pair    | 0.05       | 0.06       | 0.07       |   1.0 | 48.00",
        "Other   |            | 0.01       |            |       |  8.00",
        "Neighbor list builds = 3",
    ])
    out = bench.parse_lammps_log(text)
    assert out["loop_time"] == 0.125 and out["procs"] == 2 and out["grid_ranks"] == 2
    assert out["sections"] == {"Pair": 0.06, "Other": 0.01}  # the average column
    assert out["memory_mb_per_rank"] == 5.75 and out["neighbor_builds"] == 3
    assert out["pressure"] == [[1.0, 0.5], [0.5, 3.0]] and out["contacts"] == 299


def test_variant_scenes_keep_the_disks():
    scene, dt = bench.benchmark_state(TINY)
    assert dt > 0 and scene.periodic == (True, True)
    ordered = bench.cell_sorted(scene)
    assert sorted(ordered.radius.tolist()) == sorted(scene.radius.tolist())
    full = bench.everything_scene(scene)
    assert full.count == scene.count and full.clump_count >= 1 and full.bonds.count >= 1
    assert full.walls.count == 2 and full.periodic == (True, False)
    mat = full.material
    assert mat.rolling_friction > 0 and mat.damping_ratio > 0 and mat.local_damping > 0


def test_bench_command_runs_and_writes_json(tmp_path, capsys):
    out = tmp_path / "results.json"
    skip = "startup,memory,specialize,full,order" + ("" if HAVE_LMP else ",lammps")
    code = cli.main(["-q", "bench", "--sizes", f"{TINY}:20", "--threads", "1",
                     "--repeats", "1", "--skip", skip, "--max-wait", "0",
                     "--workdir", str(tmp_path / "work"), "--out", str(out)])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "| disks | steps | cores |" in captured.out
    res = json.loads(out.read_text())
    assert res["statistic"] == "median" and res["machine"]["nproc"] >= 1
    (entry,) = res["sizes"]
    assert entry["n"] == TINY and entry["steps"] == 20
    g = entry["gcrflow"]["1"]
    assert g["rate"] > 0 and len(g["all"]) == 1 and "load1" in g["loads"][0]
    assert (tmp_path / "work" / f"n{TINY}" / "scene.nc").exists()
    if HAVE_LMP:
        lam = entry["lammps"]["1"]
        assert lam["rate"] > 0 and lam["contacts"] > 0
        assert entry["agreement"]["1"]["ok"]
        assert entry["ratio"]["1"] == pytest.approx(g["rate"] / lam["rate"])
        assert (tmp_path / "work" / f"n{TINY}" / "data.lmp").exists()


@pytest.mark.parametrize("argv, message", [
    (["--sizes", "5000:x"], "--sizes: expected N or N:STEPS"),
    (["--threads", "0"], "--threads: 0 is outside"),
    (["--threads", "a"], "--threads: expected integers"),
    (["--skip", "nothing"], "--skip: unknown 'nothing'"),
    (["--repeats", "0"], "must be >= 1"),
])
def test_bad_options_are_one_error_line(argv, message, capsys):
    assert cli.main(["bench", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("gcrflow: error: ") and message in err[0]


def test_stress_difference_uses_lammps_xy_as_sigma_yx():
    s = np.array([[1.0, 9.0], [0.5, 2.0]])
    p = np.array([[1.0, 0.5], [0.5, 2.0]])
    assert bench.stress_difference(s, p) == 0.0


def test_rate_sensitivity_script_pairs_each_change_cell_by_cell(tmp_path):
    """benchmarks/rate_sensitivity.py on a tiny sample given twice: one row per change, one
    column per strain cell and one for the peak, every run's in the JSON lines; a bad
    --compare exits 2."""
    import subprocess
    import sys
    from pathlib import Path

    from reliability.scenes import TINY  # the reliability tests' 20-disk sample

    from gcrflow.config import load_config
    from gcrflow.io.scene import write_dataset
    from gcrflow.sample.prepare import prepare

    script = Path(__file__).resolve().parents[1] / "benchmarks" / "rate_sensitivity.py"
    sample = tmp_path / "sample.nc"
    write_dataset(prepare(load_config(None, TINY)), sample)
    runs = tmp_path / "runs.jsonl"
    proc = subprocess.run([sys.executable, str(script), str(sample), str(sample),
                           "--compare", "half_dt=biaxial.dt_factor=0.15",
                           "--compare", "soft=contact.kn=1e7,biaxial.dt_factor=0.2",
                           "--max-strain", "0.005", "--jsonl", str(runs)],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    rows = [line for line in proc.stdout.splitlines() if line.startswith("| ")]
    assert rows[0] == "| change | 0.125 % | 0.375 % | peak (0.5 % mean) |"
    assert rows[1].startswith("| half_dt (biaxial.dt_factor=0.15) | ")
    assert rows[2].startswith("| soft (contact.kn=1e7,biaxial.dt_factor=0.2) | ")
    assert all(row.count(" +- ") == 3 for row in rows[1:])
    logged = [json.loads(line) for line in runs.read_text().splitlines()]
    assert len(logged) == 2 and logged[0]["base"] == logged[1]["base"]  # same sample, seed
    assert len(logged[0]["half_dt"]) == 3 and logged[0]["soft"] != logged[0]["base"]
    bad = subprocess.run([sys.executable, str(script), str(sample), "--compare", "x=y"],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "--compare 'x=y'" in bad.stderr


def test_material_design_script_runs_the_grid_and_fits_a_surface(tmp_path):
    """benchmarks/material_design.py on the 20-disk sample: every design point tested once
    on the seed's sample, a rerun runs nothing, and the fit reads them all."""
    import subprocess
    import sys
    from pathlib import Path

    import xarray as xr
    from reliability.scenes import TINY

    script = Path(__file__).resolve().parents[1] / "benchmarks" / "material_design.py"
    design = tmp_path / "design.tsv"
    design.write_text("friction\trolling_friction\tconfining\tkn\n"
                      "0.3\t0.0\t100000\t1e8\n0.6\t0.0\t100000\t1e8\n0.3\t0.3\t100000\t1e8\n")
    sets = [*TINY, "biaxial.max_strain=0.005", "calibrate.friction_min=0.3",
            "calibrate.friction_max=0.6", "calibrate.rolling_friction_max=0.3"]
    argv = [sys.executable, str(script), "--design", str(design), "--seeds", "1",
            "--dir", str(tmp_path / "d"), "--no-clumps", "--fit", str(tmp_path / "fit.nc"),
            *[x for kv in sets for x in ("--set", kv)]]
    proc = subprocess.run(argv, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    tests = sorted((tmp_path / "d").glob("b_s*.nc"))
    assert len(tests) == 3
    stamps = [t.stat().st_mtime_ns for t in tests]
    again = subprocess.run(argv, capture_output=True, text=True)
    assert again.returncode == 0 and [t.stat().st_mtime_ns for t in tests] == stamps
    with xr.open_dataset(tmp_path / "fit.nc") as fit:
        assert fit.sizes["test"] == 3
        assert 0.3 <= fit.attrs["calibrated_friction"] <= 0.6
        assert 0.0 <= fit.attrs["calibrated_rolling_friction"] <= 0.3
        angles = fit["test_peak_friction_angle"].values
        assert np.all(np.isfinite(angles)) and np.ptp(angles) > 0
    # the tables and the dataset of the same tests (benchmarks/material_report.py)
    report = script.with_name("material_report.py")
    md, nc = tmp_path / "m.md", tmp_path / "m.nc"
    proc = subprocess.run([sys.executable, str(report), str(tmp_path / "d"), "--nc", str(nc),
                           "--md", str(md)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    rows = [line for line in md.read_text().splitlines() if line.startswith("| 0.")]
    assert len(rows) == 3 and all(" | 1 | " in row for row in rows)  # one seed per point
    with xr.open_dataset(nc) as ds:
        assert ds.sizes["biaxial_test"] == 3
        np.testing.assert_allclose(np.sort(ds["biaxial_peak_friction_angle"].values),
                                   np.sort(angles))
    empty = subprocess.run([sys.executable, str(report), str(tmp_path), "--nc", str(nc),
                            "--md", str(md)], capture_output=True, text=True)
    assert empty.returncode == 2 and "no biaxial" in empty.stderr


def test_stage_speed_script_times_the_stage_against_one_run(tmp_path):
    """benchmarks/stage_speed.py on the reliability tests' tiny sample: one row per thread
    count, whose rates are the particle-steps over the two measured times and whose ratio is
    their quotient; the profile's parts add up to its total; the JSON keeps the rows."""
    import subprocess
    import sys
    from pathlib import Path

    import xarray as xr
    from reliability.scenes import TINY

    from gcrflow.config import load_config
    from gcrflow.io.scene import write_dataset
    from gcrflow.sample.prepare import prepare

    script = Path(__file__).resolve().parents[1] / "benchmarks" / "stage_speed.py"
    sample = tmp_path / "sample.nc"
    write_dataset(prepare(load_config(None, TINY)), sample)
    out = tmp_path / "speed.json"
    proc = subprocess.run([sys.executable, str(script), "biaxial", str(sample), "--threads", "1",
                           "--repeats", "1", "--profile", "--json", str(out),
                           *(f"--set={o}" for o in TINY), "--set", "biaxial.max_strain=0.002"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    record = json.loads(out.read_text())
    (row,) = record["rows"]
    with xr.open_dataset(sample) as ds:
        disks = ds.sizes["particle"] if "particle" in ds.sizes else ds["radius"].size
    assert row["particles"] == disks and row["steps"] > 0
    work = row["particles"] * row["steps"] / 1e6
    assert row["stage_mps"] == pytest.approx(work / row["stage_s"])
    assert row["ratio"] == pytest.approx(row["run_s"] / row["stage_s"])
    parts = record["profile"]
    assert sum(v for k, v in parts.items() if k != "total") == pytest.approx(parts["total"])
    assert parts["engine loop"] > 0
    assert f"| 1 | {disks} |" in proc.stdout
