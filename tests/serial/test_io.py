"""The HDF5 writer refuses an h5py without MPI, with the install recipe.

h5py here is the real parallel build (checked first); only its report of
its own build is replaced, to reach the refusal path."""
import h5py
import pytest

from hgd_mpi.io import snapshots


def test_this_h5py_is_built_with_mpi():
    assert h5py.get_config().mpi, "h5py must be built against parallel HDF5 (see scripts/env.sh)"


def test_serial_h5py_is_refused_with_a_recipe(monkeypatch):
    class SerialConfig:
        mpi = False
    monkeypatch.setattr(h5py, "get_config", lambda: SerialConfig())
    with pytest.raises(snapshots.ParallelHDF5Missing) as info:
        snapshots.require_parallel_h5py()
    msg = str(info.value)
    assert "HDF5_MPI=ON" in msg and "--no-binary=h5py" in msg and "./dev.sh" in msg
