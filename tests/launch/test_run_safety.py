"""A run that cannot hang, under mpirun -n 2: every path the run writes is
checked before the first step, checkpoints are validated against the
scene, the output folder is locked and not silently overwritten, the
schedule of a 4294967295-step run costs nothing, and overrides go through
the schema.  Each user error is one `hgd-mpi: error:` line, exit status 2,
no traceback; every job has a timeout, so a hang fails the test."""
import json
import os
import signal
import socket
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest

from .mpijobs import hgd, mpi_env, mpirun, one_error, run_commands_in_one_job, write_scene

SCENE = """
[domain]
shape = [12, 10]
M = 16
[grains]
distribution = "uniform"
s_min = 0.001
s_max = 0.002
[run]
steps = 60
snapshot_every = 20
plots = false
progress = false
"""


def run2(*args, timeout=120):
    return mpirun(2, hgd("run", *args), timeout=timeout)


@pytest.fixture
def scene(tmp_path):
    return write_scene(tmp_path / "s.toml", SCENE)


# ---------------------------------------------------------------- paths

def test_checkpoint_folder_is_a_file(scene, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "checkpoints").write_text("in the way")
    message = one_error(run2(scene, "--output", out, "--checkpoint-every", "20"))
    assert "[checkpoint] folder" in message and "not a folder" in message


@pytest.fixture
def read_only_folder(tmp_path):
    """A folder on a read-only file system (a tmpfs mounted read-only, as
    root); without root, a folder without write permission."""
    ro = tmp_path / "ro"
    ro.mkdir()
    if os.geteuid() == 0:
        subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=1m", "tmpfs", str(ro)], check=True)
        try:
            yield ro
        finally:
            subprocess.run(["umount", str(ro)], check=True)
    else:
        ro.chmod(0o555)
        yield ro
        ro.chmod(0o755)


def test_checkpoint_folder_on_a_read_only_file_system(scene, tmp_path, read_only_folder):
    with pytest.raises(OSError):
        (read_only_folder / "probe").write_text("x")
    ckpt = read_only_folder / "ckpts"
    message = one_error(run2(scene, "--output", tmp_path / "out", "--set", f'checkpoint.folder="{ckpt}"'))
    assert "[checkpoint] folder" in message and "cannot be written" in message
    # The folder itself read-only (it exists).
    message = one_error(run2(scene, "--output", tmp_path / "out2", "--set",
                             f'checkpoint.folder="{read_only_folder}"'))
    assert "[checkpoint] folder" in message and "cannot be written" in message


def test_output_on_a_read_only_file_system(scene, read_only_folder):
    message = one_error(run2(scene, "--output", read_only_folder / "out"))
    assert "[run] output" in message and "cannot be written" in message


def test_xdmf_path_is_a_folder(scene, tmp_path):
    out = tmp_path / "out"
    (out / "snapshots.xdmf").mkdir(parents=True)
    message = one_error(run2(scene, "--output", out))
    assert "snapshots.xdmf" in message and "is a folder" in message


def test_plots_folder_is_a_file(scene, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "plots").write_text("in the way")
    message = one_error(run2(scene, "--output", out, "--set", "run.plots=true"))
    assert "plots" in message and "not a folder" in message


def test_empty_output_is_an_error(scene):
    message = one_error(run2(scene, "--output", ""))
    assert "[run] output = ''" in message and "non-empty" in message


# ---------------------------------------------------------------- schedule

def test_four_billion_steps_with_a_snapshot_every_step(tmp_path):
    huge = write_scene(tmp_path / "huge.toml", SCENE.replace("steps = 60", "steps = 4294967295")
                       .replace("snapshot_every = 20", "snapshot_every = 1"))
    r = subprocess.run(hgd("check", huge), capture_output=True, text=True, env=mpi_env(), timeout=120)
    assert r.returncode == 0 and "ok; dt" in r.stdout, r.stderr
    out = tmp_path / "out"
    t0 = time.time()
    r = run2(huge, "--output", out, "--stop-after", "5")
    assert r.returncode == 3, r.stderr[-3000:]
    assert time.time() - t0 < 110
    with h5py.File(out / "snapshots.h5", "r") as f:
        # Only what was written: steps 0..5, six snapshots, no preallocation.
        assert f.attrs["n_snapshots"] == 6 and f["lattice"].shape[0] == 6
        assert list(f["step"][:]) == [0, 1, 2, 3, 4, 5]
        assert f["lattice"].maxshape[0] is None
    assert (out / "snapshots.h5").stat().st_size < 5_000_000
    # And it continues from there.
    r = run2(huge, "--output", out, "--restart", out / "checkpoints", "--stop-after", "2")
    assert r.returncode == 3, r.stderr[-3000:]
    with h5py.File(out / "snapshots.h5", "r") as f:
        assert list(f["step"][:]) == [0, 1, 2, 3, 4, 5, 6, 7]


# ---------------------------------------------------------------- checkpoints

def test_restart_into_a_folder_with_another_runs_later_checkpoints(scene, tmp_path):
    out = tmp_path / "out"
    r = run2(scene, "--output", out, "--checkpoint-every", "20", "--checkpoint-keep", "2")
    assert r.returncode == 0, r.stderr[-3000:]
    older = sorted(p.name for p in (out / "checkpoints").iterdir())
    assert older == ["checkpoint_0000000040.h5", "checkpoint_0000000060.h5"]
    other = tmp_path / "other"
    assert run2(scene, "--output", other, "--stop-after", "10").returncode == 3
    # Continue the stopped run into the folder that holds the finished one.
    r = run2(scene, "--output", out, "--restart", other / "checkpoints" / "checkpoint_0000000010.h5",
             "--checkpoint-every", "7", "--checkpoint-keep", "2", "--stop-after", "10")
    assert r.returncode == 3, r.stderr[-3000:]
    names = sorted(p.name for p in (out / "checkpoints").iterdir())
    # Its own two newest (14, 20) are kept; the other run's files are not touched.
    assert names == ["checkpoint_0000000014.h5", "checkpoint_0000000020.h5"] + older, names
    assert "checkpoint_0000000020.h5" in r.stdout
    # The folder's most recently written checkpoint is the one to continue.
    r = run2(scene, "--output", out, "--restart", out / "checkpoints")
    assert r.returncode == 0, r.stderr[-3000:]
    assert "checkpoint_0000000020.h5 at step 20" in r.stdout


@pytest.fixture
def good_checkpoint(scene, tmp_path):
    out = tmp_path / "good"
    assert run2(scene, "--output", out, "--stop-after", "10").returncode == 3
    return out / "checkpoints" / "checkpoint_0000000010.h5"


def edited(good, path, edit):
    path.write_bytes(good.read_bytes())
    with h5py.File(path, "r+") as f:
        edit(f)
    return path


def test_bad_checkpoint_contents_are_clear_errors(scene, tmp_path, good_checkpoint):
    def code(f):
        lat = f["lattice"][...]
        lat[0, 3, 4, 0] = 65535
        f["lattice"][...] = lat

    def negative(f):
        f.attrs["step"] = -5

    def past_the_end(f):
        f.attrs["step"] = 600

    def shape(f):
        del f["lattice"]
        f["lattice"] = np.zeros((1, 8, 12, 16), dtype=np.uint16)
        f.attrs["shape"] = np.array([1, 8, 12], dtype=np.int64)

    def counter(f):
        f.attrs["counter_outflow"] = -1

    cases = {code: ["size code 65535", "outside this scene's codes"], negative: ["step = -5", "negative"],
             past_the_end: ["step 600", "[run] steps = 60"], shape: ["its lattice is 12 x 8", "10 cells"],
             counter: ["outflow = -1", "negative"]}
    # The restarts one after the other in one job on 2 ranks.
    runs = run_commands_in_one_job(
        2, {edit.__name__: ["run", scene, "--output", tmp_path / "o", "--restart",
                            edited(good_checkpoint, tmp_path / f"{edit.__name__}.h5", edit)] for edit in cases},
        tmp_path / "job")
    for edit, words in cases.items():
        message = one_error(runs[edit.__name__])
        for w in words:
            assert w in message, (edit.__name__, message)


# ---------------------------------------------------------------- memory

def test_a_lattice_too_big_for_memory(tmp_path):
    big = write_scene(tmp_path / "big.toml", SCENE.replace("[12, 10]", "[200000, 200000]")
                      .replace("M = 16", "M = 100"))
    r = subprocess.run(hgd("check", big), capture_output=True, text=True, env=mpi_env(), timeout=120)
    message = one_error(r)
    assert "needs" in message and "GiB per rank" in message and "available" in message
    message = one_error(run2(big, "--output", tmp_path / "out"))
    assert "GiB per rank" in message and "available" in message
    assert not (tmp_path / "out").exists()          # refused before anything was written
    r = subprocess.run(hgd("check", write_scene(tmp_path / "s.toml", SCENE), "--ranks", "4"),
                       capture_output=True, text=True, env=mpi_env(), timeout=120)
    assert r.returncode == 0 and "GiB per rank on 4 rank(s)" in r.stdout, r.stderr


# ---------------------------------------------------------------- the folder

def test_two_runs_into_one_folder_at_once(tmp_path):
    long_scene = write_scene(tmp_path / "long.toml", SCENE.replace("steps = 60", "steps = 100000000")
                             .replace("snapshot_every = 20", "snapshot_every = 100000000"))
    out = tmp_path / "out"
    cmd = ["mpirun", "--oversubscribe", "-n", "2"] + hgd("run", long_scene, "--output", out)
    first = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             env=mpi_env(), start_new_session=True)
    try:
        t0 = time.time()
        while not (out / "snapshots.xdmf").exists():
            assert first.poll() is None, first.communicate()
            assert time.time() - t0 < 120, "the first run did not start"
            time.sleep(0.2)
        holder = json.loads((out / ".hgd-mpi.lock").read_text())
        message = one_error(run2(long_scene, "--output", out))
        assert "in use by another run" in message
        assert f"pid {holder['pid']}" in message and socket.gethostname() in message
        assert first.poll() is None                  # the first run is untouched
    finally:
        os.kill(first.pid, signal.SIGUSR1)           # mpirun passes it on: a checkpoint, exit 3
        try:
            first.communicate(timeout=120)
        except subprocess.TimeoutExpired:
            os.killpg(first.pid, signal.SIGKILL)
            pytest.fail("the first run did not stop")
    assert first.returncode == 3
    assert not (out / ".hgd-mpi.lock").exists()      # released on the way out


def test_a_stale_lock_is_taken_over(scene, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    (out / ".hgd-mpi.lock").write_text(json.dumps({"pid": gone.pid, "host": socket.gethostname(),
                                                   "started": "earlier"}))
    r = run2(scene, "--output", out)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "took over the lock" in r.stdout and str(gone.pid) in r.stdout
    assert not (out / ".hgd-mpi.lock").exists()


def test_a_second_run_into_the_same_folder_needs_overwrite(scene, tmp_path):
    out = tmp_path / "out"
    assert run2(scene, "--output", out).returncode == 0
    message = one_error(run2(scene, "--output", out, "--steps", "40"))
    assert "already holds a run" in message and "--overwrite" in message
    with h5py.File(out / "snapshots.h5", "r") as f:
        assert f["step"][-1] == 60                   # untouched
    r = run2(scene, "--output", out, "--steps", "40", "--overwrite")
    assert r.returncode == 0, r.stderr[-3000:]
    assert "replacing the previous run" in r.stdout
    with h5py.File(out / "snapshots.h5", "r") as f:
        assert list(f["step"][:]) == [0, 20, 40]


# ---------------------------------------------------------------- overrides

def test_set_overrides_any_key_through_the_schema(scene, tmp_path):
    out = tmp_path / "out"
    r = run2(scene, "--output", out, "--set", "run.steps=30", "--set", "run.snapshot_every=15",
             "--set", "physics.nu_cs=0.6")
    assert r.returncode == 0, r.stderr[-3000:]
    with h5py.File(out / "snapshots.h5", "r") as f:
        assert list(f["step"][:]) == [0, 15, 30]
        assert "nu_cs = 0.6" in f.attrs["scene"]
    bad = {"physics.nope=1": ["unknown key 'nope'", "valid keys"],
           "nosuch.key=1": ["unknown section [nosuch]"],
           "run.steps=abc": ["steps", "expected an integer"],
           "steps=5": ["--set", "section.key=value"]}
    runs = run_commands_in_one_job(2, {setting: ["run", scene, "--output", tmp_path / "x", "--set", setting]
                                       for setting in bad}, tmp_path / "job")
    for setting, words in bad.items():
        message = one_error(runs[setting])
        for w in words:
            assert w in message, (setting, message)
    r = subprocess.run(hgd("check", scene, "--set", "physics.nu_cs=7"), capture_output=True, text=True,
                       env=mpi_env(), timeout=120)
    assert "nu_cs" in one_error(r)
