# gcrflow study configuration (SI units). The study stages add their sections here.
seed: 0
checkpoint:
  interval_s: 300.0      # s between checkpoints of a long stage (0: none); docs/cli.md
demo:
  particles: 300   # disks in the demo box
  steps: 50000     # time steps
study:                   # what `snakemake` runs (docs/workflow.md)
  name: quick            # sweep table params/study_<name>.tsv: quick (default) or paper
  table: null            # or the path of another sweep table
  confining: [100000.0, 200000.0, 300000.0]   # Pa, one biaxial test each
  biaxial_states: [peak] # saved biaxial states given the meso-analysis
  cbr_states: [2.54mm]   # saved CBR states given the meso-analysis (under the piston)
  report_run: 0          # run whose states the report's roses and force-chain maps show
  calibrate_run: null    # run the calibrate rule uses; null: first with bs_ratio 6, friction 0.5
benchmark:               # run time against error: `snakemake --cores 2 benchmark` (docs/workflow.md)
  name: benchmark        # results/<name>/, results/<name>.nc, reports/<name>.{html,md}
  table: null            # variant table; null: params/<name>.tsv
  seeds: [1, 2, 3]       # every variant on the samples of each seed
  tests: [biaxial, cbr]  # the tests each variant runs
  settings:              # every benchmark stage, before the variant's keys
    sample.base_diameter: 0.003
    prep.target_porosity: 0.22
    biaxial:sample.width: 0.05
    biaxial:sample.height: 0.1
    cbr:sample.width: 0.0762       # the half-scale mould of the quick study
    cbr:sample.height: 0.0582
    cbr.piston_width: 0.0248
    biaxial.max_strain: 0.05       # past the peak (1 to 3 %) of these dense samples
    biaxial.save_states: [peak]
    cbr.max_penetration: 0.0031    # the 2.54 mm reading and its window
    cbr.save_states: []
# Every key, its units, default and range: params/schema/config.schema.json, docs/config.md.
# Missing keys take their schema default.
sample:
  geometry: biaxial      # biaxial | cbr (sets the default width x height)
  width: null            # m; null: geometry default (biaxial 0.100, cbr 0.1524)
  height: null           # m; null: geometry default (biaxial 0.200, cbr 0.1164)
  base_diameter: 0.003   # m (0.8 mm to 6 mm)
  polydispersity: 0.15   # diameters uniform in d (1 +- 0.15)
prep:
  stress: 1000.0         # Pa, isotropic wall stress of the preparation
  target_porosity: 0.20  # the paper's 2D value
  initial_friction: 0.5
  friction_factor: 0.95  # friction times this at each step
contact:
  kn: 1.0e+8             # N/m
  ks: null               # N/m; null: kn / 2
  friction: 0.5          # friction of the tests
  density: 2650.0        # kg/m^3
  local_damping: 0.7
clumps:
  bs_ratio: 6.0          # breaking sieve BS / base diameter (the paper: 6)
  gradation: null        # CSV sieve_mm,passing_percent; null: params/gradation.csv
  kind: rigid            # rigid | bonded
  shape:                 # outline: each uniform in [min, max]
    vertices_min: 5
    vertices_max: 10
    elongation_min: 1.2
    elongation_max: 2.0
    angularity_min: 0.0  # radial roughness
    angularity_max: 0.3
  orientation:
    distribution: uniform  # uniform | von_mises
    direction: 0.0       # degree, preferred long-axis direction (von_mises)
    concentration: 1.0   # von Mises k on the doubled angle
biaxial:
  confining: 100000.0    # Pa (the study: 100, 200 and 300 kPa)
  strain_rate: null      # 1/s; null: from the target inertial number
  inertial_number: 0.00025  # quasi-static target (1e-3 is not, see docs/cli.md)
  max_strain: 0.10       # axial strain at the end
  save_states: [start, peak, end]
cbr:
  piston_width: 0.0496   # m (ASTM 3 in^2 piston)
  speed: null            # m/s; null: from the target inertial number
  inertial_number: 0.0005  # at reference_pressure 20 kPa, the bearing pressure met (docs/cli.md)
  speed_rule: fixed      # fixed | pressure: the speed of that inertial number at the piston pressure met
  local_damping: 0.0     # penetration: viscous contact damping (damping_ratio 0.2) instead
  max_penetration: 0.0127  # m
  surcharge: 2730.0      # Pa, the ASTM 4.54 kg surcharge
  save_states: [0.00254, 0.00508, end]
calibrate:               # gcrflow calibrate (docs/cli.md): contact parameters fitted to the lab
  lab: null              # lab table CSV; null: params/lab.csv
  target: peak_friction_angle   # the fitted lab row (point kind), degree
  tolerance: 1.0         # degree
  max_evaluations: 6     # biaxial tests of the search (cached ones count, study seeds do not)
  friction_min: 0.1      # contact.friction bounds
  friction_max: 1.0
  rolling_friction_max: 0.5  # then contact.rolling_friction up to this, at friction_max
