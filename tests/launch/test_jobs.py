"""Job scripts, as far as this machine allows: shell syntax, dry runs that
print what they would submit, the environment check, and for real under
mpirun -n 2 the local launcher (restart from checkpoints, Ctrl-C, SIGTERM to
mpirun) and the PBS script (wall-time signal and SIGTERM to mpirun, with a
stand-in `qsub` that records the resubmission: there is no batch system
here)."""
import os
import shutil
import signal
import subprocess
import time

import pytest

from .mpijobs import REPO, mpi_env, write_scene
from .serial_h5py import serial_h5py_dir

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
    assert lines[0:2] == [f"mkdir -p {tmp_path / 'o'}", "hgd-mpi warmup"]
    assert lines[2] == f"srun --ntasks=48 --cpus-per-task=1 --cpu-bind=cores hgd-mpi run my.toml --output {tmp_path / 'o'} --no-progress"
    assert lines[3].startswith("sbatch --export=ALL,HGD_RESUBMITS=1,SCENE=my.toml")
    text = (JOBS / "slurm.sbatch").read_text()
    assert "--signal=USR1@300" in text


def test_pbs_dry_run_restarts_from_checkpoints(tmp_path):
    out = tmp_path / "o"
    (out / "checkpoints").mkdir(parents=True)
    (out / "checkpoints" / "checkpoint_0000000100.h5").write_bytes(b"")
    lines = dry_run("pbs.pbs", tmp_path, SCENE="my.toml", OUTPUT=out, WALLTIME="01:00:00",
                    HGD_JOB_DIR=JOBS, HGD_RESUBMITS=4)
    run = lines[2]
    assert run.startswith("timeout --signal=USR1 --kill-after=240 3300 mpirun -n 64 --bind-to core hgd-mpi run my.toml")
    assert run.endswith(f"--restart {out / 'checkpoints'}")
    assert lines[3].startswith("qsub -V -v HGD_RESUBMITS=5,")


@pytest.mark.parametrize("script", ["slurm.sbatch", "pbs.pbs"])
def test_four_edit_places_the_fourth_for_the_environment(script):
    text = (JOBS / script).read_text()
    assert [n for n in range(1, 10) if f"EDIT {n}:" in text] == [1, 2, 3, 4]
    assert text.count("EDIT") == 4 and "edit the four marked" in text
    env_place = text[text.index("EDIT 4:"):].split("\nset -u")[0]
    assert "module load" in env_place and "activate" in env_place


@pytest.mark.parametrize("script", SCRIPTS)
def test_no_script_installs_anything(script):
    code = "\n".join(line for line in (JOBS / script).read_text().splitlines()
                     if not line.lstrip().startswith("#"))
    for word in ("apt-get", "sudo", "env.sh", "pip install", "conda install"):
        assert word not in code, f"{script} runs {word}"


def test_resubmission_is_capped(tmp_path):
    lines = dry_run("slurm.sbatch", tmp_path, OUTPUT=tmp_path / "o", HGD_RESUBMITS=20, HGD_MAX_RESUBMITS=20,
                    HGD_JOB_DIR=JOBS)
    assert not any(line.startswith("sbatch") for line in lines)


@pytest.mark.parametrize("script", ["slurm.sbatch", "pbs.pbs", "local.sh"])
def test_without_hgd_mpi_on_path_one_clear_line(script, tmp_path):
    env = mpi_env()
    env["PATH"] = "/usr/bin:/bin"
    args = [JOBS / script, "--dry-run"] + (["2", "collapse"] if script == "local.sh" else [])
    r = bash(*args, env=env | {"HGD_JOB_DIR": str(JOBS), "OUTPUT": str(tmp_path / "o")}, cwd=tmp_path)
    assert r.returncode == 1
    assert r.stderr.splitlines() == [r.stderr.strip()] and r.stdout == ""
    assert r.stderr.startswith("hgd job: error: hgd-mpi is not on PATH") and "docs/cluster.md" in r.stderr


def with_serial_h5py(env):
    """env with PyPI's serial h5py ahead of the parallel one."""
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(serial_h5py_dir()), env.get("PYTHONPATH")) if p)
    return env


@pytest.mark.parametrize("script", ["slurm.sbatch", "local.sh"])
def test_h5py_without_mpi_one_clear_line(script, tmp_path):
    env = with_serial_h5py(mpi_env())
    args = [JOBS / script, "--dry-run"] + (["2", "collapse"] if script == "local.sh" else [])
    r = bash(*args, env=env | {"HGD_JOB_DIR": str(JOBS), "OUTPUT": str(tmp_path / "o")}, cwd=tmp_path)
    assert r.returncode == 1 and r.stdout == ""
    line = r.stderr.strip()
    assert r.stderr.splitlines() == [line]
    assert line.startswith("hgd job: error: h5py ") and "without MPI support" in line
    assert "HDF5_MPI=ON" in line and "--no-build-isolation" in line and "docs/cluster.md" in line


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
    warm = env.pop("NUMBA_CACHE_DIR")    # the launcher then keeps a cache per output folder
    # That folder seeded with the suite's warm cache less the outlet
    # kernels' entries: the launcher's warm-up has to write those back
    # into it (from an empty folder it would compile everything, a minute).
    cache = out / ".numba_cache"
    shutil.copytree(warm, cache, ignore=lambda folder, names: [n for n in names if n.startswith("outlet.")])
    assert not list(cache.rglob("outlet.*"))
    r = bash(JOBS / "local.sh", 2, scene, out, "--stop-after", "50", cwd=tmp_path, env=env)
    assert r.returncode == 3, r.stderr[-3000:]
    assert "stopped at step 50" in r.stdout
    r = bash(JOBS / "local.sh", 2, scene, out, cwd=tmp_path, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "restarted from" in r.stdout and "at step 50" in r.stdout
    assert (out / "snapshots.h5").is_file() and list(cache.rglob("outlet.*.nbi"))


# --- signals, for real under mpirun -------------------------------------------

LONG_SCENE = """
[domain]
shape = [40, 24]
M = 16
[initial]
kind = "column"
x = [0.0, 0.4]
[run]
steps = 5000000
snapshot_every = 1000000
plots = false
progress = false
"""


def _default_signals():
    """In the child: SIGINT and SIGQUIT back to their defaults.  A shell
    started in the background without job control ignores them, children
    inherit that, and bash cannot trap a signal ignored on entry, so a test
    run from such a shell would see a launcher deaf to Ctrl-C."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGQUIT, signal.SIG_DFL)


def start(args, env, cwd):
    return subprocess.Popen(["bash", *map(str, args)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env, cwd=cwd, start_new_session=True, preexec_fn=_default_signals)


def kill_session(sid):
    """SIGKILL every process left in the session this test started (the job
    was started as the leader of a new session, so sid is its pid)."""
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    fields = f.read().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[3]) == sid:        # field 6 of stat: the session id
                try:
                    os.kill(int(entry), signal.SIGKILL)
                except ProcessLookupError:
                    pass


def finish(proc, timeout=120):
    try:
        return proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        kill_session(proc.pid)
        out, err = proc.communicate()
        pytest.fail(f"the job hung\nstdout:\n{out}\nstderr:\n{err}")


def wait_until_stepping(out, proc, timeout=120):
    """snapshots.h5 exists once the ranks have set up and taken the first
    snapshot; from then on they step (and handle the stop signals)."""
    t0 = time.monotonic()
    while not (out / "snapshots.h5").is_file():
        if proc.poll() is not None or time.monotonic() - t0 > timeout:
            out_, err = finish(proc)
            pytest.fail(f"the run did not start\nstdout:\n{out_}\nstderr:\n{err}")
        time.sleep(0.2)
    time.sleep(1.0)


def descendant(pid, name):
    """The pid of the process called `name` below pid (children first)."""
    seen = [pid]
    while seen:
        parent = seen.pop(0)
        kids = subprocess.run(["pgrep", "-P", str(parent)], capture_output=True, text=True).stdout.split()
        for kid in map(int, kids):
            try:
                with open(f"/proc/{kid}/comm") as f:
                    if f.read().strip() == name:
                        return kid
            except OSError:
                continue
            seen.append(kid)
    raise AssertionError(f"no {name} process below {pid}")


def test_sigterm_to_mpirun_exits_1_yet_the_local_launcher_continues(tmp_path):
    """What really happens: mpirun, sent SIGTERM, forwards SIGTERM to the
    ranks, kills them a second later and exits 1.  The ranks wrote their
    checkpoint in that second, so the launcher reports 3, and the next
    launch continues from that checkpoint."""
    scene = write_scene(tmp_path / "s.toml", LONG_SCENE)
    out = tmp_path / "out"
    env = mpi_env()
    proc = start([JOBS / "local.sh", 2, scene, out], env, tmp_path)
    wait_until_stepping(out, proc)
    os.kill(descendant(proc.pid, "mpirun"), signal.SIGTERM)
    stdout, stderr = finish(proc)
    assert proc.returncode == 3, stderr[-3000:]
    assert "stopped at step" in stdout and "(signal SIGTERM)" in stdout
    assert "the run ended with status 1, but wrote a checkpoint at step" in stderr
    step = int(stdout.split("stopped at step ")[1].split()[0])
    assert (out / "checkpoints" / f"checkpoint_{step:010d}.h5").is_file()
    # The next launch continues from it.
    r = bash(JOBS / "local.sh", 2, scene, out, "--stop-after", "10", cwd=tmp_path, env=env)
    assert r.returncode == 3, r.stderr[-3000:]
    assert f"restarted from {out / 'checkpoints' / f'checkpoint_{step:010d}.h5'} at step {step}" in r.stdout
    assert f"stopped at step {step + 10}" in r.stdout


def test_interrupting_the_local_launcher_stops_cleanly(tmp_path):
    """Ctrl-C reaches only the launcher (mpirun has a session of its own);
    it sends SIGUSR1 to mpirun, which forwards it, and mpirun passes 3 on."""
    scene = write_scene(tmp_path / "s.toml", LONG_SCENE)
    out = tmp_path / "out"
    proc = start([JOBS / "local.sh", 2, scene, out], mpi_env(), tmp_path)
    wait_until_stepping(out, proc)
    os.kill(proc.pid, signal.SIGINT)
    stdout, stderr = finish(proc)
    assert proc.returncode == 3, stderr[-3000:]
    assert "(signal SIGUSR1)" in stdout and "stopping after the current step" in stderr
    assert "the run ended with status" not in stderr       # mpirun itself said 3


def pbs_job(tmp_path, walltime):
    """pbs.pbs run for real on 2 ranks; `qsub` is a stand-in that records
    its arguments."""
    scene = write_scene(tmp_path / "s.toml", LONG_SCENE)
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    (bin_dir / "qsub").write_text('#!/bin/sh\necho "$@" >> "$QSUB_LOG"\n')
    (bin_dir / "qsub").chmod(0o755)
    (tmp_path / "nodes").write_text("localhost\nlocalhost\n")
    env = mpi_env()
    env.update(PATH=f"{bin_dir}{os.pathsep}{env['PATH']}", QSUB_LOG=str(tmp_path / "qsub.log"),
               PBS_NODEFILE=str(tmp_path / "nodes"), PBS_JOBID="test.1", WALLTIME=walltime,
               HGD_JOB_DIR=str(JOBS), SCENE=str(scene), OUTPUT=str(tmp_path / "out"))
    return start([JOBS / "pbs.pbs"], env, tmp_path), tmp_path / "out"


def test_pbs_wall_time_signal_resubmits(tmp_path):
    # 5 min 25 s of wall time: the USR1 comes 25 s after the start.
    proc, out = pbs_job(tmp_path, "00:05:25")
    stdout, stderr = finish(proc, timeout=180)
    assert proc.returncode == 0, stderr[-3000:]
    assert "(signal SIGUSR1)" in stdout
    resubmit = (tmp_path / "qsub.log").read_text().split()
    assert resubmit[:3] == ["-V", "-v", f"HGD_RESUBMITS=1,SCENE={tmp_path / 's.toml'},OUTPUT={out}"]
    assert resubmit[3] == str(JOBS / "pbs.pbs")


def test_pbs_resubmits_after_sigterm_to_mpirun(tmp_path):
    proc, out = pbs_job(tmp_path, "12:00:00")
    wait_until_stepping(out, proc)
    os.kill(descendant(proc.pid, "mpirun"), signal.SIGTERM)
    stdout, stderr = finish(proc)
    assert proc.returncode == 0, stderr[-3000:]
    assert "(signal SIGTERM)" in stdout and "the run ended with status 1, but wrote a checkpoint" in stderr
    assert (tmp_path / "qsub.log").read_text().startswith("-V -v HGD_RESUBMITS=1,")


def test_a_failure_without_a_new_checkpoint_is_not_resubmitted(tmp_path):
    """SIGKILL to mpirun: no rank can write anything, so the job ends with
    the failure and does not resubmit."""
    proc, out = pbs_job(tmp_path, "12:00:00")
    wait_until_stepping(out, proc)
    os.kill(descendant(proc.pid, "mpirun"), signal.SIGKILL)
    try:
        stdout, stderr = finish(proc)
    finally:
        kill_session(proc.pid)          # the ranks, which lost their mpirun
    assert proc.returncode == 128 + signal.SIGKILL, stderr[-3000:]
    assert not list(out.glob("checkpoints/checkpoint_*.h5"))
    assert not (tmp_path / "qsub.log").exists()
