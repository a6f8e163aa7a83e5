"""Compile every kernel once (Numba caches the machine code on disk), so
that the ranks of a parallel job load it instead of compiling it at the
same time and racing on the cache."""
import time


def warm_kernels():
    from mpi4py import MPI

    from .simulation import Simulation
    t0 = time.perf_counter()
    # Every mechanism, so that every kernel is compiled.
    scene = {
        "domain": {"shape": [6, 6], "M": 8, "boundary_x": "periodic"},
        "initial": {"kind": "column", "x": [0.0, 0.5], "nu": 0.5},
        "outlet": {"x": [0.5, 1.0], "y": [0.0, 0.2]},
        "kinematics": {"profile": "constant", "shear_rate": 1.0},
        "segregation": {}, "mixing": {"model": "shear_inertial"},
        "crushing": {"stress": "lithostatic", "strain_hazard": 1.0},
    }
    sim = Simulation(scene, comm=MPI.COMM_SELF)
    sim.step(2)
    sim.local_fields()
    return time.perf_counter() - t0
