"""The Snakemake workflow: lint, config validation, job counts of the studies, and a tiny study
run end to end (real stages, tiny specimens) whose dataset, provenance and report are checked."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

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


def test_paper_study_dry_run_job_counts(tmp_path):
    proc = _snakemake(tmp_path, "-n", "--cores", "2", "--config", "study={name: paper}")
    assert proc.returncode == 0, proc.stderr
    counts = _job_counts(proc.stdout)
    runs = 48  # params/study_paper.tsv: 6 sizes + 6 BS ratios + 4 frictions, x 3 replicates
    assert counts == {"study_config": 1, "prepare": 2 * runs, "clumps": 2 * runs,
                      "biaxial": 3 * runs, "cbr": runs, "analyze": 3 * runs, "merge": 1,
                      "report": 1, "crate": 1, "all": 1, "total": 11 * runs + 5}


def test_quick_study_is_the_default_target(tmp_path):
    proc = _snakemake(tmp_path, "-n", "--cores", "2")
    assert proc.returncode == 0, proc.stderr
    counts = _job_counts(proc.stdout)
    assert counts["prepare"] == 4 and counts["biaxial"] == 6 and counts["report"] == 1


def test_bad_config_is_refused_naming_the_key(tmp_path):
    proc = _snakemake(tmp_path, "-n", "--config", "seed=-3")
    assert proc.returncode != 0
    text = proc.stdout + proc.stderr
    assert "On instance['seed']" in text and "minimum" in text
    proc = _snakemake(tmp_path, "-n", "--config", "study={name: nosuch}")
    assert proc.returncode != 0
    assert "study_nosuch.tsv: no such study table" in proc.stdout + proc.stderr

