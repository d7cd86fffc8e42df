# Overlay of params/config.yaml: halving the loading rate, paired over 128 seeds
# (`snakemake --cores 2 benchmark --configfile params/benchmark_rate.yaml`; BENCHMARKS.md,
# "Halving the loading rate"). One 548-disk specimen's peak moves by several per cent under any
# change of its numerics (the noise floor), so a 3 % bound needs the mean over many pairs: its
# standard error is the spread of the paired changes over sqrt(128).
benchmark:
  name: benchmark_rate     # its table: params/benchmark_rate.tsv
  tests: [biaxial]
  accuracy_goal: 0.03     # issue 6: halving the rate changes the peak by under 3 %
  speedup_goal: 0.0       # no speed goal: the verdict is on the error alone
  settings:
    # the study's packing (params/config.yaml prep.target_porosity 0.20), not the benchmark's
    # looser 0.22: a peak strength needs a specimen that has one (at 0.22 half the 548-disk
    # specimens still harden at 5 % strain) and the paired changes spread half as much
    prep.target_porosity: 0.20
  seeds: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21, 22, 23, 24, 25, 26, 27, 28, 29, 30, 31, 32, 33, 34, 35, 36, 37, 38, 39, 40, 41, 42, 43, 44, 45, 46, 47, 48, 49, 50, 51, 52, 53, 54, 55, 56, 57, 58, 59, 60, 61, 62, 63, 64, 65, 66, 67, 68, 69, 70, 71, 72, 73, 74, 75, 76, 77, 78, 79, 80, 81, 82, 83, 84, 85, 86, 87, 88, 89, 90, 91, 92, 93, 94, 95, 96, 97, 98, 99, 100, 101, 102, 103, 104, 105, 106, 107, 108, 109, 110, 111, 112, 113, 114, 115, 116, 117, 118, 119, 120, 121, 122, 123, 124, 125, 126, 127, 128]
