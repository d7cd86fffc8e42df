# Stages 3 and 4 (method.md): one biaxial test per confinement, one CBR test, on the clumped
# samples; the saved states (the stage's <stage>.save_states) go beside each output as
# OUT_state_<name>.nc, and those of study.<stage>_states are analysed.


rule biaxial:
    input:
        config=stage_config_file("biaxial"),
        sample=test_sample("biaxial"),
    output:
        main=f"{RUN_DIR}/biaxial_{{confining}}.nc",
        states=[f"{RUN_DIR}/biaxial_{{confining}}_state_{s}.nc" for s in BIAXIAL_STATES],
    log:
        f"{LOGS}/biaxial_{{confining}}.log",
    benchmark:
        f"{BENCH}/biaxial_{{confining}}.tsv"
    params:
        gcrflow=GCRFLOW,
        engine=ENGINE,
        sets=run_sets("biaxial"),
    threads: 1
    conda:
        ENV
    resources:
        mem_mb=3000,
        runtime=600,
    shell:
        "NUMBA_NUM_THREADS={threads} {params.gcrflow} guard --log {log} --out {output} "
        "--in {input.sample} -- python -m gcrflow biaxial {input.sample} --config {input.config} "
        "{params.sets} --set biaxial.confining={wildcards.confining} "
        "--out {output.main}"


rule cbr:
    input:
        config=stage_config_file("cbr"),
        sample=test_sample("cbr"),
    output:
        main=f"{RUN_DIR}/cbr.nc",
        states=[f"{RUN_DIR}/cbr_state_{s}.nc" for s in CBR_STATES],
    log:
        f"{LOGS}/cbr.log",
    benchmark:
        f"{BENCH}/cbr.tsv"
    params:
        gcrflow=GCRFLOW,
        engine=ENGINE,
        sets=run_sets("cbr"),
    threads: 1
    conda:
        ENV
    resources:
        mem_mb=3000,
        runtime=600,
    shell:
        "NUMBA_NUM_THREADS={threads} {params.gcrflow} guard --log {log} --out {output} "
        "--in {input.sample} -- python -m gcrflow cbr {input.sample} --config {input.config} "
        "{params.sets} --out {output.main}"
