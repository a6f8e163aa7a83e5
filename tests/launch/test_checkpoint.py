"""Checkpoint and restart: a run stopped at step k and restarted on a
different number of ranks ends byte-identical to the uninterrupted run;
SIGTERM and SIGUSR1 stop a run with a checkpoint (exit status 3); a
checkpoint broken mid-write is skipped for the previous good one; bad
checkpoint files give one clear message, status 2, and no hang."""
import os
import signal
import subprocess
import time

import h5py
import numpy as np
import pytest

from .mpijobs import hgd, mpi_env, mpirun, one_error, read_run, run_commands_in_one_job, write_scene

# Every mechanism and an outlet, so that every counter has to survive.
SCENE = """
[domain]
shape = [16, 12]
M = 24
[physics]
nu_cs = 0.75
alpha = 2.0
P_stab = 0.3
[grains]
distribution = "uniform"
s_min = 0.001
s_max = 0.002
[initial]
kind = "layers"
[[initial.layers]]
y = [0.2, 0.6]
nu = 0.95
[[initial.layers]]
y = [0.6, 1.0]
nu = 0.6
[kinematics]
profile = "linear"
shear_rate = 20.0
shear_rate_top = 5.0
[segregation]
S = 0.002
[mixing]
model = "shear"
c = 0.3
[crushing]
stress = "lithostatic"
sigma_ref = 300.0
strain_hazard = 0.05
min_size = 0.0005
[outlet]
x = [0.4, 0.6]
y = [0.0, 0.1]
[run]
steps = 240
snapshot_every = 40
seed = 77
plots = false
progress = false
"""

FIELDS = ("lattice", "step", "grains", "outflow", "broken")


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    d = tmp_path_factory.mktemp("reference")
    scene = write_scene(d / "s.toml", SCENE)
    r = mpirun(2, hgd("run", scene, "--output", d / "out"))
    assert r.returncode == 0, r.stderr[-3000:]
    ref = read_run(d / "out")
    assert ref["outflow"][-1] > 0 and ref["broken"][-1] > 0
    return scene, ref


def assert_same(run, ref):
    for field in FIELDS:
        assert run[field].tobytes() == ref[field].tobytes(), field


@pytest.mark.parametrize("first,second", [(1, 2), (2, 3), (3, 1)])
def test_restart_on_another_rank_count_is_byte_identical(first, second, reference, tmp_path):
    scene, ref = reference
    out = tmp_path / "out"
    r = mpirun(first, hgd("run", scene, "--output", out, "--stop-after", "100"))
    assert r.returncode == 3, r.stderr[-3000:]
    assert "stopped at step 100" in r.stdout
    r = mpirun(second, hgd("run", scene, "--output", out, "--restart", out / "checkpoints"))
    assert r.returncode == 0, r.stderr[-3000:]
    assert "restarted from" in r.stdout and "at step 100" in r.stdout
    assert_same(read_run(out), ref)


def test_restart_into_a_new_folder_matches_the_final_state(reference, tmp_path):
    scene, ref = reference
    first = tmp_path / "first"
    assert mpirun(2, hgd("run", scene, "--output", first, "--stop-after", "70")).returncode == 3
    second = tmp_path / "second"
    r = mpirun(3, hgd("run", scene, "--output", second, "--restart",
                      first / "checkpoints" / "checkpoint_0000000070.h5"))
    assert r.returncode == 0, r.stderr[-3000:]
    run = read_run(second)
    assert list(run["step"]) == [70, 80, 120, 160, 200, 240]
    assert run["lattice"][-1].tobytes() == ref["lattice"][-1].tobytes()
    assert run["broken"][-1] == ref["broken"][-1] and run["outflow"][-1] == ref["outflow"][-1]


def test_periodic_checkpoints_keep_the_newest(reference, tmp_path):
    scene, _ = reference
    out = tmp_path / "out"
    r = mpirun(2, hgd("run", scene, "--output", out, "--checkpoint-every", "30", "--checkpoint-keep", "2"))
    assert r.returncode == 0, r.stderr[-3000:]
    names = sorted(p.name for p in (out / "checkpoints").iterdir())
    # Steps 30 ... 210 every 30, then the end state at 240; the last two kept.
    assert names == ["checkpoint_0000000210.h5", "checkpoint_0000000240.h5"]


def test_wall_clock_checkpoints(reference, tmp_path):
    scene, _ = reference
    out = tmp_path / "out"
    r = mpirun(2, hgd("run", scene, "--output", out, "--checkpoint-seconds", "0.000001", "--checkpoint-keep",
                      "1000"))
    assert r.returncode == 0, r.stderr[-3000:]
    # Checked at every chunk of <= 50 steps, and due every time: one per
    # chunk between snapshots, plus the end state.
    assert len(list((out / "checkpoints").iterdir())) >= 240 // 50


def start_run(scene, out, ranks=2, extra=()):
    cmd = ["mpirun", "--oversubscribe", "-n", str(ranks)] + hgd("run", scene, "--output", out, *extra)
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=mpi_env(), start_new_session=True)


def wait_for_progress(proc, out, timeout=120):
    """Until the run has written its first snapshot (it is stepping)."""
    t0 = time.time()
    while time.time() - t0 < timeout:
        if proc.poll() is not None:
            pytest.fail(f"run ended early: {proc.communicate()}")
        try:
            with h5py.File(out / "snapshots.h5", "r") as f:
                if int(f.attrs["n_snapshots"]) >= 2:
                    return
        except (OSError, KeyError):
            pass
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)
    pytest.fail("run did not start")


def rank_pids(out, launcher):
    """The rank processes of the run writing to `out` (what Slurm signals),
    not the mpirun that launched them."""
    r = subprocess.run(["pgrep", "-f", f"hgd_mpi run .*--output {out}"], capture_output=True, text=True)
    pids = [int(p) for p in r.stdout.split() if int(p) not in (os.getpid(), launcher)]
    assert len(pids) == 2, pids
    return pids


@pytest.mark.parametrize("how", ["SIGTERM to every rank", "SIGUSR1 to mpirun"])
def test_signal_stops_with_a_checkpoint_and_restart_matches(how, tmp_path):
    # A longer run, so the signal lands mid-run; its reference is computed here.
    long_scene = write_scene(tmp_path / "long.toml", SCENE.replace("steps = 240", "steps = 3000")
                             .replace("snapshot_every = 40", "snapshot_every = 500"))
    ref_out = tmp_path / "ref"
    assert mpirun(2, hgd("run", long_scene, "--output", ref_out)).returncode == 0
    out = tmp_path / "out"
    proc = start_run(long_scene, out)
    wait_for_progress(proc, out)
    if how.startswith("SIGTERM"):
        for pid in rank_pids(out, proc.pid):
            os.kill(pid, signal.SIGTERM)
    else:
        os.kill(proc.pid, signal.SIGUSR1)
    try:
        stdout, stderr = proc.communicate(timeout=120)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        pytest.fail("the signalled run hung")
    assert proc.returncode == 3, stderr[-3000:]
    assert "stopped at step" in stdout and "signal" in stdout
    r = mpirun(2, hgd("run", long_scene, "--output", out, "--restart", out / "checkpoints"))
    assert r.returncode == 0, r.stderr[-3000:]
    assert_same(read_run(out), read_run(ref_out))


def test_a_checkpoint_broken_mid_write_is_skipped(reference, tmp_path):
    scene, ref = reference
    out = tmp_path / "out"
    r = mpirun(2, hgd("run", scene, "--output", out, "--checkpoint-every", "40", "--stop-after", "120"))
    assert r.returncode == 3
    ckpts = out / "checkpoints"
    newest = ckpts / "checkpoint_0000000120.h5"
    # A kill during a write: the newest file truncated, and a stray .tmp.
    size = newest.stat().st_size
    with open(newest, "r+b") as f:
        f.truncate(size // 3)
    (ckpts / "checkpoint_0000000160.h5.tmp").write_bytes(b"\x89HDF\r\n")
    r = mpirun(3, hgd("run", scene, "--output", out, "--restart", ckpts))
    assert r.returncode == 0, r.stderr[-3000:]
    assert "skipping checkpoint checkpoint_0000000120.h5" in r.stdout
    assert "previous good checkpoint checkpoint_0000000080.h5" in r.stdout
    assert "unfinished write" in r.stdout
    assert_same(read_run(out), ref)


def test_bad_checkpoints_give_one_clear_message(reference, tmp_path):
    scene, _ = reference
    good_out = tmp_path / "good"
    assert mpirun(2, hgd("run", scene, "--output", good_out, "--stop-after", "40")).returncode == 3
    good = good_out / "checkpoints" / "checkpoint_0000000040.h5"
    truncated = tmp_path / "truncated.h5"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    garbage = tmp_path / "garbage.h5"
    garbage.write_bytes(os.urandom(4096))
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f["data"] = np.arange(10)
    old = tmp_path / "old.h5"
    old.write_bytes(good.read_bytes())
    with h5py.File(old, "r+") as f:
        f.attrs["format_version"] = 99
    other = write_scene(tmp_path / "other.toml", SCENE.replace("S = 0.002", "S = 0.003"))
    empty = tmp_path / "empty"
    empty.mkdir()
    expected = {  # checkpoint (and the scene restarted from it): words of the one message
        "truncated": (truncated, scene, "truncated or corrupt"),
        "garbage": (garbage, scene, "truncated or corrupt"),
        "foreign": (foreign, scene, "not an hgd_mpi checkpoint"),
        "old": (old, scene, "format version 99"),
        "other scene": (good, other, "different scene: [segregation] differs"),
        "missing": (tmp_path / "missing.h5", scene, "no such checkpoint"),
        "empty folder": (empty, scene, "no usable checkpoint"),
    }
    # The restarts one after the other in one job on 2 ranks.
    runs = run_commands_in_one_job(2, {name: ["run", restarted, "--output", tmp_path / f"o_{i}", "--restart", checkpoint]
                                       for i, (name, (checkpoint, restarted, _)) in enumerate(expected.items())},
                                   tmp_path / "job")
    for name, (_, _, words) in expected.items():
        assert words in one_error(runs[name]), name
