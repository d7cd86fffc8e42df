"""`gcrflow analyze` on a real engine state: names, units, provenance, checks against direct
counts and against the engine's own stress, refusals, figures.

The state: 256 polydisperse disks (radii 0.8..1.2 mm) on a loose jittered grid, compressed to
a jammed packing by 4 frictionless servo walls (10 kPa target), 20 000 steps of `gcrflow run`.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from gcrflow import cli
from gcrflow.analysis import ANALYZE_KEYS, ANALYZE_UNITS
from gcrflow.analysis.state import BIN_VARIABLES, EXTRA_UNITS, analyze_dataset
from gcrflow.engine.state import Material, Scene, Walls
from gcrflow.io.provenance import PROVENANCE_KEYS
from gcrflow.io.scene import open_scene_dataset, write_dataset, write_scene

STEPS = 20_000
SEED = 7
SCALARS = tuple(k for k in ANALYZE_KEYS if k not in BIN_VARIABLES)


def box_scene(n_side: int = 16, seed: int = 0, pressure: float = 1e4) -> Scene:
    """n_side^2 disks in a square box of 4 frictionless servo walls pushing at ``pressure``."""
    rng = np.random.default_rng(seed)
    r_mean = 1e-3
    cell = 2.6 * r_mean
    width = n_side * cell
    n = n_side * n_side
    ix, iy = np.divmod(np.arange(n), n_side)
    r = r_mean * rng.uniform(0.8, 1.2, n)
    slack = cell / 2 - r
    x = (ix + 0.5) * cell + rng.uniform(-1, 1, n) * slack
    y = (iy + 0.5) * cell + rng.uniform(-1, 1, n) * slack
    material = Material(kn=1e6, ks=5e5, friction=0.5, wall_friction=0.0, damping_ratio=0.3,
                        local_damping=0.2)
    corners = [(0, 0), (width, 0), (width, width), (0, width)]
    walls = Walls.from_segments([(*corners[k], *corners[(k + 1) % 4]) for k in range(4)])
    walls.servo[:] = 1
    walls.servo_force[:] = pressure * width
    walls.servo_gain[:] = 1e-4
    walls.servo_vmax[:] = 0.05
    return Scene.from_arrays(x, y, r, material, (0.0, width, 0.0, width), walls=walls,
                             vx=rng.normal(0, 0.01, n), vy=rng.normal(0, 0.01, n))


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """scene.nc (no contact list), state.nc (`gcrflow run`), fabric.nc + figs/ (`analyze`)."""
    d = tmp_path_factory.mktemp("analyze")
    paths = {"scene": d / "scene.nc", "state": d / "state.nc", "fabric": d / "fabric.nc",
             "figs": d / "figs"}
    write_scene(box_scene(), paths["scene"], attrs={"seed": SEED})
    assert cli.main(["-q", "run", str(paths["scene"]), "--steps", str(STEPS),
                     "--out", str(paths["state"])]) == 0
    assert cli.main(["-q", "analyze", str(paths["state"]), "--out", str(paths["fabric"]),
                     "--figures", str(paths["figs"])]) == 0
    return paths


@pytest.fixture(scope="module")
def state(files):
    with xr.open_dataset(files["state"]) as ds:
        return ds.load()


@pytest.fixture(scope="module")
def fabric(files):
    with xr.open_dataset(files["fabric"]) as ds:
        return ds.load()


def _refused(argv, capsys, out: Path, *expected):
    """Exit 2, exactly one line `gcrflow: error: ...` naming ``expected``, no output left."""
    code = cli.main(["-q", *argv])
    err = capsys.readouterr().err
    assert code == 2, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("gcrflow: error: "), err
    for text in expected:
        assert str(text) in lines[0], f"{text!r} not in {lines[0]!r}"
    assert not out.exists()
    assert not [p for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.")]


# ------------------------------------------------------------------------------ the output


def test_state_is_a_jammed_packing(state):
    """Guard on the test state itself: many contacts, with friction and wall contacts."""
    cj = state["contact_j"].values
    assert state.sizes["particle"] == 256
    assert np.count_nonzero(cj >= 0) > 400 and np.count_nonzero(cj < 0) > 30
    assert np.abs(state["ft"].values).max() > 0.05 * state["fn"].values.max()
    assert state.attrs["stress_xx"] > 5e3 and state.attrs["stress_yy"] > 5e3


def test_names_dims_units(fabric):
    assert dict(fabric.sizes) == {"bin": 36}
    for name in BIN_VARIABLES:
        assert name in fabric.variables and fabric[name].dims == ("bin",), name
        assert fabric[name].attrs["units"] == ANALYZE_UNITS[name], name
        assert fabric[name].attrs["long_name"], name
    for var in fabric.variables.values():
        assert "units" in var.attrs
    np.testing.assert_array_equal(fabric["bin_center"].values, np.arange(5.0, 360.0, 10.0))
    units = json.loads(fabric.attrs["attribute_units"])
    for name in SCALARS:
        assert name in fabric.attrs, name
        assert np.ndim(fabric.attrs[name]) == 0 and np.isfinite(fabric.attrs[name]), name
        assert units[name] == ANALYZE_UNITS[name], name
    for name, unit in EXTRA_UNITS.items():
        assert name in fabric.attrs and units[name] == unit, name
    assert fabric.attrs["broken_bonds"] == 0
    assert fabric.attrs["sliding_mu"] == 0.5  # the state's friction attribute


def test_provenance(files, fabric):
    for key in PROVENANCE_KEYS:
        assert key in fabric.attrs, key
    assert fabric.attrs["command"] == (
        f"gcrflow -q analyze {files['state']} --out {files['fabric']} --figures {files['figs']}")
    digest = hashlib.sha256(files["state"].read_bytes()).hexdigest()
    assert json.loads(fabric.attrs["inputs"]) == [{"path": str(files["state"]),
                                                   "sha256": digest}]
    assert fabric.attrs["seed"] == SEED  # carried from scene.nc through run
    assert fabric.attrs["steps"] == 0
    assert json.loads(fabric.attrs["config_json"])["analyze"]["mu"] == 0.5
    assert fabric.attrs["Conventions"] == "CF-1.10, ACDD-1.3"
    assert fabric.attrs["state_step"] == STEPS


def _rattlers(ci, cj, n):
    """Disks with fewer than 2 contacts with non-rattlers (walls count), removed repeatedly."""
    rattler = np.zeros(n, bool)
    while True:
        count = np.zeros(n, int)
        for i, j in zip(ci, cj, strict=True):
            if j < 0:
                count[i] += 1
            elif not rattler[i] and not rattler[j]:
                count[i] += 1
                count[j] += 1
        new = ~rattler & (count < 2)
        if not new.any():
            return rattler
        rattler |= new


def test_coordination_numbers_match_direct_count(state, fabric):
    ci, cj = state["contact_i"].values, state["contact_j"].values
    n = state.sizes["particle"]
    pairs = cj >= 0
    assert fabric.attrs["coordination_number"] == pytest.approx(2 * pairs.sum() / n, rel=1e-15)
    assert fabric.attrs["contacts"] == pairs.sum()
    assert fabric.attrs["wall_contacts"] == (~pairs).sum()
    rattler = _rattlers(ci, cj, n)
    assert fabric.attrs["rattlers"] == rattler.sum() > 0
    alive = pairs & ~rattler[ci] & ~rattler[np.where(pairs, cj, 0)]
    assert fabric.attrs["mechanical_coordination_number"] == pytest.approx(
        2 * alive.sum() / (n - rattler.sum()), rel=1e-15)


def test_love_weber_stress_matches_engine(state, fabric):
    """Same contacts, same formula (method.md: sigma_ab = (1/A) sum F_a l_b, branch vectors
    between body centres), same area (the domain box): to 1e-9 relative."""
    for ours, engine in (("stress_xx", "stress_xx"), ("stress_yy", "stress_yy"),
                         ("stress_xy", "stress_xy")):
        np.testing.assert_allclose(fabric.attrs[ours], state.attrs[engine], rtol=1e-9, atol=0,
                                   err_msg=f"{ours} vs engine {engine}")
    xmin, xmax, ymin, ymax = (state.attrs[k] for k in ("xmin", "xmax", "ymin", "ymax"))
    assert fabric.attrs["area"] == (xmax - xmin) * (ymax - ymin)


def test_love_weber_stress_xy_same_convention_as_engine(state, fabric):
    np.testing.assert_allclose(fabric.attrs["stress_xy"], state.attrs["stress_xy"], rtol=1e-9,
                               atol=0)


@pytest.fixture(scope="module")
def clumped(state):
    """The jammed state with 30 disjoint touching pairs made rigid 2-disk clumps, relaxed
    10 000 more steps: (engine RunResult, analysis dataset)."""
    from gcrflow.engine import run
    from gcrflow.io.scene import dataset_to_scene, scene_to_dataset

    scene = dataset_to_scene(state, source="state")
    clump = np.full(scene.count, -1, np.int32)
    used: set[int] = set()
    for i, j in zip(state["contact_i"].values, state["contact_j"].values, strict=True):
        if j >= 0 and i not in used and j not in used and len(used) < 60:
            clump[[i, j]] = len(used) // 2
            used |= {int(i), int(j)}
    scene.clump = clump
    result = run(scene, 10_000)
    return result, analyze_dataset(scene_to_dataset(result.scene, result), source="clumped")


def _wall_stress(result):
    """(sxx, syy) the walls apply, over the area they enclose (walls: bottom, right, top,
    left), and that area."""
    p0 = result.scene.walls.p0
    width, height = p0[1, 0] - p0[3, 0], p0[2, 1] - p0[0, 1]
    force = result.wall_force
    return force[1, 0] / height, force[2, 1] / width, width * height


def test_clumped_love_weber_equals_wall_stress(clumped):
    """In equilibrium the Love-Weber stress (body-centre branch vectors, clump-internal
    contacts left out), rescaled to the wall-enclosed area, is the stress the walls apply."""
    result, fab = clumped
    assert fab.attrs["bodies"] == 256 - 30
    sxx, syy, enclosed = _wall_stress(result)
    scale = fab.attrs["area"] / enclosed
    assert fab.attrs["stress_xx"] * scale == pytest.approx(sxx, rel=1e-6)
    assert fab.attrs["stress_yy"] * scale == pytest.approx(syy, rel=1e-6)


def test_clumped_love_weber_matches_engine(clumped):
    result, fab = clumped
    np.testing.assert_allclose(fab.attrs["stress_xx"], result.stress[0, 0], rtol=1e-9, atol=0)


def test_rose_forces_and_fractions_match_direct_counts(state, fabric):
    cj = state["contact_j"].values
    pair = cj >= 0
    fn, ft = state["fn"].values[pair], state["ft"].values[pair]
    pdf = fabric["contact_normal_pdf"].values
    width = 2 * np.pi / 36
    assert pdf.sum() * width == pytest.approx(1.0, rel=1e-12)
    np.testing.assert_allclose(pdf[:18], pdf[18:], rtol=1e-12)  # n and -n both counted
    mfn = np.nan_to_num(fabric["mean_normal_force"].values)
    assert np.sum(pdf * mfn) * width == pytest.approx(fn.mean(), rel=1e-12)
    assert fabric.attrs["strong_contact_fraction"] == pytest.approx(
        np.mean(fn > fn.mean()), rel=1e-15)
    loaded = fn > 0
    sliding = loaded & (np.abs(ft) >= (1 - 1e-3) * 0.5 * fn)
    assert fabric.attrs["sliding_fraction"] == pytest.approx(sliding.sum() / loaded.sum(),
                                                             rel=1e-15)
    assert fabric.attrs["force_chain_count"] > 0
    assert 0 <= fabric.attrs["principal_stress_direction"] < 180


def test_mu_option_reaches_sliding_fraction(files, tmp_path):
    out = tmp_path / "mu0.nc"
    assert cli.main(["-q", "analyze", str(files["state"]), "--out", str(out), "--mu", "0"]) == 0
    with xr.open_dataset(out) as ds:
        # with mu = 0 every loaded contact is on the Coulomb cap
        assert ds.attrs["sliding_fraction"] == 1.0
        assert ds.attrs["sliding_mu"] == 0.0
        assert json.loads(ds.attrs["config_json"])["analyze"]["mu"] == 0.0


def test_broken_bonds_counted(state):
    ds = state.copy()
    for name, values in (("bond_i", [0, 1, 2]), ("bond_j", [1, 2, 3]),
                         ("bond_rest", [2e-3, 2e-3, 2e-3]), ("bond_broken", [1, 0, 2])):
        ds[name] = ("bond", np.asarray(values))
    assert analyze_dataset(ds, source="bonded").attrs["broken_bonds"] == 2


def test_figures_written(files):
    figs = sorted(p.name for p in files["figs"].iterdir())
    assert figs == ["fabric_force_chain_map.png", "fabric_rose_diagram.png"]
    for name in figs:
        data = (files["figs"] / name).read_bytes()
        assert data.startswith(b"\x89PNG\r\n\x1a\n") and len(data) > 10_000, name


# ------------------------------------------------------------------------------ refusals


def test_scene_without_contacts_refused(files, tmp_path, capsys):
    out = tmp_path / "fabric.nc"
    figs = tmp_path / "figs"
    _refused(["analyze", str(files["scene"]), "--out", str(out), "--figures", str(figs)],
             capsys, out, files["scene"], "'contact_i'", "no contact list")
    assert not figs.exists()


def test_partial_contact_list_refused(state, tmp_path, capsys):
    bad = tmp_path / "no_fn.nc"
    write_dataset(state.drop_vars("fn"), bad)
    out = tmp_path / "fabric.nc"
    _refused(["analyze", str(bad), "--out", str(out)], capsys, out, bad, "'fn'", "missing")


def test_bad_contact_index_refused(state, tmp_path, capsys):
    ds = state.copy(deep=True)
    ds["contact_j"].values[3] = 10_000
    bad = tmp_path / "bad_j.nc"
    write_dataset(ds, bad)
    out = tmp_path / "fabric.nc"
    _refused(["analyze", str(bad), "--out", str(out)], capsys, out, bad, "'contact_j'", "10000")


def test_missing_input_refused(tmp_path, capsys):
    out = tmp_path / "fabric.nc"
    _refused(["analyze", str(tmp_path / "nope.nc"), "--out", str(out)], capsys, out,
             "nope.nc", "no such file")


def test_figures_path_not_a_directory_refused(files, tmp_path, capsys):
    not_dir = tmp_path / "file.txt"
    not_dir.write_text("x")
    out = tmp_path / "fabric.nc"
    _refused(["analyze", str(files["state"]), "--out", str(out), "--figures", str(not_dir)],
             capsys, out, "--figures", "not a directory")


def test_open_scene_dataset_source_named(files):
    """analyze_dataset names the file the dataset came from when no source is given."""
    ds = open_scene_dataset(files["scene"])
    with pytest.raises(ValueError, match="scene.nc: variable 'contact_i'"):
        analyze_dataset(ds)
