"""The tests' Verlet skin knob (``biaxial.skin_factor``, ``cbr.skin_factor``; issue 8): a
fraction of the mean radius, null the engine's default, bad values refused naming the key."""

from __future__ import annotations

import numpy as np
import pytest

from gcrflow.config import ConfigError, load_config
from gcrflow.engine import Material, Scene, run
from gcrflow.engine.simulation import default_skin
from gcrflow.lab.loading import chunk_skin


def _scene() -> Scene:
    rng = np.random.default_rng(3)
    n = 60
    x, y = np.meshgrid(np.arange(10), np.arange(6))
    pos = np.column_stack([0.002 + 0.0021 * x.ravel(), 0.002 + 0.0021 * y.ravel()])
    radius = rng.uniform(0.9e-3, 1.1e-3, n)
    scene = Scene.from_arrays(pos[:, 0], pos[:, 1], radius, Material(kn=1e6, ks=5e5, friction=0.5),
                              (0.0, 0.025, 0.0, 0.016))
    scene.vel[:] = rng.normal(0.0, 0.05, (n, 2))
    return scene


def test_skin_factor_scales_the_mean_radius():
    scene = _scene()
    config = load_config(None, ["biaxial.skin_factor=0.6"])
    assert chunk_skin(config["biaxial"], scene) == pytest.approx(0.6 * scene.radius.mean())
    assert chunk_skin(load_config()["cbr"], scene) is None  # null: the engine's default
    assert default_skin(scene.radius) == pytest.approx(0.3 * scene.radius.mean())


def test_a_thinner_skin_rebuilds_more_often():
    scene = _scene()
    rebuilds = {f: run(scene, 400, skin=chunk_skin({"skin_factor": f}, scene)).rebuilds
                for f in (0.05, 1.0)}
    assert rebuilds[0.05] > rebuilds[1.0]


@pytest.mark.parametrize("value", ["0", "-0.1", "3"])
def test_bad_skin_factor_is_refused_naming_the_key(value):
    with pytest.raises(ConfigError, match=r"cbr\.skin_factor"):
        load_config(None, [f"cbr.skin_factor={value}"])
