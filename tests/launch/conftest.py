"""Compile the kernels once before any multi-rank job of these tests."""
import subprocess

import pytest

from .mpijobs import hgd, mpi_env


@pytest.fixture(scope="session", autouse=True)
def warm_numba_cache():
    """Compile the kernels once, before any multi-rank job starts."""
    subprocess.run(hgd("warmup"), check=True, env=mpi_env(), capture_output=True)
