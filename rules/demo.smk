# The engine demo (no longer the default target): a few hundred disks settling in a box.


rule demo:
    output:
        "results/demo/demo.nc",
    log:
        "results/logs/demo.log",
    benchmark:
        "results/benchmarks/demo.tsv"
    params:
        gcrflow=GCRFLOW,
        engine=ENGINE,
        particles=config["demo"]["particles"],
        steps=config["demo"]["steps"],
        seed=config["seed"],
    threads: 2
    conda:
        ENV
    resources:
        mem_mb=2000,
    shell:
        "NUMBA_NUM_THREADS={threads} {params.gcrflow} demo --particles {params.particles} "
        "--steps {params.steps} --seed {params.seed} --out {output} > {log} 2>&1"
