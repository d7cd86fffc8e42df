"""Fixtures of the workflow tests: one tiny real prepared state, shared by the session, and
study run directories built around it (``synthetic.py``)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

import synthetic  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def tiny(tmp_path_factory):
    """(state dataset, its analysis, its file): a real ``gcrflow prepare`` output."""
    return synthetic.tiny_state(tmp_path_factory.mktemp("tiny"))


@pytest.fixture()
def study_dir(tmp_path, tiny):
    """A study of 4 runs (2 sizes x 2 replicates, the last failed in its biaxial test at
    200 kPa) under ``tmp_path/runs``, its table at ``tmp_path/study.tsv``."""
    from gcrflow.io.study import load_study, run_id

    table = tmp_path / "study.tsv"
    table.write_text("# test study\nbase_diameter\tbs_ratio\tfriction\treplicate\n"
                     "0.003\t6\t0.5\t0\n0.003\t6\t0.5\t1\n0.006\t6\t0.5\t0\n"
                     "0.006\t6\t0.5\t1\n")
    state, analysis, _ = tiny
    rows = load_study(table).to_dict("records")
    for k, row in enumerate(rows):
        synthetic.write_run(tmp_path / "runs" / run_id(row), state, analysis,
                            [1e5, 2e5], ["peak"], ["2.54mm"], phi=30.0 + 3 * k,
                            fail="biaxial_200000" if k == 3 else None)
    return tmp_path
