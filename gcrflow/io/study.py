"""The study's sweep table and the layout of its run directories (``docs/workflow.md``).

A study is a table ``params/study_<name>.tsv`` with one row per run. The swept columns are
:data:`SWEPT` (``base_diameter`` m, ``bs_ratio``, ``friction``, ``replicate``); any other column
is a dotted config key (``biaxial.max_strain``, say) set for that row's stages, or a key
scoped to one specimen geometry (``cbr:sample.width``: only the CBR sample's stages). Each row
is one run: a biaxial sample and a CBR sample prepared and clumped (``bs_ratio`` 0: no coarse
aggregates, the tests run on the dense base disks, as the paper's size sweep), one biaxial test per
confinement of ``study.confining``, one CBR test, and the meso-analysis of the saved states. The
Snakefile, the merge and the tests all take the run's file names from :func:`run_files`, so
they cannot drift.

The seed of a run is derived from the study seed (``seed`` of the config) and the run's
parameters (:func:`run_seed`): runs are independent, and rerunning a row gives the same seed.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import pandas as pd

__all__ = [
    "SWEPT",
    "CONFIG_KEYS",
    "StudyError",
    "load_study",
    "run_id",
    "run_seed",
    "run_overrides",
    "run_files",
    "clumped",
    "sample_role",
    "confining_label",
]

#: the swept columns of a study table, in the order of the run's directory name
SWEPT = ("base_diameter", "bs_ratio", "friction", "replicate")
#: the config key each swept column sets (``replicate`` only enters the seed)
CONFIG_KEYS = {"base_diameter": "sample.base_diameter", "bs_ratio": "clumps.bs_ratio",
               "friction": "contact.friction"}
#: the specimen geometries a column can be scoped to (``cbr:sample.width``)
GEOMETRIES = ("biaxial", "cbr")


class StudyError(ValueError):
    """A bad study table: the message names the file, the row or column and the value."""


def study_notes(path: str | os.PathLike) -> str:
    """The ``#`` comment lines that open the study table at ``path``, without the ``#``: what
    the study is and what it cuts, which the merge keeps and the report shows."""
    lines = []
    with open(path, encoding="utf-8") as f:
        for line in f:
            if not line.startswith("#"):
                break
            lines.append(line[1:].removeprefix(" ").rstrip())  # indentation kept
    return "\n".join(lines).strip()


def load_study(path: str | os.PathLike) -> pd.DataFrame:
    """The study table at ``path`` (tab-separated, ``#`` comments), checked: the swept columns
    present, numbers finite and positive (``replicate`` an integer >= 0), extra columns dotted
    config keys, no two rows with the same swept values."""
    path = Path(path)
    if not path.is_file():
        raise StudyError(f"{path}: no such study table")
    try:
        table = pd.read_csv(path, sep="\t", comment="#", skip_blank_lines=True)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise StudyError(f"{path}: not a tab-separated table ({exc})") from None
    missing = [c for c in SWEPT if c not in table.columns]
    if missing:
        raise StudyError(f"{path}: column {missing[0]!r} is missing (a study table has "
                         f"{', '.join(SWEPT)} and optional dotted config keys)")
    if table.empty:
        raise StudyError(f"{path}: no runs")
    for column in table.columns:
        scope, _, key = column.rpartition(":")
        if column not in SWEPT and ("." not in key or scope not in ("", *GEOMETRIES)):
            raise StudyError(f"{path}: column {column!r} is neither a swept column "
                             f"({', '.join(SWEPT)}) nor a dotted config key (optionally "
                             f"scoped: {', '.join(g + ':KEY' for g in GEOMETRIES)})")
    for column in SWEPT:
        values = pd.to_numeric(table[column], errors="coerce")
        for row, (raw, value) in enumerate(zip(table[column], values, strict=True)):
            ok = pd.notna(value) and value >= 0 and (column in ("replicate", "bs_ratio")
                                                      or value > 0)
            if column == "replicate":
                ok = ok and float(value) == int(value)
            if not ok:
                what = {"replicate": "an integer >= 0",
                        "bs_ratio": "a number >= 0 (0: no clumps)"}.get(column, "a number > 0")
                raise StudyError(f"{path}: row {row + 1}, column {column!r}: {raw!r} is not "
                                 f"{what}")
        table[column] = values.astype("int64" if column == "replicate" else "float64")
    dup = table.duplicated(subset=list(SWEPT))
    if dup.any():
        row = int(dup.to_numpy().nonzero()[0][0])
        raise StudyError(f"{path}: row {row + 1} repeats the swept values of an earlier row")
    return table


def _value(value: Any) -> Any:
    """A table cell as plain JSON data (numpy scalars to Python)."""
    return value.item() if hasattr(value, "item") else value


def run_id(row: Mapping) -> str:
    """The run's directory name, ``base_diameter~0.003_bs_ratio~6.0_friction~0.5_replicate~0``
    (what ``Paramspace(table[SWEPT], filename_params="*")`` names it)."""
    return "_".join(f"{c}~{_value(row[c])}" for c in SWEPT)


def run_seed(study_seed: int, row: Mapping) -> int:
    """The run's seed: the first 31 bits of sha256 over the study seed and the row's values
    (every column, sorted by name), so every run has its own reproducible seed."""
    params = {str(k): _value(v) for k, v in row.items()}
    text = json.dumps({"seed": int(study_seed), "run": params}, sort_keys=True)
    return int(hashlib.sha256(text.encode()).hexdigest()[:8], 16) & 0x7FFFFFFF


def run_overrides(study_seed: int, row: Mapping, geometry: str | None = None) -> list[str]:
    """The ``--set KEY=VALUE`` items of a run's stages on the ``geometry`` specimen: its swept
    config keys, its extra columns (those scoped to another geometry left out) and its
    derived seed (and ``sample.geometry`` when a geometry is given)."""
    items = [f"{key}={_value(row[col])}" for col, key in CONFIG_KEYS.items()
             if col != "bs_ratio" or clumped(row)]
    if geometry is not None:
        items.append(f"sample.geometry={geometry}")
    for col, v in row.items():
        scope, _, key = str(col).rpartition(":")
        if col not in SWEPT and pd.notna(v) and scope in ("", geometry):
            items.append(f"{key}={_value(v)}")
    items.append(f"seed={run_seed(study_seed, row)}")
    return items


def confining_label(confining: float) -> str:
    """The file-name label of a confinement in Pa: ``100000`` for 1e5."""
    value = float(confining)
    return str(int(value)) if value == int(value) else repr(value)


def clumped(row: Mapping) -> bool:
    """Whether the run's samples get coarse aggregates (``bs_ratio`` > 0)."""
    return float(row["bs_ratio"]) > 0


def sample_role(geometry: str, with_clumps: bool) -> str:
    """The file a run's test on ``geometry`` reads: ``clumps_<g>``, or ``prepare_<g>``
    without clumps."""
    return f"{'clumps' if with_clumps else 'prepare'}_{geometry}"


def run_files(run_dir: str | os.PathLike, confining: list[float],
              biaxial_states: list[str], cbr_states: list[str],
              with_clumps: bool = True) -> dict[str, Path]:
    """Every file of one run, by role: ``prepare_biaxial``, ``clumps_biaxial``,
    ``biaxial_<C>``, ``biaxial_<C>_state_<s>``, ``analyze_biaxial_<C>_<s>``, ``prepare_cbr``,
    ``clumps_cbr``, ``cbr``, ``cbr_state_<s>``, ``analyze_cbr_<s>`` (``<C>`` the confinement
    label in Pa; no ``clumps_*`` without clumps). Each is ``run_dir/<role>.nc``; saved states
    follow :func:`gcrflow.io.stage.extra_path`."""
    run_dir = Path(run_dir)
    roles = ["prepare_biaxial", "clumps_biaxial"] if with_clumps else ["prepare_biaxial"]
    for c in confining:
        label = confining_label(c)
        roles.append(f"biaxial_{label}")
        roles += [f"biaxial_{label}_state_{s}" for s in biaxial_states]
        roles += [f"analyze_biaxial_{label}_{s}" for s in biaxial_states]
    roles += ["prepare_cbr", "clumps_cbr", "cbr"] if with_clumps else ["prepare_cbr", "cbr"]
    roles += [f"cbr_state_{s}" for s in cbr_states]
    roles += [f"analyze_cbr_{s}" for s in cbr_states]
    return {role: run_dir / f"{role}.nc" for role in roles}
