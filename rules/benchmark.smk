# The run-time-against-error benchmark (issue 8): `snakemake --cores 2 benchmark`. Every
# variant of the benchmark table (gcrflow.io.benchmark) runs a biaxial test and a CBR test on
# the samples of each seed of benchmark.seeds; the merge takes errors against the reference
# row on the same seed's sample and the report draws the Pareto plot (docs/workflow.md).

rule benchmark_prepare:
    input:
        config=stage_config_file("prepare"),
    output:
        f"{BENCHMARK}/samples/{{sample}}/{{geometry}}_seed{{seed}}.nc",
    log:
        f"{BENCHMARK}/logs/prepare_{{sample}}_{{geometry}}_{{seed}}.log",
    wildcard_constraints:
        seed="[0-9]+",
    params:
        gcrflow=GCRFLOW,
        engine=ENGINE,
        sets=lambda wildcards: variant_sets(wildcards.geometry, sample_only=True)(wildcards),
    threads: 1
    conda:
        ENV
    resources:
        mem_mb=2000,
        runtime=60,
    shell:
        "NUMBA_NUM_THREADS={threads} {params.gcrflow} guard --log {log} --out {output} -- "
        "python -m gcrflow prepare --config {input.config} {params.sets} --out {output}"


rule benchmark_biaxial:
    input:
        config=stage_config_file("biaxial"),
        sample=variant_sample("biaxial"),
    output:
        main=f"{VARIANT_RUN}/biaxial.nc",
        state=f"{VARIANT_RUN}/biaxial_state_peak.nc",
    log:
        f"{BENCHMARK}/logs/{{variant}}_{{seed}}_biaxial.log",
    wildcard_constraints:
        seed="[0-9]+",
    params:
        gcrflow=GCRFLOW,
        engine=ENGINE,
        sets=variant_sets("biaxial"),
    threads: 1
    conda:
        ENV
    resources:
        mem_mb=2000,
        runtime=120,
    shell:
        "NUMBA_NUM_THREADS={threads} {params.gcrflow} guard --log {log} --out {output} "
        "--in {input.sample} -- python -m gcrflow biaxial {input.sample} --config {input.config} "
        "{params.sets} --out {output.main}"


rule benchmark_analyze:
    input:
        f"{VARIANT_RUN}/biaxial_state_peak.nc",
    output:
        f"{VARIANT_RUN}/analyze_biaxial_peak.nc",
    log:
        f"{BENCHMARK}/logs/{{variant}}_{{seed}}_analyze.log",
    wildcard_constraints:
        seed="[0-9]+",
    params:
        gcrflow=GCRFLOW,
        engine=ENGINE,
    threads: 1
    conda:
        ENV
    resources:
        mem_mb=2000,
        runtime=10,
    shell:
        "{params.gcrflow} guard --log {log} --out {output} --in {input} -- "
        "python -m gcrflow analyze {input} --out {output}"


rule benchmark_cbr:
    input:
        config=stage_config_file("cbr"),
        sample=variant_sample("cbr"),
    output:
        f"{VARIANT_RUN}/cbr.nc",
    log:
        f"{BENCHMARK}/logs/{{variant}}_{{seed}}_cbr.log",
    wildcard_constraints:
        seed="[0-9]+",
    params:
        gcrflow=GCRFLOW,
        engine=ENGINE,
        sets=variant_sets("cbr"),
    threads: 1
    conda:
        ENV
    resources:
        mem_mb=2000,
        runtime=120,
    shell:
        "NUMBA_NUM_THREADS={threads} {params.gcrflow} guard --log {log} --out {output} "
        "--in {input.sample} -- python -m gcrflow cbr {input.sample} --config {input.config} "
        "{params.sets} --out {output}"


rule benchmark_merge:
    input:
        config=STUDY_CONFIG,
        table=BENCHMARK_TABLE,
        runs=benchmark_files,
    output:
        BENCHMARK_NC,
    log:
        f"{BENCHMARK}/logs/merge.log",
    params:
        gcrflow=GCRFLOW,
        root=lambda wildcards, input: str(Path(input.runs[0]).parents[3]),
    threads: 1
    conda:
        ENV
    resources:
        mem_mb=2000,
        runtime=10,
    shell:
        "{params.gcrflow} benchmark-merge --config {input.config} --table {input.table} "
        "--runs {params.root} --out {output} > {log} 2>&1"


rule benchmark_report:
    input:
        BENCHMARK_NC,
    output:
        html=BENCHMARK_HTML,
        markdown=BENCHMARK_MD,
    log:
        f"{BENCHMARK}/logs/report.log",
    params:
        gcrflow=GCRFLOW,
    threads: 1
    conda:
        ENV
    resources:
        mem_mb=2000,
        runtime=10,
    shell:
        "{params.gcrflow} benchmark-report {input} --markdown {output.markdown} "
        "--out {output.html} > {log} 2>&1"


rule benchmark:
    input:
        BENCHMARK_HTML,
        BENCHMARK_MD,
