# Lab agreement (issue 9, docs/workflow.md): the contact parameters fitted to the lab friction
# angle on one run's samples (study.calibrate_run), then the CBR predicted with them.
# The run's biaxial tests at the calibration confinement, and those of the runs that differ from
# it in friction only, are the search's seeds; every evaluation is a file in CALIBRATION_CACHE.


def calibrate_run():
    """The run the calibration uses: study.calibrate_run, or the first row with bs_ratio 6
    and friction 0.5; None when there is none (the quick study: no calibration)."""
    index = config["study"]["calibrate_run"]
    rows = list(ROWS)
    if index is not None:
        return rows[int(index) % len(rows)]
    for run, row in ROWS.items():
        if float(row["bs_ratio"]) == 6.0 and float(row["friction"]) == 0.5:
            return run
    return None


CALIBRATE_RUN = calibrate_run()
CALIBRATION = f"results/{STUDY}/calibration.nc"
CALIBRATION_CACHE = f"results/{STUDY}/calibration_cache"


def calibration_files():
    """The calibration the report reads: [CALIBRATION], or [] without a calibration run."""
    return [CALIBRATION] if CALIBRATE_RUN is not None else []


def calibration_seeds():
    """Biaxial outputs at the calibration confinement of the calibration run and of the runs
    that differ from it in friction only (the study's friction sweep)."""
    c = config["calibrate"]["confining"]
    c = float(config["biaxial"]["confining"] if c is None else c)
    if c not in [float(x) for x in config["study"]["confining"]]:
        return []
    row = ROWS[CALIBRATE_RUN]
    same = [k for k in row if k != "friction"]
    return [f"{RUNS_DIR}/{run}/biaxial_{confining_label(c)}.nc" for run, other in ROWS.items()
            if all(str(other[k]) == str(row[k]) for k in same)]


if CALIBRATE_RUN is not None:

    rule calibrate:
        input:
            config=STUDY_CONFIG,
            lab=os.path.join(workflow.basedir, "params", "lab.csv"),
            biaxial=f"{RUNS_DIR}/{CALIBRATE_RUN}/"
            f"{sample_role('biaxial', clumped(ROWS[CALIBRATE_RUN]))}.nc",
            cbr=f"{RUNS_DIR}/{CALIBRATE_RUN}/"
            f"{sample_role('cbr', clumped(ROWS[CALIBRATE_RUN]))}.nc",
            seeds=calibration_seeds(),
        output:
            CALIBRATION,
        log:
            f"results/{STUDY}/logs/calibrate.log",
        benchmark:
            f"results/{STUDY}/benchmarks/calibrate.tsv"
        params:
            gcrflow=GCRFLOW,
            engine=ENGINE,
            sets=" ".join(f"--set {shlex.quote(item)}" for item in
                          run_overrides(int(config["seed"]), ROWS[CALIBRATE_RUN], "biaxial")),
            seeds=lambda wildcards, input: shlex.quote(
                "calibrate.seeds=[" + ", ".join(input.seeds) + "]"),
            cache=CALIBRATION_CACHE,
        threads: 1
        conda:
            ENV
        resources:
            mem_mb=3000,
            runtime=180,
        shell:
            "NUMBA_NUM_THREADS={threads} {params.gcrflow} guard --log {log} --out {output} "
            "--in {input.biaxial} {input.cbr} -- python -m gcrflow calibrate {input.biaxial} "
            "{input.cbr} --config {input.config} {params.sets} --set calibrate.lab={input.lab} "
            "--set calibrate.cache_dir={params.cache} --set {params.seeds} --out {output}"
