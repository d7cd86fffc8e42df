"""Files: scene NetCDF format, atomic writes, provenance attributes.

Submodules are imported on demand (``gcrflow.io.scene`` needs xarray): use
``from gcrflow.io.scene import read_scene`` or ``gcrflow.io.read_scene``.
"""

from __future__ import annotations

_LAZY = {
    "SceneError": "scene", "read_scene": "scene", "write_scene": "scene",
    "write_dataset": "scene", "scene_to_dataset": "scene", "dataset_to_scene": "scene",
    "open_scene_dataset": "scene", "provenance_attrs": "provenance",
    "atomic_path": "atomic", "atomic_open": "atomic",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(f"gcrflow.io.{_LAZY[name]}"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'gcrflow.io' has no attribute {name!r}")
