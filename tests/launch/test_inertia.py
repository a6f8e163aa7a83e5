"""Inertia on any rank count: the velocity is part of the state, so a
collapsing column draining through an outlet, with inertia on, gives
byte-identical lattices on 1 rank (in this process), on a 2 x 2 grid whose
blocks are moved while it runs ([run] balance = "dynamic": the velocity
handed over as each rank's block), and on 2 ranks stopped at step 60 and
restarted on 3 ranks from the checkpoint, which holds the velocity of the
unbroken run at that step, written as each rank's block:
1, 2, 3 ranks and 2 x 2 in three mpirun jobs, run once for the module
(the 2 x 2 grid with the default contact rule, the 2 -> 3 restart with
contact = "arch", which is "column"'s support read plus the speeds of the
row neighbours across the x cuts).
Bad input under mpirun: one clear message, exit status 2.

Beverloo's law with contact = "arch" (docs/model.md, "Inertia"): a small
silo kept full discharges at W ~ D^n with n within 1.5 +- 0.15, at a rate
that does not depend on the fill height."""
import re

import h5py
import numpy as np
import pytest

from mpi4py import MPI

from hgd_mpi import Simulation
from hgd_mpi.config import load_scene
from hgd_mpi.io.checkpoint import checkpoint_name

from .mpijobs import hgd, mpirun, read_run, run_on_grids, write_scene

STEPS, EVERY, STOP = 100, 50, 60        # the stop falls between snapshots
BALANCE_MOVES = re.compile(r"balance dynamic: (\d+) move")
SCENE = f"""
[domain]
shape = [18, 14]
M = 24
[physics]
nu_cs = 0.5
repose_angle = 30.0
alpha = 4.0
[initial]
kind = "column"
x = [0.0, 0.45]
y = [0.0, 0.9]
nu = 0.5
[outlet]
x = [0.1, 0.3]
y = [0.0, 0.08]
[inertia]
max_speed = 2.0
[run]
steps = {STEPS}
snapshot_every = {EVERY}
seed = 20261215
plots = false
progress = false
"""


def _reference(text):
    """A 1-rank run in this process: the lattice at every snapshot, the
    outflow, and the velocity (vy, vx) at step STOP."""
    sim = Simulation(load_scene(text), comm=MPI.COMM_SELF)
    frames = [sim.gather()]
    for until in sorted(set(range(EVERY, STEPS + 1, EVERY)) | {STOP}):
        sim.step(until - sim.step_index)
        if until == STOP:
            velocity = sim.mechanisms["inertia"].global_velocity()
        if until % EVERY == 0:
            frames.append(sim.gather())
    return np.array(frames), sim.outflow(), velocity


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The 1-rank references in this process and the three mpirun jobs."""
    tmp = tmp_path_factory.mktemp("inertia")
    scene = write_scene(tmp / "inertia.toml", SCENE)
    # The 2 x 2 grid (the only one whose halos have corners, which the
    # diagonal supports of the default contact rule read) runs the default;
    # the restart runs contact = "arch" (docs/model.md, the Beverloo study).
    arch = SCENE.replace("max_speed = 2.0\n", 'max_speed = 2.0\ncontact = "arch"\n')
    arch_scene = write_scene(tmp / "inertia_arch.toml", arch)
    frames, outflow, _ = _reference(SCENE)
    moves = []
    arch_frames, arch_outflow, velocity_at_stop = _reference(arch)
    column_frames, _, _ = _reference(SCENE.replace("max_speed = 2.0\n", 'max_speed = 2.0\ncontact = "column"\n'))
    # Rebalanced every 5 steps at any imbalance: blocks move while speeds
    # are non-zero.  The cuts come from measured times, so whether a check
    # moves them is up to the machine: 20 checks, not 10 (one run under a
    # loaded suite moved once in 10).
    balanced = ("--set", 'run.balance="dynamic"', "--set", "run.balance_every=5", "--set",
                "run.balance_threshold=1.0")
    grids = run_on_grids(scene, tmp, ((4, "2x2"),), args=balanced,
                         check=lambda ranks, grid, job: moves.append(BALANCE_MOVES.search(job.stdout)))
    out = tmp / "restart"
    stopped = mpirun(2, hgd("run", arch_scene, "--output", out, "--stop-after", str(STOP)))
    assert stopped.returncode == 3, stopped.stderr[-3000:]
    with h5py.File(out / "checkpoints" / checkpoint_name(STOP), "r") as f:
        checkpoint_velocity = (f["state/inertia/vy"][...], f["state/inertia/vx"][...])
        blocks = [int(f[f"state/inertia/{name}"].attrs.get("owned_blocks", 0)) for name in ("vy", "vx")]
    restarted = mpirun(3, hgd("run", arch_scene, "--output", out, "--restart", out / "checkpoints"))
    assert restarted.returncode == 0, restarted.stderr[-3000:]
    assert f"at step {STOP}" in restarted.stdout
    return {"ref": frames, "outflow": outflow, "velocity_at_stop": velocity_at_stop,
            "arch_ref": arch_frames, "arch_outflow": arch_outflow, "column_ref": column_frames,
            "2x2": grids[(4, "2x2")], "2x2_moves": moves[0], "restart": read_run(out),
            "checkpoint_velocity": checkpoint_velocity, "checkpoint_blocks": blocks}


def test_the_reference_run_moves(runs):
    """Grains fall out of the outlet and the velocity field is not zero
    (else the comparisons below say nothing about inertia)."""
    ref = runs["ref"]
    assert len(ref) == STEPS // EVERY + 1
    assert not np.array_equal(ref[0], ref[-1])
    assert runs["outflow"] > 0
    vy, _ = runs["velocity_at_stop"]
    assert vy.max() > 0.2          # m/s: 15 g dt, well past the start (g dt = 0.014 m/s)


def test_inertia_changes_the_run():
    plain = load_scene(SCENE.replace("[inertia]\nmax_speed = 2.0\n", ""))
    assert not plain.runs("inertia")
    inertial = Simulation(load_scene(SCENE), comm=MPI.COMM_SELF)
    inertial.step(STEPS)
    sim = Simulation(plain.with_changes(physics={"dt": load_scene(SCENE).dt}), comm=MPI.COMM_SELF)
    sim.step(STEPS)
    assert sim.gather().tobytes() != inertial.gather().tobytes()


def test_byte_identical_on_a_rebalanced_2x2_grid(runs):
    """The velocity follows the cells when blocks move (at least one move
    after the initial cuts, while material falls)."""
    assert runs["2x2_moves"] is not None and int(runs["2x2_moves"].group(1)) >= 2, "no rebalance while running"
    assert runs["2x2"]["lattice"].tobytes() == runs["ref"].tobytes()


def test_the_checkpoint_holds_the_velocity_of_the_unbroken_run(runs):
    """Written by 2 ranks at step STOP, each its own block: the velocity
    the 1-rank run (contact = "arch") has then."""
    assert runs["checkpoint_blocks"] == [1, 1]
    for got, want in zip(runs["checkpoint_velocity"], runs["velocity_at_stop"]):
        assert got.dtype == np.float32 and got.tobytes() == want.tobytes()


def test_a_restart_on_another_rank_count_continues_the_run(runs):
    """2 ranks up to STOP, then 3 ranks from the checkpoint: every snapshot
    and the outflow are those of the 1-rank run.  This fails when the
    restart does not load the checkpoint's velocity (the grains then start
    at rest at step STOP)."""
    got = runs["restart"]
    assert got["lattice"].tobytes() == runs["arch_ref"].tobytes(), "differs on 2 ranks, or after the restart on 3"
    assert got["outflow"][-1] == runs["arch_outflow"]
    # The arch rule is another run than the default's, and its bound binds
    # (else it would be the column rule's run).
    assert runs["arch_ref"].tobytes() != runs["ref"].tobytes()
    assert runs["arch_ref"].tobytes() != runs["column_ref"].tobytes()


def test_bad_inertia_key_under_mpirun(tmp_path):
    scene = write_scene(tmp_path / "bad.toml", SCENE.replace("max_speed = 2.0", "deflection = 2.0"))
    r = mpirun(2, hgd("run", scene, "--output", tmp_path / "out"), timeout=120)
    errors = [line for line in r.stderr.splitlines() if line.startswith("hgd-mpi: error:")]
    assert r.returncode == 2 and len(errors) == 1, r.stderr[-2000:]
    assert "[inertia] deflection = 2.0" in errors[0] and "[0, 1]" in errors[0], errors[0]
    assert "Traceback" not in r.stderr


G, CELL = 9.81, 0.01


def _full_silo(D, ny, seed, nx=48, settle=0.3, seconds=0.8):
    """A 2-D silo nx x ny cells (1 cm), M = 30, filled at nu = nu_cs = 0.5
    and kept full ([outlet] refill), a central outlet D cells wide, contact
    = "arch" with the default max_speed sqrt(2 g H).  Returns W (grains/s)
    from settle to seconds and the time-mean v_y over that window."""
    lo = (nx - D) // 2
    scene = {"domain": {"shape": [nx, ny], "M": 30, "cell_size": CELL},
             "physics": {"alpha": 4.0, "nu_cs": 0.5, "repose_angle": 30.0},
             "grains": {"size": 0.001}, "initial": {"kind": "filled", "nu": 0.5},
             "outlet": {"x": [lo / nx, (lo + D) / nx], "y": [0.0, 0.5 / ny], "refill": True},
             "inertia": {"contact": "arch"}, "run": {"seed": seed}}
    sim = Simulation(scene, comm=MPI.COMM_SELF)
    dt = sim.scene.dt
    sim.step(int(round(settle / dt)))
    start, t0 = sim.outflow(), sim.step_index * dt
    owned = sim.decomp.owned_slices()
    vy, samples = 0.0, 0
    while sim.step_index * dt < seconds:
        sim.step(10)
        vy = vy + sim.mechanisms["inertia"].vy[owned][0]
        samples += 1
    return (sim.outflow() - start) / (sim.step_index * dt - t0), vy / samples


@pytest.fixture(scope="module")
def silos():
    """W at D = 4, 8, 16 in a silo 24 cells high (seeds 1, 2), and at D = 8
    in one 40 cells high (seed 1); about 3 s of CPU."""
    low = {seed: [_full_silo(D, 24, seed) for D in (4, 8, 16)] for seed in (1, 2)}
    return {"D": (4, 8, 16), "low": low, "high": _full_silo(8, 40, 1)}


def test_beverloo_exponent_with_the_free_fall_arch(silos):
    """W ~ D^n over D = 4 ... 16 (a factor 4) with n in 1.5 +- 0.15 (the
    target band), for each seed.  Measured: n = 1.400, 1.394, 1.397, 1.412
    (seeds 1-4; mean 1.401, seed scatter 0.008, so the band's lower edge
    is 6 scatters away); without inertia 0.891 and with the default rule
    0.913 (seed 1), which fail it.  The lattice's exponent lies below 1.5
    because rows in flight at the outlet add a speed that does not grow
    with D (docs/model.md)."""
    logD = np.log(silos["D"])
    for seed, rows in silos["low"].items():
        n = np.polyfit(logD, np.log([w for w, _ in rows]), 1)[0]
        assert 1.35 <= n <= 1.65, (seed, n, [w for w, _ in rows])


def test_the_rate_does_not_depend_on_the_fill_height(silos):
    """W at D = 8 in a silo 40 cells high (seed 1) against the mean of
    seeds 1 and 2 at 24 (the default max_speed grows with H, 2.2 to 2.8
    m/s): within 4 %, three times the scatter of the ratio over seeds.
    Measured when choosing the band: 0.999, 1.004, 0.986, 1.018 (seeds 1-4,
    each against its own seed at 24; scatter 0.013); the column rule, whose
    W follows the cap, gives 1.063 (seed 1)."""
    low = np.mean([rows[1][0] for rows in silos["low"].values()])
    high, _ = silos["high"]
    assert abs(high / low - 1.0) <= 0.04, (low, high)


def test_the_flowing_channel_falls_from_the_arch(silos):
    """The time-mean v_y across the channel, 8 cells above the floor of the
    low silo at D = 16: sqrt(2 g s) with s = (i + 1/2) cells, the height
    under a 45-degree arch whose feet stand on the material at rest beside
    the outlet, within 5 %; the material beside the channel rests.
    Measured: within 1.0-2.0 % (seeds 1-4); the column rule's channel
    moves as a plug at several times these speeds."""
    _, vy = silos["low"][1][2]
    D, nx = 16, 48
    lo = (nx - D) // 2
    row = vy[8, lo:lo + D]
    s = np.minimum(np.arange(D), np.arange(D)[::-1]) + 0.5
    expected = np.sqrt(2 * G * s * CELL)
    assert np.allclose(row, expected, rtol=0.05), (row, expected)
    assert vy[8, lo - 1] < 0.05 and vy[8, lo + D] < 0.05
