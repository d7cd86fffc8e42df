# Software of every rule (`snakemake --sdm conda`): gcrflow's dependencies (pyproject.toml).
# gcrflow itself runs from the workflow's checkout (PYTHONPATH set by rules/common.smk), so the
# code a job runs is the code whose engine hash the rules record.
channels:
  - conda-forge
dependencies:
  - python>=3.11
  - numpy>=1.26
  - numba>=0.59
  - xarray>=2024.1
  - netcdf4>=1.6
  - pandas>=2.0
  - matplotlib-base>=3.8
  - pyyaml>=6.0
  - jsonschema>=4.0
  - jinja2>=3.1
  - vtk-base>=9.1
  - snakemake-minimal>=8.0
  - pip
  - pip:
      - rocrate>=0.10
