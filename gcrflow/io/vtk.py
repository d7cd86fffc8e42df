"""Saved states as VTK PolyData files for ParaView, written by VTK itself
(``vtkXMLPolyDataWriter`` of the ``vtk`` wheel): ``gcrflow export STATE.nc --vtk --out OUT.vtp``.

Three VTK XML PolyData files (``.vtp``, binary, zlib-compressed), coordinates (x, y, 0) in m:

- ``OUT.vtp``: one point and one vertex cell per disk, point data ``radius`` (m), ``velocity``
  (m/s, 3 components), ``omega`` (rad/s), ``force`` (N, 3 components: the net contact force on
  the disk, walls included), ``clump`` (-1 free), ``fixed``, ``id``. In ParaView: Glyph, glyph
  type Sphere, scale array ``radius``, scale factor 2.
- ``OUT_contacts.vtp``: one line cell per contact from centre i to centre j (to the contact
  point for a wall contact; to j's periodic image for a contact across a periodic boundary),
  cell data ``fn`` (normal force, N), ``ft`` (shear force, N), ``force`` (N, 3 components: the
  force of i on j, fn n + ft t), ``normal`` (unit, i to j), ``i``, ``j`` (particle indices, j =
  -1 - wall for a wall contact), ``wall_contact`` (1 for a wall contact). Tube with the radius
  scaled by ``fn`` draws the force chains.
- ``OUT_walls.vtp``: one line cell per wall segment, cell data ``wall_force`` (N, 3
  components, the particles' force on the wall), ``id``.

A state without a contact list (an input scene) gets a contacts file without cells and a zero
``force``.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

import numpy as np
import xarray as xr

__all__ = ["SUFFIX", "export_vtk", "read_polydata", "vtk_polydata"]

#: the file name ending of VTK XML PolyData (ParaView picks its reader by it)
SUFFIX = ".vtp"


def _xyz(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return np.column_stack([x, y, np.zeros_like(x)]).astype(np.float64)


def _polydata(points: np.ndarray, cells: np.ndarray, kind: str, data: dict[str, np.ndarray]):
    """A ``vtkPolyData`` of ``points`` (n, 3) and one cell per row of ``cells`` (vertex: (m, 1),
    line: (m, 2) point indices), with ``data`` as point data (vertices) or cell data (lines)."""
    from vtkmodules.util.numpy_support import numpy_to_vtk, numpy_to_vtkIdTypeArray
    from vtkmodules.vtkCommonCore import vtkPoints
    from vtkmodules.vtkCommonDataModel import vtkCellArray, vtkPolyData

    poly = vtkPolyData()
    vtk_points = vtkPoints()
    vtk_points.SetData(numpy_to_vtk(np.ascontiguousarray(points, np.float64), deep=True))
    poly.SetPoints(vtk_points)
    cells = np.ascontiguousarray(cells, np.int64)
    offsets = np.arange(0, cells.size + 1, max(cells.shape[1], 1), dtype=np.int64)
    cell_array = vtkCellArray()
    cell_array.SetData(numpy_to_vtkIdTypeArray(offsets, deep=True),
                       numpy_to_vtkIdTypeArray(cells.ravel(), deep=True))
    (poly.SetVerts if kind == "vertex" else poly.SetLines)(cell_array)
    target = poly.GetPointData() if kind == "vertex" else poly.GetCellData()
    for name, values in data.items():
        array = numpy_to_vtk(np.ascontiguousarray(values), deep=True)
        array.SetName(name)
        target.AddArray(array)
    return poly


def vtk_polydata(ds: xr.Dataset, source: str | os.PathLike | None = None) -> dict:
    """The ``vtkPolyData`` of a state: ``{"particles", "contacts", "walls"}``. The state and
    its contact list are checked first (:func:`gcrflow.io.scene.dataset_to_scene`, the checks
    of ``gcrflow analyze``), so a bad file is refused naming the variable and the value."""
    from gcrflow.analysis.forces import net_contact_forces
    from gcrflow.analysis.stress import contact_forces, minimum_image
    from gcrflow.io.scene import (
        CONTACT_VARS,
        dataset_contacts,
        dataset_source,
        dataset_to_scene,
        scene_period,
    )

    src = dataset_source(ds, source)
    scene = dataset_to_scene(ds, source=src)
    n = scene.count
    pos = np.asarray(scene.pos, np.float64)
    vel = np.asarray(scene.vel, np.float64)
    points = _xyz(pos[:, 0], pos[:, 1])

    if any(name in ds.variables for name in CONTACT_VARS):
        c = dataset_contacts(ds, scene, src)
    else:  # an input scene: no contact list, the same arrays without cells
        c = {name: np.zeros(0) for name in ("contact_i", "contact_j", "fn", "ft", "nx", "ny")}
    i = c["contact_i"].astype(np.int64)
    j = c["contact_j"].astype(np.int64)
    fn, ft = c["fn"].astype(np.float64), c["ft"].astype(np.float64)
    nx, ny = c["nx"].astype(np.float64), c["ny"].astype(np.float64)
    fx, fy = contact_forces(fn, ft, nx, ny)
    wall = j < 0
    jj = np.where(wall, 0, j)
    # a contact's line ends at j, or at its own extra point: the contact point of a wall
    # contact (the disk surface along n without cx, cy), j's image across a periodic side
    dx, dy = minimum_image(pos[jj, 0] - pos[i, 0], pos[jj, 1] - pos[i, 1], scene_period(scene))
    image = ~wall & ((dx != pos[jj, 0] - pos[i, 0]) | (dy != pos[jj, 1] - pos[i, 1]))
    r = np.asarray(scene.radius, np.float64)[i]
    ex = np.where(wall, c["cx"] if "cx" in c else pos[i, 0] + r * nx, pos[i, 0] + dx)
    ey = np.where(wall, c["cy"] if "cy" in c else pos[i, 1] + r * ny, pos[i, 1] + dy)
    extra = wall | image
    end = j.copy()
    end[extra] = n + np.arange(int(extra.sum()))
    contacts = _polydata(
        np.vstack([points, _xyz(ex[extra], ey[extra])]), np.column_stack([i, end]), "line",
        {"fn": fn, "ft": ft, "force": _xyz(fx, fy), "normal": _xyz(nx, ny),
         "i": i.astype(np.int32), "j": j.astype(np.int32), "wall_contact": wall.astype(np.int8)})

    particles = _polydata(
        points, np.arange(n, dtype=np.int64).reshape(-1, 1), "vertex",
        {"radius": np.asarray(scene.radius, np.float64), "velocity": _xyz(vel[:, 0], vel[:, 1]),
         "omega": np.asarray(scene.omega, np.float64),
         "force": _xyz(*net_contact_forces(i, j, fx, fy, n)),
         "clump": np.asarray(scene.clump, np.int32), "fixed": np.asarray(scene.fixed, np.int8),
         "id": np.arange(n, dtype=np.int32)})

    w = scene.walls
    m = w.count
    p0 = np.asarray(w.p0, np.float64).reshape(-1, 2)
    p1 = np.asarray(w.p1, np.float64).reshape(-1, 2)
    wf = (_xyz(ds["wall_fx"].values, ds["wall_fy"].values) if m and "wall_fx" in ds
          else np.zeros((m, 3)))
    walls = _polydata(np.vstack([_xyz(p0[:, 0], p0[:, 1]), _xyz(p1[:, 0], p1[:, 1])]),
                      np.column_stack([np.arange(m), m + np.arange(m)]), "line",
                      {"wall_force": wf, "id": np.arange(m, dtype=np.int32)})
    return {"particles": particles, "contacts": contacts, "walls": walls}


def _write(poly, path: Path) -> None:
    from vtkmodules.vtkIOXML import vtkXMLPolyDataWriter

    writer = vtkXMLPolyDataWriter()
    writer.SetFileName(str(path))
    writer.SetInputData(poly)
    writer.SetDataModeToBinary()
    writer.SetCompressorTypeToZLib()
    if writer.Write() != 1:
        raise OSError(f"{path}: VTK could not write the file")


def export_vtk(ds: xr.Dataset, out: str | os.PathLike,
               source: str | os.PathLike | None = None) -> list[Path]:
    """Write ``OUT.vtp``, ``OUT_contacts.vtp`` and ``OUT_walls.vtp`` (all or nothing);
    returns the paths written. ``out`` must end in ``.vtp`` (ValueError naming it)."""
    from gcrflow.io.atomic import atomic_path
    from gcrflow.io.stage import extra_path

    out = Path(out)
    if out.suffix != SUFFIX:
        raise ValueError(f"--out {out}: a VTK PolyData file name ends in {SUFFIX}")
    polys = vtk_polydata(ds, source=source)
    targets = [(out, polys["particles"]), (extra_path(out, "contacts"), polys["contacts"]),
               (extra_path(out, "walls"), polys["walls"])]
    with contextlib.ExitStack() as stack:
        for path, poly in targets:
            _write(poly, stack.enter_context(atomic_path(path)))
    return [p for p, _ in targets]


def read_polydata(path: str | os.PathLike) -> dict:
    """A ``.vtp`` file read back by VTK as numpy arrays: ``points`` (n, 3), ``verts`` and
    ``lines`` (point indices per cell), ``point_data`` and ``cell_data`` ({name: array}).
    For checks and notebooks; ParaView reads the files directly."""
    from vtkmodules.util.numpy_support import vtk_to_numpy
    from vtkmodules.vtkIOXML import vtkXMLPolyDataReader

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such VTK file")
    reader = vtkXMLPolyDataReader()
    reader.SetFileName(str(path))
    reader.Update()
    poly = reader.GetOutput()

    def cells(cell_array, width):
        conn = vtk_to_numpy(cell_array.GetConnectivityArray()) if cell_array.GetNumberOfCells() \
            else np.zeros(0, np.int64)
        return conn.reshape(-1, width)

    def arrays(data):
        return {data.GetArrayName(k): vtk_to_numpy(data.GetArray(k))
                for k in range(data.GetNumberOfArrays())}

    points = (vtk_to_numpy(poly.GetPoints().GetData()) if poly.GetPoints() is not None
              else np.zeros((0, 3)))
    return {"points": points, "verts": cells(poly.GetVerts(), 1),
            "lines": cells(poly.GetLines(), 2), "point_data": arrays(poly.GetPointData()),
            "cell_data": arrays(poly.GetCellData())}
