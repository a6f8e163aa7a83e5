"""hgd_mpi: parallel Heterarchical Granular Dynamics, bitwise reproducible on
any number of MPI ranks.

    from hgd_mpi import load_scene, Simulation
    sim = Simulation(load_scene("scene.toml"))
    sim.step(100)
    lattice = sim.gather()          # (nz, ny, nx, M) uint16 size codes on rank 0
    fields = sim.fields()           # {"nu", "mean_size", "harmonic_size"}
"""
from .config import Scene, SceneError, load_scene
from .decomposition import DecompositionError
from .simulation import Simulation
from .sizes import decode as sizes_from_codes

__all__ = ["Scene", "SceneError", "load_scene", "Simulation", "DecompositionError",
           "sizes_from_codes"]
__version__ = "0.1.0"
