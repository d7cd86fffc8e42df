"""Engine speed against LAMMPS, side by side, on the same dense periodic frictional state.

Used by ``gcrflow bench`` and ``benchmarks/engine_vs_lammps.py``; see ``BENCHMARKS.md``.

For each size the dense periodic packing is built once (:func:`benchmark_state`: diameters
0.8-1.0 mm, packing fraction 0.85, kn 1e5 N/m, ks kn / 2, friction 0.5, random velocities of
0.02 m/s and spins so contacts open, close and slide) and written as a scene file and a
LAMMPS data file. Both codes then advance it the same number of steps of the same dt
(0.2 of the engine's critical step):

* gcrflow: ``run(scene, steps, dt=dt, threads=t)`` after a warm-up run (compilation), timing
  the compiled time loop ``loop.advance`` inside ``run`` (not ``prepare``, the renumbering of
  the particles by cell, the initial neighbour list or the contact list built at the end;
  the whole ``run`` call is timed too, ``run_median``);
* LAMMPS: ``lmp`` (``mpirun -np ranks``) on the cross-check input of ``gcrflow.io.lammps``
  without its dumps, with its default spatial atom sort, timed by its own ``Loop time of ...``
  (setup, where it sorts first, excluded).

Both engines run at their defaults (gcrflow renumbers the particles by cell inside ``run``,
LAMMPS sorts its atoms); the "order" extra runs both in the packing's generation order
(``cell_sort_every=0``, LAMMPS's sort off).

Each measurement is repeated; the reported figure is the **median**, the best is kept too.
The end states are compared (stress tensor and contact count, see :func:`tolerances`).
The machine is shared: before each measurement the harness waits (up to a limit) until the
other processes use little CPU, and records, for each repeat, the load average and the CPU
share that *other* processes took during it (``foreign``, from ``/proc/stat`` minus this
process and its children), so a disturbed number can be recognised.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import json
import logging
import os
import platform
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

log = logging.getLogger("gcrflow")

D_MIN, D_MAX = 0.8e-3, 1.0e-3
PACKING_FRACTION = 0.85
KN = 1e5
FRICTION = 0.5
SPEED = 0.02  # m/s, the cross-check's random velocities
DT_FACTOR = 0.2
SEED = 1
DEFAULT_SIZES = (5000, 22500, 90000, 360000)
DEFAULT_STEPS = 1000
EXTRAS = ("lammps", "startup", "memory", "specialize", "full", "order")
#: size at which the extras (specialisation, everything-on, particle order) are measured
PROFILE_SIZE = 22500
#: cross-check tolerances at 200 steps (tests/engine/test_lammps_crosscheck.py)
STRESS_TOL_200 = 1e-10
GRAZING_TOL_200 = 1e-9


# --------------------------------------------------------------------------------------------
# sizes and tolerances
# --------------------------------------------------------------------------------------------


def parse_sizes(text: str, steps: int) -> list[tuple[int, int]]:
    """``"5000,22500,360000:200"`` -> [(5000, steps), (22500, steps), (360000, 200)]."""
    out = []
    for item in text.split(","):
        item = item.strip()
        if not item:
            continue
        n_text, _, s_text = item.partition(":")
        try:
            n = int(n_text.replace("_", ""))
            s = int(s_text) if s_text else int(steps)
        except ValueError:
            raise ValueError(f"expected N or N:STEPS, got {item!r}") from None
        if n < 200:
            raise ValueError(f"size must be >= 200 disks (periodic box), got {n}")
        if s < 1:
            raise ValueError(f"steps must be >= 1, got {s} in {item!r}")
        out.append((n, s))
    if not out:
        raise ValueError("no sizes given")
    return out


def tolerances(steps: int) -> dict[str, float]:
    """Cross-check tolerances scaled to ``steps``.

    Both codes differ only by rounding, which the chaotic dynamics amplify about tenfold
    every 200 steps (the cross-check's measurement, velocities and forces; the stress grows
    slower): the 200-step tolerances (stress 1e-10 of its largest component, grazing
    contacts 1e-9 d_min) are multiplied by ``10 ** ((steps - 200) / 200)`` beyond 200 steps.
    """
    growth = 10.0 ** (max(0, int(steps) - 200) / 200.0)
    return dict(stress=STRESS_TOL_200 * growth, grazing=GRAZING_TOL_200 * growth)


# --------------------------------------------------------------------------------------------
# machine load
# --------------------------------------------------------------------------------------------


def _cpu_jiffies() -> tuple[int, int]:
    """(busy, steal) jiffies of all CPUs since boot (busy: user nice system irq softirq)."""
    with open("/proc/stat") as f:
        v = [int(x) for x in f.readline().split()[1:9]]
    return v[0] + v[1] + v[2] + v[5] + v[6], v[7]


def _own_cpu() -> float:
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def ncores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


class Meter:
    """Wall time of a block, the load average around it, and the CPU share other processes
    took during it (0 = the machine was ours, 1 = every core busy with someone else)."""

    def __enter__(self):
        self.load_before = os.getloadavg()[0]
        self._busy0, self._steal0 = _cpu_jiffies()
        self._own0 = _own_cpu()
        self._t0 = time.perf_counter()
        return self

    def __exit__(self, *exc):
        self.wall = time.perf_counter() - self._t0
        busy, steal = _cpu_jiffies()
        hz = os.sysconf("SC_CLK_TCK")
        own = _own_cpu() - self._own0
        capacity = max(self.wall, 1e-9) * ncores()
        # jiffies are 1 / hz s: below ~0.3 s of wall time the shares are noise
        valid = self.wall >= 30.0 / hz
        self.foreign = max(0.0, ((busy - self._busy0) / hz - own) / capacity) if valid else None
        self.steal = (steal - self._steal0) / hz / capacity if valid else None
        self.load_after = os.getloadavg()[0]
        return False

    def record(self) -> dict:
        return dict(load1=round(max(self.load_before, self.load_after), 2),
                    foreign=None if self.foreign is None else round(self.foreign, 3),
                    steal=None if self.steal is None else round(self.steal, 3))


class Quiet:
    """How long to wait for a quiet machine, and when a run counts as undisturbed.

    Before each run it waits until other processes use less than ``threshold`` of the
    cores (sampled over 1 s), at most ``wait_each`` s, and never more than ``budget`` s in
    all. A run during which they used ``threshold`` or more is *disturbed*: it is kept in the
    record but left out of the median, and repeated (at most ``extra`` more runs per
    measurement, none once the budget is spent).
    """

    def __init__(self, threshold: float = 0.05, wait_each: float = 60.0,
                 budget: float = 1800.0, extra: int = 3):
        self.threshold = float(threshold)
        self.wait_each = float(wait_each)
        self.remaining = float(budget)
        self.extra = int(extra)

    def wait(self) -> dict:
        limit = min(self.wait_each, self.remaining)
        waited = 0.0
        while True:
            with Meter() as m:
                time.sleep(1.0)
            calm = m.foreign is None or m.foreign < self.threshold
            if calm or waited + 3.0 > limit:
                self.remaining -= waited
                return dict(foreign_before=None if m.foreign is None else round(m.foreign, 3),
                            waited_s=round(waited, 1), quiet=calm)
            time.sleep(2.0)
            waited += 3.0

    def disturbed(self, record: dict) -> bool:
        return record["foreign"] is not None and record["foreign"] >= self.threshold

    def more_runs(self) -> int:
        return self.extra if self.remaining > 0 else 0


def measure(once: Callable[[], float], repeats: int, quiet: Quiet) -> dict:
    """Call ``once()`` (returns the time to report) until ``repeats`` undisturbed runs or
    ``repeats + quiet.more_runs()`` runs; median and best over the undisturbed ones (over all
    if none was)."""
    runs = []
    while True:
        seen = quiet.wait()
        with Meter() as m:
            t = once()
        rec = dict(time=t, **m.record(), **seen)
        rec["disturbed"] = quiet.disturbed(rec)
        runs.append(rec)
        clean = [r for r in runs if not r["disturbed"]]
        if len(clean) >= repeats or len(runs) >= repeats + quiet.more_runs():
            break
    use = clean or runs
    times = [r["time"] for r in use]
    return dict(median=statistics.median(times), best=min(times), all=times,
                undisturbed=len(clean), runs=len(runs), loads=runs)


# --------------------------------------------------------------------------------------------
# the state
# --------------------------------------------------------------------------------------------


def benchmark_state(n: int, seed: int = SEED, threads: int | None = None):
    """The benchmark's dense periodic frictional packing of ``n`` disks, moving; and its dt."""
    from gcrflow.engine import critical_time_step
    from gcrflow.sample.dense import dense_periodic_packing

    scene = dense_periodic_packing(n, D_MIN, D_MAX, PACKING_FRACTION, KN, FRICTION, seed=seed,
                                   threads=threads)
    rng = np.random.default_rng(seed + 2)
    scene.vel = rng.normal(0.0, SPEED, (scene.count, 2))
    scene.omega = rng.normal(0.0, SPEED, scene.count) / scene.radius
    dt = DT_FACTOR * critical_time_step(scene)
    return scene, dt


def cell_sorted(scene):
    """The same disks renumbered by cell, as ``run`` renumbers them (``engine.reorder``)."""
    from gcrflow.engine.reorder import permuted
    from gcrflow.engine.simulation import entry_order

    return permuted(scene, entry_order(scene))


def everything_scene(scene, seed: int = SEED):
    """The disks of ``scene`` with every physics feature on, for scale.

    Periodic in x, two walls (bottom and top, friction 0.3) half a diameter beyond the former
    periodic y boundary, 1 % of the disks glued in pairs into 2-disk clumps, 2 % of the
    touching pairs bonded, rolling resistance 0.1, viscous damping 0.05, local damping
    0.02 and gravity.
    """
    from gcrflow.engine import Bonds, Material, Scene, Walls, run

    n = scene.count
    rng = np.random.default_rng(seed)
    contacts = run(scene, 0, dt_factor=DT_FACTOR, threads=1).contacts
    pairs = rng.permutation(contacts.count)
    used = np.zeros(n, bool)
    clump = np.full(n, -1, np.int32)
    bonded = []
    ncl = 0
    for k in pairs:
        i, j = int(contacts.i[k]), int(contacts.j[k])
        if used[i] or used[j]:
            continue
        if ncl < n // 200:
            clump[i] = clump[j] = ncl
            ncl += 1
        elif len(bonded) < contacts.count // 50:
            bonded.append((i, j))
        else:
            break
        used[i] = used[j] = True
    xmin, xmax, ymin, ymax = scene.box
    pos = scene.pos.copy()
    pos[:, 0] = xmin + np.mod(pos[:, 0] - xmin, xmax - xmin)
    pos[:, 1] = ymin + np.mod(pos[:, 1] - ymin, ymax - ymin)
    lo, hi = ymin - 0.5 * D_MAX, ymax + 0.5 * D_MAX
    walls = Walls.from_segments([[xmin, lo, xmax, lo], [xmax, hi, xmin, hi]])
    bi = np.array([b[0] for b in bonded], np.int64)
    bj = np.array([b[1] for b in bonded], np.int64)
    d = pos[bi] - pos[bj]
    d[:, 0] -= (xmax - xmin) * np.round(d[:, 0] / (xmax - xmin))
    d[:, 1] -= (ymax - ymin) * np.round(d[:, 1] / (ymax - ymin))
    bonds = Bonds.between(bi, bj, np.hypot(d[:, 0], d[:, 1]))
    mat = scene.material
    material = Material(
        kn=mat.kn, ks=mat.ks, friction=mat.friction, density=mat.density, wall_friction=0.3,
        rolling_friction=0.1, damping_ratio=0.05, local_damping=0.02, gravity_y=-9.81,
        bond_kn=mat.kn, bond_ks=mat.ks, bond_tensile_strength=50.0, bond_shear_strength=50.0,
    )
    return Scene.from_arrays(
        pos[:, 0], pos[:, 1], scene.radius, material, (xmin, xmax, lo - D_MAX, hi + D_MAX),
        vx=scene.vel[:, 0], vy=scene.vel[:, 1], omega=scene.omega, clump=clump,
        periodic=(True, False), walls=walls, bonds=bonds,
    )


def save_state(scene, dt: float, path) -> Path:
    path = Path(path)
    np.savez(path, pos=scene.pos, vel=scene.vel, omega=scene.omega, radius=scene.radius,
             box=np.array(scene.box), dt=dt, kn=scene.material.kn, ks=scene.material.ks,
             friction=scene.material.friction, density=scene.material.density)
    return path


def load_state(path):
    """A scene saved by :func:`save_state` (disk-only periodic), and its dt."""
    from gcrflow.engine import Material, Scene

    d = np.load(path)
    mat = Material(kn=float(d["kn"]), ks=float(d["ks"]), friction=float(d["friction"]),
                   density=float(d["density"]))
    scene = Scene.from_arrays(d["pos"][:, 0], d["pos"][:, 1], d["radius"], mat,
                              tuple(float(v) for v in d["box"]), vx=d["vel"][:, 0],
                              vy=d["vel"][:, 1], omega=d["omega"], periodic=(True, True))
    return scene, float(d["dt"])


# --------------------------------------------------------------------------------------------
# gcrflow
# --------------------------------------------------------------------------------------------


@contextlib.contextmanager
def _timed_advance(times: list):
    """Record the wall time of every call of the compiled loop ``loop.advance`` (a run calls
    it once per stretch between two renumberings by cell)."""
    from gcrflow.engine import loop

    original = loop.advance

    def timed(*args):
        t0 = time.perf_counter()
        out = original(*args)
        times.append(time.perf_counter() - t0)
        return out

    loop.advance = timed
    try:
        yield
    finally:
        loop.advance = original


def time_gcrflow(scene, steps: int, dt: float, threads: int, repeats: int, *,
                 specialize: bool = True, cell_sort_every: int | None = None,
                 quiet: Quiet | None = None) -> tuple[dict, object]:
    """Median/best stepping time of ``run`` (after a warm-up); returns (record, last result).
    ``cell_sort_every``: ``run``'s option (None: its default)."""
    from gcrflow.engine import run

    kw = dict(dt=dt, threads=threads, specialize=specialize)
    if cell_sort_every is not None:
        kw["cell_sort_every"] = cell_sort_every
    run(scene, 3, **kw)  # compile, thread pool
    times: list[float] = []
    whole: list[float] = []
    box: list = []

    def once() -> float:
        before = len(times)
        t0 = time.perf_counter()
        with _timed_advance(times):
            box[:] = [run(scene, steps, **kw)]
        whole.append(time.perf_counter() - t0)
        return sum(times[before:])

    rec = measure(once, repeats, quiet or Quiet())
    result = box[0]
    rec.update(n=scene.count, steps=int(steps), threads=int(threads),
               specialize=bool(specialize), cell_sort_every=cell_sort_every,
               run_median=statistics.median(whole), rebuilds=int(result.rebuilds),
               rate=scene.count * steps / rec["median"],
               rate_best=scene.count * steps / rec["best"],
               ns_per_particle_step=1e9 * rec["median"] / (scene.count * steps))
    return rec, result


# --------------------------------------------------------------------------------------------
# LAMMPS
# --------------------------------------------------------------------------------------------

LOOP_RE = re.compile(r"Loop time of (\S+) on (\d+) procs for (\d+) steps with (\d+) atoms")
MEMORY_RE = re.compile(r"Per MPI rank memory allocation \(min/avg/max\) = (\S+) \| (\S+) \| "
                       r"(\S+) Mbytes")
SECTION_RE = re.compile(r"^(Pair|Neigh|Comm|Output|Modify|Other)\s+\|(.*)$", re.M)
GRID_RE = re.compile(r"(\d+) by (\d+) by (\d+) MPI processor grid")


def lammps_timing_script(scene, steps: int, dt: float, *, sort: bool = False) -> str:
    """The cross-check input (``gcrflow.io.lammps.lammps_input``) without its dumps, plus the
    touching-contact count at the last step (``compute contact/atom``). ``sort=True`` lets
    LAMMPS sort atoms spatially (its default, every 1000 steps); the cross-check turns it off
    to keep the summation order, and so does the benchmark by default (same order as gcrflow).
    """
    from gcrflow.io.lammps import lammps_input

    lines = []
    for line in lammps_input(scene, steps, dt).splitlines():
        words = line.split()
        if words[:1] in (["dump"], ["dump_modify"]) or words[:2] in (
                ["compute", "cpair"], ["compute", "cids"]):
            continue
        if sort and words[:2] == ["atom_modify", "map"]:
            line = "atom_modify     map array"
        elif sort and line.startswith("# no spatial sort"):
            line = "# LAMMPS' default spatial sort (every 1000 steps)"
        if words[:1] == ["thermo_style"]:
            lines += ["compute         cc all contact/atom",
                      "compute         csum all reduce sum c_cc"]
            line += " c_csum"
        lines.append(line)
    return "\n".join(lines) + "\n"


def _lammps_env() -> dict:
    env = dict(os.environ)
    env["OMP_NUM_THREADS"] = "1"
    env.setdefault("OMPI_ALLOW_RUN_AS_ROOT", "1")
    env.setdefault("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1")
    env.setdefault("OMPI_MCA_rmaps_base_oversubscribe", "1")
    return env


def lammps_command(ranks: int, lmp: str = "lmp", mpirun: str = "mpirun") -> list[str]:
    exe = shutil.which(lmp)
    if exe is None:
        raise FileNotFoundError(f"LAMMPS executable {lmp!r} not found on PATH")
    command = [exe, "-in", "in.lammps", "-log", "log.lammps", "-screen", "none", "-nocite"]
    if ranks > 1:
        launcher = shutil.which(mpirun)
        if launcher is None:
            raise FileNotFoundError(f"MPI launcher {mpirun!r} not found on PATH")
        command = [launcher, "-np", str(int(ranks)), *command]
    return command


def parse_lammps_log(text: str) -> dict:
    """Loop time, timing breakdown (average s), memory, neighbour builds and the last thermo
    row (virial pressure tensor, contact count) of one LAMMPS run's log."""
    m = LOOP_RE.search(text)
    if m is None:
        raise ValueError("no 'Loop time of ...' line in the LAMMPS log")
    out = dict(loop_time=float(m.group(1)), procs=int(m.group(2)), steps=int(m.group(3)),
               atoms=int(m.group(4)))
    sections = {}
    for name, rest in SECTION_RE.findall(text):
        cols = [c.strip() for c in rest.split("|")]
        with contextlib.suppress(ValueError, IndexError):
            sections[name] = float(cols[1])
    out["sections"] = sections
    mem = MEMORY_RE.search(text)
    out["memory_mb_per_rank"] = float(mem.group(2)) if mem else None
    builds = re.search(r"Neighbor list builds = (\d+)", text)
    out["neighbor_builds"] = int(builds.group(1)) if builds else None
    grid = GRID_RE.search(text)
    out["grid_ranks"] = int(np.prod([int(g) for g in grid.groups()])) if grid else 1
    header = None
    last = None
    for line in text.splitlines():
        words = line.split()
        if words[:1] == ["Step"]:
            header = words
        elif header and len(words) == len(header):
            try:
                last = dict(zip(header, map(float, words), strict=True))
            except ValueError:
                pass
        elif line.startswith("Loop time"):
            header = None
    if last is not None:
        p = np.array([[last["c_pvir[1]"], last["c_pvir[4]"]],
                      [last["c_pvir[4]"], last["c_pvir[2]"]]])
        out["pressure"] = p.tolist()
        out["contacts"] = int(round(last["c_csum"] / 2.0))
    return out


def time_lammps(scene, steps: int, dt: float, ranks: int, repeats: int, workdir, *,
                sort: bool = False, quiet: Quiet | None = None, timeout: float | None = None,
                lmp: str = "lmp", mpirun: str = "mpirun") -> dict:
    """Median/best LAMMPS loop time (from its log) of ``repeats`` runs in ``workdir``, whose
    ``data.lmp`` must hold the scene (:func:`gcrflow.io.lammps.write_lammps_data`)."""
    work = Path(workdir)
    (work / "in.lammps").write_text(lammps_timing_script(scene, steps, dt, sort=sort))
    command = lammps_command(ranks, lmp, mpirun)
    runs = []

    def once() -> float:
        (work / "log.lammps").unlink(missing_ok=True)
        proc = subprocess.run(command, cwd=work, env=_lammps_env(), capture_output=True,
                              text=True, timeout=timeout, check=False)
        logfile = work / "log.lammps"
        text = logfile.read_text(errors="replace") if logfile.exists() else ""
        if proc.returncode != 0 or "Loop time" not in text:
            tail = "\n".join((text or proc.stdout + proc.stderr).splitlines()[-15:])
            raise RuntimeError(f"{' '.join(command)} (in {work}) failed with exit code "
                               f"{proc.returncode}:\n{tail}")
        parsed = parse_lammps_log(text)
        if parsed["grid_ranks"] != ranks:
            raise RuntimeError(f"LAMMPS ran on {parsed['grid_ranks']} ranks, asked {ranks} "
                               "(is lmp built with MPI?)")
        runs.append(parsed)
        return parsed["loop_time"]

    rec = measure(once, repeats, quiet or Quiet())
    last = runs[-1]
    rec.update(n=scene.count, steps=int(steps), ranks=int(ranks), sort=bool(sort),
               rate=scene.count * steps / rec["median"],
               rate_best=scene.count * steps / rec["best"],
               ns_per_particle_step=1e9 * rec["median"] / (scene.count * steps),
               sections=last["sections"], memory_mb_per_rank=last["memory_mb_per_rank"],
               neighbor_builds=last["neighbor_builds"], pressure=last.get("pressure"),
               contacts=last.get("contacts"),
               pressures=[r.get("pressure") for r in runs],
               contact_counts=[r.get("contacts") for r in runs],
               command=" ".join(command))
    return rec


# --------------------------------------------------------------------------------------------
# agreement of the end states
# --------------------------------------------------------------------------------------------


def stress_difference(stress, pressure) -> float:
    """Largest of |xx|, |yy|, |yx - LAMMPS xy| over the largest |LAMMPS component|."""
    s = np.asarray(stress)
    p = np.asarray(pressure)
    ds = np.array([s[0, 0] - p[0, 0], s[1, 1] - p[1, 1], s[1, 0] - p[0, 1]])
    return float(np.max(np.abs(ds)) / np.max(np.abs(p)))


def _grazing_check(scene, result, steps, dt, workdir, ranks) -> dict:
    """Contact-by-contact comparison (LAMMPS dumps): are the unmatched pairs grazing?"""
    from gcrflow.io.lammps import run_lammps

    frame = run_lammps(scene, steps, dt, ranks=ranks, workdir=workdir)
    n = scene.count
    lx = scene.box[1] - scene.box[0]
    ly = scene.box[3] - scene.box[2]
    c = result.contacts
    key_e = c.i.astype(np.int64) * n + c.j
    key_l = frame["contacts"]["i"] * n + frame["contacts"]["j"]
    only = np.setxor1d(key_e, key_l)
    a, b = only // n, only % n
    e = result.scene
    d = e.pos[a] - e.pos[b]
    d[:, 0] -= lx * np.round(d[:, 0] / lx)
    d[:, 1] -= ly * np.round(d[:, 1] / ly)
    grazing = np.abs(e.radius[a] + e.radius[b] - np.hypot(d[:, 0], d[:, 1]))
    return dict(unmatched=int(only.size),
                unmatched_overlap=float(np.max(grazing, initial=0.0)) / float(scene.radius.min()
                                                                               * 2.0))


def agreement(scene, result, lammps_rec: dict, steps: int, dt: float, workdir) -> dict:
    """Compare gcrflow's end state with every LAMMPS repeat (stress, contact count)."""
    tol = tolerances(steps)
    diffs = [stress_difference(result.stress, p) for p in lammps_rec["pressures"]]
    counts = lammps_rec["contact_counts"]
    out = dict(stress_difference=max(diffs), stress_tolerance=tol["stress"],
               contacts_gcrflow=int(result.contacts.count), contacts_lammps=counts,
               ranks=lammps_rec["ranks"])
    ok = max(diffs) < tol["stress"]
    if any(cnt != result.contacts.count for cnt in counts):
        g = _grazing_check(scene, result, steps, dt, Path(workdir) / "check",
                           lammps_rec["ranks"])
        out.update(g, grazing_tolerance=tol["grazing"])
        ok = ok and (g["unmatched"] == 0 or g["unmatched_overlap"] < tol["grazing"])
        ok = ok and all(abs(cnt - result.contacts.count) <= g["unmatched"] for cnt in counts)
    out["ok"] = bool(ok)
    return out


# --------------------------------------------------------------------------------------------
# start-up and memory (fresh processes)
# --------------------------------------------------------------------------------------------

_STARTUP_CHILD = r"""
import json, sys, time
t0 = time.perf_counter()
import gcrflow.engine as engine
from gcrflow.io.scene import read_scene
import numpy as np
t1 = time.perf_counter()
scene = read_scene(sys.argv[1])
dt = float(sys.argv[2])
t2 = time.perf_counter()
engine.run(scene, 1, dt=dt, threads=1)
t3 = time.perf_counter()
engine.run(scene, 1, dt=dt, threads=1)
t4 = time.perf_counter()
print(json.dumps(dict(imports_s=t1 - t0, read_s=t2 - t1, first_run_s=t3 - t2,
                      second_run_s=t4 - t3)))
"""


def startup_times(scene_file, dt: float, cache_dir=None) -> dict:
    """Time to the first step of a fresh process: cold (empty ``NUMBA_CACHE_DIR``, everything
    compiled) and warm (a second process on the cache the first one wrote). Each: the whole
    process (interpreter start, imports, reading the scene file, ``run(scene, 1)``) and its
    parts."""
    own = cache_dir is None
    cache = Path(tempfile.mkdtemp(prefix="gcrflow-bench-numba-")) if own else Path(cache_dir)
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache))
    out = {}
    try:
        for label in ("cold", "warm"):
            seen = Quiet(wait_each=60.0, budget=120.0).wait()
            with Meter() as m:
                proc = subprocess.run([sys.executable, "-c", _STARTUP_CHILD, str(scene_file),
                                       repr(float(dt))], env=env, capture_output=True,
                                      text=True, check=False)
            if proc.returncode != 0:
                raise RuntimeError(f"start-up child failed:\n{proc.stderr[-2000:]}")
            rec = json.loads(proc.stdout.strip().splitlines()[-1])
            rec.update(process_s=m.wall, **m.record(), **seen)
            out[label] = rec
    finally:
        if own:
            shutil.rmtree(cache, ignore_errors=True)
    return out


_MEMORY_CHILD = r"""
import json, sys
from gcrflow.bench import load_state, state_bytes
from gcrflow.engine import run
def status(key):
    for line in open("/proc/self/status"):
        if line.startswith(key):
            return int(line.split()[1]) * 1024
scene, dt = load_state(sys.argv[1])
steps = int(sys.argv[2])
small = scene.copy()
keep = slice(0, min(2000, scene.count))
for name in ("pos", "vel", "omega", "radius", "clump", "fixed"):
    setattr(small, name, getattr(scene, name)[keep].copy())
run(small, 2, dt=dt, threads=1)  # compile on a small scene: its buffers stay small
with open("/proc/self/clear_refs", "w") as f:
    f.write("5")  # reset the peak RSS
base = status("VmRSS")
result = run(scene, steps, dt=dt, threads=1)
peak = status("VmHWM")
print(json.dumps(dict(base_rss=base, peak_rss=peak, peak_delta=peak - base,
                      arrays=state_bytes(scene))))
"""


def _nbytes(obj) -> int:
    if isinstance(obj, np.ndarray):
        return int(obj.nbytes)
    if isinstance(obj, tuple | list):
        return sum(_nbytes(x) for x in obj)
    return 0


def state_bytes(scene) -> dict:
    """Bytes of the engine's working arrays for ``scene`` (``simulation.prepare``): particle
    state, neighbour lists with their per-pair history and forces, walls, clumps, bonds."""
    from gcrflow.engine.simulation import prepare

    prep = prepare(scene)
    parts = dict(particles=_nbytes(prep.particles), neighbour_lists=_nbytes(prep.nb),
                 walls=_nbytes(prep.walls) + _nbytes(prep.wnb), clumps=_nbytes(prep.clumps),
                 bonds=_nbytes(prep.bonds) + _nbytes(prep.bond_ends))
    # the loop allocates force (N, 2) and torque (N,) and, at a rebuild, the new lists
    parts["loop_buffers"] = scene.count * 24
    parts["total"] = sum(parts.values())
    parts["pairs"] = int(prep.nb[1].shape[0])
    return parts


def memory_use(state_file, steps: int) -> dict:
    """Peak RSS growth of ``run(scene, steps)`` in a fresh process (after compiling on a
    small scene), and the engine's working arrays counted exactly (``state_bytes``)."""
    proc = subprocess.run([sys.executable, "-c", _MEMORY_CHILD, str(state_file), str(steps)],
                          capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"memory child failed:\n{proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


# --------------------------------------------------------------------------------------------
# the machine
# --------------------------------------------------------------------------------------------


def _first_line(command: list[str], pattern: str | None = None) -> str | None:
    try:
        proc = subprocess.run(command, capture_output=True, text=True, timeout=60, check=False)
    except (OSError, subprocess.TimeoutExpired):
        return None
    for line in (proc.stdout + proc.stderr).splitlines():
        if line.strip() and (pattern is None or re.search(pattern, line)):
            return line.strip()
    return None


def machine_info() -> dict:
    import numba

    import gcrflow
    from gcrflow.engine.source import source_hash

    cpu = None
    with contextlib.suppress(OSError), open("/proc/cpuinfo") as f:
        for line in f:
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    mem = None
    with contextlib.suppress(OSError), open("/proc/meminfo") as f:
        for line in f:
            if line.startswith("MemTotal"):
                mem = int(line.split()[1]) * 1024
                break
    lmp = _first_line(["lmp", "-h"], r"\d{4}") if shutil.which("lmp") else None
    root = Path(__file__).resolve().parents[1]
    commit = _first_line(["git", "-C", str(root), "rev-parse", "--short", "HEAD"])
    try:
        layer = numba.threading_layer()
    except ValueError:
        layer = None
    return dict(
        date_utc=_dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M:%S UTC"),
        nproc=ncores(), cpu=cpu, memory_bytes=mem, python=platform.python_version(),
        numba=numba.__version__, numpy=np.__version__, gcrflow=gcrflow.__version__,
        engine_hash=source_hash(), git_commit=commit, numba_threading_layer=layer,
        numba_num_threads=numba.config.NUMBA_NUM_THREADS,
        lammps=re.sub(r"^.*Simulator - ", "", lmp) if lmp else None,
        mpi=_first_line(["mpirun", "--version"]) if shutil.which("mpirun") else None,
        load_average=os.getloadavg(), platform=platform.platform(),
    )


# --------------------------------------------------------------------------------------------
# the whole benchmark
# --------------------------------------------------------------------------------------------


def run_benchmark(sizes: list[tuple[int, int]], threads: list[int], *, repeats: int = 3,
                  skip: set[str] | frozenset = frozenset(), workdir=None,
                  quiet: Quiet | None = None, progress: Callable[[str], None] | None = None,
                  profile_size: int = PROFILE_SIZE) -> dict:
    """Measure everything for ``sizes`` [(disks, steps)]; returns a JSON-able dict.

    ``skip`` may hold any of :data:`EXTRAS`. LAMMPS runs with ``ranks`` = each of
    ``threads``. The extras "specialize", "full" and "order" are measured at the size nearest
    ``profile_size``; "memory" and "order" also at the largest size.
    """
    from gcrflow.engine import run
    from gcrflow.io.directory import work_dir
    from gcrflow.io.lammps import write_lammps_data
    from gcrflow.io.scene import write_scene

    say = progress or log.info
    quiet = quiet or Quiet()
    work, tmp = work_dir(workdir, "gcrflow-bench-")
    do_lammps = "lammps" not in skip
    if do_lammps:
        for r in threads:
            lammps_command(r)  # fail early: lmp / mpirun missing
    started = time.perf_counter()
    out: dict = dict(machine=machine_info(), sizes=[], repeats=int(repeats),
                     threads=list(threads), statistic="median", extras={})
    largest = max(n for n, _ in sizes)
    near = min((abs(n - profile_size), n) for n, _ in sizes)[1]
    try:
        for n, steps in sizes:
            d = work / f"n{n}"
            d.mkdir(exist_ok=True)
            say(f"bench: {n} disks: building the dense packing ...")
            t0 = time.perf_counter()
            scene, dt = benchmark_state(n)
            build_s = time.perf_counter() - t0
            write_scene(scene, d / "scene.nc")
            save_state(scene, dt, d / "state.npz")
            if do_lammps:
                write_lammps_data(scene, d / "data.lmp")
            entry = dict(n=scene.count, steps=int(steps), dt=dt, build_s=build_s,
                         tolerances=tolerances(steps), gcrflow={}, lammps={}, agreement={})
            results = {}
            for t in threads:
                say(f"bench: {n} disks, {steps} steps: gcrflow, {t} thread(s) ...")
                rec, results[t] = time_gcrflow(scene, steps, dt, t, repeats, quiet=quiet)
                entry["gcrflow"][str(t)] = rec
                say(f"bench:   {rec['rate'] / 1e6:.3g} M particle-steps/s "
                    f"(median of {repeats}; loads {[x['load1'] for x in rec['loads']]})")
            first = results[threads[0]]
            entry["contacts_start"] = int(run(scene, 0, dt=dt, threads=threads[0])
                                          .contacts.count)
            entry["contacts_end"] = int(first.contacts.count)
            c = first.contacts
            entry["sliding_fraction"] = float(np.mean(np.abs(c.ft) >= 0.999 * FRICTION * c.fn))
            entry["threads_bit_identical"] = all(
                np.array_equal(results[t].stress, first.stress)
                and np.array_equal(results[t].scene.pos, first.scene.pos) for t in threads)
            if do_lammps:
                for r in threads:
                    say(f"bench: {n} disks, {steps} steps: LAMMPS, {r} rank(s) ...")
                    rec = time_lammps(scene, steps, dt, r, repeats, d, sort=True,
                                      quiet=quiet)
                    entry["lammps"][str(r)] = rec
                    entry["agreement"][str(r)] = agreement(scene, first, rec, steps, dt, d)
                    g = entry["gcrflow"].get(str(r))
                    if g is not None:
                        entry.setdefault("ratio", {})[str(r)] = g["rate"] / rec["rate"]
                    say(f"bench:   {rec['rate'] / 1e6:.3g} M particle-steps/s; agreement "
                        f"{entry['agreement'][str(r)]}")
            out["sizes"].append(entry)
            if n == near:
                _profile_extras(out["extras"], scene, steps, dt, threads, repeats, skip, d,
                                quiet, say, do_lammps)
            if n == largest:
                if "memory" not in skip:
                    say(f"bench: {n} disks: memory (fresh process) ...")
                    mem = memory_use(d / "state.npz", min(steps, 50))
                    mem["n"] = scene.count
                    mem["peak_delta_per_particle"] = mem["peak_delta"] / scene.count
                    mem["arrays_per_particle"] = mem["arrays"]["total"] / scene.count
                    lam = entry["lammps"].get("1")
                    if lam and lam["memory_mb_per_rank"] is not None:
                        mem["lammps_estimate_per_particle"] = (
                            lam["memory_mb_per_rank"] * 2**20 / scene.count)
                    out["extras"]["memory"] = mem
                if "order" not in skip and n != near:
                    _order_extra(out["extras"], scene, steps, dt, threads, repeats, d, quiet,
                                 say, do_lammps)
            if "startup" not in skip and n == min(s for s, _ in sizes):
                say(f"bench: {n} disks: cold and warm start (fresh processes) ...")
                out["extras"]["startup"] = dict(n=scene.count,
                                                **startup_times(d / "scene.nc", dt))
    finally:
        if tmp is not None:
            tmp.cleanup()
    out["elapsed_s"] = time.perf_counter() - started
    out["machine"]["load_average_end"] = os.getloadavg()
    return out


def _profile_extras(extras, scene, steps, dt, threads, repeats, skip, work, quiet, say,
                    do_lammps):
    if "specialize" not in skip:
        spec = {}
        for t in threads:
            say(f"bench: {scene.count} disks: specialize=False, {t} thread(s) ...")
            rec, _ = time_gcrflow(scene, steps, dt, t, repeats, specialize=False, quiet=quiet)
            spec[str(t)] = rec
        extras["specialize_false"] = spec
    if "full" not in skip:
        full = everything_scene(scene)
        from gcrflow.engine import critical_time_step

        fdt = DT_FACTOR * critical_time_step(full)
        rec_all = {}
        for t in threads:
            say(f"bench: {full.count} disks, everything on, {t} thread(s) ...")
            rec, res = time_gcrflow(full, steps, fdt, t, repeats, quiet=quiet)
            rec["features"] = res.features
            rec["clumps"] = full.clump_count
            rec["bonds"] = full.bonds.count
            rec["walls"] = full.walls.count
            rec["dt"] = fdt
            rec_all[str(t)] = rec
        extras["everything"] = rec_all
    if "order" not in skip:
        _order_extra(extras, scene, steps, dt, threads, repeats, work, quiet, say, do_lammps)


def _order_extra(extras, scene, steps, dt, threads, repeats, work, quiet, say, do_lammps):
    """Both engines in the packing's generation order: gcrflow not renumbering its particles
    (``cell_sort_every=0``), LAMMPS with its spatial sort off."""
    from gcrflow.io.lammps import write_lammps_data

    rec_all = dict(gcrflow={}, lammps_unsorted={})
    for t in threads:
        say(f"bench: {scene.count} disks, generation order, gcrflow {t} thread(s) ...")
        rec, res = time_gcrflow(scene, steps, dt, t, repeats, cell_sort_every=0, quiet=quiet)
        rec["contacts_end"] = int(res.contacts.count)
        rec_all["gcrflow"][str(t)] = rec
    if do_lammps:
        d = Path(work) / "unsorted"
        d.mkdir(exist_ok=True)
        write_lammps_data(scene, d / "data.lmp")
        for r in threads:
            say(f"bench: {scene.count} disks, LAMMPS without atom sorting, {r} rank(s) ...")
            rec_all["lammps_unsorted"][str(r)] = time_lammps(scene, steps, dt, r, repeats, d,
                                                             sort=False, quiet=quiet)
    extras.setdefault("order", {})[str(scene.count)] = rec_all


# --------------------------------------------------------------------------------------------
# report
# --------------------------------------------------------------------------------------------


def _m(rate: float) -> str:
    return f"{rate / 1e6:.2f}"


def _loads(rec: dict) -> str:
    """Load average range / largest foreign CPU share of the runs behind a median."""
    runs = rec["loads"]
    used = [r for r in runs if not r.get("disturbed")] or runs
    la = [r["load1"] for r in used]
    fo = [r["foreign"] for r in used if r["foreign"] is not None]
    share = f"{100 * max(fo):.0f}%" if fo else "n/a"
    if len(used) < len(runs):
        share += f" ({len(runs) - len(used)} disturbed run(s) dropped)"
    elif any(r.get("disturbed") for r in runs):
        share += " (all runs disturbed)"
    return f"{min(la):.2f}-{max(la):.2f} / {share}"


def markdown_report(res: dict) -> str:
    """The tables of BENCHMARKS.md from :func:`run_benchmark`'s result."""
    threads = [str(t) for t in res["threads"]]
    rows = ["| disks | steps | cores | gcrflow Mps/s | LAMMPS Mps/s | gcrflow / LAMMPS | "
            "gcrflow ns/ps | LAMMPS ns/ps | gcrflow whole run() Mps/s | "
            "agree (stress diff / tol, contacts) | load1 / foreign CPU (gcrflow; LAMMPS) |",
            "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|---|"]
    for e in res["sizes"]:
        for t in threads:
            g = e["gcrflow"].get(t)
            lam = e["lammps"].get(t)
            a = e["agreement"].get(t)
            agree = "-"
            if a:
                cl = sorted(set(a["contacts_lammps"]))
                agree = (f"{'yes' if a['ok'] else 'NO'} ({a['stress_difference']:.1e} / "
                         f"{a['stress_tolerance']:.0e}, {a['contacts_gcrflow']} vs "
                         f"{','.join(map(str, cl))})")
            cells = [f"{e['n']:,}", str(e["steps"]), t, _m(g["rate"]) if g else "-",
                     _m(lam["rate"]) if lam else "-",
                     f"{g['rate'] / lam['rate']:.2f}" if (g and lam) else "-",
                     f"{g['ns_per_particle_step']:.0f}" if g else "-",
                     f"{lam['ns_per_particle_step']:.0f}" if lam else "-",
                     _m(e["n"] * e["steps"] / g["run_median"]) if g and "run_median" in g
                     else "-", agree,
                     f"{_loads(g) if g else '-'}; {_loads(lam) if lam else '-'}"]
            rows.append("| " + " | ".join(cells) + " |")
    out = ["### Speed, same state, same steps (median of "
           f"{res['repeats']} repeats; Mps/s = million particle-steps per second, "
           "ns/ps = nanoseconds per particle-step per run, i.e. wall time, not CPU time)", "",
           *rows, ""]
    ex = res["extras"]
    if "specialize_false" in ex or "everything" in ex or "order" in ex:
        out += ["### Variants at one size (gcrflow, median of "
                f"{res['repeats']})", "",
                "| variant | disks | steps | cores | Mps/s | ns/ps | vs disk-only specialised | "
                "load1 / foreign CPU |", "|---|---:|---:|---:|---:|---:|---:|---|"]
        base = {(e["n"], t): e["gcrflow"][t] for e in res["sizes"] for t in e["gcrflow"]}
        lam_base = {(e["n"], t): e["lammps"][t] for e in res["sizes"] for t in e["lammps"]}

        def row(name, rec, ref):
            rel = f"{rec['rate'] / ref['rate']:.2f}x" if ref else "-"
            cores = rec.get("threads", rec.get("ranks"))
            return (f"| {name} | {rec['n']:,} | {rec['steps']} | {cores} | {_m(rec['rate'])} | "
                    f"{rec['ns_per_particle_step']:.0f} | {rel} | {_loads(rec)} |")

        for t, rec in ex.get("specialize_false", {}).items():
            out.append(row("disk-only, specialize=False (every feature compiled in, idle)",
                           rec, base.get((rec["n"], t))))
        for t, rec in ex.get("everything", {}).items():
            out.append(row(f"everything on ({rec['clumps']} clumps, {rec['bonds']} bonds, "
                           f"{rec['walls']} walls, rolling, damping, gravity)", rec,
                           base.get((rec["n"], t))))
        for n, o in ex.get("order", {}).items():
            for t, rec in o["gcrflow"].items():
                out.append(row("disk-only, generation order (cell_sort_every=0)", rec,
                               base.get((int(n), t))))
            for r, rec in o.get("lammps_unsorted", {}).items():
                ref = lam_base.get((int(n), r))
                rel = f"{rec['rate'] / ref['rate']:.2f}x vs LAMMPS sorted" if ref else "-"
                out.append(f"| LAMMPS with its atom sort off | {rec['n']:,} | {rec['steps']} | "
                           f"{r} | {_m(rec['rate'])} | {rec['ns_per_particle_step']:.0f} | "
                           f"{rel} | {_loads(rec)} |")
        out.append("")
    if "startup" in ex:
        s = ex["startup"]
        out += [f"### Time to the first step ({s['n']:,} disks, fresh process, 1 thread)", "",
                "| start | whole process s | imports s | read scene s | first run(1 step) s | "
                "second run s | load1 / foreign CPU |", "|---|---:|---:|---:|---:|---:|---|"]
        for label in ("cold", "warm"):
            r = s[label]
            out.append(f"| {label} | {r['process_s']:.2f} | {r['imports_s']:.2f} | "
                       f"{r['read_s']:.2f} | {r['first_run_s']:.2f} | {r['second_run_s']:.3f}"
                       f" | {_loads(dict(loads=[r]))} |")
        out.append("")
    if "memory" in ex:
        m = ex["memory"]
        a = m["arrays"]
        out += [f"### Memory at {m['n']:,} disks ({a['pairs']:,} listed pairs)", "",
                "| measure | bytes per disk |", "|---|---:|",
                f"| gcrflow peak RSS growth during run() (fresh process, VmHWM - VmRSS) | "
                f"{m['peak_delta_per_particle']:.0f} |",
                f"| gcrflow working arrays counted exactly (state {a['particles'] / m['n']:.0f}"
                f" + neighbour lists {a['neighbour_lists'] / m['n']:.0f} + loop buffers "
                f"{a['loop_buffers'] / m['n']:.0f}) | {m['arrays_per_particle']:.0f} |"]
        if "lammps_estimate_per_particle" in m:
            out.append(f"| LAMMPS own estimate, 1 rank ('Per MPI rank memory allocation') | "
                       f"{m['lammps_estimate_per_particle']:.0f} |")
        out.append("")
    return "\n".join(out)


def write_json(res: dict, path) -> None:
    from gcrflow.io.atomic import write_text

    write_text(path, json.dumps(res, indent=1, default=_jsonable) + "\n")


def _jsonable(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj)}")
