"""Helpers for tests that start real MPI jobs with mpirun."""
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]


def mpi_env():
    env = dict(os.environ)
    env.update(OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
               # Oversubscribed ranks must yield the core while they wait.
               OMPI_MCA_mpi_yield_when_idle="1", OMP_NUM_THREADS="1", NUMBA_NUM_THREADS="1")
    env.setdefault("NUMBA_CACHE_DIR", str(REPO / ".numba_cache"))
    return env


def mpirun(n, args, timeout=240, cwd=None):
    """Run `args` on n ranks; returns CompletedProcess.  A job still running
    after `timeout` seconds is killed and the test fails as hung."""
    cmd = ["mpirun", "--oversubscribe", "-n", str(n)] + [str(a) for a in args]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=mpi_env(), cwd=cwd, start_new_session=True)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        pytest.fail(f"{' '.join(cmd)} hung for {timeout} s\nstdout:\n{out}\nstderr:\n{err}")
    return subprocess.CompletedProcess(cmd, proc.returncode, out, err)


def hgd(*args):
    return [sys.executable, "-m", "hgd_mpi", *args]


def write_scene(path, text):
    path.write_text(text)
    return path


def read_run(folder):
    """The datasets a rank-invariance comparison looks at."""
    import h5py
    with h5py.File(Path(folder) / "snapshots.h5", "r") as f:
        n = int(f.attrs["n_snapshots"])
        return {name: np.asarray(f[name][:n]) for name in ("lattice", "step", "grains", "outflow", "broken")}
