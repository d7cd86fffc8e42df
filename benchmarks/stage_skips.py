"""What each stage's scene compiles and computes, and what each skip saves (issue 8).

    python benchmarks/stage_skips.py STATE.nc [STATE.nc ...] [--steps 200] [--repeats 5]

For each saved state (a prepared sample, a biaxial state, a CBR state: the scene as that
stage runs it, walls, servo and material included) one chunk of ``--steps`` steps at 0.3 of
the critical step, as the lab tests run them (``gcrflow.lab.loading``), best of
``--repeats``, one thread:

- the physics the engine compiled for the scene (``RunResult.features``) and the chunk with
  every feature compiled in, idle (``specialize=False``): the speedup of the skips;
- the chunk's fixed cost, ``run(scene, 0)`` (the arrays copied in, the neighbour list built,
  the state and contact list copied out): what a longer chunk would save;
- the meso-analysis row the lab tests record after every chunk (``meso_row``): what
  analysing only at saved states would save.

Prints a Markdown table (BENCHMARKS.md, "Skip what a scene doesn't need").
"""

from __future__ import annotations

import argparse
import os
import platform
import time

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

from gcrflow.engine import critical_time_step, run  # noqa: E402
from gcrflow.io.scene import read_scene  # noqa: E402
from gcrflow.lab.loading import meso_row  # noqa: E402


def _best(fn, repeats: int) -> tuple[float, object]:
    best, out = float("inf"), None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def measure(path: str, steps: int, repeats: int) -> dict:
    """The timings of one state (module notes)."""
    scene = read_scene(path)
    dt = 0.3 * critical_time_step(scene)
    for specialize in (True, False):  # compile both variants first
        run(scene, steps, dt=dt, threads=1, specialize=specialize)
    chunk, result = _best(lambda: run(scene, steps, dt=dt, threads=1), repeats)
    full, _ = _best(lambda: run(scene, steps, dt=dt, threads=1, specialize=False), repeats)
    fixed, _ = _best(lambda: run(scene, 0, dt=dt, threads=1), repeats)
    meso, _ = _best(lambda: meso_row(result), repeats)
    on = sorted(k for k, v in result.features.items() if v)
    return {"state": os.path.basename(path), "particles": scene.count,
            "walls": scene.walls.count, "features": ", ".join(on) or "none",
            "chunk_ms": 1e3 * chunk, "full_ms": 1e3 * full, "fixed_ms": 1e3 * fixed,
            "meso_ms": 1e3 * meso}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("states", nargs="+", metavar="STATE.nc")
    parser.add_argument("--steps", type=int, default=200, help="steps per chunk (200)")
    parser.add_argument("--repeats", type=int, default=5, help="best of (5)")
    args = parser.parse_args()
    print(f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, {platform.node()}, "
          f"{os.cpu_count()} CPUs, 1 thread, chunks of {args.steps} steps, best of "
          f"{args.repeats}\n")
    print("| state | particles | walls | compiled features | chunk (ms) | all compiled in "
          "(ms) | skip speedup | fixed cost per chunk | meso row per chunk |")
    print("|---|---:|---:|---|---:|---:|---:|---:|---:|")
    for path in args.states:
        m = measure(path, args.steps, args.repeats)
        print(f"| {m['state']} | {m['particles']} | {m['walls']} | {m['features']} | "
              f"{m['chunk_ms']:.2f} | {m['full_ms']:.2f} | {m['full_ms'] / m['chunk_ms']:.2f}x | "
              f"{m['fixed_ms']:.2f} ms ({100 * m['fixed_ms'] / m['chunk_ms']:.0f} %) | "
              f"{m['meso_ms']:.2f} ms ({100 * m['meso_ms'] / m['chunk_ms']:.0f} %) |")


if __name__ == "__main__":
    main()
