"""The Snakemake workflow: lint, config validation, job counts of the studies, and a tiny study
run end to end (real stages, tiny specimens) whose dataset, provenance and report are checked."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
SNAKEMAKE = [sys.executable, "-m", "snakemake", "-s", str(ROOT / "Snakefile")]


def _snakemake(workdir: Path, *args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([*SNAKEMAKE, "-d", str(workdir), *args], capture_output=True,
                          text=True, timeout=timeout, check=False)


def _job_counts(text: str) -> dict[str, int]:
    table = text.split("Job stats:", 1)[1]
    return {m[1]: int(m[2]) for m in re.finditer(r"^(\w+)\s+(\d+)$", table, re.M)}


def test_lint_is_clean(tmp_path):
    proc = _snakemake(tmp_path, "--lint")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "Lints for" not in proc.stdout + proc.stderr


def expected_job_counts(table: Path, overrides: list[str] | None = None) -> dict[str, int]:
    """The jobs of a study, from its sweep table and the config (``params/config.yaml`` with
    ``overrides``): per run 2 prepare, 2 clumps (if clumped), one biaxial per confinement,
    one cbr, one analyze per saved state analysed; then study_config, merge, report, crate."""
    from gcrflow.config import load_config
    from gcrflow.io.study import clumped, load_study

    study = load_config(None, overrides or [])["study"]
    rows = load_study(table).to_dict("records")
    runs, with_clumps = len(rows), sum(clumped(row) for row in rows)
    n_conf = len(study["confining"])
    counts = {"study_config": 1, "prepare": 2 * runs, "clumps": 2 * with_clumps,
              "biaxial": n_conf * runs, "cbr": runs,
              "analyze": (n_conf * len(study["biaxial_states"]) + len(study["cbr_states"]))
              * runs, "merge": 1, "report": 1, "crate": 1, "all": 1}
    counts = {rule: n for rule, n in counts.items() if n}
    counts["total"] = sum(counts.values())
    return counts


def test_paper_study_dry_run_job_counts(tmp_path):
    proc = _snakemake(tmp_path, "-n", "--cores", "2", "--config", "study={name: paper}")
    assert proc.returncode == 0, proc.stderr
    expected = expected_job_counts(ROOT / "params" / "study_paper.tsv", ["study.name=paper"])
    assert _job_counts(proc.stdout) == expected
    assert expected["clumps"] > 0 and expected["biaxial"] >= 3 * expected["cbr"]


def test_quick_study_is_the_default_target(tmp_path):
    proc = _snakemake(tmp_path, "-n", "--cores", "2")
    assert proc.returncode == 0, proc.stderr
    assert _job_counts(proc.stdout) == expected_job_counts(ROOT / "params" / "study_quick.tsv")


def test_bad_config_is_refused_naming_the_key(tmp_path):
    proc = _snakemake(tmp_path, "-n", "--config", "seed=-3")
    assert proc.returncode != 0
    text = proc.stdout + proc.stderr
    assert "On instance['seed']" in text and "minimum" in text
    proc = _snakemake(tmp_path, "-n", "--config", "study={name: nosuch}")
    assert proc.returncode != 0
    assert "study_nosuch.tsv: no such study table" in proc.stdout + proc.stderr



#: the tiny study: two sizes (one with clumps, one without), one replicate, small specimens
TINY_TABLE = (
    "base_diameter\tbs_ratio\tfriction\treplicate\tbiaxial:sample.width\tbiaxial:sample.height"
    "\tcbr:sample.width\tcbr:sample.height\tprep.target_porosity\n"
    "0.0025\t3\t0.5\t0\t0.03\t0.06\t0.06\t0.046\t0.21\n"
    "0.003\t0\t0.5\t0\t0.03\t0.06\t0.06\t0.046\t0.21\n")
TINY_CONFIG = """study:
  name: tiny
  table: {table}
  confining: [100000.0, 200000.0]
biaxial:
  max_strain: 0.03
cbr:
  piston_width: 0.02
  max_penetration: 0.006
"""


@pytest.mark.slow
def test_tiny_study_end_to_end(tmp_path):
    """The whole workflow on a tiny study: the dataset's dimensions and names, its provenance
    (the checkout's commit), the report in Chromium, the crate; a rerun has nothing to do."""
    import json

    import xarray as xr
    from browser import check_report

    (tmp_path / "study_tiny.tsv").write_text(TINY_TABLE)
    overlay = tmp_path / "tiny.yaml"
    overlay.write_text(TINY_CONFIG.format(table=tmp_path / "study_tiny.tsv"))
    proc = _snakemake(tmp_path, "--cores", "2", "--configfile", str(overlay), timeout=3000)
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-4000:]

    with xr.open_dataset(tmp_path / "results" / "study.nc") as ds:
        ds = ds.load()
    assert ds.sizes["run"] == 2 and ds.sizes["confining"] == 2
    assert ds.base_diameter.values.tolist() == [0.0025, 0.003]
    assert ds.status.values.tolist() == [0, 0], ds.error.values
    for name in ("peak_friction_angle", "peak_deviator_stress", "coordination_number",
                 "fabric_a", "force_a_n", "force_a_t", "cbr", "mc_friction_angle",
                 "contact_normal_pdf", "curve_deviator_stress", "curve_piston_pressure"):
        assert name in ds and np.isfinite(ds[name].values).any(), name
    assert np.isfinite(ds.coarse_fraction.values[0]) and np.isnan(ds.coarse_fraction.values[1])
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True,
                          text=True, check=True).stdout.strip()
    commits = {str(c) for c, s in zip(ds.file_git_commit.values.ravel(),
                                      ds.file_status.values.ravel(), strict=True) if not s}
    commits.discard("")
    assert commits and all(c.removesuffix("-dirty") == head for c in commits)
    assert ds.attrs["git_commit"].removesuffix("-dirty") == head
    config = json.loads(ds.attrs["config_json"])
    assert config["study"] == "tiny" and config["confining"] == [1e5, 2e5]
    # each run's stages ran with its derived seed
    sample = xr.open_dataset(next((tmp_path / "results" / "tiny" / "runs").glob(
        "base_diameter~0.003_*/prepare_biaxial.nc")))
    assert int(sample.attrs["seed"]) == int(ds.seed.values[1])
    assert json.loads(sample.attrs["config_json"])["sample"]["width"] == 0.03
    sample.close()

    report = tmp_path / "reports" / "study.html"
    check = check_report(report, tmp_path, "report_tiny_study")
    assert check["images"] >= 8 and check["broken"] == [] and check["console"] == []
    meta = json.loads((tmp_path / "results" / "crate" / "ro-crate-metadata.json").read_text())
    assert any(e.get("@type") == "CreateAction" for e in meta["@graph"])

    proc = _snakemake(tmp_path, "-n", "--cores", "2", "--configfile", str(overlay))
    assert "Nothing to be done" in proc.stdout + proc.stderr
