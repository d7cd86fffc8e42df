"""Failed runs recorded as datasets, so that a study's merge shows them instead of losing them.

``gcrflow guard --out OUT.nc [--out ...] [--in IN.nc ...] --log LOG -- gcrflow STAGE ...``
runs one stage command. When the stage refuses its input or stops on an instability (exit
status 2), every declared output is written as a *failure dataset* (no variables; attributes
``status = "failed"``, ``failed_stage``, ``error``, ``exit_status`` and the provenance of
``datasets.md``) and the guard exits 0, so the workflow goes on with the other runs. When an
input is itself a failure dataset the stage is not run at all: the outputs are failure
datasets naming the upstream stage and its error. Any other exit status (a bug, an interrupt)
is passed on unchanged, and Snakemake stops as it should.
"""

from __future__ import annotations

import contextlib
import os
import shlex
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import xarray as xr

__all__ = ["FAILED", "failure_dataset", "read_failure", "run_guarded"]

#: the ``status`` attribute of a failure dataset
FAILED = "failed"
#: the exit status of bad input / a stopped simulation (gcrflow.cli.EXIT_BAD_INPUT)
EXIT_BAD_INPUT = 2


def failure_dataset(stage: str, error: str, exit_status: int, command: str,
                    inputs: Sequence[str | os.PathLike], wall_time_s: float,
                    seed: int | None = None) -> xr.Dataset:
    """The dataset written instead of a stage's output when the stage failed: no variables,
    the failure (``status``, ``failed_stage``, ``error``, ``exit_status``) and provenance."""
    from gcrflow.io.provenance import provenance_attrs

    ds = xr.Dataset()
    ds.attrs.update(provenance_attrs(
        command, None, seed, [p for p in inputs if Path(p).is_file()], wall_time_s, 0,
        title=f"gcrflow {stage}: failed run",
        summary=f"The stage {stage} did not produce its output: {error}"))
    ds.attrs.update({"status": FAILED, "failed_stage": stage, "error": error,
                     "exit_status": int(exit_status)})
    return ds


def read_failure(path: str | os.PathLike) -> dict | None:
    """``{"failed_stage", "error"}`` when ``path`` is a failure dataset, else None (also for
    a file that is not NetCDF: the stage itself will say what is wrong with it)."""
    try:
        with xr.open_dataset(path) as ds:
            attrs = dict(ds.attrs)
    except (OSError, ValueError):
        return None
    if attrs.get("status") != FAILED:
        return None
    return {"failed_stage": str(attrs.get("failed_stage", "?")),
            "error": str(attrs.get("error", ""))}


def _stage_name(command: Sequence[str]) -> str:
    """``biaxial`` for ``gcrflow -q biaxial ...`` or ``python -m gcrflow biaxial ...`` (the
    first word after ``gcrflow`` that is not an option)."""
    names = [Path(w).name for w in command]
    start = names.index("gcrflow") + 1 if "gcrflow" in names else 1
    words = [w for w in command[start:] if not w.startswith("-")]
    return words[0] if words else names[0]


def _seed(command: Sequence[str]) -> int | None:
    for word in command:
        if word.startswith("seed="):
            with contextlib.suppress(ValueError):
                return int(word.split("=", 1)[1])
    return None


def _error_line(stderr: str) -> str:
    """The stage's one-line error (``gcrflow: error: ...``), else its last line."""
    lines = [ln.strip() for ln in stderr.splitlines() if ln.strip()]
    for line in reversed(lines):
        if line.startswith("gcrflow: error:"):
            return line.removeprefix("gcrflow: error:").strip()
    return lines[-1] if lines else "no message"


def run_guarded(command: Sequence[str], outputs: Sequence[str | os.PathLike],
                inputs: Sequence[str | os.PathLike] = (),
                log: str | os.PathLike | None = None) -> int:
    """Run ``command`` (a stage command writing ``outputs``); returns the exit status to
    report (0 when the failure was recorded). See the module notes."""
    from gcrflow.io.stage import write_stage_output

    command = [str(c) for c in command]
    cmd_text = shlex.join(command)
    stage = _stage_name(command)
    started = time.perf_counter()
    upstream = next(((p, f) for p in inputs if (f := read_failure(p)) is not None), None)
    log_file = Path(log) if log is not None else None
    if upstream is not None:
        path, failure = upstream
        error = f"not run: input {path} failed in {failure['failed_stage']}: {failure['error']}"
        status, output = EXIT_BAD_INPUT, f"gcrflow: error: {error}\n"
        if log_file is not None:
            log_file.write_text(f"$ {cmd_text}\n{output}", encoding="utf-8")
    elif log_file is not None:  # the log fills as the stage runs (its progress lines)
        with open(log_file, "w", encoding="utf-8") as f:
            f.write(f"$ {cmd_text}\n")
            f.flush()
            status = subprocess.run(command, stdout=f, stderr=subprocess.STDOUT,
                                    check=False).returncode
        output = log_file.read_text(encoding="utf-8", errors="replace")
    else:
        proc = subprocess.run(command, capture_output=True, text=True, check=False)
        status, output = proc.returncode, proc.stdout + proc.stderr
        sys.stderr.write(output)
    if upstream is None:
        error = _error_line(output)
    if status == EXIT_BAD_INPUT and log_file is not None:
        with open(log_file, "a", encoding="utf-8") as f:
            f.write(f"gcrflow guard: exit status {status}: failure recorded in "
                    f"{', '.join(map(str, outputs))}\n")
    if status != EXIT_BAD_INPUT:
        return status
    ds = failure_dataset(stage, error, status, cmd_text, inputs,
                         time.perf_counter() - started, _seed(command))
    for out in outputs:
        write_stage_output(ds, out)
    return 0
