# gcrflow study workflow. Rules stay thin: each calls a gcrflow command.
# Until the study stages land (sample, lab tests, analysis, report), the default target is the
# engine demo: a few hundred disks settling in a box, written as a scene with provenance.

configfile: "params/config.yaml"


include: "rules/demo.smk"


rule all:
    input:
        "results/demo/demo.nc",
