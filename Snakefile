# gcrflow study workflow (docs/workflow.md). Rules stay thin: each calls one gcrflow command.
#
#   snakemake --cores 2                                  # the quick study (README)
#   snakemake --cores 2 --config 'study={name: paper}'   # the paper's full sweep
#   snakemake --profile profiles/slurm --config 'study={name: paper}'   # on a SLURM cluster
#
# params/config.yaml is validated against params/schema/config.schema.json (defaults filled
# in); the resolved config is written to results/<study>/config.yaml and every stage reads it,
# so `--config` and `--configfile` reach the stages as they reach the workflow.

import os

from snakemake.utils import min_version, validate

min_version("8.0")


configfile: os.path.join(workflow.basedir, "params", "config.yaml")


validate(config, "params/schema/config.schema.json")


include: "rules/common.smk"
include: "rules/sample.smk"
include: "rules/lab.smk"
include: "rules/analysis.smk"
include: "rules/study.smk"
include: "rules/demo.smk"


rule all:
    input:
        "results/study.nc",
        "reports/study.html",
        "results/crate/ro-crate-metadata.json",
    default_target: True
