"""Cross-check of the engine against LAMMPS ``pair_style gran/hooke/history`` (2D disks).

The same dense, frictional, periodic disk state (2,000 disks, diameters 1-2 mm, packing
fraction 0.85, kn = 1e5 N/m, ks = kn / 2 = LAMMPS kt, friction 0.5, no damping) with random
velocities and spins, so that contacts open, close and slide and the shear history matters,
is advanced 200 steps of the same dt (0.2 of the engine's critical step) by both codes.
Compared at steps 0, 100 and 200: positions, velocities, angular velocities, per-particle
forces and torques, every contact (matched by its atom-id pair: normal and shear force),
the contact count and the stress tensor (LAMMPS: virial-only pressure tensor).

Tolerances, and why. Both codes are double-precision velocity Verlet with the same contact
law term by term, so they differ only by floating-point rounding: the order of the force
sums, periodic images (LAMMPS stores ghost atoms at x + L, rounded, the engine takes the
minimum image of x_i - x_j) and the rounding of the masses. At step 0 the only difference is
the law evaluated on identical inputs: the cancellation in r_i + r_j - |x_i - x_j| on
positions of order L = 0.065 m puts the floor at kn ulp(L) ~ 1e-12 N, measured 4e-13 of the
largest normal force. The dynamics then amplify the difference chaotically, about tenfold
every 200 steps here (measured at steps 1 / 100 / 200 / 400 / 1000, relative to the largest
value: velocities 3e-14 / 6e-12 / 1.4e-11 / 1.4e-10 / 4e-9, contact forces 4e-13 / 2.4e-12 /
4.9e-12 / 7e-11 / 5e-9; positions 2e-16 / 4e-14 / 2e-13 / 1.2e-12 / 7e-11 of the smallest
diameter; stress 4e-15 / 2e-14 / 2e-14 / 9e-14 / 5e-12; contact sets identical). The
tolerances, 1e-8 on velocities, spins and forces, 1e-10 d_min on positions and 1e-10 on the
stress, are 2.5 to 3 decades above the values measured at 200 steps (room for other seeds
and rebuild timings), yet tight enough to catch a parameter off by a part in a million:
giving LAMMPS ks or friction times (1 + 1e-6) makes velocities, spins and forces differ by
1e-6 to 6e-6 at step 200, and kn times (1 + 1e-9) already breaks the stress tolerance (1e-9);
a wrong sign, a missing term or a shear update one step off would be of order 1. The 2-rank
LAMMPS run (domain decomposition, another summation order) meets the same tolerances.
"""

from __future__ import annotations

import os
import shutil
import stat

import numpy as np
import pytest

from gcrflow.engine import Material, Scene, Walls, critical_time_step, run
from gcrflow.io.lammps import (
    LammpsError,
    check_translatable,
    lammps_input,
    parse_dump,
    run_lammps,
    write_lammps_data,
)
from gcrflow.sample.dense import dense_periodic_packing

HAVE_LMP = shutil.which("lmp") is not None

N = 2000
D_MIN, D_MAX = 1e-3, 2e-3
KN = 1e5
MU = 0.5
STEPS = 200
EVERY = 100

#: relative to the largest value of the quantity (positions: to the smallest diameter)
TOL = dict(pos=1e-10, vel=1e-8, omega=1e-8, force=1e-8, stress=1e-10)
#: at step 0 (no dynamics yet): the contact law on identical inputs
TOL_STEP0 = 1e-11


def _moving_packing() -> tuple[Scene, float]:
    scene = dense_periodic_packing(N, D_MIN, D_MAX, 0.85, KN, MU, seed=7, threads=1)
    rng = np.random.default_rng(3)
    scene.vel = rng.normal(0.0, 0.02, (N, 2))
    scene.omega = rng.normal(0.0, 0.02, N) / scene.radius
    dt = 0.2 * critical_time_step(scene)
    return scene, dt


@pytest.fixture(scope="module")
def case():
    scene, dt = _moving_packing()
    # one thread: bit-identical to any thread count, and immune to oversubscribed cores
    engine = {k: run(scene, k, dt=dt, threads=1) for k in range(0, STEPS + 1, EVERY)}
    return scene, dt, engine


def _compare(scene: Scene, result, frame) -> dict[str, float]:
    """Largest differences engine - LAMMPS, each relative to its natural scale."""
    n = scene.count
    lx = scene.box[1] - scene.box[0]
    ly = scene.box[3] - scene.box[2]
    e = result.scene
    dpos = e.pos - frame["pos"]
    dpos[:, 0] -= lx * np.round(dpos[:, 0] / lx)
    dpos[:, 1] -= ly * np.round(dpos[:, 1] / ly)
    c = result.contacts
    lc = frame["contacts"]
    key_e = c.i.astype(np.int64) * n + c.j
    key_l = lc["i"] * n + lc["j"]
    common, ie, il = np.intersect1d(key_e, key_l, return_indices=True)
    only = np.setxor1d(key_e, key_l)
    # a pair listed by one code only must be grazing (overlap at the rounding level)
    a, b = only // n, only % n
    d = e.pos[a] - e.pos[b]
    d[:, 0] -= lx * np.round(d[:, 0] / lx)
    d[:, 1] -= ly * np.round(d[:, 1] / ly)
    grazing = np.abs(e.radius[a] + e.radius[b] - np.hypot(d[:, 0], d[:, 1]))
    fmax = float(np.max(np.abs(lc["fn"])))
    # per-particle force and torque from the engine's contacts: the force of i on j is
    # fn n + ft t (t = n rotated +90 degrees), its torques -r ft on both disks
    f_on_j = np.column_stack([c.fn * c.nx - c.ft * c.ny, c.fn * c.ny + c.ft * c.nx])
    force = np.zeros((n, 2))
    torque = np.zeros(n)
    np.add.at(force, c.i, -f_on_j)
    np.add.at(force, c.j, f_on_j)
    np.add.at(torque, c.i, -e.radius[c.i] * c.ft)
    np.add.at(torque, c.j, -e.radius[c.j] * c.ft)
    s, p = result.stress, frame["pressure"]
    # LAMMPS keeps xx, yy and xy = sum l_x f_y / A of the virial (l = x_i - x_j, f the force
    # on i); the engine's Love-Weber tensor is sigma_ab = sum f_a l_b / A (method.md), not
    # symmetric out of equilibrium, so LAMMPS' xy is the engine's sigma_yx
    ds = np.array([s[0, 0] - p[0, 0], s[1, 1] - p[1, 1], s[1, 0] - p[0, 1]])
    return dict(
        pos=float(np.max(np.abs(dpos))) / D_MIN,
        vel=float(np.max(np.abs(e.vel - frame["vel"]))) / float(np.max(np.abs(frame["vel"]))),
        omega=float(np.max(np.abs(e.omega - frame["omega"])))
        / float(np.max(np.abs(frame["omega"]))),
        fn=float(np.max(np.abs(c.fn[ie] - lc["fn"][il]))) / fmax,
        ft=float(np.max(np.abs(c.ft[ie] - lc["ft"][il]))) / fmax,
        particle_force=float(np.max(np.abs(force - frame["force"]))) / fmax,
        particle_torque=float(np.max(np.abs(torque - frame["torque"]))) / (fmax * D_MAX),
        stress=float(np.max(np.abs(ds))) / float(np.max(np.abs(p))),
        contacts_engine=c.count,
        contacts_lammps=frame["contact_count"],
        unmatched=int(only.size),
        unmatched_overlap=float(np.max(grazing, initial=0.0)) / D_MIN,
        sliding=float(np.mean(np.abs(c.ft) >= 0.999 * MU * c.fn)),
    )


def _check(scene, engine, lammps) -> None:
    for step, result in engine.items():
        diff = _compare(scene, result, lammps["frames"][step])
        print(f"\nstep {step} ({lammps['ranks']} rank(s)): "
              + ", ".join(f"{k} {v:.3g}" for k, v in diff.items()))
        assert diff["unmatched"] == 0 or diff["unmatched_overlap"] < 1e-9, diff
        assert abs(diff["contacts_engine"] - diff["contacts_lammps"]) <= diff["unmatched"]
        if step == 0:
            assert diff["fn"] < TOL_STEP0 and diff["ft"] < TOL_STEP0, diff
            assert diff["particle_force"] < TOL_STEP0, diff
        for name, key in (("pos", "pos"), ("vel", "vel"), ("omega", "omega"),
                          ("force", "fn"), ("force", "ft"), ("force", "particle_force"),
                          ("force", "particle_torque"), ("stress", "stress")):
            assert diff[key] < TOL[name], f"step {step}: {key} differs by {diff[key]:.3g}"
    # the run exercised what it is meant to: contacts changed and many slide
    first, last = engine[0].contacts.count, engine[STEPS].contacts.count
    assert abs(last - first) > 0.05 * first
    assert _compare(scene, engine[STEPS], lammps["frames"][STEPS])["sliding"] > 0.05


@pytest.mark.lammps
@pytest.mark.skipif(not HAVE_LMP, reason="LAMMPS binary lmp not on PATH")
def test_one_rank_matches_engine(case, tmp_path):
    scene, dt, engine = case
    lammps = run_lammps(scene, STEPS, dt, ranks=1, workdir=tmp_path, dump_every=EVERY)
    assert sorted(lammps["frames"]) == sorted(engine)
    _check(scene, engine, lammps)


@pytest.mark.lammps
@pytest.mark.skipif(shutil.which("mpirun") is None, reason="mpirun not on PATH")
@pytest.mark.skipif(not HAVE_LMP, reason="LAMMPS binary lmp not on PATH")
def test_two_ranks_match_engine(case, tmp_path):
    scene, dt, engine = case
    lammps = run_lammps(scene, STEPS, dt, ranks=2, workdir=tmp_path, dump_every=EVERY)
    log = (tmp_path / "log.lammps").read_text()
    assert "2 by 1 by 1 MPI processor grid" in log or "1 by 2 by 1 MPI processor grid" in log
    _check(scene, engine, lammps)


@pytest.mark.lammps
@pytest.mark.skipif(not HAVE_LMP, reason="LAMMPS binary lmp not on PATH")
def test_disks_outside_the_periodic_box_and_contacts_across_it(tmp_path):
    """A 4 x 4 lattice of touching disks, every row and column closing through the periodic
    boundary, two centres given one period outside the box (LAMMPS remaps them)."""
    length = 0.02
    x = np.repeat(np.arange(4), 4) * 0.005 + 0.0025
    y = np.tile(np.arange(4), 4) * 0.005 + 0.0025
    x[0] -= length
    x[5] += length
    x[10] += 1e-4
    scene = Scene.from_arrays(
        x, y, np.full(16, 0.00251), Material(kn=1e5, ks=5e4, friction=0.5),
        (0.0, length, 0.0, length), periodic=(True, True), vx=np.linspace(-0.01, 0.01, 16),
        omega=np.linspace(1.0, -1.0, 16),
    )
    lammps = run_lammps(scene, 20, 1e-6, workdir=tmp_path, dump_every=10)
    for step in (0, 10, 20):
        engine = run(scene, step, dt=1e-6, threads=1)
        frame = lammps["frames"][step]
        d = engine.scene.pos - frame["pos"]
        d -= length * np.round(d / length)
        assert np.max(np.abs(d)) < 1e-12 * length
        assert np.max(np.abs(engine.scene.vel - frame["vel"])) < 1e-12
        assert engine.contacts.count == frame["contact_count"] == 31
        np.testing.assert_allclose(engine.stress[0, 0], frame["pressure"][0, 0], rtol=1e-12)


# ---- the translation itself (no LAMMPS needed) ----------------------------------------------


def _small_scene() -> Scene:
    rng = np.random.default_rng(0)
    n = 50
    mat = Material(kn=2e5, ks=7e4, friction=0.3, density=2000.0)
    return Scene.from_arrays(
        rng.uniform(0, 0.1, n), rng.uniform(-0.05, 0.05, n), rng.uniform(2e-3, 4e-3, n), mat,
        (0.0, 0.1, -0.05, 0.05), vx=rng.normal(size=n), vy=rng.normal(size=n),
        omega=rng.normal(size=n), periodic=(True, True),
    )


def test_data_file_round_trips_every_double(tmp_path):
    scene = _small_scene()
    path = write_lammps_data(scene, tmp_path / "data.lmp")
    text = path.read_text().splitlines()
    start = text.index("Atoms # sphere") + 2
    atoms = np.array([line.split() for line in text[start:start + scene.count]], float)
    vstart = text.index("Velocities") + 2
    vel = np.array([line.split() for line in text[vstart:vstart + scene.count]], float)
    assert np.array_equal(atoms[:, 0], np.arange(1, scene.count + 1))
    assert np.all(atoms[:, 1] == 1)
    assert np.array_equal(0.5 * atoms[:, 2], scene.radius)
    assert np.array_equal(atoms[:, 4:6], scene.pos)
    assert np.all(atoms[:, 6] == 0)
    assert np.array_equal(vel[:, 1:3], scene.vel)
    assert np.array_equal(vel[:, 6], scene.omega)
    assert np.all(vel[:, 3:6] == 0)
    # LAMMPS' sphere mass 4/3 pi r^3 rho3 is the disk mass rho pi r^2
    r = scene.radius
    np.testing.assert_allclose(4.0 / 3.0 * np.pi * r**3 * atoms[:, 3],
                               scene.material.density * np.pi * r**2, rtol=1e-14)
    assert "0 0.10000000000000001 xlo xhi" in text
    assert "-0.050000000000000003 0.050000000000000003 ylo yhi" in text


def test_input_script_carries_the_law():
    scene = _small_scene()
    script = lammps_input(scene, 300, 1e-6, 100)
    lines = [" ".join(line.split()) for line in script.splitlines()]
    for expected in (
        "units si", "dimension 2", "boundary p p p", "atom_style sphere", "comm_modify vel yes",
        "newton off", "pair_style gran/hooke/history 200000 70000 0.0 0.0 0.29999999999999999 0",
        "set group all density/disc 2000", "fix integrate all nve/sphere disc",
        "fix planar all enforce2d", "timestep 9.9999999999999995e-07", "run 300",
        "compute pvir all pressure NULL virial", "thermo 100",
    ):
        assert expected in lines, expected
    assert any(line.startswith("dump atoms all custom 100 ") and "omegaz" in line
               and "tqz" in line for line in lines)
    with pytest.raises(ValueError, match="dump_every"):
        lammps_input(scene, 10, 1e-6, 0)
    with pytest.raises(ValueError, match="must divide"):
        lammps_input(scene, 10, 1e-6, 3)


def test_untranslatable_scenes_are_refused():
    scene = _small_scene()
    bounded = scene.copy()
    bounded.periodic = (True, False)
    with pytest.raises(ValueError, match="periodic"):
        check_translatable(bounded)
    damped = scene.copy()
    damped.material = Material(kn=2e5, ks=7e4, friction=0.3, damping_ratio=0.1)
    with pytest.raises(ValueError, match="damping_ratio"):
        check_translatable(damped)
    walled = scene.copy()
    walled.walls = Walls.from_segments([[0.0, -0.05, 0.1, -0.05]])
    with pytest.raises(ValueError, match="walls"):
        check_translatable(walled)


def test_failure_names_the_command_and_the_log_tail(tmp_path):
    fake = tmp_path / "fake_lmp"
    fake.write_text("#!/bin/sh\necho 'ERROR: Lost atoms: original 50 current 49' > log.lammps\n"
                    "echo 'Last command: run 10' >> log.lammps\nexit 1\n")
    fake.chmod(fake.stat().st_mode | stat.S_IXUSR)
    with pytest.raises(LammpsError) as info:
        run_lammps(_small_scene(), 10, 1e-6, workdir=tmp_path / "work", lmp=str(fake))
    message = str(info.value)
    assert str(fake) in message and "exit code 1" in message
    assert "Lost atoms" in message and "Last command: run 10" in message
    with pytest.raises(LammpsError, match="not found on PATH"):
        run_lammps(_small_scene(), 10, 1e-6, lmp="no-such-lmp-binary")


def test_dump_parser_reads_frames(tmp_path):
    path = tmp_path / "x.dump"
    path.write_text(
        "ITEM: TIMESTEP\n0\nITEM: NUMBER OF ATOMS\n2\nITEM: BOX BOUNDS pp pp pp\n0 1\n0 1\n"
        "-1 1\nITEM: ATOMS id x\n2 0.5\n1 0.25\nITEM: TIMESTEP\n5\nITEM: NUMBER OF ENTRIES\n0\n"
        "ITEM: BOX BOUNDS pp pp pp\n0 1\n0 1\n-1 1\nITEM: ENTRIES c_a c_b\n"
    )
    frames = parse_dump(path)
    assert sorted(frames) == [0, 5]
    assert frames[0][0] == ["id", "x"] and frames[0][1].tolist() == [[2, 0.5], [1, 0.25]]
    assert frames[5][1].shape == (0, 2)
    assert os.path.exists(path)
