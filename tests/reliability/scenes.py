"""Small scenes for the reliability tests: every physics feature the engine restarts, on a
few dozen disks so that a run of a few hundred steps takes milliseconds once compiled."""

from __future__ import annotations

import contextlib
import shutil
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from gcrflow.engine.state import Bonds, Material, Scene, Walls
from gcrflow.io.checkpoint import Checkpoint

R = 2e-3  # m, base radius
#: `prepare` on a 12 mm box of about 20 disks grown fast: about 100 cycles, a second or two
TINY = ["sample.width=0.012", "sample.height=0.012", "sample.base_diameter=0.002",
        "prep.target_porosity=0.5", "prep.initial_fraction=0.8", "prep.growth_rate=0.01"]
#: provenance attributes that differ between any two runs of the same command
VOLATILE = {"created", "date_created", "wall_time_s", "history", "git_commit", "command"}


@contextlib.contextmanager
def checkpoint_copies(folder: Path) -> Iterator[list[Path]]:
    """Inside the block every checkpoint a stage saves is also copied to ``folder/copyK.nc``;
    yields the list of the copies (in saving order), to resume from any of them."""
    copies: list[Path] = []
    save = Checkpoint.save

    def keep(self, *args, **kw):
        save(self, *args, **kw)
        copies.append(folder / f"copy{len(copies)}.nc")
        shutil.copy(self.path, copies[-1])

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(Checkpoint, "save", keep)
        yield copies


def material(**kw) -> Material:
    """Every contact feature on: dashpot, local damping, friction, rolling, gravity, bonds."""
    base = dict(kn=1e6, ks=5e5, friction=0.5, wall_friction=0.3, rolling_friction=0.05,
                damping_ratio=0.1, local_damping=0.1, gravity_y=-9.81, bond_kn=1e6,
                bond_ks=5e5, bond_tensile_strength=0.3, bond_shear_strength=0.3)
    base.update(kw)
    return Material(**base)


def _box(width: float, height: float, servo_force: float) -> Walls:
    """Floor, right, left walls (normals inwards) and a servo-driven lid pressing down."""
    segments = [(0, 0, width, 0), (width, 0, width, height), (0, height, 0, 0),
                (width, height, 0, height)]
    walls = Walls.from_segments(segments)
    walls.servo[3] = 1
    walls.servo_force[3] = servo_force
    walls.servo_gain[3] = 2e-4
    walls.servo_vmax[3] = 0.2
    return walls


def pile(seed: int = 0, cols: int = 8, rows: int = 6, clumps: bool = False,
         bonds: bool = False) -> Scene:
    """Slightly polydisperse disks on a jittered grid, overlapping their neighbours by up to
    4 % (a compressed packing), moving at random, under gravity, in a box whose lid is a
    servo wall. ``clumps``: every other disk of a row is a 2-disk clump (its
    second disk overlapping). ``bonds``: the bottom row is one bonded beam (weak bonds that
    break as the pile settles)."""
    rng = np.random.default_rng(seed)
    cell = 2 * R
    x, y, r, clump = [], [], [], []
    ncl = 0
    for row in range(rows):
        for col in range(cols):
            cx, cy = (col + 0.5) * cell, (row + 0.5) * cell
            radius = 0.5 * cell * rng.uniform(0.98, 1.04)
            if clumps and (row + col) % 2 == 1 and row > 0:
                angle = rng.uniform(0, np.pi)
                off = 0.3 * radius * np.array([np.cos(angle), np.sin(angle)])
                for sign in (1, -1):
                    x.append(cx + sign * off[0])
                    y.append(cy + sign * off[1])
                    r.append(radius * 0.75)
                    clump.append(ncl)
                ncl += 1
                continue
            jitter = rng.uniform(-1, 1, 2) * 0.01 * cell
            x.append(cx + jitter[0])
            y.append(cy + jitter[1])
            r.append(radius)
            clump.append(-1)
    width, height = cols * cell, rows * cell * 1.005
    n = len(x)
    v = rng.normal(0, 0.05, (n, 2))
    scene = Scene.from_arrays(x, y, r, material(), (0, width, 0, height), vx=v[:, 0],
                              vy=v[:, 1], clump=clump, walls=_box(width, height, 2.0))
    if bonds:
        bottom = [k for k in range(cols)]
        # touch the bottom row's neighbours: pull them together onto one line
        for k in bottom:
            scene.pos[k] = ((k + 0.5) * cell, cell * 0.5)
            scene.radius[k] = 0.5 * cell
        i = np.array(bottom[:-1])
        scene.bonds = Bonds.between(i, i + 1, np.full(i.size, cell))
    scene.validate()
    return scene


def periodic_gas(seed: int = 0, side: int = 8, xmin: float = -0.0137) -> Scene:
    """Disks on a grid in a box periodic in x and y (its corner off the origin, so that a
    wrap rounds), moving fast enough to cross the sides many times."""
    rng = np.random.default_rng(seed)
    length = side * 2 * R
    g = xmin + (np.arange(side) + 0.5) * 2 * R
    x, y = np.meshgrid(g, g)
    n = side * side
    return Scene.from_arrays(x.ravel(), y.ravel(), np.full(n, 1.02 * R),
                             material(gravity_y=0.0), (xmin, xmin + length, xmin, xmin + length),
                             vx=rng.normal(0, 2, n), vy=rng.normal(0, 2, n),
                             periodic=(True, True))


def scene_bits(scene: Scene) -> dict:
    """Every array and scalar of a scene (restart state included, but not the loop arrays
    it keeps for the next run: the same state, however they hold it), as bytes."""
    out = {}
    for name in ("pos", "vel", "omega", "radius", "clump", "fixed"):
        out[name] = np.asarray(getattr(scene, name)).tobytes()
    for group in ("walls", "bonds", "history"):
        obj = getattr(scene, group)
        for name, value in vars(obj).items():
            out[f"{group}.{name}"] = np.asarray(value).tobytes()
    if scene.restart is not None:
        for name, value in vars(scene.restart).items():
            if name == "continuation":
                continue
            out[f"restart.{name}"] = value if isinstance(value, str) else (
                None if value is None else np.asarray(value).tobytes())
    out["time"] = float(scene.time).hex()
    out["step"] = int(scene.step)
    return out


def result_bits(result) -> dict:
    """The scene's bits plus the contact list, stress and wall forces of a RunResult."""
    out = scene_bits(result.scene)
    for name, value in vars(result.contacts).items():
        out[f"contacts.{name}"] = np.asarray(value).tobytes()
    out["stress"] = np.asarray(result.stress).tobytes()
    out["wall_force"] = np.asarray(result.wall_force).tobytes()
    return out


def differences(a: dict, b: dict) -> list[str]:
    """Names whose bits differ (an empty list: bit-identical)."""
    return sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))


def same_output(a: xr.Dataset, b: xr.Dataset) -> list[str]:
    """Names of variables or attributes of two stage outputs that differ (the bits of every
    array, the value of every attribute but the volatile provenance ones)."""
    bad = [k for k in set(a.variables) | set(b.variables)
           if k not in a.variables or k not in b.variables
           or a[k].dtype != b[k].dtype or a[k].values.tobytes() != b[k].values.tobytes()]
    bad += [k for k in set(a.attrs) | set(b.attrs) if k not in VOLATILE
            and str(a.attrs.get(k)) != str(b.attrs.get(k))]
    return sorted(bad)
