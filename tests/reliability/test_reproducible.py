"""Reproducibility: the same config and seed give a bit-identical prepared sample (same thread
count), another seed gives another sample; the seed is recorded in the output."""

from __future__ import annotations

import numpy as np

from gcrflow.config import load_config
from gcrflow.sample.prepare import prepare

from .scenes import TINY, same_output


def test_same_seed_same_bits_other_seed_other_sample():
    a = prepare(load_config(None, [*TINY, "seed=11"]))
    b = prepare(load_config(None, [*TINY, "seed=11"]))
    c = prepare(load_config(None, [*TINY, "seed=12"]))
    assert same_output(a, b) == []
    assert a.attrs["seed"] == 11 and c.attrs["seed"] == 12
    assert a.attrs["config_hash"] != c.attrs["config_hash"]
    # another sample, not a relabelling of the same one
    assert a.sizes["particle"] != c.sizes["particle"] or not np.array_equal(
        np.sort(a["radius"].values), np.sort(c["radius"].values))
    assert not np.array_equal(a["x"].values, c["x"].values[: a.sizes["particle"]])
