"""Stage outputs: the main file plus extras beside it, all or nothing."""

from __future__ import annotations

import numpy as np
import pytest
import xarray as xr

from gcrflow.io.stage import StageOutput, extra_path, write_stage_output


def _ds(value: float) -> xr.Dataset:
    return xr.Dataset({"v": ("k", np.array([value]), {"units": "1"})})


def test_extras_go_beside_the_main_file(tmp_path):
    out = tmp_path / "biaxial.nc"
    paths = write_stage_output(StageOutput(_ds(1.0), {"state_peak": _ds(2.0)}), out)
    assert paths == [out, tmp_path / "biaxial_state_peak.nc"]
    assert extra_path(out, "state_peak") == paths[1]
    with xr.open_dataset(paths[1]) as ds:
        assert float(ds["v"][0]) == 2.0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["biaxial.nc", "biaxial_state_peak.nc"]


def test_a_failing_extra_leaves_no_file(tmp_path):
    bad = xr.Dataset({"v": ("k", np.array([object()], dtype=object))})  # not writable
    with pytest.raises(Exception):  # noqa: B017 - whatever netCDF4 raises
        write_stage_output(StageOutput(_ds(1.0), {"a": _ds(2.0), "b": bad}), tmp_path / "o.nc")
    assert list(tmp_path.iterdir()) == []
