# The study: every run merged into results/study.nc, the HTML report, the RO-Crate.


rule merge:
    input:
        config=STUDY_CONFIG,
        table=STUDY_TABLE,
        runs=all_run_files(),
    output:
        STUDY_NC,
    log:
        f"results/{STUDY}/logs/merge.log",
    benchmark:
        f"results/{STUDY}/benchmarks/merge.tsv"
    params:
        gcrflow=GCRFLOW,
        runs_dir=lambda wildcards, input: os.path.dirname(os.path.dirname(input.runs[0])),
    threads: 1
    conda:
        ENV
    resources:
        mem_mb=4000,
        runtime=30,
    shell:
        "{params.gcrflow} merge --config {input.config} --table {input.table} "
        "--runs {params.runs_dir} --out {output} > {log} 2>&1"


rule report:
    input:
        study=STUDY_NC,
        states=report_states(),
        calibration=CALIBRATION_FILES,
    output:
        html=REPORT_HTML,
        figures=report(
            directory(REPORT_FIGURES),
            patterns=["{name}.png"],
            caption="../reports/caption.rst",
            category="Study",
        ),
    log:
        f"results/{STUDY}/logs/report.log",
    benchmark:
        f"results/{STUDY}/benchmarks/report.tsv"
    params:
        gcrflow=GCRFLOW,
        lab=os.path.join(workflow.basedir, "params", "lab.csv"),
        benchmarks=f"results/{STUDY}/benchmarks",
    threads: 1
    conda:
        ENV
    resources:
        mem_mb=4000,
        runtime=30,
    shell:
        "{params.gcrflow} report {input.study} --states {input.states} --lab {params.lab} "
        "--benchmarks {params.benchmarks} --figures {output.figures} --out {output.html} "
        "--calibration {input.calibration} > {log} 2>&1"


rule crate:
    input:
        config=STUDY_CONFIG,
        table=STUDY_TABLE,
        study=STUDY_NC,
        report=REPORT_HTML,
    output:
        f"{CRATE}/ro-crate-metadata.json",
    log:
        f"results/{STUDY}/logs/crate.log",
    benchmark:
        f"results/{STUDY}/benchmarks/crate.tsv"
    params:
        gcrflow=GCRFLOW,
        crate=lambda wildcards, output: os.path.dirname(output[0]),
    threads: 1
    conda:
        ENV
    resources:
        mem_mb=1000,
        runtime=10,
    shell:
        "{params.gcrflow} crate --config {input.config} --table {input.table} --study {input.study} "
        "--report {input.report} --out {params.crate} > {log} 2>&1"
