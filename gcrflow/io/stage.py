"""What a stage returns and how it is written: one main dataset plus named extra datasets
(saved states of a test, say) that go beside it.

``gcrflow COMMAND ... --out OUT.nc`` writes the main dataset to ``OUT.nc`` and each extra
``name`` to ``OUT_name.nc`` in the same directory. All files are written to temporaries first and
renamed only once every one of them is complete, so a failed or killed command leaves none of
them behind (``docs/cli.md``).
"""

from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass, field
from pathlib import Path

import xarray as xr

__all__ = ["StageOutput", "extra_path", "write_stage_output"]


@dataclass
class StageOutput:
    """The datasets of one stage run: ``main`` (the ``--out`` file) and ``extras`` (name ->
    dataset, e.g. ``{"state_peak": ...}``), in the order they are to be written."""

    main: xr.Dataset
    extras: dict[str, xr.Dataset] = field(default_factory=dict)


def extra_path(out: str | os.PathLike, name: str) -> Path:
    """Where the extra dataset ``name`` of the stage output ``out`` is written:
    ``OUT_name.nc`` beside ``OUT.nc``."""
    out = Path(out)
    return out.with_name(f"{out.stem}_{name}{out.suffix or '.nc'}")


def write_stage_output(output: StageOutput | xr.Dataset, out: str | os.PathLike) -> list[Path]:
    """Write ``output`` (all or nothing) and return the paths written, main file first."""
    from gcrflow.io.atomic import atomic_path
    from gcrflow.io.scene import write_dataset

    if isinstance(output, xr.Dataset):
        output = StageOutput(output)
    out = Path(out)
    targets = [(out, output.main)]
    targets += [(extra_path(out, name), ds) for name, ds in output.extras.items()]
    with contextlib.ExitStack() as stack:
        for path, ds in targets:
            write_dataset(ds, stack.enter_context(atomic_path(path)))
    return [path for path, _ in targets]
