"""Helpers for tests that start real MPI jobs with mpirun.  The job
environment and launch are those of the studies (scaling/_common.py)."""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from scaling._common import REPO, job_command, mpi_env, run_job

__all__ = ["REPO", "mpi_env", "mpirun", "hgd", "write_scene", "read_run", "run_on_grids", "GRIDS"]

# The rank counts and process grids a rank-invariance test compares: one
# rank, splits along one axis (2 and 3 ranks: an odd split), and a 2 x 2 grid.
GRIDS = ((1, None), (2, None), (3, None), (4, "2x2"))


def mpirun(n, args, timeout=240, cwd=None):
    """Run `args` on n ranks; returns CompletedProcess.  A job still running
    after `timeout` seconds is killed and the test fails as hung."""
    cmd = job_command(n, args, oversubscribe=True)
    try:
        return run_job(cmd, timeout, cwd=cwd)
    except subprocess.TimeoutExpired as exc:
        pytest.fail(f"{' '.join(cmd)} hung for {timeout} s\nstdout:\n{exc.output}\nstderr:\n{exc.stderr}")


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


def run_on_grids(scene, folder, runs=GRIDS, read=read_run, timeout=240):
    """Run the scene file once per (ranks, grid) of `runs`, each into its own
    folder under `folder`; returns {(ranks, grid): read(output folder)}.  A
    job that fails fails the test with its stderr."""
    results = {}
    for ranks, grid in runs:
        out = Path(folder) / f"out_{ranks}_{grid}"
        r = mpirun(ranks, hgd("run", scene, "--output", out) + (["--grid", grid] if grid else []), timeout=timeout)
        assert r.returncode == 0, r.stderr[-3000:]
        results[(ranks, grid)] = read(out)
    return results
