"""Generate the stability map of docs/stability.md (issue 8).

    python tests/stability/stability_map.py            # print the tables
    python tests/stability/stability_map.py --write    # and replace them in docs/stability.md

Every row is run here, through :mod:`cases` (the same scenes and probes as the tests); the
tables sit between the ``<!-- map:start -->`` and ``<!-- map:end -->`` markers of the page.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import cases  # noqa: E402

from gcrflow.lab.loading import wall_normal_forces  # noqa: E402

DOC = Path(__file__).resolve().parents[2] / "docs" / "stability.md"
START, END = "<!-- map:start -->", "<!-- map:end -->"
FACTORS = (0.1, 0.2, 0.5, 0.8, 0.95, 1.0, 1.01, 1.5, 2.0)
STEPS = 3000


def _cell(o: cases.Outcome) -> str:
    text = o.label
    if o.garbage:
        text = "GARBAGE: " + "; ".join(o.garbage)
    elif o.status == "stable" and np.isfinite(o.energy_ratio):
        text += f" (E {o.energy_ratio:.2f})"
    return text


def _dt(scene, factor: float) -> dict:
    """Run options for ``factor`` x the critical step (above 1: an explicit ``dt``, which the
    engine must refuse)."""
    if factor <= 1.0:
        return dict(dt_factor=factor)
    return dict(dt=factor * cases.simulation.critical_time_step(scene))


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return out + [""]


def _undamped(scene, **changes):
    return cases.with_material(scene, local_damping=0.0, **changes)


def step_factor_table() -> list[str]:
    scenes = {
        "pile, 120 disks 1:1.5, shaken 0.1 m/s": cases.shaken(
            _undamped(cases.settled_pile()), 0.1),
        "pile, 120 disks 1:10, shaken 0.1 m/s": cases.shaken(
            _undamped(cases.settled_pile(size_ratio=10.0)), 0.1),
        "periodic hexagonal lattice, 1 % overlap": cases.lattice(friction=0.5),
    }
    rows = []
    for name, scene in scenes.items():
        rows.append([name] + [_cell(cases.probe(scene, STEPS, **_dt(scene, f)))
                              for f in FACTORS])
    return _table(["scene \\ dt / dt_c"] + [f"{f:g}" for f in FACTORS], rows)


def grid_table(title: str, values, scene_of, factors=(0.2, 0.5, 1.0)) -> list[str]:
    rows = []
    for v in values:
        scene = scene_of(v)
        rows.append([f"{v:g}"] + [_cell(cases.probe(scene, STEPS, dt_factor=f))
                                  for f in factors])
    return _table([f"{title} \\ dt / dt_c"] + [f"{f:g}" for f in factors], rows)


def impact_table() -> list[str]:
    rows = []
    for onto in ("wall", "disk"):
        for kn in (1e5, 1e6, 1e7):
            for v in (0.1, 1.0, 3.0, 10.0):
                scene = cases.impact(v, kn=kn, onto=onto)
                rows.append([onto, f"{kn:g}", f"{v:g}"] + [
                    _cell(cases.probe(scene, STEPS, dt_factor=f)) for f in (0.2, 1.0)])
    return _table(["onto", "kn (N/m)", "speed (m/s)", "0.2", "1"], rows)


def clump_table() -> list[str]:
    rows = []
    for ratio in (3.0, 10.0, 20.0):
        for v in (0.0, 1.0, 10.0):
            scene = cases.clump_rain(ratio, speed=v)
            rows.append([f"{ratio:g}", f"{v:g}"] + [
                _cell(cases.probe(scene, STEPS, dt_factor=f)) for f in (0.2, 0.5, 1.0)])
    return _table(["big / tiny member", "drop speed (m/s)", "0.2", "0.5", "1"], rows)


def servo_table() -> list[str]:
    rows = []
    for damping in (0.7, 0.0):
        for alpha in (0.1, 0.5, 1.0, 2.0, 4.0, 8.0, 32.0, 128.0):
            scene = cases.servo_box(alpha, local_damping=damping)
            o = cases.probe(scene, STEPS, dt_factor=0.2)
            target = scene.walls.servo_force[2]
            held = swing = ""
            if o.status == "stable" and not o.garbage:
                held = f"{wall_normal_forces(o.result)[2] / target:.3f}"
                swing = f"{abs(o.result.scene.walls.vel[2, 1]):.3g}"
            rows.append([f"{damping:g}", f"{alpha:g}", _cell(o), held, swing])
    return _table(["local damping", "servo alpha (G k_w dt)", "outcome at 0.2 dt_c",
                   "lid force / target", "lid speed at the end (m/s)"], rows)


def tunnel_table() -> list[str]:
    rows = []
    for kn in (1e5, 1e6, 1e7):
        for v in (3.0, 10.0):
            starts = np.linspace(3 * cases.R, 4 * cases.R, 6)
            dt = cases.simulation.critical_time_step(cases.impact_with_margin(v, kn, starts[0]))
            steps = int(np.ceil(8 * cases.R / (v * dt)))  # 8 radii of travel: at the floor
            labels = []
            for start in starts:
                o = cases.probe(cases.impact_with_margin(v, kn, start), steps, dt_factor=1.0)
                labels.append("GARBAGE: " + "; ".join(o.garbage) if o.garbage else o.label)
            counts = ", ".join(f"{labels.count(k)} {k}" for k in sorted(set(labels)))
            rows.append([f"{kn:g}", f"{v:g}", f"{v * dt / cases.R:.2f}", str(steps), counts])
    return _table(["kn (N/m)", "speed (m/s)", "v dt / r", "steps",
                   "outcomes of 6 start heights (3 to 4 r)"], rows)


def limit_table() -> list[str]:
    scenes = {
        "two disks, bonded, ks = 0 (exact bound)": cases.bonded_pair(),
        "hexagonal lattice, frictionless, ks/kn 0.5": cases.lattice(),
        "hexagonal lattice, friction 0.5, ks/kn 0.1": cases.lattice(0.1, friction=0.5),
        "hexagonal lattice, friction 0.5, ks/kn 1": cases.lattice(1.0, friction=0.5),
        "hexagonal lattice, kn 1e8, friction 0.5": cases.lattice(kn=1e8, friction=0.5),
        "bonded chain, size ratio 1:10": cases.bonded_chain(10.0),
        "bonded clump pair, tiny members 1:3": cases.clump_pair(3.0, bonded=True),
        "bonded clump pair, tiny members 1:10": cases.clump_pair(10.0, bonded=True),
    }
    rows = []
    for name, scene in scenes.items():
        dt_c, ratio = cases.empirical_limit(scene)
        rows.append([name, f"{dt_c:.4g}", f"{ratio:.3f}"])
    return _table(["scene", "dt_c (s)", "empirical limit / dt_c"], rows)


SECTIONS = [
    ("Time-step factor (0.1 up past 1)", step_factor_table),
    ("Stiffness ratio ks/kn (pile 1:1.5, shaken 0.1 m/s, undamped)",
     lambda: grid_table("ks/kn", (0.1, 0.25, 0.5, 1.0), lambda v: cases.shaken(
         _undamped(cases.settled_pile(), ks=v * 1e6), 0.1))),
    ("Normal stiffness kn over four decades (pile settled at that kn, shaken 0.1 m/s)",
     lambda: grid_table("kn (N/m)", (1e4, 1e5, 1e6, 1e7, 1e8), lambda v: cases.shaken(
         _undamped(cases.settled_pile(kn=v)), 0.1))),
    ("Polydispersity (log-uniform radii, rmax / rmin; pile shaken 0.1 m/s)",
     lambda: grid_table("rmax / rmin", (1.0, 2.0, 5.0, 10.0), lambda v: cases.shaken(
         _undamped(cases.settled_pile(size_ratio=v)), 0.1))),
    ("Impact speed (one disk r = 1 mm, undamped, friction 0.5)", impact_table),
    ("Clumps with tiny and large members (12 clumps falling into a box)", clump_table),
    ("Servo gain (lid held at 20 kPa on the pile, servo_vmax 0.5 m/s)", servo_table),
    ("Critical-step estimate against the empirical stability limit (bisection)", limit_table),
    ("Wall tunnelling (impact on the floor at dt = dt_c, 8 radii of travel, domain with a "
     "margin of two box widths beyond the walls)", tunnel_table),
]


def generate(sections=None) -> str:
    """The tables (all, or the 1-based ``sections``), each printed as soon as it is done."""
    lines = [START, ""]
    for k, (title, make) in enumerate(SECTIONS, 1):
        if sections and k not in sections:
            continue
        t0 = time.perf_counter()
        part = [f"### {title}", ""] + make()
        print("\n".join(part), flush=True)
        print(f"{title}: {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
        lines += part
    return "\n".join(lines + [END])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--write", action="store_true", help=f"replace the tables in {DOC}")
    parser.add_argument("--sections", type=int, nargs="*", help="only these (1-based), printed")
    args = parser.parse_args()
    text = generate(args.sections)
    if args.write and not args.sections:
        doc = DOC.read_text()
        head, rest = doc.split(START, 1)
        tail = rest.split(END, 1)[1]
        DOC.write_text(head + text + tail)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
