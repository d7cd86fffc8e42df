"""Atomic writes: all or nothing, never a partial file, never a stray temporary."""

from __future__ import annotations

import os

import numpy as np
import pytest
import xarray as xr

from gcrflow.io.atomic import atomic_open, atomic_path, write_bytes, write_text
from gcrflow.io.scene import write_dataset


class Boom(Exception):
    pass


def _listing(directory):
    return sorted(p.name for p in directory.iterdir())


def test_success_replaces(tmp_path):
    target = tmp_path / "out.txt"
    target.write_text("old")
    write_text(target, "new")
    assert target.read_text() == "new"
    assert _listing(tmp_path) == ["out.txt"]


def test_permissions_follow_umask(tmp_path):
    target = tmp_path / "out.bin"
    old = os.umask(0o022)
    try:
        write_bytes(target, b"x")
    finally:
        os.umask(old)
    assert target.stat().st_mode & 0o777 == 0o644


@pytest.mark.parametrize("exc", [Boom, KeyboardInterrupt])
def test_writer_raising_midway_leaves_nothing(tmp_path, exc):
    target = tmp_path / "out.bin"
    with pytest.raises(exc), atomic_open(target, "wb") as f:
        f.write(b"partial" * 1000)
        f.flush()
        raise exc()
    assert _listing(tmp_path) == []


def test_writer_raising_keeps_previous_file(tmp_path):
    target = tmp_path / "out.bin"
    target.write_bytes(b"previous")
    with pytest.raises(Boom), atomic_path(target) as tmp:
        tmp.write_bytes(b"half")
        assert tmp.parent == tmp_path and tmp != target
        raise Boom
    assert target.read_bytes() == b"previous"
    assert _listing(tmp_path) == ["out.bin"]


def test_missing_directory(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"), \
            atomic_path(tmp_path / "no" / "out.nc"):
        pass


def test_atomic_open_refuses_read_modes(tmp_path):
    with pytest.raises(ValueError), atomic_open(tmp_path / "x", "r"):
        pass


def test_netcdf_writer_failing_midway(tmp_path):
    """to_netcdf fails after it has started the file: nothing is left, the old file stays."""
    target = tmp_path / "out.nc"
    target.write_bytes(b"previous")
    good = np.arange(1000.0)
    ds = xr.Dataset({"a": ("n", good), "b": ("n", good),
                     "z": ("n", np.array([object()] * 1000, dtype=object))})
    with pytest.raises(Exception):  # noqa: B017 - whatever netCDF4/xarray raises
        write_dataset(ds, target)
    assert target.read_bytes() == b"previous"
    assert _listing(tmp_path) == ["out.nc"]


def test_netcdf_interrupted_midway(tmp_path, monkeypatch):
    target = tmp_path / "out.nc"
    original = xr.Dataset.to_netcdf

    def to_netcdf_then_crash(self, path, *args, **kwargs):
        original(self, path, *args, **kwargs)
        assert os.path.getsize(path) > 0  # the data went to the temporary file ...
        raise Boom("disk full")  # ... and then something failed before the rename

    monkeypatch.setattr(xr.Dataset, "to_netcdf", to_netcdf_then_crash)
    with pytest.raises(Boom):
        write_dataset(xr.Dataset({"a": ("n", np.arange(10.0))}), target)
    assert _listing(tmp_path) == []
