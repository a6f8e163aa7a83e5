"""Helpers for tests that start real MPI jobs with mpirun.  The job
environment and launch are those of the studies (scaling/_common.py)."""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from scaling._common import REPO, job_command, mpi_env, run_job

__all__ = ["REPO", "mpi_env", "mpirun", "hgd", "write_scene", "read_run", "read_run_and_groups", "run_on_grids",
           "run_scenes_on_grids",
           "GRIDS", "run_commands_in_one_job", "one_error"]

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


def read_run_and_groups(folder, groups=("inlets", "outlets")):
    """read_run's datasets and every dataset of those groups the file has,
    as "group/name"."""
    import h5py
    out = read_run(folder)
    with h5py.File(Path(folder) / "snapshots.h5", "r") as f:
        n = int(f.attrs["n_snapshots"])
        for group in (g for g in groups if g in f):
            for name in f[group]:
                out[f"{group}/{name}"] = np.asarray(f[group][name][:n])
    return out


def run_on_grids(scene, folder, runs=GRIDS, read=read_run, timeout=240, args=(), check=None):
    """Run the scene file once per (ranks, grid) of `runs` (with the extra
    command-line `args`), each into its own folder under `folder`; returns
    {(ranks, grid): read(output folder)}.  A job that fails fails the test
    with its stderr; check(ranks, grid, completed process), when given,
    looks at each job's output."""
    results = {}
    for ranks, grid in runs:
        out = Path(folder) / f"out_{ranks}_{grid}"
        r = mpirun(ranks, hgd("run", scene, "--output", out, *args) + (["--grid", grid] if grid else []),
                   timeout=timeout)
        assert r.returncode == 0, r.stderr[-3000:]
        if check is not None:
            check(ranks, grid, r)
        results[(ranks, grid)] = read(out)
    return results


# One job's ranks run each scene file after the other with the `hgd-mpi run`
# command line (hgd_mpi.cli.main): arguments in threes, scene, output
# folder, process grid ("-": the default one).
RUN_EACH = """
import sys
from hgd_mpi.cli import main
for scene, out, grid in zip(sys.argv[1::3], sys.argv[2::3], sys.argv[3::3]):
    code = main(["run", scene, "--output", out] + (["--grid", grid] if grid != "-" else []))
    if code:
        sys.exit(f"hgd-mpi run {scene} exited with status {code}")
"""


def run_scenes_on_grids(scenes, folder, runs=GRIDS, read=read_run, seconds_per_run=60, check=None):
    """run_on_grids for several scene files at once: one job per (ranks,
    grid) runs, one after the other, every scene that lists that pair, so
    that a job starts (and loads the kernels) once for all of them.  scenes
    = {name: scene file}; runs = the (ranks, grid) pairs of every scene, or
    {name: its pairs}; check(ranks, grid, completed process, names of the
    scenes it ran), when given, looks at each job's output.  Returns
    {name: {(ranks, grid): read(output folder)}}."""
    wanted = {name: list(runs[name] if isinstance(runs, dict) else runs) for name in scenes}
    pairs = list(dict.fromkeys(pair for name in scenes for pair in wanted[name]))
    script = write_scene(Path(folder) / "run_each.py", RUN_EACH)
    results = {name: {} for name in scenes}
    for ranks, grid in pairs:
        names = [name for name in scenes if (ranks, grid) in wanted[name]]
        outs = {name: Path(folder) / f"scene{list(scenes).index(name)}_{ranks}_{grid}" for name in names}
        args = [a for name in names for a in (scenes[name], outs[name], grid or "-")]
        r = mpirun(ranks, [sys.executable, script, *args], timeout=120 + seconds_per_run * len(names))
        assert r.returncode == 0, f"{ranks} rank(s), grid {grid}:\n{r.stderr[-3000:]}"
        if check is not None:
            check(ranks, grid, r, names)
        for name in names:
            results[name][(ranks, grid)] = read(outs[name])
    return results


# One job's ranks run each command line of a JSON file with hgd_mpi.cli.main,
# one after the other, each with its own stdout and stderr, and write
# {name: [status, stdout, stderr]} to OUT.RANK.
RUN_COMMANDS = """
import contextlib, io, json, sys
from mpi4py import MPI
from hgd_mpi.cli import main
with open(sys.argv[1]) as f:
    commands = json.load(f)
results = {}
for name, argv in commands.items():
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = main(argv)
    results[name] = [status, out.getvalue(), err.getvalue()]
with open(f"{sys.argv[2]}.{MPI.COMM_WORLD.Get_rank()}", "w") as f:
    json.dump(results, f)
"""


def run_commands_in_one_job(ranks, commands, folder, seconds_per_command=30):
    """Several `hgd-mpi` command lines ({name: [arguments after hgd-mpi]})
    run by hgd_mpi.cli.main one after the other in ONE mpirun job, so that
    the interpreter, MPI and the kernels start once for all of them (a job
    of its own costs about 2 s each).  Meant for commands that end with a
    status (bad input: 2): one that raises aborts the job and fails the
    test.  Returns {name: CompletedProcess-like with returncode and every
    rank's stdout and stderr joined}, so the checks of one job's output
    apply unchanged; a command that hangs fails the test as hung."""
    import json
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    listing = folder / "commands.json"
    listing.write_text(json.dumps({name: [str(a) for a in argv] for name, argv in commands.items()}))
    script = write_scene(folder / "run_commands.py", RUN_COMMANDS)
    result = folder / "results"
    r = mpirun(ranks, [sys.executable, script, listing, result], timeout=60 + seconds_per_command * len(commands))
    assert r.returncode == 0, r.stderr[-3000:]
    per_rank = [json.loads(Path(f"{result}.{rank}").read_text()) for rank in range(ranks)]
    merged = {}
    for name in commands:
        statuses = {results[name][0] for results in per_rank}
        assert len(statuses) == 1, f"{name}: the ranks returned {statuses}"
        merged[name] = subprocess.CompletedProcess(
            commands[name], statuses.pop(), "".join(results[name][1] for results in per_rank),
            "".join(results[name][2] for results in per_rank))
    return merged


def one_error(r):
    """The one `hgd-mpi: error:` line of a job (or command) that ended with
    status 2 and no traceback; fails the test otherwise."""
    errors = [line for line in r.stderr.splitlines() if line.startswith("hgd-mpi: error:")]
    assert r.returncode == 2, (r.returncode, r.stdout[-2000:], r.stderr[-3000:])
    assert len(errors) == 1, r.stderr[-3000:]          # one message, from rank 0 only
    assert "Traceback" not in r.stderr and "Traceback" not in r.stdout
    return errors[0]
