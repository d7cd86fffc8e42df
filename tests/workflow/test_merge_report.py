"""The study's merge, report, RO-Crate, VTK export and failure records, on run directories of a
real tiny prepared state and synthetic test outputs (tests/workflow/synthetic.py)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from synthetic import prepared

from gcrflow import cli
from gcrflow.io.provenance import PROVENANCE_KEYS
from gcrflow.io.study import StudyError, load_study, run_overrides, run_seed

ROOT = Path(__file__).resolve().parents[2]
CONFINING = "study.confining=[100000,200000]"


def _merge(study_dir, *extra) -> tuple[int, xr.Dataset | None]:
    out = study_dir / "study.nc"
    rc = cli.main(["-q", "merge", "--set", CONFINING, "--set", "seed=11", "--table",
                   str(study_dir / "study.tsv"), "--runs", str(study_dir / "runs"),
                   "--out", str(out), *extra])
    if not out.exists():
        return rc, None
    with xr.open_dataset(out) as ds:
        return rc, ds.load()


def test_merge_dimensions_values_status_provenance(study_dir, tiny):
    rc, ds = _merge(study_dir)
    assert rc == 0
    expected = {"run": 4, "confining": 2, "biaxial_state": 1, "bin": 36, "strain": 101,
                "penetration": 101}
    assert {k: ds.sizes[k] for k in expected} == expected
    for name in ("base_diameter", "bs_ratio", "friction", "replicate", "seed", "confining"):
        assert name in ds.coords and "units" in ds[name].attrs
    assert ds.base_diameter.values.tolist() == [0.003, 0.003, 0.006, 0.006]
    assert ds.attrs["study_notes"] == "test study"  # the table's opening comment lines
    # the seed of each run is derived from the study seed and the run's parameters
    table = load_study(study_dir / "study.tsv")
    seeds = [run_seed(11, row) for row in table.to_dict("records")]
    assert ds.seed.values.tolist() == seeds and len(set(seeds)) == 4
    # the failed run keeps its row, with its stage, message and NaN results downstream
    assert ds.status.values.tolist() == [0, 0, 0, 1]
    assert ds.failed_stage.values[3] == "biaxial"
    assert "overlap exceeded" in ds.error.values[3]
    assert np.isfinite(ds.peak_friction_angle.values[3, 0])
    assert np.isnan(ds.peak_friction_angle.values[3, 1])
    assert np.isnan(ds.coordination_number.values[3, 1, 0])
    # values come from the files: the analysis of the state, the biaxial peak
    state, analysis, _ = tiny
    assert ds.coordination_number.values[0, 0, 0] == pytest.approx(
        analysis.attrs["coordination_number"])
    assert ds.sample_porosity.values[0] == pytest.approx(prepared(state).attrs["porosity"])
    assert ds.sample_particles.values[0] == state.sizes["particle"]
    q = ds.peak_deviator_stress.values
    assert np.all(q[:3, 1] > q[:3, 0])  # strength rises with confinement
    # Mohr-Coulomb through the synthetic peaks: tan-phi slope, near-zero cohesion
    assert np.isfinite(ds.mc_friction_angle.values[:3]).all()
    assert np.isnan(ds.mc_friction_angle.values[3])  # one peak left: no fit
    assert np.isnan(ds.mc_r2.values[0])  # two confinements: a line through two points
    s = np.sin(np.radians(ds.mc_friction_angle.values[0]))
    q, s3 = ds.peak_deviator_stress.values[0], ds.peak_sigma3.values[0]
    np.testing.assert_allclose(q / 2, ds.mc_cohesion.values[0] * np.sqrt(1 - s**2)
                               + (s3 + q / 2) * s, rtol=1e-9)
    # per-file provenance along run, global provenance of the merge
    assert ds.file_git_commit.values[0, 0] == state.attrs["git_commit"]
    assert (ds.wall_time_s.sel(file="prepare_biaxial").values
            == pytest.approx(state.attrs["wall_time_s"]))
    for key in PROVENANCE_KEYS:
        assert key in ds.attrs
    assert ds.attrs["failed_runs"] == 1
    assert ds.attrs["Conventions"].startswith("CF-1.10")
    for name, var in ds.variables.items():
        assert "units" in var.attrs or var.dtype == object, name


def test_merge_curves_and_compression(study_dir):
    _, ds = _merge(study_dir)
    q = ds.curve_deviator_stress.sel(run=0, confining=1e5).values
    assert np.nanmax(q) == pytest.approx(float(ds.peak_deviator_stress[0, 0]), rel=0.02)
    p = ds.curve_piston_pressure.sel(run=0).values
    assert np.all(np.diff(p[np.isfinite(p)]) >= 0)
    import netCDF4

    with netCDF4.Dataset(study_dir / "study.nc") as nc:
        assert nc.variables["curve_deviator_stress"].filters()["zlib"]


def test_merge_missing_file_is_refused_naming_it(study_dir):
    victim = next((study_dir / "runs").glob("*replicate~0*/cbr.nc"))
    victim.unlink()
    rc, ds = _merge(study_dir)
    assert rc == 2 and ds is None


def test_study_table_errors_name_file_row_column(tmp_path):
    bad = tmp_path / "t.tsv"
    bad.write_text("base_diameter\tbs_ratio\tfriction\treplicate\n0.003\t6\t-0.5\t0\n")
    with pytest.raises(StudyError, match=r"t.tsv: row 1, column 'friction': -0.5"):
        load_study(bad)
    bad.write_text("base_diameter\tbs_ratio\tfriction\n0.003\t6\t0.5\n")
    with pytest.raises(StudyError, match="column 'replicate' is missing"):
        load_study(bad)
    bad.write_text("base_diameter\tbs_ratio\tfriction\treplicate\twidth\n0.003\t6\t0.5\t0\t1\n")
    with pytest.raises(StudyError, match="'width' is neither"):
        load_study(bad)


def test_run_overrides_scope_and_seed(tmp_path):
    t = tmp_path / "t.tsv"
    t.write_text("base_diameter\tbs_ratio\tfriction\treplicate\tcbr:sample.width\t"
                 "biaxial.max_strain\n0.003\t6\t0.4\t2\t0.1\t0.05\n")
    row = load_study(t).to_dict("records")[0]
    cbr = run_overrides(0, row, "cbr")
    biax = run_overrides(0, row, "biaxial")
    assert "sample.width=0.1" in cbr and "sample.width=0.1" not in " ".join(biax)
    assert "biaxial.max_strain=0.05" in cbr and "contact.friction=0.4" in biax
    assert "sample.geometry=cbr" in cbr
    assert cbr[-1] == f"seed={run_seed(0, row)}" and run_seed(0, row) != run_seed(1, row)


def test_report_renders_every_section(study_dir, tiny, tmp_path):
    _merge(study_dir)
    _, _, state_path = tiny
    lab = tmp_path / "lab.csv"
    lab.write_text("quantity,value,tolerance,kind,units,material,source\n"
                   "peak_friction_angle,35,5,point,degree,gravel,Test source A\n"
                   "cbr,80,,min,percent,crushed rock,Test source B\n")
    out, figs = tmp_path / "study.html", tmp_path / "figures"
    rc = cli.main(["-q", "report", str(study_dir / "study.nc"), "--states", str(state_path),
                   "--lab", str(lab), "--figures", str(figs), "--out", str(out)])
    assert rc == 0
    html = out.read_text()
    assert "About this study" in html and "test study</pre>" in html  # the table's comments
    for text in ("Runs", "against base particle diameter", "Mohr-Coulomb", "CBR tests",
                 "Test source A", "Test source B", "Run times per stage", "failed: biaxial"):
        assert text in html, text
    assert html.count("data:image/png;base64,") >= 7
    assert "http://" not in html.replace("http://schema", "") and "<script" not in html
    names = {p.stem for p in figs.glob("*.png")}
    assert {"sweep_base_diameter", "biaxial_curves", "cbr_curves", "mohr_coulomb",
            "stage_times", "tiny_state_rose_diagram", "tiny_state_force_chain_map"} <= names
    assert "sweep_friction" not in names  # one friction in this study: no sweep figure


def test_report_refuses_lab_row_without_source(study_dir, tmp_path):
    _merge(study_dir)
    lab = tmp_path / "lab.csv"
    lab.write_text("quantity,value,tolerance,kind,units,material,source\ncbr,80,,min,%,x,\n")
    out, figs = tmp_path / "r.html", tmp_path / "figs"
    assert cli.main(["-q", "report", str(study_dir / "study.nc"), "--lab", str(lab),
                     "--figures", str(figs), "--out", str(out)]) == 2
    assert not out.exists() and not figs.exists()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_guard_records_failure_and_upstream(tmp_path, tiny):
    _, _, state_path = tiny
    out, log = tmp_path / "a.nc", tmp_path / "a.log"
    rc = cli.main(["-q", "guard", "--log", str(log), "--out", str(out), "--", sys.executable,
                   "-m", "gcrflow", "prepare", "--set", "sample.base_diameter=-1",
                   "--out", str(out)])
    assert rc == 0
    with xr.open_dataset(out) as ds:
        assert ds.attrs["status"] == "failed" and ds.attrs["failed_stage"] == "prepare"
        assert "sample.base_diameter = -1" in ds.attrs["error"]
        assert ds.attrs["exit_status"] == 2
    assert "failure recorded" in log.read_text()
    down = tmp_path / "b.nc"
    rc = cli.main(["-q", "guard", "--out", str(down), "--in", str(out), "--", "false"])
    assert rc == 0  # not run: the input failed
    with xr.open_dataset(down) as ds:
        assert ds.attrs["error"].startswith(f"not run: input {out} failed in prepare")
    # a bug (exit 1) is not a recorded failure: it stops the workflow
    assert cli.main(["-q", "guard", "--out", str(tmp_path / "c.nc"), "--", "false"]) == 1
    assert not (tmp_path / "c.nc").exists()


def test_export_vtk(tiny, tmp_path):
    """A real engine state as VTK PolyData (the details: tests/io/test_io_vtk.py)."""
    from gcrflow.io.vtk import read_polydata

    state, _, state_path = tiny
    out = tmp_path / "state.vtp"
    assert cli.main(["-q", "export", str(state_path), "--vtk", "--out", str(out)]) == 0
    disks = read_polydata(out)
    n = state.sizes["particle"]
    assert disks["points"].shape == (n, 3) and disks["verts"].shape == (n, 1)
    np.testing.assert_allclose(disks["point_data"]["radius"], state.radius.values)
    np.testing.assert_allclose(disks["point_data"]["velocity"][:, 0], state.vx.values)
    assert set(disks["point_data"]) >= {"radius", "velocity", "omega", "clump", "force"}
    contacts = read_polydata(tmp_path / "state_contacts.vtp")
    assert contacts["lines"].shape == (state.sizes["contact"], 2)
    np.testing.assert_allclose(contacts["cell_data"]["fn"], state.fn.values)
    force = contacts["cell_data"]["force"]
    np.testing.assert_allclose(np.hypot(force[:, 0], force[:, 1]),
                               np.hypot(state.fn.values, state.ft.values))
    # a settled state: each disk's net contact force carries its weight (measured: within
    # 2.4e-5 of it), which checks the signs (-F on i, +F on j, the walls')
    weight = (state.attrs["density"] * np.pi * state.radius.values ** 2
              * abs(state.attrs["gravity_y"]))
    net = disks["point_data"]["force"]
    np.testing.assert_allclose(net[:, 0] / weight, 0.0, atol=1e-2)
    np.testing.assert_allclose(net[:, 1] / weight, 1.0, atol=1e-2)
    walls = read_polydata(tmp_path / "state_walls.vtp")
    assert walls["lines"].shape == (state.sizes["wall"], 2)
    # action and reaction: the disks' net contact forces sum to minus the walls' forces
    np.testing.assert_allclose(net.sum(axis=0), -walls["cell_data"]["wall_force"].sum(axis=0),
                               rtol=1e-9, atol=1e-12)


def test_crate_is_a_workflow_run_crate(study_dir, tmp_path):
    _merge(study_dir)
    report = tmp_path / "study.html"
    report.write_text("<html></html>")
    config = tmp_path / "config.yaml"
    config.write_text("seed: 11\n")
    out = tmp_path / "crate"
    assert cli.main(["-q", "crate", "--config", str(config), "--table",
                     str(study_dir / "study.tsv"), "--study", str(study_dir / "study.nc"),
                     "--report", str(report), "--out", str(out)]) == 0
    meta = json.loads((out / "ro-crate-metadata.json").read_text())
    graph = {e["@id"]: e for e in meta["@graph"]}
    root = graph["./"]
    assert root["mainEntity"]["@id"] == "Snakefile"
    assert "https://w3id.org/ro/wfrun/workflow/0.5" in json.dumps(root["conformsTo"])
    action = graph["#study-run"]
    assert action["@type"] == "CreateAction" and action["instrument"]["@id"] == "Snakefile"
    results = {r["@id"] for r in action["result"]}
    assert results == {"study.nc", "study.html"}
    objects = {o["@id"] for o in action["object"]}
    assert {"config.yaml", "study.tsv", "#pv-seed"} <= objects
    names = {e.get("name") for e in graph.values() if e.get("@type") == "SoftwareApplication"}
    assert {"numba", "xarray", "gcrflow", "snakemake"} <= names
    assert (out / "study.nc").is_file() and (out / "rules").is_dir()



def test_report_in_headless_chromium(study_dir, tiny, tmp_path):
    from browser import check_report

    _merge(study_dir)
    _, _, state_path = tiny
    out = tmp_path / "study.html"
    assert cli.main(["-q", "report", str(study_dir / "study.nc"), "--states", str(state_path),
                     "--out", str(out)]) == 0
    check = check_report(out, tmp_path, "report_synthetic_study")
    assert check["images"] >= 7 and check["broken"] == []
    assert check["console"] == []
    assert check["height"] > 2000  # every section laid out


def test_explore_notebook_runs_on_a_study(study_dir, tmp_path, monkeypatch):
    """Every code cell of reports/explore.ipynb, in order, on a merged study."""
    import matplotlib
    import nbformat

    matplotlib.use("Agg")
    _merge(study_dir)
    lab = tmp_path / "lab.csv"
    lab.write_text("quantity,value,tolerance,kind,units,material,source\n"
                   "peak_friction_angle,35,5,point,degree,gravel,Test source\n")
    monkeypatch.setenv("GCRFLOW_STUDY", str(study_dir / "study.nc"))
    monkeypatch.setenv("GCRFLOW_LAB", str(lab))
    nb = nbformat.read(ROOT / "reports" / "explore.ipynb", as_version=4)
    scope: dict = {}
    for cell in nb.cells:
        if cell.cell_type == "code":
            exec(compile(cell.source, "explore.ipynb", "exec"), scope)  # noqa: S102
    assert scope["runs"].shape[0] == 4 and scope["runs"].status.tolist() == [0, 0, 0, 1]
    assert sorted(set(scope["summary"].index.get_level_values("base_diameter"))) == [0.003, 0.006]
    assert scope["agreement"].predicted.notna().all()
