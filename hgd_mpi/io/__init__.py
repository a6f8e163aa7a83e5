"""Output: parallel HDF5 snapshots (snapshots.py) with an XDMF sidecar for
ParaView (xdmf.py)."""
from .snapshots import FORMAT_NAME, FORMAT_VERSION, SnapshotWriter, require_parallel_h5py
from .xdmf import write_xdmf

__all__ = ["FORMAT_NAME", "FORMAT_VERSION", "SnapshotWriter", "require_parallel_h5py", "write_xdmf"]
