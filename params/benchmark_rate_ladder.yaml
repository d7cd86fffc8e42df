# Overlay of params/config.yaml: the biaxial test's rate ladder, inertial numbers 1e-3 to
# 6.25e-5 halving at each rung, paired over 32 seeds (`snakemake --cores 2 benchmark
# --configfile params/benchmark_rate_ladder.yaml`; BENCHMARKS.md, "The rate ladder"): where
# the peak strength stops moving with the rate. The packing as in params/benchmark_rate.yaml.
benchmark:
  name: benchmark_rate_ladder  # its table: params/benchmark_rate_ladder.tsv
  tests: [biaxial]
  accuracy_goal: 0.03     # the defaults against a quarter of their rate
  speedup_goal: 0.0       # no speed goal
  settings:
    prep.target_porosity: 0.20  # the study's packing (params/benchmark_rate.yaml)
  seeds: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21, 22, 23, 24, 25, 26, 27, 28, 29, 30, 31, 32]
