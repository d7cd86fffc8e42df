"""A lab stage's speed against the engine's own: the biaxial or CBR stage on a prepared sample
against one ``gcrflow.engine.run`` call of the same scene, same walls, physics and steps.

    python benchmarks/stage_speed.py biaxial SAMPLE.nc [--threads 1 2] [--set KEY=VALUE ...]
    python benchmarks/stage_speed.py cbr SAMPLE.nc --set cbr.max_penetration=0.0005

For each thread count it runs the stage (config defaults plus ``--set``; keep the test short
with ``biaxial.max_strain`` or ``cbr.max_penetration``), then ``run`` of the stage's end state
(its walls still moving and servo-controlled as the last chunk left them) for as many steps in
one call, at the stage's step factor and skin (without the biaxial test's background flow of
the local damping: give ``--set biaxial.damp_fluctuations=false`` for the same physics on both
sides). Both rates are million particle-steps per
second of the whole call, the stage's start-up included; their ratio is the stage's speed as a
fraction of the engine's. With ``--profile`` the stage runs under cProfile once more and the
time is split by where it goes (engine loop, prepare and list rebuild, contact list and
renumbering, meso rows, checkpoints, the rest). Prints a Markdown table; ``--json`` keeps it.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import pstats
import time
from pathlib import Path

import numba
import xarray as xr

from gcrflow.bench import machine_info
from gcrflow.config import load_config
from gcrflow.engine import run
from gcrflow.io.scene import dataset_to_scene
from gcrflow.lab.biaxial import biaxial
from gcrflow.lab.cbr import cbr
from gcrflow.lab.loading import chunk_skin

STAGES = {"biaxial": biaxial, "cbr": cbr}

#: where a profiled stage's time goes: category -> functions (file suffix, name) whose
#: cumulative time counts there, the first match winning
PROFILE_PARTS = {
    "engine loop": [("engine/loop.py", "advance")],
    "prepare and rebuild": [("engine/simulation.py", "prepare"),
                            ("engine/reorder.py", "permuted"),
                            ("engine/simulation.py", "entry_order")],
    "contact list and renumbering": [("engine/simulation.py", "_finish"),
                                     ("engine/simulation.py", "_in_scene_numbering")],
    "meso rows": [("lab/loading.py", "meso_row")],
    "checkpoints": [("io/checkpoint.py", "maybe_save")],
}


def stage_config(stage: str, overrides: list[str]) -> dict:
    """The stage's config: defaults, no saved states but the end, no checkpoints."""
    return load_config(None, [f"{stage}.save_states=[end]", "checkpoint.interval_s=0",
                              *overrides])


def time_stage(stage: str, config: dict, sample: xr.Dataset):
    """(seconds, particles, steps, end scene) of one stage call."""
    started = time.perf_counter()
    out = STAGES[stage](config, sample.copy(deep=True))
    seconds = time.perf_counter() - started
    end = dataset_to_scene(out.extras["state_end"])
    return seconds, int(out.main.attrs["particles"]), int(out.main.attrs["steps"]), end


def time_run(scene, steps: int, config: dict, stage: str) -> float:
    """Seconds of one engine call of ``steps`` on ``scene`` at the stage's settings."""
    section = config[stage]
    started = time.perf_counter()
    run(scene, steps, dt_factor=float(section["dt_factor"]), skin=chunk_skin(section, scene))
    return time.perf_counter() - started


def profile_parts(stage: str, config: dict, sample: xr.Dataset) -> dict[str, float]:
    """Seconds of a profiled stage call by :data:`PROFILE_PARTS`, plus ``total``."""
    profiler = cProfile.Profile()
    started = time.perf_counter()
    profiler.enable()
    STAGES[stage](config, sample.copy(deep=True))
    profiler.disable()
    total = time.perf_counter() - started
    stats = pstats.Stats(profiler).stats
    parts = {name: 0.0 for name in PROFILE_PARTS}
    for (path, _line, func), (_cc, _nc, _tt, cumulative, _callers) in stats.items():
        for name, targets in PROFILE_PARTS.items():
            if any(path.endswith(suffix) and func == f for suffix, f in targets):
                parts[name] += cumulative
                break
    parts["rest (Python between chunks, series, outputs)"] = total - sum(parts.values())
    parts["total"] = total
    return parts


def measure(stage: str, sample_path: str, threads: list[int], overrides: list[str],
            repeats: int) -> list[dict]:
    """One row per thread count: the stage's and the engine's rates, best of ``repeats``."""
    config = stage_config(stage, overrides)
    sample = xr.load_dataset(sample_path)
    rows = []
    for t in threads:
        numba.set_num_threads(t)
        best_stage, best_run = float("inf"), float("inf")
        for _ in range(repeats):  # interleaved: a busy spell slows both alike
            seconds, particles, steps, end = time_stage(stage, config, sample)
            best_stage = min(best_stage, seconds)
            best_run = min(best_run, time_run(end, steps, config, stage))
        rate = particles * steps / 1e6
        rows.append(dict(threads=t, particles=particles, steps=steps,
                         stage_s=best_stage, run_s=best_run, stage_mps=rate / best_stage,
                         run_mps=rate / best_run, ratio=best_run / best_stage))
    return rows


def markdown(stage: str, sample: str, rows: list[dict], parts: dict | None) -> str:
    lines = [f"Stage `{stage}` on `{Path(sample).name}` against one `run` call of its end "
             "state (million particle-steps per second, best of the repeats):", "",
             "| threads | particles | steps | stage s | run s | stage Mps/s | run Mps/s | "
             "stage / run |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['threads']} | {r['particles']} | {r['steps']} | {r['stage_s']:.2f} "
                     f"| {r['run_s']:.2f} | {r['stage_mps']:.2f} | {r['run_mps']:.2f} | "
                     f"{r['ratio']:.2f} |")
    if parts:
        total = parts["total"]
        lines += ["", "Where a profiled stage call's time goes (cProfile, so slower than "
                  "the rows above):", "", "| part | s | share |", "|---|---|---|"]
        for name, seconds in parts.items():
            if name != "total":
                lines.append(f"| {name} | {seconds:.2f} | {seconds / total:.1%} |")
        lines.append(f"| total | {total:.2f} | |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("stage", choices=sorted(STAGES))
    parser.add_argument("sample", help="a prepared sample (gcrflow prepare / clumps)")
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="KEY=VALUE")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--profile", action="store_true")
    parser.add_argument("--json", help="write the rows, the profile and the machine here")
    args = parser.parse_args()
    rows = measure(args.stage, args.sample, args.threads, args.overrides, args.repeats)
    parts = None
    if args.profile:
        numba.set_num_threads(args.threads[0])
        parts = profile_parts(args.stage, stage_config(args.stage, args.overrides),
                              xr.load_dataset(args.sample))
    print(markdown(args.stage, args.sample, rows, parts))
    if args.json:
        record = dict(stage=args.stage, sample=args.sample, overrides=args.overrides,
                      rows=rows, profile=parts, machine=machine_info())
        Path(args.json).write_text(json.dumps(record, indent=1, default=str) + "\n")


if __name__ == "__main__":
    main()
