from gcrflow.io.provenance import engine_hash


rule demo:
    output:
        "results/demo/demo.nc",
    log:
        "results/logs/demo.log",
    benchmark:
        "results/benchmarks/demo.tsv"
    params:
        engine=engine_hash(),
        particles=config["demo"]["particles"],
        steps=config["demo"]["steps"],
        seed=config["seed"],
    threads: 2
    resources:
        mem_mb=2000,
    shell:
        "NUMBA_NUM_THREADS={threads} gcrflow demo --particles {params.particles} "
        "--steps {params.steps} --seed {params.seed} --out {output} > {log} 2>&1"
