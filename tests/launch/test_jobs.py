"""Job scripts, as far as this machine allows: shell syntax, dry runs that
print what they would submit, and the local launcher for real under
mpirun -n 2 (including its restart from checkpoints)."""
import shutil
import subprocess

import pytest

from .mpijobs import REPO, mpi_env, write_scene

JOBS = REPO / "jobs"
SCRIPTS = ["common.sh", "slurm.sbatch", "pbs.pbs", "local.sh"]


def bash(*args, env=None, cwd=None, timeout=300):
    return subprocess.run(["bash", *map(str, args)], capture_output=True, text=True,
                          env=env or mpi_env(), cwd=cwd, timeout=timeout)


@pytest.mark.parametrize("script", SCRIPTS)
def test_shell_syntax(script):
    r = bash("-n", JOBS / script)
    assert r.returncode == 0, r.stderr


@pytest.mark.parametrize("script", SCRIPTS)
def test_shellcheck(script):
    assert shutil.which("shellcheck"), "scripts/env.sh installs shellcheck"
    # From the repository root, where the scripts' "source=jobs/common.sh" directives point.
    r = subprocess.run(["shellcheck", "-x", str(JOBS / script)], capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 0, r.stdout


def dry_run(script, tmp_path, **env):
    e = mpi_env()
    e.update({k: str(v) for k, v in env.items()})
    r = bash(JOBS / script, "--dry-run", env=e, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    return [line[2:] for line in r.stdout.splitlines() if line.startswith("+ ")]


def test_slurm_dry_run(tmp_path):
    lines = dry_run("slurm.sbatch", tmp_path, SCENE="my.toml", OUTPUT=tmp_path / "o",
                    SLURM_JOB_NUM_NODES=3, SLURM_CPUS_ON_NODE=16, HGD_JOB_DIR=JOBS)
    assert lines[1:3] == [f"mkdir -p {tmp_path / 'o'}", "hgd-mpi warmup"]
    assert lines[3] == f"srun --ntasks=48 --cpus-per-task=1 --cpu-bind=cores hgd-mpi run my.toml --output {tmp_path / 'o'} --no-progress"
    assert lines[4].startswith("sbatch --export=ALL,HGD_RESUBMITS=1,SCENE=my.toml")
    text = (JOBS / "slurm.sbatch").read_text()
    assert text.count("EDIT") == 3 and "--signal=USR1@300" in text


def test_pbs_dry_run_restarts_from_checkpoints(tmp_path):
    out = tmp_path / "o"
    (out / "checkpoints").mkdir(parents=True)
    (out / "checkpoints" / "checkpoint_0000000100.h5").write_bytes(b"")
    lines = dry_run("pbs.pbs", tmp_path, SCENE="my.toml", OUTPUT=out, WALLTIME="01:00:00",
                    HGD_JOB_DIR=JOBS, HGD_RESUBMITS=4)
    run = lines[3]
    assert run.startswith("timeout --signal=USR1 --kill-after=240 3300 mpirun -n 64 --bind-to core hgd-mpi run my.toml")
    assert run.endswith(f"--restart {out / 'checkpoints'}")
    assert lines[4].startswith("qsub -V -v HGD_RESUBMITS=5,")
    assert (JOBS / "pbs.pbs").read_text().count("EDIT") == 3


def test_resubmission_is_capped(tmp_path):
    lines = dry_run("slurm.sbatch", tmp_path, OUTPUT=tmp_path / "o", HGD_RESUBMITS=20, HGD_MAX_RESUBMITS=20,
                    HGD_JOB_DIR=JOBS)
    assert not any(line.startswith("sbatch") for line in lines)


def test_threads_are_pinned_to_one():
    text = (JOBS / "common.sh").read_text()
    for var in ("OMP_NUM_THREADS=1", "NUMBA_NUM_THREADS=1", "OPENBLAS_NUM_THREADS=1", "MKL_NUM_THREADS=1"):
        assert var in text


def test_local_launcher_runs_and_continues_from_checkpoints(tmp_path):
    scene = write_scene(tmp_path / "s.toml", """
[domain]
shape = [20, 12]
M = 16
[initial]
kind = "column"
x = [0.0, 0.4]
[run]
steps = 120
snapshot_every = 40
plots = false
progress = false
""")
    out = tmp_path / "out"
    env = mpi_env()
    env.pop("NUMBA_CACHE_DIR")           # the launcher then keeps a cache per output folder
    r = bash(JOBS / "local.sh", 2, scene, out, "--stop-after", "50", cwd=tmp_path, env=env)
    assert r.returncode == 3, r.stderr[-3000:]
    assert "stopped at step 50" in r.stdout
    r = bash(JOBS / "local.sh", 2, scene, out, cwd=tmp_path, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "restarted from" in r.stdout and "at step 50" in r.stdout
    assert (out / "snapshots.h5").is_file() and (out / ".numba_cache").is_dir()
