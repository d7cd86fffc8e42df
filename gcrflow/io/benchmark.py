"""The run-time-against-error benchmark (``snakemake --cores 2 benchmark``, docs/workflow.md).

A variant table ``params/benchmark.tsv`` (tab-separated, ``#`` comments) has one row per
setting of the numerics: ``variant`` (its name, in file names), ``knob`` (what it varies, the
group of the Pareto plot), ``base`` (``reference``: empty cells take the ``reference`` row's
value, i.e. one knob moved from the conservative reference; ``default``: empty cells take the
config's, i.e. one knob moved from the defaults) and dotted config keys, optionally scoped to
one specimen geometry (``biaxial:contact.local_damping``) as in a study table. One row is
named ``reference``, with base ``default``.

Every variant runs a biaxial test and a CBR test for each seed of ``benchmark.seeds``; the
dense samples are prepared per seed and shared by all the variants that set no ``sample.*``
or ``prep.*`` key (so their errors are paired: the same packing under other numerics);
``benchmark.settings`` (dotted keys, scoped as in the table) apply to every stage first. The
Snakefile, the merge and the tests take the file names from :func:`variant_files` and
:func:`sample_file`.
"""

from __future__ import annotations

import json
import math
import os
import re
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import xarray as xr

__all__ = [
    "REFERENCE",
    "BenchmarkError",
    "BenchmarkTable",
    "load_benchmark",
    "stage_overrides",
    "sample_id",
    "sample_file",
    "TEST_ROLES",
    "variant_files",
    "QUANTITIES",
    "ERROR_QUANTITIES",
    "merge_benchmark",
    "PEAK_WINDOW",
    "STRAIN_CELL",
]

#: the name of the reference row (the conservative settings every error is taken against)
REFERENCE = "reference"
#: the columns of a benchmark table besides the config keys
COLUMNS = ("variant", "knob", "base")
#: what empty cells of a row take: the reference row's values or the config's
BASES = ("reference", "default")
#: the geometries a key can be scoped to (``cbr:sample.width``)
GEOMETRIES = ("biaxial", "cbr")
#: config sections that make a new sample: a row setting one gets its own prepared samples
SAMPLE_SECTIONS = ("sample", "prep")
_NAME = re.compile(r"^[A-Za-z0-9_.+-]+$")


class BenchmarkError(ValueError):
    """A bad benchmark table or setting: the message names the file, row or key and value."""


@dataclass(frozen=True)
class BenchmarkTable:
    """The variants, in table order: name -> (knob, base, {column: cell text})."""

    path: str
    knobs: dict[str, str]
    bases: dict[str, str]
    cells: dict[str, dict[str, str]]

    @property
    def variants(self) -> list[str]:
        return list(self.knobs)


def _check_key(column: str, where: str) -> None:
    scope, _, key = column.rpartition(":")
    if "." not in key or scope not in ("", *GEOMETRIES) or key.startswith("."):
        raise BenchmarkError(f"{where}: {column!r} is not a dotted config key (optionally "
                             f"scoped: {', '.join(g + ':KEY' for g in GEOMETRIES)})")


def load_benchmark(path: str | os.PathLike) -> BenchmarkTable:
    """The benchmark table at ``path``, checked: the columns :data:`COLUMNS` first, variant
    names unique and file-name safe, a ``reference`` row of base ``default``, every base one
    of :data:`BASES`, every other column a (scoped) dotted config key. Cells stay text (read
    as YAML by the stages, as ``--set`` values); the stages check the values."""
    path = Path(path)
    if not path.is_file():
        raise BenchmarkError(f"{path}: no such benchmark table")
    try:
        table = pd.read_csv(path, sep="\t", comment="#", dtype=str, keep_default_na=False,
                            skip_blank_lines=True)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise BenchmarkError(f"{path}: not a tab-separated table ({exc})") from None
    if tuple(table.columns[:3]) != COLUMNS:
        raise BenchmarkError(f"{path}: the first columns must be {', '.join(COLUMNS)}, got "
                             f"{', '.join(map(str, table.columns[:3]))}")
    for column in table.columns[3:]:
        _check_key(str(column), f"{path}: column")
    knobs, bases, cells = {}, {}, {}
    for row, record in enumerate(table.to_dict("records"), start=1):
        name, knob, base = (record[c].strip() for c in COLUMNS)
        if not _NAME.match(name):
            raise BenchmarkError(f"{path}: row {row}: variant {name!r} is not a file-name "
                                 f"safe name (letters, digits, _ . + -)")
        if name in knobs:
            raise BenchmarkError(f"{path}: row {row}: variant {name!r} is repeated")
        if not knob:
            raise BenchmarkError(f"{path}: row {row} ({name}): the knob is empty")
        if base not in BASES:
            raise BenchmarkError(f"{path}: row {row} ({name}): base {base!r} is not one of "
                                 f"{', '.join(BASES)}")
        knobs[name], bases[name] = knob, base
        cells[name] = {str(c): v.strip() for c, v in record.items()
                       if c not in COLUMNS and v.strip()}
    if REFERENCE not in knobs:
        raise BenchmarkError(f"{path}: no row named {REFERENCE!r} (the settings every error "
                             f"is taken against)")
    if bases[REFERENCE] != "default":
        raise BenchmarkError(f"{path}: the {REFERENCE!r} row's base must be 'default', got "
                             f"{bases[REFERENCE]!r}")
    return BenchmarkTable(str(path), knobs, bases, cells)


def _scoped(items: Mapping[str, object], geometry: str) -> dict[str, str]:
    """The ``key: value`` items of ``items`` that apply on ``geometry`` (unscoped or scoped
    to it), scope removed."""
    out = {}
    for column, value in items.items():
        scope, _, key = str(column).rpartition(":")
        if scope in ("", geometry):
            out[key] = str(value)
    return out


def _resolved(table: BenchmarkTable, variant: str, settings: Mapping[str, object],
              geometry: str) -> dict[str, str]:
    """The variant's keys on ``geometry``: the settings, then the reference row (base
    reference), then its own cells; later ones win."""
    if variant not in table.knobs:
        raise BenchmarkError(f"{table.path}: no variant {variant!r}")
    for column in settings:
        _check_key(str(column), "benchmark.settings")
    merged = _scoped(settings, geometry)
    if table.bases[variant] == "reference":
        merged.update(_scoped(table.cells[REFERENCE], geometry))
    merged.update(_scoped(table.cells[variant], geometry))
    return merged


def stage_overrides(table: BenchmarkTable, variant: str, settings: Mapping[str, object],
                    geometry: str, seed: int, *, sample_only: bool = False) -> list[str]:
    """The ``--set KEY=VALUE`` items of the variant's stages on ``geometry`` with ``seed``
    (``sample.geometry`` and ``seed`` included); with ``sample_only`` only the keys that make
    the sample (:data:`SAMPLE_SECTIONS`), for ``gcrflow prepare``."""
    items = _resolved(table, variant, settings, geometry)
    if sample_only:
        items = {k: v for k, v in items.items() if k.split(".")[0] in SAMPLE_SECTIONS}
    items = {**items, "sample.geometry": geometry, "seed": str(int(seed))}
    return [f"{k}={v}" for k, v in items.items()]


def sample_id(table: BenchmarkTable, variant: str, settings: Mapping[str, object]) -> str:
    """The name of the variant's samples: ``base`` when its sample keys are the reference's,
    else its own sample keys joined (``sample.base_diameter~0.0045``)."""
    def sample_keys(name: str) -> dict[str, str]:
        items = {}
        for geometry in GEOMETRIES:
            for k, v in _resolved(table, name, settings, geometry).items():
                if k.split(".")[0] in SAMPLE_SECTIONS:
                    items[f"{geometry}:{k}"] = v
        return items

    own, reference = sample_keys(variant), sample_keys(REFERENCE)
    if own == reference:
        return "base"
    changed = sorted({k.split(":", 1)[1] for k in set(own) | set(reference)
                      if own.get(k) != reference.get(k)})
    return "_".join(f"{k}~{own.get(f'biaxial:{k}', own.get(f'cbr:{k}', 'config'))}"
                    for k in changed)


def sample_file(root: str | os.PathLike, sample: str, geometry: str, seed: int) -> Path:
    """The prepared ``geometry`` sample ``sample`` of ``seed`` under the benchmark's ``root``
    (``results/benchmark``)."""
    return Path(root) / "samples" / sample / f"{geometry}_seed{int(seed)}.nc"


#: the tests a variant can run (``benchmark.tests``) and the files each writes, by role
TEST_ROLES = {"biaxial": ("biaxial", "biaxial_state_peak", "analyze_biaxial_peak"),
              "cbr": ("cbr",)}


def variant_files(root: str | os.PathLike, variant: str, seed: int,
                  tests: tuple[str, ...] | list[str] = tuple(TEST_ROLES)) -> dict[str, Path]:
    """The files of one variant and seed for ``tests`` (:data:`TEST_ROLES`), by role:
    ``biaxial``, ``biaxial_state_peak``, ``analyze_biaxial_peak``, ``cbr``."""
    run = Path(root) / "runs" / variant / f"seed{int(seed)}"
    return {role: run / f"{role}.nc" for test in TEST_ROLES if test in tests
            for role in TEST_ROLES[test]}


# --------------------------------------------------------------------------------------------
# the merge: every variant and seed into one dataset, errors against the reference
# --------------------------------------------------------------------------------------------

#: the benchmark's results per (variant, seed): name -> (role, source, units, long name); the
#: source an attribute of the role's file, or computed from its series (``pressure_2_54``,
#: ``smoothed_peak``)
QUANTITIES = {
    "peak_deviator_stress": ("biaxial", "peak_deviator_stress", "Pa",
                             "peak deviator stress q = s1 - s3"),
    "smoothed_peak_deviator_stress": ("biaxial", "smoothed_peak", "Pa",
                                      "peak of the deviator stress averaged over "
                                      "PEAK_WINDOW of axial strain"),
    "peak_friction_angle": ("biaxial", "peak_friction_angle", "degree",
                            "peak mobilised friction angle"),
    "peak_axial_strain": ("biaxial", "peak_axial_strain", "1",
                          "axial strain of the peak row (at the test's end: the specimen "
                          "still hardens and its peak is the last row)"),
    "fabric_a_peak": ("analyze_biaxial_peak", "fabric_a", "1",
                      "contact-normal anisotropy a at the peak"),
    "pressure_2_54": ("cbr", "pressure_2_54", "Pa",
                      "bearing pressure at 2.54 mm without the origin correction (mean over "
                      "cbr.reading_window)"),
    "cbr_2_54": ("cbr", "cbr_2_54", "percent",
                 "CBR at 2.54 mm with the ASTM origin correction (NaN: the corrected reading "
                 "lies past the test's end)"),
}
#: the quantities whose relative error against the reference the benchmark reports
ERROR_QUANTITIES = ("peak_deviator_stress", "smoothed_peak_deviator_stress",
                    "peak_friction_angle", "fabric_a_peak", "pressure_2_54")
#: axial strain over which the deviator stress is averaged before its peak is taken: one
#: row of a small specimen's series is one draw of its stick-slip noise (+-20 % at 548 disks)
PEAK_WINDOW = 0.005
#: each biaxial run's deviator stress is also compared strain by strain, as its mean over
#: cells of this much axial strain: before the peak paired curves hardly scatter, so a bias of
#: the numerics shows there that the peak's noise hides
STRAIN_CELL = 0.0025


def _open_result(path: Path) -> tuple[xr.Dataset | None, str]:
    """The dataset at ``path`` loaded and ``""``, or None and its error for a failure dataset
    (``gcrflow guard``); a missing or unreadable file is an error naming it."""
    from gcrflow.io.failure import FAILED

    if not path.is_file():
        raise BenchmarkError(f"{path}: no such file (the benchmark's stages have not all "
                             f"finished)")
    try:
        with xr.open_dataset(path) as ds:
            ds = ds.load()
    except (OSError, ValueError) as exc:
        raise BenchmarkError(f"{path}: not a readable NetCDF file ({exc})") from None
    if ds.attrs.get("status") == FAILED:
        return None, str(ds.attrs.get("error", ""))
    return ds, ""


def _pressure_2_54(ds: xr.Dataset) -> float:
    """The bearing pressure at 2.54 mm of a CBR output, uncorrected: the mean of its curve
    over the test's reading window (what the ASTM reading is before the origin shift)."""
    from gcrflow.lab.cbr import mean_pressure

    config = json.loads(ds.attrs["config_json"])
    return mean_pressure(ds["penetration"].values, ds["piston_pressure"].values, 0.00254,
                         float(config["cbr"]["reading_window"]))


def _deviator_curve(ds: xr.Dataset) -> tuple[np.ndarray, np.ndarray]:
    """A biaxial output's (axial strain, deviator stress), rows of no strain increase left
    out (a piecewise-linear curve for :func:`gcrflow.lab.cbr.mean_pressure`)."""
    strain, q = ds["axial_strain"].values, ds["deviator_stress"].values
    keep = np.concatenate(([True], np.diff(strain) > 0))
    return strain[keep], q[keep]


def _smoothed_peak(ds: xr.Dataset) -> float:
    """The largest mean of the deviator stress over :data:`PEAK_WINDOW` of axial strain (the
    window centred on each recorded strain), from a biaxial output's series."""
    from gcrflow.lab.cbr import mean_pressure  # the window mean of a piecewise-linear curve

    strain, q = _deviator_curve(ds)
    means = [mean_pressure(strain, q, at, PEAK_WINDOW) for at in strain]
    return float(np.nanmax(means)) if np.isfinite(means).any() else math.nan


def _strain_cells(curves: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]],
                  shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """The centres of the :data:`STRAIN_CELL` cells up to the longest curve's end and each
    (variant, seed) curve's mean deviator stress over each cell (NaN past its end)."""
    from gcrflow.lab.cbr import mean_pressure

    end = max((strain[-1] for strain, _ in curves.values()), default=0.0)
    centres = (np.arange(int(end / STRAIN_CELL + 1e-9)) + 0.5) * STRAIN_CELL
    means = np.full((*shape, centres.size), np.nan)
    for (i, j), (strain, q) in curves.items():
        means[i, j] = [mean_pressure(strain, q, at, STRAIN_CELL) for at in centres]
    return centres, means


def merge_benchmark(table: BenchmarkTable, root: str | os.PathLike, config: Mapping, *,
                    command: str = "gcrflow benchmark-merge", sources: list[str] | None = None
                    ) -> xr.Dataset:
    """The benchmark dataset from the files under ``root`` (``results/benchmark``): dims
    ``variant`` (coordinates ``knob``, ``base``) and ``seed``; per test its wall time, engine
    steps and particles; the :data:`QUANTITIES`; ``error_<q>``, the relative error of each
    :data:`ERROR_QUANTITIES` against the reference variant on the same seed; ``speedup_<test>``,
    the reference's wall time over the variant's. A failed stage leaves NaN and its error in
    ``failure`` (empty: none). Tests not in ``benchmark.tests`` are not read: NaN."""
    from gcrflow.io.merge import _attr  # an attribute as a float, NaN when absent
    from gcrflow.io.provenance import provenance_attrs

    started = time.perf_counter()
    variants, seeds = table.variants, [int(s) for s in config["benchmark"]["seeds"]]
    tests = [t for t in TEST_ROLES if t in config["benchmark"].get("tests", TEST_ROLES)]
    shape = (len(variants), len(seeds))
    values = {name: np.full(shape, np.nan) for name in QUANTITIES}
    for test in TEST_ROLES:
        for what in ("wall_time", "steps", "particles"):
            values[f"{test}_{what}"] = np.full(shape, np.nan)
    computed = {"pressure_2_54": _pressure_2_54, "smoothed_peak": _smoothed_peak}
    failure = np.full(shape, "", dtype=object)
    curves = {}
    inputs = []
    for i, variant in enumerate(variants):
        for j, seed in enumerate(seeds):
            opened = {}
            for role, path in variant_files(root, variant, seed, tests).items():
                if role == "biaxial_state_peak":
                    continue
                inputs.append(str(path))
                ds, error = _open_result(path)
                if ds is not None:
                    opened[role] = ds
                elif not failure[i, j]:
                    failure[i, j] = f"{role}: {error}"
            # a failed stage's values stay NaN
            for name, (role, source, _, _) in QUANTITIES.items():
                if role in opened:
                    ds = opened[role]
                    values[name][i, j] = (computed[source](ds) if source in computed
                                          else _attr(ds, source))
            if "biaxial" in opened:
                curves[i, j] = _deviator_curve(opened["biaxial"])
            for test in TEST_ROLES:
                if test in opened:
                    for what, attr in (("wall_time", "wall_time_s"), ("steps", "steps"),
                                       ("particles", "particles")):
                        values[f"{test}_{what}"][i, j] = _attr(opened[test], attr)
    ref = variants.index(REFERENCE)
    data = {}
    for name, (_, _, units, long_name) in QUANTITIES.items():
        data[name] = (("variant", "seed"), values[name], {"units": units,
                                                          "long_name": long_name})
    for name in ERROR_QUANTITIES:
        error = values[name] / values[name][ref] - 1.0
        data[f"error_{name}"] = (("variant", "seed"), error, {
            "units": "1", "long_name": f"relative error of {name} against the reference "
                                       f"variant on the same seed's sample"})
    for test in TEST_ROLES:
        wall = values[f"{test}_wall_time"]
        data[f"{test}_wall_time"] = (("variant", "seed"), wall, {
            "units": "s", "long_name": f"wall time of the {test} test (its own work)"})
        data[f"{test}_steps"] = (("variant", "seed"), values[f"{test}_steps"], {
            "units": "1", "long_name": f"engine steps of the {test} test"})
        data[f"{test}_particles"] = (("variant", "seed"), values[f"{test}_particles"], {
            "units": "1", "long_name": f"particles of the {test} test"})
        data[f"speedup_{test}"] = (("variant", "seed"), wall[ref] / wall, {
            "units": "1", "long_name": f"the reference's {test} wall time over the variant's "
                                       f"(same seed)"})
    centres, cells = _strain_cells(curves, shape)
    data["deviator_stress_by_strain"] = (("variant", "seed", "axial_strain"), cells, {
        "units": "Pa", "long_name": "mean deviator stress over each cell of STRAIN_CELL axial "
                                    "strain (NaN past the run's end)"})
    data["error_deviator_stress_by_strain"] = (
        ("variant", "seed", "axial_strain"), cells / cells[ref] - 1.0, {
            "units": "1", "long_name": "relative error of deviator_stress_by_strain against the "
                                       "reference variant on the same seed's sample"})
    data["failure"] = (("variant", "seed"), failure.astype(str), {
        "long_name": "the first failed stage and its error (empty: none)"})
    coords = {"variant": variants, "seed": seeds,
              "axial_strain": ("axial_strain", centres, {
                  "units": "1", "long_name": "centre of a cell of STRAIN_CELL axial strain"}),
              "knob": ("variant", [table.knobs[v] for v in variants]),
              "base": ("variant", [table.bases[v] for v in variants]),
              "settings": ("variant", [json.dumps(table.cells[v], sort_keys=True)
                                       for v in variants])}
    ds = xr.Dataset(data, coords=coords)
    ds.attrs.update(provenance_attrs(
        command, config, int(config["seed"]), [*(sources or []), *inputs],
        time.perf_counter() - started, 0, title="gcrflow benchmark: run time against error",
        summary=f"{' and '.join(tests)} tests of every variant of the benchmark table on the "
                "samples of each seed; errors against the reference variant."))
    ds.attrs["reference"] = REFERENCE
    ds.attrs["tests"] = " ".join(tests)
    ds.attrs["failed"] = int(np.count_nonzero(failure != ""))
    return ds
