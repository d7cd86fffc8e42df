# The study's table, runs and file names; shared by every rule (gcrflow.io.study).
import os
import shlex
from functools import cache
from pathlib import Path

from snakemake.utils import Paramspace

from gcrflow.io.benchmark import (
    load_benchmark,
    sample_file,
    sample_id,
    stage_overrides,
    variant_files,
)
from gcrflow.io.provenance import config_hash, engine_hash
from gcrflow.io.study import (
    SWEPT,
    clumped,
    confining_label,
    load_study,
    run_files,
    run_id,
    run_overrides,
    sample_role,
)

STUDY = config["study"]["name"]
STUDY_TABLE = config["study"]["table"] or os.path.join(
    workflow.basedir, "params", f"study_{STUDY}.tsv")
TABLE = load_study(STUDY_TABLE)
PARAMSPACE = Paramspace(TABLE[list(SWEPT)], filename_params="*", single_wildcard="run")
ROWS = {run_id(row): row for row in TABLE.to_dict("records")}
CONFINING = [confining_label(c) for c in config["study"]["confining"]]
BIAXIAL_STATES = list(config["study"]["biaxial_states"])
CBR_STATES = list(config["study"]["cbr_states"])
RUNS_DIR = f"results/{STUDY}/runs"
RUN_DIR = f"{RUNS_DIR}/{{run}}"
LOGS = f"results/{STUDY}/logs/{{run}}"
BENCH = f"results/{STUDY}/benchmarks/{{run}}"
STUDY_CONFIG = f"results/{STUDY}/config.yaml"
# the study's products: the quick (default) study's keep the plain names the docs use, any
# other study's carry its name, so two studies in one checkout never overwrite each other
PRODUCT = "study" if STUDY == "quick" else STUDY
STUDY_NC = f"results/{PRODUCT}.nc"
REPORT_HTML = f"reports/{PRODUCT}.html"
REPORT_FIGURES = "reports/figures" if STUDY == "quick" else f"reports/{PRODUCT}_figures"
CRATE = "results/crate" if STUDY == "quick" else f"results/{PRODUCT}_crate"
ENGINE = engine_hash()  # engine changes rerun every stage (--rerun-triggers params)
ENV = "envs/gcrflow.yaml"
# every rule runs the gcrflow of this checkout, whatever else is installed
GCRFLOW = (f"PYTHONPATH={shlex.quote(workflow.basedir)}${{PYTHONPATH:+:$PYTHONPATH}} "
           "python -m gcrflow")


wildcard_constraints:
    run="[^/]+",
    geometry="biaxial|cbr",
    confining="[0-9.e+]+",
    state="[A-Za-z0-9.]+",


#: the config sections each stage's command reads (its input files' attributes aside). Each
#: stage reads its own copy of the study config, results/<study>/config/<stage>.yaml, which
#: the stage_config job rewrites only when those sections change: a change to another section
#: (a new calibrate.* key, study.report_run) reruns no finished stage, one to a stage's own
#: sections reruns that stage and what follows it (docs/workflow.md)
STAGE_SECTIONS = {
    "prepare": ("seed", "sample", "prep", "contact"),
    "clumps": ("seed", "contact", "clumps"),
    "biaxial": ("seed", "contact", "biaxial"),
    "cbr": ("seed", "contact", "cbr"),
    "calibrate": ("seed", "contact", "biaxial", "cbr", "calibrate"),
}


def stage_settings(stage):
    """The digest of the config sections ``stage`` reads (STAGE_SECTIONS)."""
    return config_hash({name: config.get(name) for name in STAGE_SECTIONS[stage]})


def write_config(path, resolved):
    """Write the resolved config ``resolved`` to ``path`` as YAML, atomically."""
    import yaml

    from gcrflow.io.atomic import write_text

    write_text(path, yaml.safe_dump(resolved, sort_keys=True))


def stage_config_file(stage):
    """The study config file the stage ``stage`` reads."""
    return f"results/{STUDY}/config/{stage}.yaml"


def run_sets(geometry=None):
    """The --set options of one run's stages on a specimen geometry (default: the rule's
    {geometry} wildcard): its swept keys, extra columns and derived seed."""

    def sets(wildcards):
        g = geometry or wildcards.get("geometry")
        items = run_overrides(int(config["seed"]), ROWS[wildcards.run], g)
        return " ".join(f"--set {shlex.quote(item)}" for item in items)

    return sets


def all_run_files():
    """Every file of every run of the study (what the merge reads)."""
    return [str(path) for run in PARAMSPACE.instance_patterns
            for path in run_files(f"{RUNS_DIR}/{run}", config["study"]["confining"],
                                  BIAXIAL_STATES, CBR_STATES, clumped(ROWS[run])).values()]


def report_states(wildcards=None):
    """The saved states of the run the report draws (study.report_run)."""
    run = list(PARAMSPACE.instance_patterns)[int(config["study"]["report_run"]) % len(TABLE)]
    files = run_files(f"{RUNS_DIR}/{run}", config["study"]["confining"], BIAXIAL_STATES,
                      CBR_STATES, clumped(ROWS[run]))
    return [str(p) for role, p in files.items() if "_state_" in role]


def test_sample(geometry):
    """The sample a run's test on ``geometry`` reads: clumped, or the dense sample when the
    run's bs_ratio is 0."""
    return lambda wildcards: (f"{RUNS_DIR}/{wildcards.run}/"
                              f"{sample_role(geometry, clumped(ROWS[wildcards.run]))}.nc")


# ---- the run-time-against-error benchmark (rules/benchmark.smk, gcrflow.io.benchmark)

BENCHMARK_NAME = config["benchmark"]["name"]
BENCHMARK = f"results/{BENCHMARK_NAME}"
BENCHMARK_NC = f"results/{BENCHMARK_NAME}.nc"
BENCHMARK_HTML = f"reports/{BENCHMARK_NAME}.html"
BENCHMARK_MD = f"reports/{BENCHMARK_NAME}.md"
BENCHMARK_TABLE = config["benchmark"]["table"] or os.path.join(
    workflow.basedir, "params", f"{BENCHMARK_NAME}.tsv")
BENCHMARK_SEEDS = [int(s) for s in config["benchmark"]["seeds"]]
BENCHMARK_TESTS = list(config["benchmark"]["tests"])
BENCHMARK_SETTINGS = config["benchmark"]["settings"]
VARIANT_RUN = f"{BENCHMARK}/runs/{{variant}}/seed{{seed}}"


@cache
def benchmark_table():
    """The variant table, read once and only when a benchmark job is wanted (a bad table
    stops the benchmark, not the study)."""
    return load_benchmark(BENCHMARK_TABLE)


def variant_sets(geometry, sample_only=False):
    """The --set options of a variant's stage on ``geometry`` (gcrflow.io.benchmark)."""

    def sets(wildcards):
        table = benchmark_table()
        variant = wildcards.get("variant") or next(
            v for v in table.variants
            if sample_id(table, v, BENCHMARK_SETTINGS) == wildcards.sample)
        items = stage_overrides(table, variant, BENCHMARK_SETTINGS, geometry,
                                int(wildcards.seed), sample_only=sample_only)
        return " ".join(f"--set {shlex.quote(item)}" for item in items)

    return sets


def variant_sample(geometry):
    """The sample a variant's test on ``geometry`` reads."""
    return lambda wildcards: str(sample_file(
        BENCHMARK, sample_id(benchmark_table(), wildcards.variant, BENCHMARK_SETTINGS),
        geometry, int(wildcards.seed)))


def benchmark_files(wildcards=None):
    """Every variant's files for every seed (what the merge reads)."""
    table = benchmark_table()
    return [str(p) for v in table.variants for s in BENCHMARK_SEEDS
            for p in variant_files(BENCHMARK, v, s, BENCHMARK_TESTS).values()]
