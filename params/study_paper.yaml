# Settings of the paper study (params/study_paper.tsv), over params/config.yaml; the command
# line (--config, --configfile) still wins. Sized for one 2-core machine (issue 9):
study:
  confining: [100000.0]    # Pa: one confinement (the full study, study_paper_full, has three)
  biaxial_states: [peak]
  cbr_states: [2.54mm]
cbr:
  max_penetration: 0.00762  # m: to the ASTM 7.62 mm reading (default 12.7): the readings at
                            # 2.54 and 5.08 mm and their windows lie below it; saves 40 % of
                            # each quasi-static CBR test, the study's costliest jobs at 0.8 mm
