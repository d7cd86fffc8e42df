"""Exact restarts: a run split into chunks, in memory or through a written scene file, is
bit-identical to the uninterrupted run (same thread count), for both integrators, with
disks, clumps, servo walls, bonds, friction, rolling, dashpot and local damping."""

from __future__ import annotations

import numpy as np
import pytest
import xarray as xr

from gcrflow.engine import run
from gcrflow.io.scene import read_scene, write_scene

from .scenes import differences, periodic_gas, pile, result_bits, scene_bits

A, B = 300, 400  # steps of the two chunks
#: a thin neighbour skin, so that both chunks rebuild their lists several times
SKIN = 0.05 * 2e-3


@pytest.fixture(scope="module", params=["disks", "clumps_bonds"])
def scene(request):
    if request.param == "disks":
        return pile(seed=1)
    return pile(seed=2, clumps=True, bonds=True)


#: renumber the particles by cell at steps 250 and 500: one inside each chunk (150: the split
#: at step 300 falls on a renumbering step)
EVERY = 250


@pytest.mark.parametrize("every", [None, EVERY, 150])
@pytest.mark.parametrize("integrator", ["verlet", "leapfrog"])
def test_chunked_run_is_bit_identical(scene, integrator, every):
    kw = dict(integrator=integrator, skin=SKIN)
    if every:
        kw["cell_sort_every"] = every
    whole = run(scene, A + B, **kw)
    first = run(scene, A, **kw)
    second = run(first.scene, B, dt=first.dt, **kw)
    # (renumbering every 150 steps, each stretch starts on fresh lists: the settling pile
    # may need no rebuild in one)
    assert first.rebuilds > 0 and (second.rebuilds > 0 or every == 150)
    assert first.scene.history.i.size > 0
    assert differences(result_bits(second), result_bits(whole)) == []
    if scene.bonds.count:  # the run did break bonds, on both sides of the restart
        assert 0 < np.count_nonzero(whole.scene.bonds.broken)


@pytest.mark.parametrize("integrator", ["verlet", "leapfrog"])
def test_restart_through_a_written_scene(scene, integrator, tmp_path):
    kw = dict(integrator=integrator, skin=SKIN, cell_sort_every=EVERY)
    whole = run(scene, A + B, **kw)
    first = run(scene, A, **kw)
    path = tmp_path / "a.nc"
    write_scene(first.scene, path, first)
    back = read_scene(path)
    # the file carries the loop state, the particle order the run ended in at least
    assert back.restart is not None and back.restart.order is not None
    assert differences(scene_bits(back), scene_bits(first.scene)) == []
    second = run(back, B, dt=first.dt, **kw)
    assert differences(result_bits(second), result_bits(whole)) == []


def test_two_threads_chunked(scene):
    """The same with the parallel kernels on 2 threads (bit-identical to 1 thread too)."""
    whole = run(scene, A + B, threads=2, skin=SKIN)
    second = run(run(scene, A, threads=2, skin=SKIN).scene, B, dt=whole.dt, threads=2,
                 skin=SKIN)
    assert differences(result_bits(second), result_bits(whole)) == []
    one = run(scene, A + B, threads=1, skin=SKIN)
    assert differences(result_bits(whole), result_bits(one)) == []


def test_changed_scene_recomputes_its_forces(scene):
    """A scene changed after the run (radii grown, as the preparation does) must not reuse
    the stale forces: the restart state is dropped, and the next run starts as from a fresh
    scene (the same result as a copy without restart state)."""
    first = run(scene, A)
    grown = first.scene.copy()
    grown.radius = grown.radius * 1.001
    fresh = grown.copy()
    fresh.restart = None
    assert differences(result_bits(run(grown, 50)), result_bits(run(fresh, 50))) == []
    # and the restart state of an unchanged scene is used: dropping it changes the result
    # (the stale-free path above is not simply always taken)
    kept = run(first.scene, 50, dt=first.dt)
    dropped_scene = first.scene.copy()
    dropped_scene.restart = None
    dropped = run(dropped_scene, 50, dt=first.dt)
    assert differences(result_bits(kept), result_bits(dropped)) != []


def test_neighbour_skin_does_not_change_the_result(scene):
    """Partners are summed in index order, so when the lists are rebuilt does not matter."""
    a = run(scene, A + B, skin=SKIN)
    b = run(scene, A + B, skin=0.6 * 2e-3)
    assert a.rebuilds > b.rebuilds
    assert differences(result_bits(a), result_bits(b)) == []


@pytest.mark.parametrize("cut", [1300, 4100])
def test_periodic_chunked_run_is_bit_identical(cut):
    """Disks crossing the periodic sides: wrapped at the step they cross, not at a rebuild,
    so the rebuild schedule (which a restart changes) does not round their positions."""
    scene = periodic_gas()
    whole = run(scene, 6000, skin=SKIN)
    first = run(scene, cut, skin=SKIN)
    second = run(first.scene, 6000 - cut, dt=first.dt, skin=SKIN)
    assert np.abs(whole.scene.pos - scene.pos).max() > 0.5 * (scene.box[1] - scene.box[0])
    assert differences(result_bits(second), result_bits(whole)) == []
    assert differences(result_bits(run(scene, 6000, skin=0.3 * 2e-3)), result_bits(whole)) == []


def test_run_command_in_chunks_is_one_call(tmp_path, monkeypatch, capsys):
    """`gcrflow run` advances in chunks between progress reports: the output is the single
    call's, bit for bit (contacts and stress included)."""
    import gcrflow.engine
    from gcrflow import cli

    monkeypatch.setattr(cli, "ADVANCE_CHUNK_S", 1e-9)  # chunks of 1000, then 100 steps
    calls = []

    def counted(scene, steps, **kw):
        calls.append(steps)
        return run(scene, steps, **kw)

    monkeypatch.setattr(gcrflow.engine, "run", counted)
    src, out = tmp_path / "s.nc", tmp_path / "o.nc"
    write_scene(pile(seed=7), src)
    assert cli.main(["-q", "run", str(src), "--steps", "1250", "--out", str(out)]) == 0
    assert calls == [1000, 100, 100, 50]
    whole = run(read_scene(src), 1250)
    back = read_scene(out)
    assert differences(scene_bits(back), scene_bits(whole.scene)) == []
    with xr.open_dataset(out) as ds:
        assert ds["fn"].values.tobytes() == whole.contacts.fn.tobytes()
        assert ds.attrs["stress_xx"] == whole.stress[0, 0]
        assert ds.attrs["dt_critical"] == whole.dt_critical


def _retarget(scene) -> None:
    """What a lab stage does between chunks: the lid's servo force and a wall's velocity."""
    scene.walls.servo_force[3] *= 1.5
    scene.walls.servo_gain[3] *= 0.5
    scene.walls.vel[1] = (-1e-3, 0.0)


def test_retargeted_walls_keep_the_restart_state(scene):
    """A wall's velocity and servo settings are controls, not state: changed between two runs
    they keep the restart state (and its particle order), which moving a wall does not."""
    first = run(scene, A, skin=SKIN, cell_sort_every=EVERY)
    _retarget(first.scene)
    assert first.scene.restart.valid_for(first.scene)
    moved = first.scene.copy()
    moved.walls.p0[1, 0] += 1e-6
    assert not moved.restart.valid_for(moved)


def test_the_continued_run_is_the_prepared_one(scene):
    """The next run of a result's scene goes on in the loop arrays the run ended with (its
    walls re-targeted): bit-identical to preparing the same scene afresh (a copy, which
    drops them), and running that scene a second time gives the same result again."""
    kw = dict(skin=SKIN, cell_sort_every=EVERY)
    first = run(scene, A, **kw)
    _retarget(first.scene)
    fresh = first.scene.copy()
    assert fresh.restart.continuation is None and first.scene.restart.continuation is not None
    continued = run(first.scene, B, dt=first.dt, **kw)
    again = run(first.scene, B, dt=first.dt, **kw)
    prepared = run(fresh, B, dt=first.dt, **kw)
    assert differences(result_bits(continued), result_bits(prepared)) == []
    assert differences(result_bits(again), result_bits(prepared)) == []
    # and the re-targeting acted: the same run without it ends elsewhere
    untouched = run(run(scene, A, **kw).scene, B, dt=first.dt, **kw)
    assert differences(result_bits(untouched), result_bits(continued)) != []
