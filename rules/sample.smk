# Stages 1 and 2 (method.md): the dense sample of each geometry, then its coarse aggregates.


rule study_config:
    output:
        STUDY_CONFIG,
    params:
        gcrflow=GCRFLOW,
        config=config,
    log:
        f"results/{STUDY}/logs/study_config.log",
    benchmark:
        f"results/{STUDY}/benchmarks/study_config.tsv"
    threads: 1
    resources:
        mem_mb=500,
        runtime=5,
    run:
        write_config(output[0], params.config)


rule stage_config:
    output:
        stage_config_file("{stage}"),
    params:
        settings=lambda wildcards: stage_settings(wildcards.stage),
    log:
        f"results/{STUDY}/logs/stage_config_{{stage}}.log",
    wildcard_constraints:
        stage="|".join(STAGE_SECTIONS),
    threads: 1
    resources:
        mem_mb=500,
        runtime=5,
    run:
        write_config(output[0], config)


rule prepare:
    input:
        config=stage_config_file("prepare"),
    output:
        f"{RUN_DIR}/prepare_{{geometry}}.nc",
    log:
        f"{LOGS}/prepare_{{geometry}}.log",
    benchmark:
        f"{BENCH}/prepare_{{geometry}}.tsv"
    params:
        gcrflow=GCRFLOW,
        engine=ENGINE,
        sets=run_sets(),
    threads: 1
    conda:
        ENV
    resources:
        mem_mb=2000,
        runtime=120,
    shell:
        "NUMBA_NUM_THREADS={threads} {params.gcrflow} guard --log {log} --out {output} -- "
        "python -m gcrflow prepare --config {input.config} {params.sets} --out {output}"


rule clumps:
    input:
        config=stage_config_file("clumps"),
        sample=f"{RUN_DIR}/prepare_{{geometry}}.nc",
    output:
        f"{RUN_DIR}/clumps_{{geometry}}.nc",
    log:
        f"{LOGS}/clumps_{{geometry}}.log",
    benchmark:
        f"{BENCH}/clumps_{{geometry}}.tsv"
    params:
        gcrflow=GCRFLOW,
        engine=ENGINE,
        sets=run_sets(),
    threads: 1
    conda:
        ENV
    resources:
        mem_mb=2000,
        runtime=120,
    shell:
        "NUMBA_NUM_THREADS={threads} {params.gcrflow} guard --log {log} --out {output} "
        "--in {input.sample} -- python -m gcrflow clumps {input.sample} --config {input.config} "
        "{params.sets} --out {output}"
