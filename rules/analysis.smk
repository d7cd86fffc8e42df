# Stage 5 (method.md): the meso-analysis of every saved state.


rule analyze:
    input:
        f"{RUN_DIR}/{{test}}_state_{{state}}.nc",
    output:
        f"{RUN_DIR}/analyze_{{test}}_{{state}}.nc",
    log:
        f"{LOGS}/analyze_{{test}}_{{state}}.log",
    benchmark:
        f"{BENCH}/analyze_{{test}}_{{state}}.tsv"
    wildcard_constraints:
        test="biaxial_[0-9.e+]+|cbr",
    params:
        gcrflow=GCRFLOW,
        engine=ENGINE,
    threads: 1
    conda:
        ENV
    resources:
        mem_mb=2000,
        runtime=30,
    shell:
        "{params.gcrflow} guard --log {log} --out {output} --in {input} -- "
        "python -m gcrflow analyze {input} --out {output}"
