"""`gcrflow clumps` (method.md stage 2): gradation, outlines, orientations, bad input, engine.

Most checks use a triangular lattice of slightly polydisperse disks (built in milliseconds, no
engine run), large enough for the gradation and orientation statistics; the engine checks use
a small sample prepared by `prepare` (about 400 disks, some 20 s).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import xarray as xr

from gcrflow import cli
from gcrflow.config import load_config
from gcrflow.engine import run
from gcrflow.engine.state import Material, Scene, Walls
from gcrflow.io.provenance import PROVENANCE_KEYS, file_sha256
from gcrflow.io.scene import dataset_to_scene, scene_to_dataset, write_dataset
from gcrflow.sample.clumps import CLUMPS_KEYS, ClumpsError, clumps
from gcrflow.sample.gradation import (
    DEFAULT_GRADATION,
    GradationError,
    coarse_classes,
    passing_percent,
    read_gradation,
)
from gcrflow.sample.outline import (
    draw_orientations,
    expected_orientation_a,
    feret,
    points_in_polygon,
    polygon_moments,
    polygons_overlap,
    random_outline,
    rotate,
)

CLUMP_VARS = ("clump_x", "clump_y", "clump_angle", "clump_size", "clump_aspect",
              "clump_members")
SIEVE_VARS = ("passing_target", "passing_achieved")


def lattice_sample(width: float, height: float, d: float, poly: float = 0.1,
                   seed: int = 0) -> xr.Dataset:
    """A scene dataset: a triangular lattice of disks, diameters uniform in d (1 +- poly),
    spaced so that none touch, in a box of 4 walls."""
    rng = np.random.default_rng(seed)
    a = d * (1 + poly) * 1.001
    rows = int((height - a) / (a * math.sqrt(3) / 2)) + 1
    cols = int((width - a) / a)
    j, i = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    x = (a / 2 + i * a + (j % 2) * a / 2).ravel()
    y = (a / 2 + j * a * math.sqrt(3) / 2).ravel()
    r = 0.5 * d * (1 + poly * rng.uniform(-1, 1, x.size))
    mat = Material(kn=1e8, ks=5e7, friction=0.5, density=2650.0, local_damping=0.7)
    c = [(0, 0), (width, 0), (width, height), (0, height)]
    walls = Walls.from_segments([(*c[k], *c[(k + 1) % 4]) for k in range(4)])
    return scene_to_dataset(Scene.from_arrays(x, y, r, mat, (0, width, 0, height),
                                              walls=walls))


def write_csv(path, rows, header="sieve_mm,passing_percent"):
    path.write_text(header + "\n" + "".join(f"{a},{b}\n" for a, b in rows))
    return path


# --------------------------------------------------------------------------------------------
# gradation tables
# --------------------------------------------------------------------------------------------


def test_default_gradation_is_the_lab_reference_grading():
    g = read_gradation()
    assert g.source == str(DEFAULT_GRADATION)
    np.testing.assert_allclose(g.sieve * 1e3, [0.075, 0.425, 2.36, 4.75, 9.5, 13.2, 19, 26.5])
    np.testing.assert_array_equal(g.passing, [7, 20, 35, 56, 70, 87, 98, 100])
    # log-linear between sieves: exact at the sieves, halfway in log size = halfway in percent
    np.testing.assert_allclose(g.passing_at(g.sieve), g.passing)
    assert g.passing_at(math.sqrt(4.75e-3 * 9.5e-3)) == pytest.approx(63.0)
    bounds, fractions, passing_bs = coarse_classes(g, 4.8e-3)
    np.testing.assert_allclose(bounds * 1e3, [4.8, 9.5, 13.2, 19, 26.5])
    assert passing_bs == pytest.approx(56 + 14 * math.log(4.8 / 4.75) / math.log(2))
    assert fractions.sum() == pytest.approx(1 - passing_bs / 100)
    np.testing.assert_allclose(fractions[1:], [0.17, 0.11, 0.02])


@pytest.mark.parametrize("rows, header, match", [
    ([(1, 10), (2, 50), (4, 40), (8, 100)], None, "line 4: passing_percent = 40 .* must not "
     "decrease"),
    ([(1, 10), (2, 50), (4, 90)], None, "line 4: passing_percent = 90 at the largest sieve"),
    ([(1, 10), (2, 150), (4, 100)], None, "line 3: passing_percent = 150 must be within"),
    ([(1, 10), (0, 50), (4, 100)], None, "line 3: sieve_mm = 0 must be > 0"),
    ([(1, 10), ("x", 50), (4, 100)], None, "line 3: sieve_mm = 'x' is not a number"),
    ([(1, 10), (1, 50), (4, 100)], None, "lines 2 and 3: sieve_mm = 1 appears twice"),
    ([(4, 100)], None, "at least 2 sieves"),
    ([(1, 10), (4, 100)], "size,passing_percent", "column 'sieve_mm' is missing"),
])
def test_bad_gradation_is_refused_naming_file_and_line(tmp_path, rows, header, match):
    path = write_csv(tmp_path / "g.csv", rows, **({"header": header} if header else {}))
    with pytest.raises(GradationError, match=match) as err:
        read_gradation(path)
    assert str(err.value).startswith(str(path))


def test_breaking_sieve_outside_the_grading():
    g = read_gradation()
    for bs in (0.05e-3, 30e-3):
        with pytest.raises(GradationError, match="outside the grading"):
            coarse_classes(g, bs)


def test_passing_percent_counts_grains_below_the_opening():
    sizes, masses = np.array([1.0, 2.0, 3.0]), np.array([1.0, 2.0, 3.0])
    np.testing.assert_allclose(passing_percent([0.5, 2.0, 2.5, 4.0], sizes, masses, 6.0),
                               [0, 100 / 6, 50, 100])


# --------------------------------------------------------------------------------------------
# outlines and orientations
# --------------------------------------------------------------------------------------------


def test_polygon_geometry_is_exact_on_a_rectangle():
    rect = np.array([[-2, -1], [2, -1], [2, 1], [-2, 1]], float)
    turned = rotate(rect, 0.7) + [3.0, -1.0]
    area, cx, cy, axis = polygon_moments(turned)
    assert (area, cx, cy, axis) == pytest.approx((8.0, 3.0, -1.0, 0.7))
    assert feret(turned) == pytest.approx((2.0, math.sqrt(20)))
    inside = points_in_polygon([3.0, 3.0 + 2.1 * math.cos(0.7), 3 + 1.9 * math.cos(0.7)],
                               [-1.0, -1.0 + 2.1 * math.sin(0.7), -1 + 1.9 * math.sin(0.7)],
                               turned)
    assert inside.tolist() == [True, False, True]
    assert polygons_overlap(rect, rect + [3.9, 0.5])
    assert not polygons_overlap(rect, rect + [4.1, 0.0])
    assert polygons_overlap(rect, 0.5 * rect)  # one inside the other: no edge crossing


def test_random_outline_is_star_shaped_and_elongated():
    rng = np.random.default_rng(3)
    for _ in range(50):
        poly = random_outline(rng, int(rng.integers(3, 13)), 1.8, 0.3)
        area, cx, cy, axis = polygon_moments(poly)
        assert area > 0 and abs(cx) < 1e-12 and abs(cy) < 1e-12
        angles = np.unwrap(np.arctan2(poly[:, 1], poly[:, 0]))
        assert np.all(np.diff(angles) > 0) and angles[-1] - angles[0] < 2 * np.pi
    # without roughness the long axis is x and the Feret ratio is near the elongation
    poly = random_outline(rng, 64, 2.0, 0.0)
    width, length = feret(poly)
    axis = polygon_moments(poly)[3]
    assert min(axis, np.pi - axis) < 0.02
    assert length / width == pytest.approx(2.0, rel=0.01)


@pytest.mark.parametrize("kappa", [0.5, 2.0, 8.0])
def test_von_mises_orientation_anisotropy_matches_2_i1_over_i0(kappa):
    a = expected_orientation_a("von_mises", kappa)
    # 2 I1 / I0 from the power series, independent of the quadrature in the code
    k = np.arange(60)
    lgam = np.array([math.lgamma(v + 1) for v in k])
    i0 = np.sum(np.exp(2 * k * math.log(kappa / 2) - 2 * lgam))
    i1 = np.sum(np.exp((2 * k + 1) * math.log(kappa / 2) - lgam - np.array(
        [math.lgamma(v + 2) for v in k])))
    assert a == pytest.approx(2 * i1 / i0, rel=1e-12)
    theta0 = math.radians(30.0)
    theta = draw_orientations(np.random.default_rng(1), 200_000, "von_mises", theta0, kappa)
    assert theta.min() >= 0 and theta.max() < np.pi
    sample_a = 2 * np.mean(np.cos(2 * (theta - theta0)))
    assert sample_a == pytest.approx(a, abs=0.01)
    assert abs(np.mean(np.sin(2 * (theta - theta0)))) < 0.01
    uniform = draw_orientations(np.random.default_rng(1), 200_000, "uniform", 0.0, 0.0)
    assert abs(2 * np.mean(np.exp(2j * uniform))) < 0.01
    assert expected_orientation_a("uniform", kappa) == 0.0


# --------------------------------------------------------------------------------------------
# the stage on lattice samples
# --------------------------------------------------------------------------------------------


def _check_aggregates(ds: xr.Dataset) -> None:
    """Members inside their outline, outlines inside the walls and disjoint, tables agree."""
    x, y, agg = ds["x"].values, ds["y"].values, ds["aggregate"].values
    n = ds.sizes["clump"]
    polys = []
    for c in range(n):
        ox, oy = ds["clump_outline_x"].values[c], ds["clump_outline_y"].values[c]
        poly = np.column_stack([ox[np.isfinite(ox)], oy[np.isfinite(oy)]])
        polys.append(poly)
        inside = points_in_polygon(x, y, poly)
        np.testing.assert_array_equal(inside, agg == c)  # every centre inside joins, only they
        assert poly[:, 0].min() >= ds.attrs["xmin"] and poly[:, 0].max() <= ds.attrs["xmax"]
        assert poly[:, 1].min() >= ds.attrs["ymin"] and poly[:, 1].max() <= ds.attrs["ymax"]
        assert feret(poly)[0] == pytest.approx(ds["clump_size"].values[c], rel=1e-9)
    for a in range(n):
        for b in range(a + 1, n):
            assert not polygons_overlap(polys[a], polys[b]), (a, b)
    np.testing.assert_array_equal(ds["clump_members"].values, np.bincount(agg[agg >= 0],
                                                                          minlength=n))
    r = ds["radius"].values
    area = np.pi * r**2
    assert ds.attrs["coarse_fraction"] == pytest.approx(area[agg >= 0].sum() / area.sum())
    fine = agg < 0
    recomputed = passing_percent(
        ds["sieve"].values, np.concatenate([2 * r[fine], ds["clump_size"].values]),
        np.concatenate([area[fine], ds["clump_area"].values]), area.sum())
    np.testing.assert_allclose(ds["passing_achieved"].values, recomputed)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_gradation_within_3_points_on_the_default_biaxial_specimen(seed):
    # the default biaxial specimen (0.1 m x 0.2 m) of 0.8 mm disks: ~29,000 disks, BS = 4.8 mm,
    # aggregates 4.8 to 26.5 mm; the largest holds ~2 % of the solid area, so half an aggregate
    # (the placement's granularity) is well inside 3 points
    sample = lattice_sample(0.1, 0.2, 0.0008)
    ds = clumps(load_config(overrides=[f"seed={seed}"]), sample)
    above = ds["sieve"].values >= ds.attrs["bs"]
    assert above.sum() == 5
    error = np.abs(ds["passing_achieved"] - ds["passing_target"]).values[above]
    assert error.max() <= 3.0, ds[list(SIEVE_VARS)].to_dataframe()
    assert ds.attrs["gradation_error"] == pytest.approx(error.max())
    assert ds.attrs["coarse_fraction"] == pytest.approx(ds.attrs["coarse_fraction_target"],
                                                        abs=0.01)
    assert ds.attrs["unplaced_aggregates"] == 0
    assert ds.attrs["bs"] == pytest.approx(6 * 2 * sample["radius"].values.mean())
    _check_aggregates(ds)
    # rigid: one clump per aggregate
    np.testing.assert_array_equal(ds["clump"].values, ds["aggregate"].values)
    assert ds.sizes["clump"] == ds.attrs["clumps"] > 30


def _orientation_config(tmp_path, **orientation):
    # many small, elongated aggregates (4.8 to 6.7 mm of 0.8 mm disks): ~190 on 0.15 m x 0.15 m
    path = write_csv(tmp_path / "small.csv", [(0.075, 0), (4, 40), (6.7, 100)])
    sets = [f"clumps.gradation={path}", "clumps.shape.elongation_min=1.6",
            "clumps.shape.elongation_max=2.2", "clumps.shape.angularity_max=0.15"]
    sets += [f"clumps.orientation.{k}={v}" for k, v in orientation.items()]
    return load_config(overrides=sets)


def test_uniform_orientations_give_near_zero_anisotropy(tmp_path):
    ds = clumps(_orientation_config(tmp_path), lattice_sample(0.15, 0.15, 0.0008))
    n = ds.attrs["clumps"]
    assert n > 150
    # isotropic axes: a is Rayleigh-distributed with sigma = sqrt(2 / n) (~0.1); 4 sigma
    assert ds.attrs["orientation_a"] < 4 * math.sqrt(2 / n)
    assert ds.attrs["orientation_a_expected"] == 0.0
    assert ds.attrs["gradation_error"] < 3.0
    assert ds["orientation_pdf"].sum().item() * math.radians(10) == pytest.approx(1.0)


def test_preferred_orientation_gives_its_expected_anisotropy(tmp_path):
    kappa, direction = 2.0, 30.0
    config = _orientation_config(tmp_path, distribution="von_mises", concentration=kappa,
                                 direction=direction)
    ds = clumps(config, lattice_sample(0.15, 0.15, 0.0008))
    n = ds.attrs["clumps"]
    expected = expected_orientation_a("von_mises", kappa)
    assert ds.attrs["orientation_a_expected"] == pytest.approx(expected)
    # sampling spread of 2 cos(2 (theta - theta0)) for a von Mises on 2 theta
    phi = np.linspace(-np.pi, np.pi, 4096, endpoint=False)
    w = np.exp(kappa * (np.cos(phi) - 1))
    var = 4 * np.sum(np.cos(phi) ** 2 * w) / np.sum(w) - expected**2
    tol = 4 * math.sqrt(var / n)  # ~0.23 for ~190 aggregates
    assert ds.attrs["orientation_a_tensor"] == pytest.approx(expected, abs=tol)
    assert ds.attrs["orientation_a"] == pytest.approx(expected, abs=tol + 0.02)
    assert ds.attrs["orientation_theta"] == pytest.approx(direction, abs=5.0)
    # the member disks' long axes follow the outlines' drawn ones
    d = np.radians(ds["clump_angle"] - ds["clump_drawn_angle"]).values
    assert np.median(np.abs(np.sin(d))) < math.sin(math.radians(5))


def test_bonded_kind_bonds_members_only(tmp_path):
    sample = lattice_sample(0.06, 0.06, 0.002, poly=0.0)  # equal disks, gap 0.1 % of d
    config = load_config(overrides=["clumps.kind=bonded", "clumps.bs_ratio=3",
                                    "clumps.bond_tensile_strength=123",
                                    "clumps.bond_shear_strength=45"])
    ds = clumps(config, sample)
    agg = ds["aggregate"].values
    bi, bj = ds["bond_i"].values, ds["bond_j"].values
    assert (ds["clump"].values == -1).all()  # bonded clusters are free disks
    assert (agg[bi] >= 0).all() and (agg[bi] == agg[bj]).all()
    # the lattice's 6 neighbours (gap 0.1 % of d) are bonded, nothing farther
    gap = np.hypot(ds["x"][bi].values - ds["x"][bj].values, ds["y"][bi].values
                   - ds["y"][bj].values) - 0.002
    assert gap.max() < 0.05 * 0.001 and ds.attrs["bonds"] == bi.size
    members = np.flatnonzero(agg >= 0)
    assert bi.size > 2 * members.size  # interior disks carry 6 bonds, border ones fewer
    assert ds.attrs["bond_tensile_strength"] == 123 and ds.attrs["bond_shear_strength"] == 45
    assert ds.attrs["bond_kn"] == 1e8 and ds.attrs["bond_ks"] == 5e7


# --------------------------------------------------------------------------------------------
# bad input: one error line naming the culprit, exit status 2, no output
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def lattice_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("lattice") / "lattice.nc"
    write_dataset(lattice_sample(0.06, 0.06, 0.002), path)
    return path


def _bad(tmp_path, sets, match, sample, capsys):
    out = tmp_path / "out.nc"
    argv = ["clumps", str(sample), *[a for s in sets for a in ("--set", s)], "--out", str(out)]
    assert cli.main(argv) == 2
    err = [e for e in capsys.readouterr().err.splitlines() if e.startswith("gcrflow: error: ")]
    assert len(err) == 1, err
    assert match in err[0], err[0]
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(out.stem)]


@pytest.mark.parametrize("sets, match", [
    (["clumps.bs_ratio=20"], "mm (clumps.bs_ratio x base diameter) is outside the grading "
     "(0.075 to 26.5 mm)"),
    (["clumps.bs_ratio=1.05"], "mm is not above the largest disk"),
    (["clumps.bs_ratio=0.5"], "clumps.bs_ratio = 0.5: must be > 1"),
    (["clumps.shape.vertices_min=9", "clumps.shape.vertices_max=6"],
     "clumps.shape.vertices_min = 9 is above clumps.shape.vertices_max = 6"),
    (["clumps.kind=glued"], "clumps.kind = 'glued': must be one of rigid, bonded"),
    (["clumps.gradation=/nonexistent/g.csv"], "/nonexistent/g.csv: cannot read the gradation"),
])
def test_bad_config_is_refused(tmp_path, capsys, lattice_file, sets, match):
    _bad(tmp_path, sets, match, lattice_file, capsys)


def test_non_monotonic_gradation_is_refused(tmp_path, capsys, lattice_file):
    path = write_csv(tmp_path / "g.csv", [(1, 10), (10, 60), (20, 55), (30, 100)])
    _bad(tmp_path, [f"clumps.gradation={path}"], f"{path}: line 4: passing_percent = 55 at "
         "sieve 20 mm is below 60", lattice_file, capsys)


def test_bs_below_the_smallest_sieve_is_refused(tmp_path, capsys, lattice_file):
    path = write_csv(tmp_path / "g.csv", [(10, 20), (30, 100)])
    _bad(tmp_path, [f"clumps.gradation={path}", "clumps.bs_ratio=3"], "mm (clumps.bs_ratio x "
         "base diameter) is outside the grading (10 to 30 mm)",
         lattice_file, capsys)


def test_a_clumped_sample_is_refused(tmp_path, capsys):
    sample = lattice_sample(0.06, 0.06, 0.002)
    sample["clump"][:3] = 0
    path = tmp_path / "clumped.nc"
    write_dataset(sample, path)
    _bad(tmp_path, [], "variable 'clump': the sample already has 1 clumps", path, capsys)
    with pytest.raises(ClumpsError, match="already has 1 clumps"):
        clumps(load_config(), sample)
    path.unlink()


def test_no_room_for_any_aggregate_is_refused(tmp_path, capsys):
    # a strip 8 mm high cannot hold any aggregate of 12 mm or more
    path = tmp_path / "strip.nc"
    write_dataset(lattice_sample(0.1, 0.008, 0.002), path)
    _bad(tmp_path, [], "no aggregate could be placed", path, capsys)
    path.unlink()


# --------------------------------------------------------------------------------------------
# the engine runs the output
# --------------------------------------------------------------------------------------------


def _stirred_run(ds: xr.Dataset, steps: int, source):
    """The output as a scene, random velocities of 1 cm/s (collisions), ``steps`` steps."""
    scene = dataset_to_scene(ds, source=source)
    scene.vel[:] = np.random.default_rng(0).normal(0, 0.01, scene.vel.shape)
    result = run(scene, steps)
    assert np.all(np.isfinite(result.scene.pos)) and np.all(np.isfinite(result.scene.vel))
    return scene, result


def _assert_rigid(scene, after, d: float) -> None:
    """Member distances kept within each clump (to 1e-9 d), while the clumps moved by far
    more (in a dense sample, 400 steps at 1 cm/s move them ~1e-7 m)."""
    moved = 0.0
    for c in range(scene.clump_count):
        m = np.flatnonzero(scene.clump == c)
        before = np.hypot(*(scene.pos[m, None] - scene.pos[None, m]).transpose(2, 0, 1))
        now = np.hypot(*(after.pos[m, None] - after.pos[None, m]).transpose(2, 0, 1))
        assert np.abs(now - before).max() < 1e-9 * d, c
        moved = max(moved, float(np.abs(after.pos[m] - scene.pos[m]).max()))
    assert moved > 1e-5 * d


def test_engine_runs_the_rigid_output(tmp_path):
    ds = clumps(load_config(overrides=["clumps.bs_ratio=3"]), lattice_sample(0.06, 0.06, 0.002))
    path = tmp_path / "clumped.nc"
    write_dataset(ds, path)
    with xr.open_dataset(path) as f:  # through the file: the scene contract
        ds = f.load()
    scene, result = _stirred_run(ds, 400, path)
    assert scene.clump_count == ds.attrs["clumps"] >= 2
    _assert_rigid(scene, result.scene, 0.002)


def test_engine_breaks_weak_bonds_only(tmp_path):
    sample = lattice_sample(0.06, 0.06, 0.002, poly=0.0)
    strong = clumps(load_config(overrides=["clumps.kind=bonded", "clumps.bs_ratio=3"]), sample)
    weak = clumps(load_config(overrides=["clumps.kind=bonded", "clumps.bs_ratio=3",
                                         "clumps.bond_tensile_strength=1e-3",
                                         "clumps.bond_shear_strength=1e-3"]), sample)
    _, result = _stirred_run(strong, 300, "strong")
    assert np.count_nonzero(result.scene.bonds.broken) == 0
    _, result = _stirred_run(weak, 300, "weak")
    broken = result.scene.bonds.broken
    assert np.count_nonzero(broken) > 0.5 * broken.size  # 1 cm/s pulls most pairs apart
    assert set(np.unique(broken)) <= {0, 1, 2}


# --------------------------------------------------------------------------------------------
# a prepared sample through the CLI
# --------------------------------------------------------------------------------------------

#: the brief's small specimen: about 900 disks, prepared in some 40 s
SMALL = ["sample.width=0.06", "sample.height=0.06", "sample.base_diameter=0.002"]


@pytest.mark.slow
def test_cli_on_a_prepared_sample(tmp_path, capsys):
    from gcrflow.sample.prepare import prepare

    prepared = tmp_path / "sample.nc"
    write_dataset(prepare(load_config(overrides=SMALL)), prepared)
    out = tmp_path / "clumped.nc"
    sets = [*SMALL, "clumps.bs_ratio=3"]
    argv = ["clumps", str(prepared), *[a for s in sets for a in ("--set", s)], "--out", str(out)]
    assert cli.main(argv) == 0
    assert "clumps = " in capsys.readouterr().err
    with xr.open_dataset(out) as f:
        ds = f.load()
    for name in (*CLUMP_VARS, *SIEVE_VARS, "sieve", "aggregate", "contact_i"):
        assert name in ds.variables and "units" in ds[name].attrs, name
    for name in CLUMP_VARS:
        assert ds[name].dims == ("clump",)
    for key in (*CLUMPS_KEYS, *PROVENANCE_KEYS):
        assert key in ds.attrs, key
    # still a prepared sample for the laboratory tests (the workflow runs biaxial on it)
    from gcrflow.lab.loading import prepared_scene
    from gcrflow.sample.prepare import PREPARE_KEYS, SAMPLE_KEYS

    for key in (*PREPARE_KEYS, *SAMPLE_KEYS):
        assert key in ds.attrs, key
    assert prepared_scene(ds, str(out), "biaxial").clump_count == ds.attrs["clumps"]
    units = json.loads(ds.attrs["attribute_units"])
    assert units["orientation_theta"] == "degree" and units["coarse_fraction"] == "1"
    inputs = {e["name"]: e for e in json.loads(ds.attrs["inputs"])}
    assert inputs["sample"] == {"name": "sample", "path": str(prepared),
                                "sha256": file_sha256(prepared)}
    assert inputs["gradation"]["path"] == str(DEFAULT_GRADATION)
    assert json.loads(ds.attrs["config_json"])["clumps"]["bs_ratio"] == 3
    assert ds.attrs["clumps"] >= 2
    _check_aggregates(ds)
    scene, result = _stirred_run(ds, 400, out)
    _assert_rigid(scene, result.scene, 0.002)
