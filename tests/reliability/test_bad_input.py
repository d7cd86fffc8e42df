"""Bad input, property-based (hypothesis): random malformed scene files, states, samples and
configs fed to every command. None may crash (a traceback) or hang: exit status 2, one line
``gcrflow: error: ...`` naming the file or the key and the value, and no output file."""

from __future__ import annotations

import functools
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gcrflow import cli
from gcrflow.config import load_config, schema_keys
from gcrflow.engine import run
from gcrflow.io.scene import open_scene_dataset, write_dataset, write_scene
from gcrflow.sample.prepare import prepare

from .scenes import TINY, pile

SETTINGS = settings(max_examples=25, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.function_scoped_fixture,
                                           HealthCheck.too_slow])


@functools.cache
def _files(root: str) -> dict[str, Path]:
    """Valid inputs of every command, built once: a run state (scene + contacts), a biaxial
    sample and a CBR sample (both from `prepare`)."""
    d = Path(root)
    scene = pile(seed=6, bonds=True)
    result = run(scene, 30)
    write_scene(result.scene, d / "state.nc", result)
    out = {"state": d / "state.nc"}
    for geometry in ("biaxial", "cbr"):
        ds = prepare(load_config(None, [*TINY, f"sample.geometry={geometry}"]))
        write_dataset(ds, d / f"{geometry}.nc")
        out[geometry] = d / f"{geometry}.nc"
    return out


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    return _files(str(tmp_path_factory.mktemp("valid")))


# ---- mutations of a valid file that always make it invalid

FLOAT_VARS = ("x", "y", "vx", "vy", "omega", "radius", "wall_x0", "wall_y1", "wall_vx",
              "bond_rest", "history_shear_x", "history_rolling", "fn", "nx")
REQUIRED_VARS = ("x", "y", "vx", "radius", "clump", "wall_x0", "wall_vy", "bond_i", "history_j",
                 "contact_i", "fn")
REQUIRED_ATTRS = ("xmin", "xmax", "ymax", "kn", "ks", "friction")
BAD_NUMBERS = (math.nan, math.inf, -math.inf)

mutation = st.one_of(
    st.tuples(st.just("value"), st.sampled_from(FLOAT_VARS), st.integers(0, 10**6),
              st.sampled_from(BAD_NUMBERS)),
    st.tuples(st.just("radius"), st.just("radius"), st.integers(0, 10**6),
              st.floats(-1.0, 0.0)),
    st.tuples(st.just("outside"), st.sampled_from(("x", "y")), st.integers(0, 10**6),
              st.floats(1.01, 100.0)),
    st.tuples(st.just("drop"), st.sampled_from(REQUIRED_VARS), st.just(0), st.just(0.0)),
    st.tuples(st.just("dims"), st.sampled_from(REQUIRED_VARS), st.just(0), st.just(0.0)),
    st.tuples(st.just("2d"), st.sampled_from(("x", "radius", "wall_x1", "fn")), st.just(0),
              st.just(0.0)),
    st.tuples(st.just("attr"), st.sampled_from(REQUIRED_ATTRS), st.integers(0, 3),
              st.just(0.0)),
    st.tuples(st.just("index"), st.sampled_from(("clump", "bond_j", "history_i", "contact_j")),
              st.integers(0, 10**6), st.just(0.0)),
    st.tuples(st.just("overlap_walls"), st.just("wall"), st.integers(0, 3), st.just(0.0)),
    st.tuples(st.just("truncate"), st.just(""), st.integers(0, 10**9), st.just(0.0)),
)


def _mutate(src: Path, dst: Path, m) -> None:
    kind, name, k, value = m
    if kind == "truncate":
        data = src.read_bytes()
        dst.write_bytes(data[: k % len(data)])
        return
    ds = open_scene_dataset(src)
    if kind in ("value", "radius", "outside", "index"):
        a = ds[name].values.copy()
        i = k % a.size
        if kind == "outside":
            lo, hi = (ds.attrs["xmin"], ds.attrs["xmax"]) if name == "x" else (
                ds.attrs["ymin"], ds.attrs["ymax"])
            a[i] = hi + value * (hi - lo)
        elif kind == "index":
            a[i] = -2 if name == "clump" else 10**6 + k
        else:
            a[i] = value
        ds[name] = (ds[name].dims, a, ds[name].attrs)
    elif kind == "drop":
        ds = ds.drop_vars(name)
    elif kind == "dims":
        ds[name] = (("elsewhere",), ds[name].values, ds[name].attrs)
    elif kind == "2d":
        dim, v = ds[name].dims[0], ds[name].values
        ds = ds.drop_vars(name)
        ds[name] = ((dim, "extra"), np.stack([v, v], 1))
    elif kind == "attr":
        bad = [None, "abc", math.nan, -1.0][k]
        if bad is None:
            del ds.attrs[name]
        else:
            ds.attrs[name] = bad if name not in ("xmin",) or bad != -1.0 else 1e9
    elif kind == "overlap_walls":
        w = k % ds.sizes["wall"]
        extra = ds.isel(wall=[w])
        ds = xr.concat([ds[[v for v in ds.data_vars if ds[v].dims == ("wall",)]], extra[
            [v for v in ds.data_vars if ds[v].dims == ("wall",)]]], dim="wall").merge(
            ds.drop_dims("wall"), compat="override")
        ds.attrs.update(open_scene_dataset(src).attrs)
    write_dataset(ds, dst)


def _assert_refused(code: int, err: str, out: Path, names) -> None:
    assert "Traceback" not in err, err
    lines = [ln for ln in err.splitlines() if ln.startswith("gcrflow: error:")]
    assert code == 2 and len(lines) == 1, (code, err)
    assert any(str(n) in lines[0] for n in names), (lines[0], names)
    assert not out.exists()
    assert [p.name for p in out.parent.iterdir() if p.name.startswith(f".{out.name}")] == []


COMMANDS = {  # command -> (valid input, extra arguments)
    "run": ("state", ["--steps", "5"]),
    "analyze": ("state", []),
    "clumps": ("biaxial", []),
    "biaxial": ("biaxial", []),
    "cbr": ("cbr", []),
}


@pytest.mark.parametrize("command", sorted(COMMANDS))
@SETTINGS
@given(m=mutation)
def test_malformed_input_file(command, m, files, tmp_path_factory, capsys):
    which, extra = COMMANDS[command]
    d = tmp_path_factory.mktemp(command)
    bad, out = d / "bad.nc", d / "out.nc"
    if m[0] in ("index", "value", "drop", "dims", "2d") and m[1] in ("fn", "nx", "contact_i",
                                                                    "contact_j") \
            and command not in ("analyze",):
        m = ("value", "x", m[2], math.nan)  # only analyze reads the contact list
    if m[0] in ("drop", "dims", "index") and m[1] in ("bond_i", "history_j", "history_i",
                                                      "bond_j") and which != "state":
        m = ("radius", "radius", m[2], -1.0)  # prepared samples have no bonds
    _mutate(files[which], bad, m)
    code = cli.main(["-q", command, str(bad), *extra, "--out", str(out)])
    _assert_refused(code, capsys.readouterr().err, out, [bad])
    shutil.rmtree(d)


# ---- configs: every key of the schema with a value it refuses


def _bad_values(sub: dict) -> list:
    """Values the schema refuses for a key (type mismatches, NaN, infinities, out of range)."""
    types = sub.get("type", [])
    types = [types] if isinstance(types, str) else types
    out = []
    if "number" in types or "integer" in types:
        out += ["abc", "[1, 2]", "{a: 1}", "nan", ".inf", "-.inf", "true"]
        for bound, delta in (("minimum", -1), ("exclusiveMinimum", 0), ("maximum", 1),
                             ("exclusiveMaximum", 0)):
            if bound in sub:
                edge = sub[bound] + delta * max(1.0, abs(sub[bound]))
                out.append(str(int(edge)) if "integer" in types and "number" not in types
                           else repr(float(edge)))
        if "integer" in types and "number" not in types:
            out.append("1.5")
    if "string" in types:
        out += ["[1, 2]", "3"] if "enum" in sub else ["[1, 2]"]
        if "enum" in sub:
            out.append("no_such_choice")
    if "boolean" in types:
        out += ["abc", "3"]
    if "array" in types:
        out += ["abc", "nan"]
    if "null" not in types:
        out.append("")
    return out


CASES = [(key, value) for key, sub in schema_keys() for value in _bad_values(sub)]


def test_every_key_has_refusable_values():
    keys = {k for k, _ in CASES}
    assert {"prep.stress", "contact.kn", "seed", "checkpoint.interval_s"} <= keys


@pytest.mark.parametrize("stage", ["prepare", "clumps", "biaxial", "cbr"])
@SETTINGS
@given(case=st.sampled_from(CASES))
def test_bad_config_value_is_refused_naming_the_key(stage, case, files, tmp_path_factory,
                                                     capsys):
    key, value = case
    # the refusal must come before any work: load_config alone must refuse it
    with pytest.raises(ValueError):
        load_config(None, [f"{key}={value}"])
    d = tmp_path_factory.mktemp(stage)
    out = d / "out.nc"
    inputs = [] if stage == "prepare" else [str(files["cbr" if stage == "cbr" else "biaxial"])]
    code = cli.main(["-q", stage, *inputs, "--set", f"{key}={value}", "--out", str(out)])
    _assert_refused(code, capsys.readouterr().err, out, [key])
    shutil.rmtree(d)


@SETTINGS
@given(text=st.text(min_size=1, max_size=20), option=st.sampled_from(
    ["--steps", "--dt", "--dt-factor", "--integrator"]))
def test_bad_run_arguments(text, option, files, tmp_path_factory, capsys):
    """Random text for a numeric or choice option: refused unless it is a valid value."""
    valid = {"--steps": lambda t: t.strip().lstrip("+").isdigit() and len(t.strip()) < 6,
             "--dt": lambda t: False, "--dt-factor": lambda t: False,
             "--integrator": lambda t: t in ("verlet", "leapfrog")}
    if valid[option](text) or text.startswith("-"):
        return  # a valid value (or an option-like word argparse reads as another option)
    try:
        number = float(text)
        if option in ("--dt", "--dt-factor") and (math.isfinite(number) and number > 0):
            return  # a positive time step may be valid; --dt 1 is refused elsewhere
    except ValueError:
        pass
    d = tmp_path_factory.mktemp("args")
    out = d / "out.nc"
    argv = ["-q", "run", str(files["state"]), option, text, "--out", str(out)]
    if option != "--steps":
        argv[3:3] = ["--steps", "2"]
    code = cli.main(argv)
    _assert_refused(code, capsys.readouterr().err, out, [option.lstrip("-"), option])
    shutil.rmtree(d)
