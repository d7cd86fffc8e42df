"""Zones of the test specimens (gcrflow.analysis.zones): the piston zone of a CBR state and the
side-wall bands of a biaxial state found from the walls, and the shares of strong contacts,
chain contacts, normal force and broken bonds inside them, on hand-made contact sets."""

from __future__ import annotations

import numpy as np
import pytest

from gcrflow.analysis.zones import in_zone, specimen_zone, zone_shares
from gcrflow.engine import Walls

# mould 0.1 x 0.06 m, piston 0.02 m wide at the centre, walls as gcrflow cbr builds them
XL, XR, YB, YT, HALF = 0.0, 0.1, 0.0, 0.06, 0.01


def cbr_walls(face_y: float = YT) -> Walls:
    from gcrflow.lab.cbr import _walls

    w = _walls(XL, XR, YB, YT, HALF, 0.02, 0.005)
    w.p0[2, 1] = w.p1[2, 1] = face_y  # the piston face after penetration
    return w


def biaxial_walls() -> Walls:
    from gcrflow.lab.biaxial import _walls

    return _walls(XL, XR, YB, 0.2, 0.01)


def test_piston_zone_from_the_walls():
    zone = specimen_zone(cbr_walls(face_y=0.055), {"piston_width": 2 * HALF})
    assert zone.kind == "piston"
    np.testing.assert_allclose(zone.rects, ((0.04, 0.06, 0.055 - 0.02, 0.055),))
    assert zone.specimen == (XL, XR, YB, YT)  # up to the surcharge plates
    assert zone.area_fraction == pytest.approx(0.02 * 0.02 / (0.1 * 0.06))
    half = specimen_zone(cbr_walls(), {"piston_width": 2 * HALF}, piston_depth=0.5)
    assert half.depth == pytest.approx(0.01)
    # no piston of that width, or a state of neither test: no zone
    assert specimen_zone(cbr_walls(), {"piston_width": 0.03}) is None
    assert specimen_zone(cbr_walls(), {}) is None
    with pytest.raises(ValueError, match="wall_band"):
        specimen_zone(cbr_walls(), {"piston_width": 0.02}, wall_band=0.6)


def test_side_wall_bands_from_the_walls():
    zone = specimen_zone(biaxial_walls(), {"confining": 1e5}, wall_band=0.15)
    assert zone.kind == "side_walls"
    np.testing.assert_allclose(zone.rects, ((0.0, 0.015, 0.0, 0.2), (0.085, 0.1, 0.0, 0.2)))
    assert zone.area_fraction == pytest.approx(0.3)
    assert in_zone(zone, np.array([0.01, 0.05, 0.09]), np.array([0.1, 0.1, 0.1])).tolist() == [
        True, False, True]


def test_shares_count_the_contacts_between_bodies_in_the_zone():
    zone = specimen_zone(cbr_walls(), {"piston_width": 2 * HALF})  # x 0.04..0.06, y 0.04..0.06
    # 10 disks; contacts 0-3 inside the zone (fn 10), 4-9 outside (fn 1), then a wall contact
    # and a clump-internal contact inside the zone carrying large forces: both left out
    n = 12
    x = np.linspace(0.005, 0.095, n)
    y = np.full(n, 0.01)
    clump = np.full(n, -1)
    clump[10:] = 0
    ci = np.array([0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 0, 10])
    cj = np.array([1, 2, 3, 4, 5, 6, 7, 8, 9, 0, -1, 11])
    fn = np.array([10, 10, 10, 10, 1, 1, 1, 1, 1, 1, 1000, 1000], float)
    cx = np.array([0.045, 0.05, 0.055, 0.05, 0.01, 0.02, 0.03, 0.07, 0.08, 0.09, 0.05, 0.05])
    cy = np.array([0.045, 0.05, 0.055, 0.059, 0.01, 0.02, 0.03, 0.05, 0.05, 0.05, 0.05, 0.05])
    chain = np.array([0, 0, 0, -1, 1, 1, -1, -1, -1, -1, -1, -1])
    broken = np.array([1, 2, 0, 1, 1])
    bx = np.array([0.05, 0.045, 0.05, 0.055, 0.01])
    by = np.array([0.05, 0.05, 0.05, 0.05, 0.01])
    s = zone_shares(zone, x, y, np.full(n, 0.003), ci, cj, fn, np.ones(len(ci)),
                    np.zeros(len(ci)), clump, contact_chain=chain, bond_broken=broken,
                    break_x=bx, break_y=by, cx=cx, cy=cy)
    assert s["zone_contact_fraction"] == pytest.approx(0.4)
    assert s["zone_strong_fraction"] == pytest.approx(1.0)  # mean 4.6: the 4 inside
    assert s["zone_force_fraction"] == pytest.approx(40 / 46)
    assert s["zone_chain_fraction"] == pytest.approx(3 / 5)
    assert s["zone_broken_bond_fraction"] == pytest.approx(3 / 4)  # the intact one not counted
    assert s["zone_broken_bonds"] == 3
    assert s["zone_area_fraction"] == pytest.approx(0.02 * 0.02 / 0.006)
    assert s["zone_width"] == pytest.approx(0.02) and s["zone_depth"] == pytest.approx(0.02)
    # without a zone, or without bonds: NaN, 0 in the zone
    none = zone_shares(None, x, y, np.full(n, 0.003), ci, cj, fn, np.ones(len(ci)),
                       np.zeros(len(ci)), clump)
    assert np.isnan(none["zone_strong_fraction"]) and none["zone_broken_bonds"] == 0
    nob = zone_shares(zone, x, y, np.full(n, 0.003), ci, cj, fn, np.ones(len(ci)),
                      np.zeros(len(ci)), clump, cx=cx, cy=cy)
    assert np.isnan(nob["zone_broken_bond_fraction"]) and np.isnan(nob["zone_chain_fraction"])


def _box_state():
    """A real settled state: 64 disks under gravity in a 0.02 m box of 4 walls."""
    from gcrflow.engine import Material, Scene, run
    from gcrflow.io.scene import scene_to_dataset

    rng = np.random.default_rng(3)
    w, h = 0.02, 0.02
    gx, gy = np.meshgrid(np.linspace(0.0015, w - 0.0015, 8), np.linspace(0.0015, h - 0.0015, 8))
    x = gx.ravel() + rng.uniform(-2e-4, 2e-4, 64)
    y = gy.ravel() + rng.uniform(-2e-4, 2e-4, 64)
    walls = Walls.from_segments([[0, 0, w, 0], [w, 0, w, h], [w, h, 0, h], [0, h, 0, 0]])
    mat = Material(kn=1e6, ks=5e5, friction=0.5, gravity_y=-9.81, local_damping=0.7)
    scene = Scene.from_arrays(x, y, np.full(64, 1.2e-3), mat, (-0.005, w + 0.005, -0.005,
                                                               h + 0.005), walls=walls)
    result = run(scene, 3000)
    return scene_to_dataset(result.scene, result)


def test_analyze_dataset_reports_the_zone_of_a_biaxial_state():
    """The box state marked as a biaxial state: the attributes of gcrflow analyze carry the
    side-wall zone; without the mark there is none."""
    from gcrflow.analysis.state import analyze_dataset

    h = 0.02  # the box height
    ds = _box_state()
    plain = analyze_dataset(ds, source="box")
    assert plain.attrs["zone"] == "none" and np.isnan(plain.attrs["zone_area_fraction"])
    marked = analyze_dataset(ds.assign_attrs(confining=1e5), source="box", wall_band=0.25)
    a = marked.attrs
    assert a["zone"] == "side_walls"
    assert a["zone_area_fraction"] == pytest.approx(0.5)
    assert 0 < a["zone_contact_fraction"] < 1 and 0 <= a["zone_strong_fraction"] <= 1
    assert a["zone_width"] == pytest.approx(0.005) and a["zone_depth"] == pytest.approx(h)
    # the force-chain map outlines the zone (two bands: two dashed rectangles)
    from gcrflow.analysis.state import analysis_figures

    fig = analysis_figures(ds.assign_attrs(confining=1e5), marked, source="box")
    lines = fig["force_chain_map"].axes[0].get_lines()
    dashed = [ln for ln in lines if ln.get_linestyle() == "--"]
    assert len(dashed) == 2 and dashed[0].get_label() == "zone"
    plain_fig = analysis_figures(ds, plain, source="box")["force_chain_map"]
    assert not [ln for ln in plain_fig.axes[0].get_lines() if ln.get_linestyle() == "--"]


def test_analyze_command_zone_options(tmp_path, capsys):
    """`gcrflow analyze --wall-band F` sizes the zone and is recorded; a bad value is refused
    on one line naming the option, with no output."""
    import json

    import xarray as xr

    from gcrflow import cli
    from gcrflow.io.scene import write_dataset

    state = tmp_path / "state.nc"
    write_dataset(_box_state().assign_attrs(confining=1e5), state)
    out = tmp_path / "fabric.nc"
    assert cli.main(["-q", "analyze", str(state), "--wall-band", "0.2", "--out", str(out)]) == 0
    with xr.open_dataset(out) as ds:
        assert ds.attrs["zone_area_fraction"] == pytest.approx(0.4)
        config = json.loads(ds.attrs["config_json"])["analyze"]
    assert config["wall_band"] == 0.2 and config["piston_depth"] == 1.0
    bad = tmp_path / "bad.nc"
    assert cli.main(["-q", "analyze", str(state), "--wall-band", "0.7", "--out", str(bad)]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and "--wall-band" in err[0] and "0.7" in err[0]
    assert not bad.exists()
