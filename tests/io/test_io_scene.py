"""Scene <-> Dataset <-> file: exact round trips and clear errors on bad input."""

from __future__ import annotations

import math
import tempfile
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gcrflow.engine.state import Bonds, ContactHistory, Material, Scene, Walls
from gcrflow.io.scene import (
    ATTRIBUTES,
    VARIABLES,
    SceneError,
    dataset_to_scene,
    read_scene,
    scene_to_dataset,
    write_dataset,
    write_scene,
)


def random_scene(seed: int = 0, n: int = 40, walls: int = 4, bonds: int = 6,
                 history: int = 10) -> Scene:
    """A scene exercising every field: clumps, fixed disks, servo walls, bonds (some broken),
    contact history with wall entries, odd floats (negative zero, subnormal, 1/3)."""
    rng = np.random.default_rng(seed)
    box = (-0.1 + rng.random() * 1e-3, 0.2, 0.0, 0.3 / 3)
    pos = np.stack([rng.uniform(box[0], box[1], n), rng.uniform(box[2], box[3], n)], axis=1)
    vel = rng.normal(0, 1, (n, 2))
    if n:
        vel[0, 0] = -0.0
        vel[-1, 1] = 5e-324
    clump = np.full(n, -1, np.int32)
    clump[: n // 2] = rng.integers(0, max(1, n // 8), n // 2)
    fixed = (rng.random(n) < 0.2).astype(np.int8)
    w = Walls.from_segments(rng.uniform(-0.1, 0.2, (walls, 4)), rng.normal(0, 1, (walls, 2)))
    w.servo[:] = rng.integers(0, 2, walls)
    w.servo_force[:] = rng.uniform(0, 1e3, walls)
    w.servo_gain[:] = rng.uniform(0, 1e-3, walls)
    w.servo_vmax[:] = rng.uniform(0, 1, walls)
    if n >= 2 and bonds:
        bi = rng.integers(0, n - 1, bonds).astype(np.int32)
        b = Bonds.between(bi, bi + 1, rng.uniform(1e-3, 2e-3, bonds))
        b.shear[:] = rng.normal(0, 1e-6, (bonds, 2))
        broken = rng.random(bonds) < 0.5
        b.broken[broken] = rng.integers(1, 3, broken.sum())
        b.break_step[broken] = rng.integers(0, 10_000, broken.sum())
        b.break_x[broken] = rng.random(broken.sum())
        b.break_y[broken] = rng.random(broken.sum())
    else:
        b = Bonds.empty()
    if n and history:
        hi = rng.integers(0, n, history).astype(np.int32)
        hj = rng.integers(-walls if walls else 0, n, history).astype(np.int32)
        h = ContactHistory(hi, hj, rng.normal(0, 1e-5, (history, 2)), rng.normal(0, 1, history))
    else:
        h = ContactHistory.empty()
    material = Material(
        kn=1e7 * rng.random() + 1, ks=1 / 3, friction=0.1 + rng.random(), density=2650.0,
        wall_friction=rng.random(), rolling_friction=rng.random(), rolling_stiffness=2.0,
        damping_ratio=0.999 * rng.random(), local_damping=0.5, gravity_x=-0.0,
        gravity_y=-9.81, bond_kn=1e6, bond_ks=2e5, bond_tensile_strength=3.0,
        bond_shear_strength=4.0,
    )
    scene = Scene(pos=pos, vel=vel, omega=rng.normal(0, 10, n),
                  radius=rng.uniform(1e-3, 3e-3, n), clump=clump, fixed=fixed,
                  material=material, box=box, periodic=(True, False), walls=w, bonds=b,
                  history=h, time=float(rng.random() / 7), step=int(rng.integers(0, 2**40)))
    scene.validate()
    return scene


def _same_array(name, a, b):
    a, b = np.asarray(a), np.asarray(b)
    assert a.dtype == b.dtype, f"{name}: dtype {a.dtype} != {b.dtype}"
    assert a.shape == b.shape, f"{name}: shape {a.shape} != {b.shape}"
    assert a.tobytes() == b.tobytes(), f"{name}: values differ"
    assert b.flags.c_contiguous, f"{name}: not C-contiguous"


def assert_scene_identical(a: Scene, b: Scene) -> None:
    for name in ("pos", "vel", "omega", "radius", "clump", "fixed"):
        _same_array(name, getattr(a, name), getattr(b, name))
    for part in ("walls", "bonds", "history"):
        pa, pb = getattr(a, part), getattr(b, part)
        for f in fields(pa):
            _same_array(f"{part}.{f.name}", getattr(pa, f.name), getattr(pb, f.name))
    for f in fields(Material):
        va, vb = getattr(a.material, f.name), getattr(b.material, f.name)
        assert type(vb) is float and np.float64(va).tobytes() == np.float64(vb).tobytes(), f.name
    assert a.box == b.box and all(type(v) is float for v in b.box)
    assert a.periodic == b.periodic and all(type(v) is bool for v in b.periodic)
    assert np.float64(a.time).tobytes() == np.float64(b.time).tobytes()
    assert a.step == b.step and type(b.step) is int


# ---------------------------------------------------------------------------- round trips


def test_round_trip_dataset_and_file(tmp_path):
    scene = random_scene(1)
    ds = scene_to_dataset(scene)
    assert_scene_identical(scene, dataset_to_scene(ds))
    path = tmp_path / "scene.nc"
    write_dataset(ds, path)
    back = read_scene(path)
    assert_scene_identical(scene, back)
    # and again: file -> scene -> file is stable
    write_scene(back, tmp_path / "again.nc")
    assert_scene_identical(scene, read_scene(tmp_path / "again.nc"))


def test_dataset_is_independent_of_scene():
    scene = random_scene(2)
    ds = scene_to_dataset(scene)
    scene.pos[0, 0] = 123.0
    scene.history.shear[0, 0] = 1.0
    assert ds["x"].values[0] != 123.0
    back = dataset_to_scene(ds)
    back.radius[0] = 9.0
    assert ds["radius"].values[0] != 9.0


@settings(max_examples=20, deadline=None, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 30), walls=st.integers(0, 3),
       bonds=st.integers(0, 4), history=st.integers(0, 5))
def test_round_trip_random(seed, n, walls, bonds, history):
    scene = random_scene(seed, n, walls, bonds, history)
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "s.nc"
        write_scene(scene, path)
        assert_scene_identical(scene, read_scene(path))


def test_names_dims_dtypes_and_units(tmp_path):
    scene = random_scene(3)
    write_scene(scene, tmp_path / "s.nc")
    ds = xr.open_dataset(tmp_path / "s.nc")
    for name in ("x", "y", "vx", "vy", "omega", "radius", "clump", "fixed"):
        assert ds[name].dims == ("particle",)
    assert ds["clump"].dtype == np.int32 and ds["fixed"].dtype == np.int8
    for name in ("wall_x0", "wall_y0", "wall_x1", "wall_y1", "wall_vx", "wall_vy",
                 "wall_servo", "wall_servo_force", "wall_servo_gain", "wall_servo_vmax"):
        assert ds[name].dims == ("wall",)
    for name in ("bond_i", "bond_j", "bond_rest", "bond_shear_x", "bond_shear_y",
                 "bond_broken", "bond_break_step", "bond_break_x", "bond_break_y"):
        assert ds[name].dims == ("bond",)
    for name in ("history_i", "history_j", "history_shear_x", "history_shear_y",
                 "history_rolling"):
        assert ds[name].dims == ("history",)
    for name, var in ds.variables.items():
        assert "units" in var.attrs, name
        assert var.attrs["units"] == VARIABLES[name][2]
        assert var.encoding.get("zlib"), name
    for name in ATTRIBUTES:
        assert name in ds.attrs, name
    assert ds.attrs["periodic_x"] == 1 and ds.attrs["periodic_y"] == 0
    ds.close()


class FakeContacts:
    def __init__(self, k, n_particles, n_walls, rng):
        self.i = rng.integers(0, n_particles, k).astype(np.int32)
        self.j = rng.integers(-n_walls, n_particles, k).astype(np.int32)
        self.fn, self.ft = rng.random(k), rng.normal(0, 1, k)
        angle = rng.uniform(0, 2 * np.pi, k)
        self.nx, self.ny = np.cos(angle), np.sin(angle)
        self.cx, self.cy = rng.random(k), rng.random(k)


class FakeResult:
    """Quacks like gcrflow.engine.RunResult (so this test needs no engine)."""

    def __init__(self, scene, k=7, seed=0):
        rng = np.random.default_rng(seed)
        self.scene = scene
        self.contacts = FakeContacts(k, scene.count, scene.walls.count, rng)
        self.stress = np.array([[1.5e3, -2.0], [-2.0, 3.25e3]])
        self.wall_force = rng.normal(0, 1, (scene.walls.count, 2))
        self.dt, self.dt_critical, self.steps, self.rebuilds = 1e-6, 5e-6, 10, 3
        self.wall_time_s = 0.5


def test_result_variables(tmp_path):
    scene = random_scene(4)
    result = FakeResult(scene)
    ds = scene_to_dataset(scene, result)
    c = result.contacts
    for name, ref in (("contact_i", c.i), ("contact_j", c.j), ("fn", c.fn), ("ft", c.ft),
                      ("nx", c.nx), ("ny", c.ny), ("cx", c.cx), ("cy", c.cy)):
        assert ds[name].dims == ("contact",)
        _same_array(name, ref.astype(ds[name].dtype), ds[name].values)
    assert ds["contact_i"].dtype == np.int32 and ds["contact_j"].dtype == np.int32
    np.testing.assert_array_equal(ds["wall_fx"].values, result.wall_force[:, 0])
    np.testing.assert_array_equal(ds["wall_fy"].values, result.wall_force[:, 1])
    assert (ds.attrs["stress_xx"], ds.attrs["stress_yy"], ds.attrs["stress_xy"]) == (
        1.5e3, 3.25e3, -2.0)
    assert ds.attrs["dt"] == 1e-6 and ds.attrs["dt_critical"] == 5e-6
    write_dataset(ds, tmp_path / "r.nc")
    # the result variables are ignored on reading: the scene comes back unchanged
    assert_scene_identical(scene, read_scene(tmp_path / "r.nc"))
    with xr.open_dataset(tmp_path / "r.nc") as back:
        assert back.sizes["contact"] == 7
        assert all("units" in v.attrs for v in back.variables.values())


def test_written_dataset_reencoded(tmp_path):
    """A dataset read from a file (carrying encodings) can be written again unchanged."""
    scene = random_scene(5)
    write_scene(scene, tmp_path / "a.nc")
    with xr.open_dataset(tmp_path / "a.nc") as ds:
        write_dataset(ds.load(), tmp_path / "b.nc")
    assert_scene_identical(scene, read_scene(tmp_path / "b.nc"))


def test_defaults_of_optional_names():
    scene = random_scene(6, walls=0, bonds=0, history=0)
    ds = scene_to_dataset(scene).drop_vars("fixed")
    for name in ("density", "wall_friction", "rolling_friction", "damping_ratio",
                 "local_damping", "gravity_x", "gravity_y", "periodic_x", "periodic_y",
                 "time", "step"):
        del ds.attrs[name]
    back = dataset_to_scene(ds)
    assert back.material.density == 2650.0 and back.material.gravity_y == 0.0
    assert back.time == 0.0 and back.step == 0 and back.periodic == (False, False)
    assert back.fixed.dtype == np.int8 and not back.fixed.any()
    assert back.walls.count == 0 and back.bonds.count == 0 and back.history.i.size == 0


def test_hand_built_file_with_other_dtypes(tmp_path):
    """A scene written by another program: float32 positions, int64 clump, int attrs."""
    ds = xr.Dataset(
        {"x": ("particle", np.array([0.5, 1.5], np.float32)),
         "y": ("particle", np.array([0.5, 0.5])), "vx": ("particle", [0.0, 0.0]),
         "vy": ("particle", [0.0, 0.0]), "omega": ("particle", [0.0, 0.0]),
         "radius": ("particle", [0.4, 0.4]), "clump": ("particle", np.array([-1, -1]))},
        attrs={"xmin": 0, "xmax": 2, "ymin": 0, "ymax": 1, "kn": 1e5, "ks": 1e5,
               "friction": 0.5},
    )
    ds.to_netcdf(tmp_path / "hand.nc")
    scene = read_scene(tmp_path / "hand.nc")
    assert scene.pos.dtype == np.float64 and scene.clump.dtype == np.int32
    assert scene.box == (0.0, 2.0, 0.0, 1.0)


# ---------------------------------------------------------------------------- bad input


def _base() -> xr.Dataset:
    return scene_to_dataset(random_scene(7, n=10, walls=2, bonds=3, history=4))


def _set(name, index, value):
    def edit(ds):
        data = ds[name].values.copy()
        data[index] = value
        ds[name] = (ds[name].dims, data, ds[name].attrs)
        return ds
    return edit


def _attr(name, value):
    def edit(ds):
        ds.attrs[name] = value
        return ds
    return edit


def _del_attr(name):
    def edit(ds):
        del ds.attrs[name]
        return ds
    return edit


def _redim(name, dims, shape_fn=lambda a: a):
    def edit(ds):
        ds[name] = (dims, shape_fn(ds[name].values))
        return ds
    return edit


BAD = {
    # id: (edit, expected substrings of the message besides the file name)
    "missing radius": (lambda ds: ds.drop_vars("radius"), ["'radius'", "missing"]),
    "missing x": (lambda ds: ds.drop_vars("x"), ["'x'", "missing"]),
    "missing clump": (lambda ds: ds.drop_vars("clump"), ["'clump'", "missing"]),
    "missing wall_y1": (lambda ds: ds.drop_vars("wall_y1"), ["'wall_y1'", "missing"]),
    "missing bond_rest": (lambda ds: ds.drop_vars("bond_rest"), ["'bond_rest'", "missing"]),
    "missing kn": (_del_attr("kn"), ["'kn'", "missing"]),
    "missing xmax": (_del_attr("xmax"), ["'xmax'", "missing"]),
    "missing friction": (_del_attr("friction"), ["'friction'", "missing"]),
    "radius on other dim": (_redim("radius", ("grain",)), ["'radius'", "grain", "particle"]),
    "radius 2-D": (_redim("radius", ("particle", "two"), lambda a: np.stack([a, a], 1)),
                   ["'radius'", "dimensions"]),
    "wall_vx on particle dim": (
        lambda ds: ds.assign(wall_vx=("particle", np.zeros(ds.sizes["particle"]))),
        ["'wall_vx'", "wall"]),
    "nan x": (_set("x", 3, np.nan), ["'x'", "particle 3", "nan"]),
    "inf vy": (_set("vy", 2, np.inf), ["'vy'", "particle 2", "inf"]),
    "nan omega": (_set("omega", 0, np.nan), ["'omega'", "nan"]),
    "nan radius": (_set("radius", 5, np.nan), ["'radius'", "nan"]),
    "negative radius": (_set("radius", 4, -0.00125), ["'radius'", "particle 4", "-0.00125"]),
    "zero radius": (_set("radius", 1, 0.0), ["'radius'", "particle 1", "0.0"]),
    "clump below -1": (_set("clump", 2, -7), ["'clump'", "-7"]),
    "fixed 3": (_set("fixed", 0, 3), ["'fixed'", "3"]),
    "nan wall": (_set("wall_x1", 1, np.nan), ["'wall_x1'", "wall 1", "nan"]),
    "wall servo 5": (_set("wall_servo", 0, 5), ["'wall_servo'", "5"]),
    "bond index": (_set("bond_j", 1, 10), ["'bond_j'", "bond 1", "10"]),
    "bond to itself": (lambda ds: _set("bond_j", 0, int(ds["bond_i"][0]))(ds),
                       ["'bond_j'", "itself"]),
    "bond broken 9": (_set("bond_broken", 2, 9), ["'bond_broken'", "9"]),
    "history index": (_set("history_i", 0, -1), ["'history_i'", "-1"]),
    "history wall index": (_set("history_j", 0, -3), ["'history_j'", "-3"]),
    "kn string": (_attr("kn", "stiff"), ["'kn'", "stiff"]),
    "kn negative": (_attr("kn", -1.0), ["'kn'", "-1.0"]),
    "kn nan": (_attr("kn", np.nan), ["'kn'", "nan"]),
    "friction negative": (_attr("friction", -0.5), ["'friction'", "-0.5"]),
    "damping ratio 1.5": (_attr("damping_ratio", 1.5), ["'damping_ratio'", "1.5"]),
    "xmax below xmin": (_attr("xmax", -5.0), ["'xmax'", "-5.0"]),
    "periodic 2": (_attr("periodic_x", 2), ["'periodic_x'", "2"]),
    "step negative": (_attr("step", -4), ["'step'", "-4"]),
    "step fractional": (_attr("step", 1.5), ["'step'", "1.5"]),
    "particle outside box": (_set("y", 0, 55.0), ["'y'", "particle 0", "55.0"]),
    "clump not integer": (
        lambda ds: ds.assign(clump=("particle", np.full(ds.sizes["particle"], 0.5))),
        ["'clump'", "0.5"]),
    "no particles": (lambda ds: ds.isel(particle=slice(0, 0)).drop_vars(
        [v for v in ds.variables if v.startswith(("bond_", "history_"))]),
        ["'particle'", "no particles"]),
    "x is text": (lambda ds: ds.assign(x=("particle", ["a"] * ds.sizes["particle"])),
                  ["'x'", "non-numeric"]),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_scene_raises_scene_error(tmp_path, case):
    edit, expected = BAD[case]
    path = tmp_path / "bad.nc"
    write_dataset(edit(_base()), path)
    with pytest.raises(SceneError) as info:
        read_scene(path)
    message = str(info.value)
    assert isinstance(info.value, ValueError)
    assert message.startswith(f"{path}: "), message
    for text in expected:
        assert text in message, f"{text!r} not in {message!r}"
    assert "\n" not in message
    # in memory too, naming the source given
    with pytest.raises(SceneError, match="^mem: "):
        dataset_to_scene(edit(_base()), source="mem")


def test_missing_file(tmp_path):
    path = tmp_path / "nope.nc"
    with pytest.raises(SceneError, match=f"^{path}: no such file"):
        read_scene(path)


def test_directory(tmp_path):
    with pytest.raises(SceneError, match="directory"):
        read_scene(tmp_path)


def test_not_netcdf(tmp_path):
    path = tmp_path / "text.nc"
    path.write_text("this is not a NetCDF file\n")
    with pytest.raises(SceneError, match=f"^{path}: not a readable NetCDF"):
        read_scene(path)


def test_empty_file(tmp_path):
    path = tmp_path / "empty.nc"
    path.write_bytes(b"")
    with pytest.raises(SceneError, match=f"^{path}: "):
        read_scene(path)


@pytest.mark.parametrize("fraction", [0.1, 0.5, 0.9])
def test_truncated_netcdf(tmp_path, fraction):
    path = tmp_path / "t.nc"
    write_scene(random_scene(8, n=2000), path)
    data = path.read_bytes()
    path.write_bytes(data[: math.floor(len(data) * fraction)])
    with pytest.raises(SceneError, match=f"^{path}: "):
        read_scene(path)


def test_unreadable_file(tmp_path):
    import os

    if os.geteuid() == 0:
        pytest.skip("root reads any file")
    path = tmp_path / "locked.nc"
    write_scene(random_scene(9), path)
    path.chmod(0)
    with pytest.raises(SceneError, match=f"^{path}: "):
        read_scene(path)
