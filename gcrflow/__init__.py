"""gcrflow: a 2D DEM virtual laboratory for graded crushed rocks.

``import gcrflow`` is fast: the engine (Numba) and xarray load on first use. For notebooks::

    import gcrflow
    ds = gcrflow.open_scene("sample.nc")            # checked scene file as an xarray.Dataset
    out = gcrflow.run_scene(ds, 1000)               # advance; final scene + contacts + stress
    scene = gcrflow.Scene.from_arrays(x, y, r, gcrflow.Material(kn=1e6, ks=5e5, friction=0.5),
                                      box=(0, 1, 0, 1))
    out = gcrflow.run_scene(scene, 1000, dt_factor=0.1)
"""

from __future__ import annotations

from importlib import metadata as _metadata

try:
    __version__ = _metadata.version("gcrflow")
except _metadata.PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.1.0+unknown"

__all__ = [
    "__version__",
    "open_scene",
    "read_scene",
    "write_scene",
    "run_scene",
    "scene_to_dataset",
    "dataset_to_scene",
    "SceneError",
    "Scene",
    "Material",
    "Walls",
    "Bonds",
]

_LAZY = {
    "Scene": "gcrflow.engine.state",
    "Material": "gcrflow.engine.state",
    "Walls": "gcrflow.engine.state",
    "Bonds": "gcrflow.engine.state",
    "read_scene": "gcrflow.io.scene",
    "write_scene": "gcrflow.io.scene",
    "scene_to_dataset": "gcrflow.io.scene",
    "dataset_to_scene": "gcrflow.io.scene",
    "SceneError": "gcrflow.io.scene",
}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'gcrflow' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))


def open_scene(path):
    """Open and check a scene file; returns it as an in-memory ``xarray.Dataset``.

    Raises ``gcrflow.SceneError`` (a ValueError naming the file, variable and bad value).
    """
    from gcrflow.io.scene import dataset_to_scene, open_scene_dataset

    ds = open_scene_dataset(path)
    dataset_to_scene(ds, source=path)  # the checks
    return ds


def run_scene(scene, steps: int, **kwargs):
    """Advance a scene ``steps`` steps and return the final state as an ``xarray.Dataset``
    (scene variables, contacts, wall forces, stress, ``dt``; see ``docs/cli.md``).

    ``scene`` is a ``gcrflow.Scene``, an ``xarray.Dataset`` in the scene format, or a path to
    a scene file. ``kwargs`` go to ``gcrflow.engine.run`` (``dt``, ``dt_factor``,
    ``integrator``). The input is not modified.
    """
    import os

    import xarray as xr

    from gcrflow.engine import run
    from gcrflow.engine.state import Scene
    from gcrflow.io.provenance import provenance_attrs
    from gcrflow.io.scene import dataset_to_scene, read_scene, scene_to_dataset

    inputs = []
    if isinstance(scene, xr.Dataset):
        scene = dataset_to_scene(scene)
    elif isinstance(scene, str | os.PathLike):
        inputs = [scene]
        scene = read_scene(scene)
    elif not isinstance(scene, Scene):
        raise TypeError(f"run_scene needs a Scene, a Dataset or a path, got {type(scene).__name__}")
    result = run(scene, int(steps), **kwargs)
    ds = scene_to_dataset(result.scene, result)
    call = ", ".join([repr(os.fspath(inputs[0])) if inputs else "scene", str(int(steps)),
                      *(f"{k}={v!r}" for k, v in sorted(kwargs.items()))])
    ds.attrs.update(provenance_attrs(
        f"gcrflow.run_scene({call})", {"run": {"steps": int(steps), **kwargs}}, None, inputs,
        result.wall_time_s, int(result.steps), title="gcrflow.run_scene result"))
    return ds
