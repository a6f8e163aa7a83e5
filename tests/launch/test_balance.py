"""Work-balanced ranks ([run] balance = "dynamic"; hgd_mpi/decomposition/balance.py)
under real mpirun jobs of `hgd-mpi run`: blocks chosen from the work and
moved between ranks mid-run leave every snapshot dataset byte-identical to
equal blocks on one rank (lattice, counters, outlets, the stress field, the
output fields), on 2 and 3 ranks and a 2x2 grid; a rebalanced run stopped
with a checkpoint restarts on another rank count to the same final state;
bad [run] balance keys are one clear error.

The scene exercises every per-cell array a move carries: masks, two
outlets (one refilling), the propagation stress field held for 3 steps
(balance checks every 10 steps, so most moves happen while a held field is
in use), nu_cs caps from it (nu_cs_law = "critical_state"), crushing from
the field, and all five output fields.  balance_threshold = 1 moves
whenever the best cuts differ, so the blocks follow the draining column."""
import re

import subprocess

import h5py
import numpy as np
import pytest

from .mpijobs import hgd, mpirun, read_run, write_scene

SCENE = """
[domain]
shape = [24, 16]
M = 24
cell_size = 0.1
[physics]
nu_cs = 0.55
alpha = 3.0
repose_angle = 30.0
nu_cs_law = "critical_state"
nu_cs_lambda = 1.0
nu_cs_xi = 0.7
[grains]
distribution = "bidisperse"
sizes = [0.02, 0.04]
[initial]
kind = "column"
x = [0.0, 0.45]
y = [0.0, 0.9]
nu = 0.8
[[mask]]
kind = "box"
x = [0.55, 0.7]
y = [0.3, 0.45]
[[outlet]]
x = [0.3, 0.45]
y = [0.0, 0.07]
refill = true
[[outlet]]
x = [0.85, 0.95]
y = [0.0, 0.07]
[stress]
model = "propagation"
closure = "passive"
every = 3
[crushing]
stress = "field"
sigma_ref = 20000.0
[output]
fields = ["velocity", "flux", "swap_rate", "shear_rate", "stress"]
[run]
steps = 140
snapshot_every = 70
seed = 31
plots = false
progress = false
balance = "dynamic"
balance_every = 10
balance_threshold = 1.0
"""

BALANCE_LINE = re.compile(r"balance dynamic: (\d+) move\(s\).*cuts x \[([\d, ]+)\] y \[([\d, ]+)\]")


def every_dataset(folder):
    out = {}
    with h5py.File(folder / "snapshots.h5", "r") as f:
        f.visititems(lambda name, obj: out.__setitem__(name, obj[()]) if isinstance(obj, h5py.Dataset) else None)
    return out


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The scene on one rank with equal blocks: (scene path, output folder)."""
    tmp = tmp_path_factory.mktemp("balance")
    scene = write_scene(tmp / "scene.toml", SCENE)
    out = tmp / "reference"
    r = mpirun(1, hgd("run", scene, "--output", out, "--set", "run.balance=\"off\""))
    assert r.returncode == 0, r.stderr[-3000:]
    return scene, out


def test_moving_blocks_mid_run_keeps_every_dataset_byte_identical(reference, tmp_path):
    scene, ref_out = reference
    ref = every_dataset(ref_out)
    assert {"lattice", "outlets/grains", "stress_sigma_yy", "velocity", "flux", "broken"} <= set(ref)
    assert not np.array_equal(ref["lattice"][0], ref["lattice"][-1])
    assert ref["outflow"][-1] > 0 and ref["broken"][-1] > 0
    for ranks, grid in ((2, None), (3, None), (4, "2x2")):
        out = tmp_path / f"out_{ranks}_{grid}"
        r = mpirun(ranks, hgd("run", scene, "--output", out) + (["--grid", grid] if grid else []))
        assert r.returncode == 0, r.stderr[-3000:]
        line = BALANCE_LINE.search(r.stdout)
        assert line, r.stdout[-2000:]
        # One move from the initial lattice, and more while running.
        assert int(line.group(1)) >= 2, line.group(0)
        cuts_x = [int(c) for c in line.group(2).split(",")]
        px = 2 if grid else ranks
        assert len(cuts_x) == px + 1
        res = every_dataset(out)
        assert set(res) == set(ref)
        for name in ref:
            assert res[name].tobytes() == ref[name].tobytes(), f"{name} differs on {ranks} ranks {grid or ''}"


def test_a_rebalanced_run_restarts_on_another_rank_count(reference, tmp_path):
    scene, ref_out = reference
    out = tmp_path / "out"
    # A checkpoint does not hold the stress field: a restart computes it
    # afresh, which matches an unbroken run at a multiple of [stress] every (3).
    r = mpirun(2, hgd("run", scene, "--output", out, "--stop-after", "60"))
    assert r.returncode == 3, r.stderr[-3000:]
    r = mpirun(3, hgd("run", scene, "--output", out, "--restart", out / "checkpoints"))
    assert r.returncode == 0, r.stderr[-3000:]
    assert "at step 60" in r.stdout and int(BALANCE_LINE.search(r.stdout).group(1)) >= 2
    ref, res = read_run(ref_out), read_run(out)
    for name in ("lattice", "step", "grains", "outflow", "broken"):
        assert res[name][-1].tobytes() == ref[name][-1].tobytes(), f"{name} differs after the restart"


@pytest.mark.parametrize("setting, words", [
    ('run.balance="sometimes"', ['[run] balance', '"off", "static", "dynamic"']),
    ("run.balance_threshold=0.5", ["[run] balance_threshold = 0.5", "[1, 100]"]),
    ("run.balance_every=0", ["[run] balance_every = 0", "[1, "]),
])
def test_bad_balance_keys_are_one_clear_error(reference, tmp_path, setting, words):
    scene, _ = reference
    if setting.startswith("run.balance_threshold"):       # on two ranks: no rank hangs
        r = mpirun(2, hgd("run", scene, "--output", tmp_path / "o", "--set", setting), timeout=120)
    else:
        r = subprocess.run(hgd("check", scene, "--set", setting), capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr[-2000:]
    errors = [line for line in r.stderr.splitlines() if line.startswith("hgd-mpi: error:")]
    assert errors and all(w in errors[0] for w in words), r.stderr[-2000:]
