"""Tiny prepared samples for the laboratory tests (a few hundred disks, built once per
session through `gcrflow prepare`, about 20 s each on one core)."""

from __future__ import annotations

import pytest
from lab_helpers import BIAXIAL_SAMPLE, CBR_SAMPLE, sets

from gcrflow import cli


def _prepare(tmp_path_factory, name: str, overrides) -> str:
    out = tmp_path_factory.mktemp(name) / "sample.nc"
    assert cli.main(["-q", "prepare", *sets(overrides), "--out", str(out)]) == 0
    return str(out)


@pytest.fixture(scope="session")
def biaxial_sample(tmp_path_factory) -> str:
    return _prepare(tmp_path_factory, "biaxial_sample", BIAXIAL_SAMPLE)


@pytest.fixture(scope="session")
def cbr_sample(tmp_path_factory) -> str:
    return _prepare(tmp_path_factory, "cbr_sample", CBR_SAMPLE)
