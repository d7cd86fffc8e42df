"""Provenance attributes: every key of datasets.md, stable hashes, NetCDF-safe values."""

from __future__ import annotations

import datetime as dt
import hashlib
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from gcrflow.io.provenance import (
    PROVENANCE_KEYS,
    config_hash,
    config_json,
    engine_hash,
    git_commit,
    provenance_attrs,
)
from gcrflow.io.scene import write_dataset

ROOT = Path(__file__).resolve().parents[2]
CONFIG = {"contact": {"friction": 0.3, "kn": 1e6}, "seed": 4, "sample": {"geometry": "cbr"}}


def _attrs(tmp_path, **kw):
    inp = tmp_path / "in.nc"
    inp.write_bytes(b"some input bytes")
    args = dict(command=["gcrflow", "run", str(inp), "--steps", "10"], config=CONFIG, seed=4,
                inputs=[inp], wall_time_s=1.25, steps=10)
    args.update(kw)
    return provenance_attrs(**args), inp


def test_every_key(tmp_path):
    attrs, inp = _attrs(tmp_path)
    listed = ["gcrflow_version", "git_commit", "engine_hash", "config_json", "config_hash",
              "seed", "command", "inputs", "created", "wall_time_s", "steps",
              "package_versions"]
    assert set(listed) == set(PROVENANCE_KEYS)
    for key in listed:
        assert key in attrs, key
    for key in ("Conventions", "title", "summary", "history", "source", "date_created"):
        assert attrs[key], key
    assert "CF-1.10" in attrs["Conventions"] and "ACDD-1.3" in attrs["Conventions"]
    assert json.loads(attrs["config_json"]) == CONFIG
    assert attrs["seed"] == 4 and attrs["steps"] == 10 and attrs["wall_time_s"] == 1.25
    assert attrs["command"] == f"gcrflow run {inp} --steps 10"
    inputs = json.loads(attrs["inputs"])
    assert inputs == [{"path": str(inp),
                       "sha256": hashlib.sha256(b"some input bytes").hexdigest()}]
    versions = json.loads(attrs["package_versions"])
    for name in ("python", "numpy", "numba", "xarray", "netCDF4", "snakemake"):
        assert versions[name], name
    assert versions["numpy"] == np.__version__
    created = dt.datetime.fromisoformat(attrs["created"].replace("Z", "+00:00"))
    assert created.utcoffset() == dt.timedelta(0)
    assert abs((dt.datetime.now(dt.UTC) - created).total_seconds()) < 60
    assert attrs["engine_hash"].startswith("sha256:") and len(attrs["engine_hash"]) == 71
    commit = attrs["git_commit"]
    assert commit == "unknown" or len(commit.removesuffix("-dirty")) == 40


def test_written_to_netcdf(tmp_path):
    attrs, _ = _attrs(tmp_path, seed=None, inputs={"scene": tmp_path / "in.nc"})
    assert attrs["seed"] == -1
    assert json.loads(attrs["inputs"])[0]["name"] == "scene"
    ds = xr.Dataset({"a": ("n", np.zeros(3), {"units": "1"})}, attrs=attrs)
    write_dataset(ds, tmp_path / "p.nc")
    with xr.open_dataset(tmp_path / "p.nc") as back:
        for key, value in attrs.items():
            assert back.attrs[key] == value, key


def test_config_hash_stable():
    reordered = {"sample": {"geometry": "cbr"}, "seed": 4,
                 "contact": {"kn": 1e6, "friction": 0.3}}
    assert config_json(CONFIG) == config_json(reordered)
    assert config_hash(CONFIG) == config_hash(reordered)
    assert config_hash(CONFIG) == "sha256:" + hashlib.sha256(
        b'{"contact":{"friction":0.3,"kn":1000000.0},"sample":{"geometry":"cbr"},"seed":4}'
    ).hexdigest()
    assert config_hash(CONFIG) != config_hash({**CONFIG, "seed": 5})
    # numpy scalars hash like the Python numbers they hold
    assert config_hash({"a": np.float64(0.3), "b": np.int64(2)}) == config_hash({"a": 0.3, "b": 2})


def test_config_hash_same_in_another_process():
    code = ("import json,sys; from gcrflow.io.provenance import config_hash; "
            "print(config_hash(json.loads(sys.argv[1])))")
    out = subprocess.run([sys.executable, "-c", code, json.dumps(CONFIG)], cwd=ROOT,
                         capture_output=True, text=True, check=True,
                         env={"PYTHONHASHSEED": "123", "PATH": "/usr/bin:/bin",
                              "PYTHONPATH": str(ROOT)})
    assert out.stdout.strip() == config_hash(CONFIG)


def test_config_not_json():
    with pytest.raises(TypeError, match="not JSON"):
        config_json({"a": object()})


def test_engine_hash_follows_sources(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "a.py").write_text("x = 1\n")
    (tmp_path / "sub" / "b.py").write_text("y = 2\n")
    (tmp_path / "notes.txt").write_text("ignored")
    h1 = engine_hash(tmp_path)
    (tmp_path / "notes.txt").write_text("still ignored")
    from gcrflow.engine.source import source_hash

    source_hash.cache_clear()
    assert engine_hash(tmp_path) == h1
    (tmp_path / "sub" / "b.py").write_text("y = 3\n")
    source_hash.cache_clear()
    assert engine_hash(tmp_path) != h1


def test_git_commit_outside_checkout(tmp_path):
    assert git_commit(tmp_path) == "unknown"


@pytest.mark.skipif(shutil.which("git") is None, reason="needs git")
def test_git_commit_dirty(tmp_path):
    def git(*args):
        subprocess.run(["git", *args], cwd=tmp_path, check=True, capture_output=True)

    git("init", "-q")
    assert git_commit(tmp_path) == "unknown"  # no commit yet
    (tmp_path / "f.txt").write_text("1")
    git("add", "f.txt")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "-m", "init")
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=tmp_path, capture_output=True,
                          text=True, check=True).stdout.strip()
    assert git_commit(tmp_path) == head
    (tmp_path / ".gitignore").write_text("ignored.txt\n")
    git("add", ".gitignore")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "-m", "ignore")
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=tmp_path, capture_output=True,
                          text=True, check=True).stdout.strip()
    (tmp_path / "ignored.txt").write_text("x")
    assert git_commit(tmp_path) == head
    (tmp_path / "f.txt").write_text("2")
    assert git_commit(tmp_path) == head + "-dirty"
    git("checkout", "-q", "f.txt")
    assert git_commit(tmp_path) == head
    (tmp_path / "new_module.py").write_text("x = 1\n")
    assert git_commit(tmp_path) == head + "-dirty"
