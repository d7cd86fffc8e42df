"""Tiny prepared samples for the laboratory tests (a few hundred disks, built once per
session through `gcrflow prepare`, about 20 s each on one core)."""

from __future__ import annotations

import pytest
from lab_helpers import sets

from gcrflow import cli

#: biaxial specimen 30 mm x 60 mm of d = 2.5 mm disks: about 290 disks
BIAXIAL_SAMPLE = ["sample.width=0.03", "sample.height=0.06", "sample.base_diameter=0.0025",
                  "prep.target_porosity=0.21"]
#: a small CBR mould 60 mm x 46 mm of d = 3 mm disks: about 300 disks
CBR_SAMPLE = ["sample.geometry=cbr", "sample.width=0.06", "sample.height=0.046",
              "sample.base_diameter=0.003", "prep.target_porosity=0.21"]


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
