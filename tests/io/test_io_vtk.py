"""VTK PolyData export (``gcrflow export --vtk``): the files read back by VTK have one point and
vertex per disk with its arrays, one line per contact ending where it should (centre j, the
contact point of a wall contact, j's periodic image), the net contact forces, the walls; bad
input is refused with exit 2 and nothing written."""

from __future__ import annotations

import numpy as np

from gcrflow import cli
from gcrflow.engine import Material, Scene, Walls
from gcrflow.io.scene import scene_to_dataset, write_dataset
from gcrflow.io.vtk import export_vtk, read_polydata


def _state():
    """Five disks in a box periodic in x (disks 3 and 4: one clump), one bottom wall, and a
    contact list written by hand: a pair, a pair across the periodic side, a wall contact."""
    mat = Material(kn=1e6, ks=5e5, friction=0.5)
    walls = Walls.from_segments([[0.0, 0.0, 0.1, 0.0]])
    x = np.array([0.020, 0.0298, 0.002, 0.097, 0.088])
    y = np.array([0.005, 0.005, 0.030, 0.030, 0.030])
    r = np.full(5, 0.005)
    scene = Scene.from_arrays(x, y, r, mat, (0.0, 0.1, 0.0, 0.1), periodic=(True, False),
                              walls=walls, vx=[0.1, 0, 0, 0, 0], vy=[0, -0.2, 0, 0, 0],
                              omega=[0, 0, 3.0, 0, 0], clump=[-1, -1, -1, 0, 0])
    ds = scene_to_dataset(scene)
    # contact 1: disk 2 (x=0.002) touches disk 3 (x=0.097) across x = 0 / 0.1
    ds["contact_i"] = ("contact", np.array([0, 2, 0], np.int32))
    ds["contact_j"] = ("contact", np.array([1, 3, -1], np.int32))
    ds["fn"] = ("contact", np.array([10.0, 4.0, 7.0]))
    ds["ft"] = ("contact", np.array([1.0, -0.5, 2.0]))
    ds["nx"] = ("contact", np.array([1.0, -1.0, 0.0]))
    ds["ny"] = ("contact", np.array([0.0, 0.0, -1.0]))
    ds["cx"] = ("contact", np.array([0.0249, 0.0, 0.02]))
    ds["cy"] = ("contact", np.array([0.005, 0.030, 0.0]))
    ds["wall_fx"] = ("wall", np.array([2.0]))
    ds["wall_fy"] = ("wall", np.array([-7.0]))
    return ds


def test_vtp_files_read_back(tmp_path):
    ds = _state()
    out = tmp_path / "state.vtp"
    paths = export_vtk(ds, out)
    assert [p.name for p in paths] == ["state.vtp", "state_contacts.vtp", "state_walls.vtp"]
    assert b'type="PolyData"' in out.read_bytes()[:400]

    disks = read_polydata(out)
    n = ds.sizes["particle"]
    assert disks["points"].shape == (n, 3) and disks["verts"].tolist() == [[k] for k in range(n)]
    assert disks["lines"].shape == (0, 2)
    pd = disks["point_data"]
    assert set(pd) == {"radius", "velocity", "omega", "force", "clump", "fixed", "id"}
    np.testing.assert_array_equal(disks["points"][:, :2], np.column_stack([ds.x, ds.y]))
    np.testing.assert_array_equal(pd["radius"], ds.radius.values)
    np.testing.assert_array_equal(pd["velocity"], [[0.1, 0, 0], [0, -0.2, 0]] + [[0, 0, 0]] * 3)
    np.testing.assert_array_equal(pd["omega"], [0, 0, 3.0, 0, 0])
    np.testing.assert_array_equal(pd["clump"], [-1, -1, -1, 0, 0])
    # net contact force: F = fn n + ft t (t = n rotated +90 deg) of i on j, -F on i
    f_pair, f_per, f_wall = np.array([10.0, 1.0]), np.array([-4.0, 0.5]), np.array([2.0, -7.0])
    expected = np.zeros((n, 2))
    expected[0] = -f_pair - f_wall
    expected[1] = f_pair
    expected[2] = -f_per
    expected[3] = f_per
    np.testing.assert_allclose(pd["force"][:, :2], expected, atol=1e-12)
    np.testing.assert_array_equal(pd["force"][:, 2], 0.0)

    contacts = read_polydata(tmp_path / "state_contacts.vtp")
    lines = contacts["lines"]
    assert lines.shape == (3, 2) and contacts["verts"].shape == (0, 1)
    pts = contacts["points"]
    assert pts.shape == (n + 2, 3)  # the disks, j's periodic image, the wall's contact point
    assert lines[0].tolist() == [0, 1]
    # across the periodic side: from disk 2 to disk 3's image at x = 0.097 - 0.1
    assert lines[1, 0] == 2 and lines[1, 1] >= n
    np.testing.assert_allclose(pts[lines[1, 1], :2], [-0.003, 0.030])
    assert lines[2, 0] == 0
    np.testing.assert_allclose(pts[lines[2, 1], :2], [0.02, 0.0])
    cd = contacts["cell_data"]
    assert set(cd) == {"fn", "ft", "force", "normal", "i", "j", "wall_contact"}
    np.testing.assert_array_equal(cd["fn"], [10.0, 4.0, 7.0])
    np.testing.assert_array_equal(cd["ft"], [1.0, -0.5, 2.0])
    np.testing.assert_allclose(cd["force"][:, :2], [f_pair, f_per, f_wall])
    np.testing.assert_array_equal(cd["normal"][:, :2], [[1, 0], [-1, 0], [0, -1]])
    np.testing.assert_array_equal(cd["j"], [1, 3, -1])
    np.testing.assert_array_equal(cd["wall_contact"], [0, 0, 1])

    walls = read_polydata(tmp_path / "state_walls.vtp")
    assert walls["lines"].tolist() == [[0, 1]]
    np.testing.assert_array_equal(walls["points"], [[0, 0, 0], [0.1, 0, 0]])
    np.testing.assert_array_equal(walls["cell_data"]["wall_force"], [[2.0, -7.0, 0.0]])


def test_scene_without_contacts_or_walls(tmp_path):
    ds = _state()
    ds = ds.drop_vars([v for v in ds.variables if ds[v].dims in (("contact",), ("wall",))])
    export_vtk(ds, tmp_path / "s.vtp")
    disks = read_polydata(tmp_path / "s.vtp")
    assert disks["points"].shape == (5, 3)
    np.testing.assert_array_equal(disks["point_data"]["force"], 0.0)
    contacts = read_polydata(tmp_path / "s_contacts.vtp")
    assert contacts["lines"].shape == (0, 2) and contacts["points"].shape == (5, 3)
    assert set(contacts["cell_data"]) == {"fn", "ft", "force", "normal", "i", "j",
                                          "wall_contact"}
    assert read_polydata(tmp_path / "s_walls.vtp")["lines"].shape == (0, 2)


def test_export_command_and_bad_input(tmp_path, capsys):
    ds = _state()
    state = tmp_path / "state.nc"
    write_dataset(ds, state)
    out = tmp_path / "out.vtp"
    assert cli.main(["-q", "export", str(state), "--vtk", "--out", str(out)]) == 0
    assert read_polydata(out)["points"].shape == (5, 3)

    def refused(path, out_name, message):
        capsys.readouterr()
        target = tmp_path / out_name
        assert cli.main(["-q", "export", str(path), "--vtk", "--out", str(target)]) == 2
        err = capsys.readouterr().err.strip()
        assert message in err and len(err.splitlines()) == 1, err
        assert not list(tmp_path.glob(f"{target.stem}*"))

    refused(tmp_path / "none.nc", "a.vtp", "none.nc")
    refused(state, "b.vtu", "ends in .vtp")
    bad = ds.copy()
    bad["nx"] = ("contact", np.array([1.0, 0.5, 0.0]))
    write_dataset(bad, tmp_path / "bad.nc")
    refused(tmp_path / "bad.nc", "c.vtp", "variable 'nx'")
    bad = ds.copy()
    bad["contact_j"] = ("contact", np.array([1, 9, -1], np.int32))
    write_dataset(bad, tmp_path / "bad2.nc")
    refused(tmp_path / "bad2.nc", "d.vtp", "contact_j")
