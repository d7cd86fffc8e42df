# Settings of the paper study (params/study_paper.tsv), over params/config.yaml; the command
# line (--config, --configfile) still wins. Sized for one 2-core machine (issue 9):
study:
  confining: [100000.0]    # Pa: one confinement (the full study, study_paper_full, has three)
  biaxial_states: [peak]
  cbr_states: [2.54mm]
