"""gcrflow's 2D DEM engine: disks and rigid clumps, linear contacts, walls, periodicity.

The kernels are Numba functions on structure-of-arrays state; :func:`run` is the front.
Layout: ``state`` (the arrays), ``neighbors`` (cell lists, Verlet lists), ``contact_law``
(one contact's physics), ``pair_forces`` and ``walls`` (forces over lists), ``integrate``
(bodies and clumps), ``timestep`` (critical step), ``guards`` (stability checks), ``loop``
(the compiled time loop), ``reorder`` (the particle order runs work in) and ``simulation``
(the Python front). No I/O here.
"""

from .source import configure_numba_cache, launch_parallel_backend

configure_numba_cache()  # before any kernel is decorated
launch_parallel_backend()  # before any (cached) kernel runs

from .guards import SimulationError  # noqa: E402
from .simulation import Contacts, RunResult, critical_time_step, run  # noqa: E402
from .state import Bonds, ContactHistory, Material, Scene, Walls  # noqa: E402

__all__ = [
    "Bonds",
    "ContactHistory",
    "Contacts",
    "Material",
    "RunResult",
    "Scene",
    "SimulationError",
    "Walls",
    "critical_time_step",
    "run",
]
