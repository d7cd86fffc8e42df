# Lab agreement (issue 9, docs/workflow.md): the contact parameters fitted to the lab friction
# angle on one run's samples, then the CBR predicted with them (gcrflow calibrate).
#
# The run: study.calibrate_run, or the first row with bs_ratio 6 and friction 0.5; none (the
# quick study): no calibration, and the report says so. Its seeds: the biaxial outputs at the
# calibration confinement of that run and of the runs that differ from it in friction only (the
# study's friction sweep). Every other evaluation is a file in CALIBRATION_CACHE.

_CAL_INDEX = config["study"]["calibrate_run"]
CALIBRATE_RUN = (
    list(ROWS)[int(_CAL_INDEX) % len(ROWS)] if _CAL_INDEX is not None
    else next((run for run, row in ROWS.items()
               if float(row["bs_ratio"]) == 6.0 and float(row["friction"]) == 0.5), None))
CALIBRATION = f"results/{STUDY}/calibration.nc"
CALIBRATION_CACHE = f"results/{STUDY}/calibration_cache"
#: what the report reads: the calibration, or nothing without a calibration run
CALIBRATION_FILES = [CALIBRATION] if CALIBRATE_RUN is not None else []
_CAL_CONFINING = float(config["calibrate"]["confining"] or config["biaxial"]["confining"])
CALIBRATION_SEEDS = [
    f"{RUNS_DIR}/{run}/biaxial_{confining_label(_CAL_CONFINING)}.nc"
    for run, row in ROWS.items()
    if CALIBRATE_RUN is not None
    and _CAL_CONFINING in [float(c) for c in config["study"]["confining"]]
    and all(str(row[k]) == str(ROWS[CALIBRATE_RUN][k]) for k in row if k != "friction")
]


if CALIBRATE_RUN is not None:

    rule calibrate:
        input:
            config=stage_config_file("calibrate"),
            lab=os.path.join(workflow.basedir, "params", "lab.csv"),
            biaxial=f"{RUNS_DIR}/{CALIBRATE_RUN}/"
            f"{sample_role('biaxial', clumped(ROWS[CALIBRATE_RUN]))}.nc",
            cbr=f"{RUNS_DIR}/{CALIBRATE_RUN}/"
            f"{sample_role('cbr', clumped(ROWS[CALIBRATE_RUN]))}.nc",
            seeds=CALIBRATION_SEEDS,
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
            seeds=shlex.quote("calibrate.seeds=[" + ", ".join(CALIBRATION_SEEDS) + "]"),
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
