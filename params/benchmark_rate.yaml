# Overlay of params/config.yaml: halving the loading rate, paired over 64 seeds
# (`snakemake --cores 2 benchmark --configfile params/benchmark_rate.yaml`; BENCHMARKS.md,
# "Halving the loading rate"). One 548-disk specimen's peak moves by +-12 % under any change
# of its numerics (the noise floor), so a 3 % bound needs the mean over many pairs: its
# standard error is that spread / sqrt(64), about 1.5 %.
benchmark:
  name: benchmark_rate     # its table: params/benchmark_rate.tsv
  tests: [biaxial]
  accuracy_goal: 0.03     # issue 6: halving the rate changes the peak by under 3 %
  speedup_goal: 0.0       # no speed goal: the verdict is on the error alone
  seeds: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21, 22, 23, 24, 25, 26, 27, 28, 29, 30, 31, 32, 33, 34, 35, 36, 37, 38, 39, 40, 41, 42, 43, 44, 45, 46, 47, 48, 49, 50, 51, 52, 53, 54, 55, 56, 57, 58, 59, 60, 61, 62, 63, 64]
