"""The laboratory tests resume from a checkpoint bit-identically: biaxial and CBR on a tiny
prepared sample, resumed from a checkpoint in the middle of the test (saved states and the
last engine result restored), against the uninterrupted test."""

from __future__ import annotations

import shutil

import pytest

from gcrflow.config import load_config
from gcrflow.io.scene import write_dataset
from gcrflow.lab.biaxial import biaxial
from gcrflow.lab.cbr import cbr
from gcrflow.sample.prepare import prepare

from .scenes import TINY, checkpoint_copies, same_output

STAGES = {
    "biaxial": (biaxial, ["biaxial.max_strain=0.01"]),
    # a faster piston than the quasi-static default: the resume, not the bearing, is tested,
    # and a checkpoint is written every chunk
    "cbr": (cbr, ["cbr.piston_width=0.004", "cbr.max_penetration=0.0008",
                  "cbr.inertial_number=0.004"]),
}


@pytest.mark.parametrize("name", sorted(STAGES))
def test_lab_test_resumed_mid_way_is_bit_identical(name, tmp_path):
    function, sets = STAGES[name]
    sample_path = tmp_path / "sample.nc"
    sample = prepare(load_config(None, [*TINY, f"sample.geometry={name}"]))
    write_dataset(sample, sample_path)
    config = load_config(None, [*sets, "checkpoint.interval_s=1e-6"])
    with checkpoint_copies(tmp_path) as copies:
        whole = function(config, sample, sources=[sample_path],
                         checkpoint=tmp_path / "a.checkpoint.nc")
    assert len(copies) > 4
    for k in (len(copies) // 3, 2 * len(copies) // 3):  # phases and saved states differ
        middle = tmp_path / f"b{k}.checkpoint.nc"
        shutil.copy(copies[k], middle)
        resumed = function(config, sample, sources=[sample_path], checkpoint=middle)
        assert same_output(whole.main, resumed.main) == [], k
        assert sorted(whole.extras) == sorted(resumed.extras)
        for key in whole.extras:
            assert same_output(whole.extras[key], resumed.extras[key]) == [], (k, key)
