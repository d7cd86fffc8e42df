"""gcrflow against LAMMPS on the same dense periodic frictional state (see BENCHMARKS.md).

    python benchmarks/engine_vs_lammps.py [--sizes 5000,22500,...] [--steps N]
        [--threads 1,2] [--repeats R] [--skip WHAT,...] [--workdir DIR] [--out results.json]

is ``gcrflow bench`` with the same options: the harness is ``gcrflow.bench``.
"""

from __future__ import annotations

import sys

from gcrflow.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", *sys.argv[1:]]))
