"""Saved states as VTK files for ParaView, written by ``meshio`` (``gcrflow export STATE.nc
--vtk --out OUT.vtu``).

Three VTK XML unstructured-grid files (``.vtu``: meshio writes no ``.vtp``; ParaView treats
these vertex and line cells as it treats PolyData):

- ``OUT.vtu``: one point and one vertex cell per disk at (x, y, 0), point data ``radius`` (m),
  ``velocity`` (m/s, 3 components), ``omega`` (rad/s), ``clump`` (-1 free), ``fixed``, ``id``.
  In ParaView: Glyph, glyph type Sphere, scale array ``radius``, scale factor 2.
- ``OUT_contacts.vtu``: one line cell per contact from centre to centre (to the contact point
  for a wall contact), cell data ``fn``, ``ft`` (N), ``force`` (N, 3 components: the force of i
  on j, fn n + ft t), ``normal``, ``wall_contact`` (1 for a wall contact). Tube filter with the
  radius scaled by ``fn`` draws the force chains.
- ``OUT_walls.vtu``: one line cell per wall segment, cell data ``wall_force`` (N).

A state without a contact list (an input scene) gets an empty contacts file.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

import numpy as np
import xarray as xr

__all__ = ["export_vtk", "vtk_meshes"]


def _xyz(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return np.column_stack([x, y, np.zeros_like(x)]).astype(np.float64)


def vtk_meshes(ds: xr.Dataset, source: str | os.PathLike | None = None) -> dict:
    """The ``meshio.Mesh`` objects of a state: ``{"particles", "contacts", "walls"}``. The
    state is checked as a scene first (:func:`gcrflow.io.scene.dataset_to_scene`), so a bad
    file is refused naming the variable and the value."""
    import meshio

    from gcrflow.analysis.stress import contact_forces
    from gcrflow.io.scene import dataset_to_scene

    scene = dataset_to_scene(ds, source=source)
    n = scene.count
    pos = np.asarray(scene.pos)
    vel = np.asarray(scene.vel)
    points = _xyz(pos[:, 0], pos[:, 1])
    particles = meshio.Mesh(
        points, [("vertex", np.arange(n, dtype=np.int64).reshape(-1, 1))],
        point_data={"radius": np.asarray(scene.radius, np.float64),
                    "velocity": _xyz(vel[:, 0], vel[:, 1]),
                    "omega": np.asarray(scene.omega, np.float64),
                    "clump": np.asarray(scene.clump, np.int32),
                    "fixed": np.asarray(scene.fixed, np.int32),
                    "id": np.arange(n, dtype=np.int32)})

    if "contact_i" in ds:
        i = ds["contact_i"].values.astype(np.int64)
        j = ds["contact_j"].values.astype(np.int64)
        fn, ft = ds["fn"].values, ds["ft"].values
        nx, ny = ds["nx"].values, ds["ny"].values
        wall = j < 0
        cx = ds["cx"].values if "cx" in ds else np.full(i.shape, np.nan)
        cy = ds["cy"].values if "cy" in ds else np.full(i.shape, np.nan)
        # each wall contact ends at its own extra point, the contact point
        extra = _xyz(cx[wall], cy[wall])
        end = j.copy()
        end[wall] = n + np.arange(int(wall.sum()))
        fx, fy = contact_forces(fn, ft, nx, ny)
        contacts = meshio.Mesh(
            np.vstack([points, extra]), [("line", np.column_stack([i, end]))],
            cell_data={"fn": [fn.astype(np.float64)], "ft": [ft.astype(np.float64)],
                       "force": [_xyz(fx, fy)], "normal": [_xyz(nx, ny)],
                       "wall_contact": [wall.astype(np.int32)]})
    else:
        contacts = meshio.Mesh(points, [("line", np.zeros((0, 2), np.int64))],
                               cell_data={"fn": [np.zeros(0)], "ft": [np.zeros(0)]})

    w = scene.walls
    m = w.count
    if m:
        p0, p1 = np.asarray(w.p0, np.float64), np.asarray(w.p1, np.float64)
        wall_points = np.vstack([_xyz(p0[:, 0], p0[:, 1]), _xyz(p1[:, 0], p1[:, 1])])
        cells = np.column_stack([np.arange(m), m + np.arange(m)]).astype(np.int64)
        wf = (_xyz(ds["wall_fx"].values, ds["wall_fy"].values) if "wall_fx" in ds
              else np.zeros((m, 3)))
        walls = meshio.Mesh(wall_points, [("line", cells)], cell_data={"wall_force": [wf]})
    else:
        walls = meshio.Mesh(np.zeros((0, 3)), [("line", np.zeros((0, 2), np.int64))])
    return {"particles": particles, "contacts": contacts, "walls": walls}


def export_vtk(ds: xr.Dataset, out: str | os.PathLike,
               source: str | os.PathLike | None = None) -> list[Path]:
    """Write ``out`` (``.vtu``), ``out_contacts.vtu`` and ``out_walls.vtu`` (all or nothing);
    returns the paths written."""
    import meshio

    from gcrflow.io.atomic import atomic_path
    from gcrflow.io.stage import extra_path

    out = Path(out)
    meshes = vtk_meshes(ds, source=source)
    targets = [(out, meshes["particles"]), (extra_path(out, "contacts"), meshes["contacts"]),
               (extra_path(out, "walls"), meshes["walls"])]
    with contextlib.ExitStack() as stack:
        for path, mesh in targets:
            tmp = stack.enter_context(atomic_path(path))
            meshio.write(tmp, mesh, file_format="vtu")
    return [p for p, _ in targets]
