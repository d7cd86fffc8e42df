"""Where gcrflow's step time goes: each piece of the compiled Verlet step timed on its own.

    python benchmarks/profile_engine.py [--n 22500] [--threads 1,2] [--steps 1000]
        [--state STATE.npz] [--out profile.json]

The benchmark's disk-only state (``gcrflow.bench.benchmark_state``, or a ``state.npz`` that
``gcrflow bench --workdir`` left) is prepared as ``run`` does (``simulation.prepare``), then
each kernel the time loop ``loop.advance`` calls is run ``reps`` times inside a compiled
loop (no Python dispatch in the timing) and its time per call multiplied by its calls per
step: pair_forces, gather_forces, finalize_free (the three parts of compute_forces),
kick (twice a step), drift, max_displacement, check_particles, the energy guard (every 100
steps) and the neighbour rebuild with the critical-step bound that follows it (every
``steps / rebuilds`` steps, measured by a real run). An empty parallel region gives the
fork-join cost per region. The sum is compared with the measured step of ``run``.
The same pieces are timed on the disks renumbered by cell (``gcrflow.bench.cell_sorted``).
Kicks and drifts alternate +h and -h so the state does not walk away.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numba
import numpy as np
from numba import njit, prange

from gcrflow import bench
from gcrflow.engine import guards, loop, run
from gcrflow.engine.integrate import finalize_free, max_displacement
from gcrflow.engine.neighbors import build_pairs, transpose_pairs
from gcrflow.engine.pair_forces import gather_forces, pair_forces
from gcrflow.engine.simulation import prepare

ENERGY_EVERY = 100


@njit
def _rep_pair_forces(reps, particles, nb, physics, dt, update):
    pos, vel, omega, radius, mass, inertia, inv_mass, inv_inertia, clump, fixed = particles
    row_start, pair_j, tr_start, tr_pair, pair_bond, shear, rolling, pair_f, pair_t, pair_fn, \
        ref_pos = nb
    law, wall_law, period, gravity, alpha, max_overlap = physics[:6]
    deep = 0
    for _ in range(reps):
        d, b = pair_forces(pos, vel, omega, radius, inv_mass, row_start, pair_j, shear, rolling,
                           pair_bond, None, None, None, None, None, None, law, period, dt,
                           update, 0, max_overlap, pair_f, pair_t, pair_fn)
        deep += d
    return deep


@njit
def _rep_gather(reps, nb, force, torque):
    row_start, pair_j, tr_start, tr_pair, pair_bond, shear, rolling, pair_f, pair_t = nb[:9]
    for _ in range(reps):
        gather_forces(row_start, tr_start, tr_pair, pair_f, pair_t, force, torque)


@njit
def _rep_finalize(reps, particles, physics, force, torque):
    pos, vel, omega, radius, mass, inertia, inv_mass, inv_inertia, clump, fixed = particles
    for _ in range(reps):
        finalize_free(vel, omega, force, torque, mass, clump, fixed, physics[3], physics[4],
                      pos, physics[6])


@njit
def _rep_compute_forces(reps, particles, nb, physics, force, torque, dt, update):
    for _ in range(reps):
        loop.compute_forces(particles, None, None, None, nb, None, force, torque, physics, dt,
                            update, 0)


@njit
def _rep_kick(reps, particles, force, torque, h):
    for _ in range(reps):
        loop.kick(particles, None, force, torque, h)
        loop.kick(particles, None, force, torque, -h)


@njit
def _rep_drift(reps, particles, dt):
    for _ in range(reps):
        loop.drift(particles, None, dt)
        loop.drift(particles, None, -dt)


@njit
def _rep_travel(reps, pos, ref_pos, period):
    s = 0.0
    for _ in range(reps):
        s += max_displacement(pos, ref_pos, period)
    return s


@njit
def _rep_check(reps, pos, vel, omega, box, period):
    s = 0
    for _ in range(reps):
        st, bad = guards.check_particles(pos, vel, omega, box, period)
        s += st
    return s


@njit
def _rep_energy(reps, particles, nb, springs, period):
    e = 0.0
    for _ in range(reps):
        e += loop.system_energy(particles, None, None, None, nb, None, springs, period)
    return e


@njit
def _rep_rebuild(reps, particles, nb, geometry):
    m = 0
    for _ in range(reps):
        new, _w = loop.rebuild(particles, None, None, None, None, nb, None, geometry)
        m += new[1].shape[0]
    return m


@njit
def _rep_build_pairs(reps, particles, geometry):
    pos, vel, omega, radius, mass, inertia, inv_mass, inv_inertia, clump, fixed = particles
    box, period, skin, cell_size = geometry
    m = 0
    for _ in range(reps):
        start, pj = build_pairs(pos, radius, clump, fixed, box, period, skin, cell_size, None,
                                None)
        m += pj.shape[0]
    return m


@njit
def _rep_transpose(reps, n, nb):
    m = 0
    for _ in range(reps):
        a, b = transpose_pairs(n, nb[0], nb[1])
        m += b.shape[0]
    return m


@njit
def _rep_critical(reps, particles, nb, springs, period, rotation):
    lam = 0.0
    for _ in range(reps):
        lam += loop.critical_bound(particles, None, None, None, nb, None, springs, period,
                                   rotation)
    return lam


@njit(parallel=True)
def _empty_region(out):
    for i in prange(out.shape[0]):
        out[i] += 1.0


@njit
def _rep_empty(reps, out):
    for _ in range(reps):
        _empty_region(out)


def _timed(fn, reps, *args):
    fn(1, *args)  # compile and warm
    t0 = time.perf_counter()
    fn(reps, *args)
    return (time.perf_counter() - t0) / reps


def _pieces(scene, dt, reps: int, rebuild_every: float) -> dict:
    """Seconds per call and calls per step of each piece of the step."""
    prep = prepare(scene)
    p, nb, phys, geo = prep.particles, prep.nb, prep.physics, prep.geometry
    n = scene.count
    force = np.zeros((n, 2))
    torque = np.zeros(n)
    period = geo[1]
    out = {}

    def add(name, fn, per_step, *args, r=reps):
        out[name] = dict(call_s=_timed(fn, r, *args), per_step=per_step)

    add("pair_forces", _rep_pair_forces, 1.0, p, nb, phys, dt, True)
    add("gather_forces", _rep_gather, 1.0, nb, force, torque)
    add("finalize_free", _rep_finalize, 1.0, p, phys, force, torque)
    add("kick (x2)", _rep_kick, 1.0, p, force, torque, 0.5 * dt)  # a +h and a -h call
    add("drift", _rep_drift, 1.0, p, dt)
    out["drift"]["call_s"] /= 2.0  # two drifts per rep, one per step
    add("max_displacement", _rep_travel, 1.0, p[0], nb[10], period)
    add("check_particles", _rep_check, 1.0, p[0], p[1], p[2], geo[0], period)
    add("energy guard", _rep_energy, 1.0 / ENERGY_EVERY, p, nb, prep.springs, period,
        r=max(1, reps // 10))
    slow = max(1, reps // 20)
    add("rebuild (all)", _rep_rebuild, 1.0 / rebuild_every, p, nb, geo, r=slow)
    add("  of which build_pairs", _rep_build_pairs, 0.0, p, geo, r=slow)
    add("  of which transpose_pairs", _rep_transpose, 0.0, n, nb, r=slow)
    add("critical bound after a rebuild", _rep_critical, 1.0 / rebuild_every, p, nb,
        prep.springs, period, prep.rotation, r=slow)
    add("compute_forces (whole, for reference)", _rep_compute_forces, 0.0, p, nb, phys, force,
        torque, dt, True)
    threads = numba.get_num_threads()
    add("empty parallel region (fork-join)", _rep_empty, 8.0, np.zeros(max(threads, 1)),
        r=reps * 10)
    out["_pairs"] = int(nb[1].shape[0])
    return out


def _measured_step(scene, dt, steps, threads):
    times: list[float] = []
    run(scene, 3, dt=dt, threads=threads)
    with bench._timed_advance(times):
        res = run(scene, steps, dt=dt, threads=threads)
    return times[-1] / steps, res.rebuilds


def profile(scene, dt, threads_list, steps: int, reps: int) -> dict:
    result = dict(n=scene.count, steps=steps, reps=reps, threads={},
                  load_start=os.getloadavg())
    variants = dict(as_built=scene, cell_sorted=bench.cell_sorted(scene))
    for t in threads_list:
        numba.set_num_threads(t)
        rt = {}
        for label, sc in variants.items():
            with bench.Meter() as m:
                step_s, rebuilds = _measured_step(sc, dt, steps, t)
                pieces = _pieces(sc, dt, reps, steps / max(rebuilds, 1))
            rt[label] = dict(step_s=step_s, rebuilds=rebuilds, pieces=pieces, **m.record())
        result["threads"][str(t)] = rt
    result["load_end"] = os.getloadavg()
    return result


def report(res: dict) -> str:
    lines = []
    for t, rt in res["threads"].items():
        for label, r in rt.items():
            step = r["step_s"]
            pieces = {k: v for k, v in r["pieces"].items() if not k.startswith("_")}
            lines += [f"### {res['n']:,} disks ({r['pieces']['_pairs']:,} listed pairs), "
                      f"{t} thread(s), {label.replace('_', ' ')}: measured step "
                      f"{1e6 * step:.0f} us ({r['rebuilds']} rebuilds in {res['steps']} steps;"
                      f" load1 {r['load1']}, foreign CPU {r['foreign']})", "",
                      "| piece | us per call | calls per step | us per step | share of the "
                      "measured step |", "|---|---:|---:|---:|---:|"]
            total = 0.0
            for name, v in pieces.items():
                us = 1e6 * v["call_s"] * v["per_step"]
                if not name.startswith(("  ", "compute_forces", "empty")):
                    total += us
                share = f"{100 * us / (1e6 * step):.1f}%" if v["per_step"] else "-"
                lines.append(f"| {name} | {1e6 * v['call_s']:.1f} | {v['per_step']:.3g} | "
                             f"{us:.1f} | {share} |")
            lines += [f"| **sum of the pieces** (without the fork-join line) | | | "
                      f"{total:.0f} | {100 * total / (1e6 * step):.0f}% |", ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=bench.PROFILE_SIZE)
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--reps", type=int, default=200)
    ap.add_argument("--state", default=None, help="state.npz written by gcrflow bench")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    if args.state:
        scene, dt = bench.load_state(args.state)
    else:
        scene, dt = bench.benchmark_state(args.n)
    threads = [int(t) for t in args.threads.split(",")]
    res = profile(scene, dt, threads, args.steps, args.reps)
    print(report(res))
    if args.out:
        with open(args.out, "w") as f:
            json.dump(res, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
