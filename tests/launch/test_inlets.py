"""Inlets under mpirun: the three placement modes, a schedule, a mask and a
refilling outlet give byte-identical lattices and /inlets tables on 1, 2
and 3 ranks and the 2x2 grid; the grain balance initial + in - out +
refilled = inside holds exactly at every snapshot; a run stopped mid-fill
(with grains waiting to enter) and restarted on another rank count ends
bit for bit where the uninterrupted run ends; a feed that overflows its
cells stops with one clear message, exit status 2 and a checkpoint."""
import h5py
import numpy as np
import pytest

from .mpijobs import hgd, mpirun, read_run_and_groups, run_on_grids, write_scene

SCENE = """
[domain]
shape = [20, 16]
M = 16
[physics]
nu_cs = 0.6
alpha = 2.0
[grains]
distribution = "bidisperse"
sizes = [0.001, 0.002]
fractions = [0.5, 0.5]
[initial]
kind = "column"
x = [0.0, 1.0]
y = [0.0, 0.25]
nu = 1.0
[[mask]]
kind = "box"
x = [0.6, 0.75]
y = [0.5, 0.6]
[[mask]]
kind = "box"
x = [0.0, 0.1]
y = [0.9, 1.0]
[[inlet]]
mode = "region"
x = [0.0, 0.5]
y = [0.1, 0.5]
mass_rate = 0.2
grains = { distribution = "lognormal", s_min = 0.0008, s_max = 0.003, median = 0.0015, sigma = 0.4 }
[[inlet]]
mode = "charge"
x = [0.3, 1.0]
y = [0.0, 0.9]
centre = 0.7
width = 0.1
mass_rate = 0.1
schedule = [0.0, 0.15, 0.35]
states = ["open", "closed", "open"]
[[inlet]]
mode = "pour"
x = [0.05, 0.3]
mass_rate = 0.03
[[outlet]]
x = [0.8, 1.0]
y = [0.0, 0.1]
opening = 0.5
refill = true
[[outlet]]
x = [0.4, 0.6]
y = [0.0, 0.1]
schedule = [0.3]
states = ["open"]
[run]
steps = 300
snapshot_every = 60
seed = 4242
plots = false
progress = false
"""

read = read_run_and_groups          # read_run's datasets and every dataset of /inlets and /outlets


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """One rank (with plots) and the 2x2 grid run the whole scene; 2 ranks
    run it to step 150 (stopped there with grains waiting to enter, a
    checkpoint) and 3 ranks restart from that checkpoint to the end, in the
    same folder."""
    tmp = tmp_path_factory.mktemp("inlets")
    scene = write_scene(tmp / "inlets.toml", SCENE)
    done = {"n1": run_on_grids(scene, tmp, [(1, None)], read=read, args=("--set", "run.plots=true"))[(1, None)],
            "g2x2": run_on_grids(scene, tmp, [(4, "2x2")], read=read)[(4, "2x2")]}
    done["plots"] = sorted(p.name for p in (tmp / "out_1_None" / "plots").glob("*.png"))
    out = tmp / "n2_then_n3"
    r = mpirun(2, hgd("run", scene, "--output", out, "--stop-after", "150"))
    assert r.returncode == 3, r.stderr[-3000:]
    done["n2"] = read(out)
    with h5py.File(next((out / "checkpoints").glob("checkpoint_*.h5")), "r") as f:
        done["waiting_at_stop"] = f["state/inlet/waiting"].shape[0]
    r = mpirun(3, hgd("run", scene, "--output", out, "--restart", out / "checkpoints"))
    assert r.returncode == 0, r.stderr[-3000:]
    done["n2_then_n3"] = read(out)
    return done


def test_inlets_are_byte_identical_on_any_rank_count_and_grid(runs):
    reference = runs["n1"]
    assert reference["inlets/grains"].sum() > 500           # all three inlets delivered
    assert (reference["inlets/grains"].sum(axis=(0, 2)) > 0).all()
    assert reference["inlets/waiting"].sum() > 0             # the region inlet's full cells made grains wait
    for name in ("g2x2", "n2", "n2_then_n3"):
        other = runs[name]
        n = other["step"].shape[0]                           # n2: the snapshots up to its stop
        assert n == (reference["step"].shape[0] if name != "n2" else 3), (name, n)   # steps 0, 60, 120
        for key, value in reference.items():
            assert value.dtype == other[key].dtype and np.array_equal(value[:n], other[key], equal_nan=True), \
                (name, key)


def test_the_grain_balance_is_exact_at_every_snapshot(runs):
    d = runs["n1"]
    inflow = np.cumsum(d["inlets/grains"].sum(axis=(1, 2)))
    outflow = np.cumsum(d["outlets/grains"].sum(axis=(1, 2)))
    refilled = np.cumsum(d["outlets/refilled"].sum(axis=1))
    initial = d["grains"][0]
    assert inflow[-1] > 0 and outflow[-1] > 0 and refilled[-1] > 0
    assert np.array_equal(d["grains"], initial + inflow - outflow + refilled)
    # The lattice holds what the counters say, and the outflow counter agrees.
    assert np.array_equal((d["lattice"] != 0).sum(axis=(1, 2, 3, 4)), d["grains"])
    assert np.array_equal(d["outflow"], outflow)
    assert "inflow.png" in runs["plots"] and "outflow.png" in runs["plots"]
    # The charge inlet is closed from 0.15 s to 0.35 s (snapshots 2 and 3 at
    # 0.21 and 0.31 s): it makes nothing then, and again after.
    made = d["inlets/made"][:, 1]
    assert made[3] == made[2] > made[1] > 0 and made[-1] > made[3]


def test_restart_mid_fill_on_another_rank_count_continues_bit_for_bit(runs):
    # Compared above (n2_then_n3 against n1, every dataset); here: the stop
    # fell where grains were waiting, so their list crossed the restart.
    assert runs["waiting_at_stop"] > 0, "no grain was waiting at the stop: the restart test lost its point"
    assert runs["n2_then_n3"]["step"][-1] == 300


def test_a_feed_that_overflows_stops_with_a_checkpoint(tmp_path):
    text = """
[domain]
shape = [8, 10]
M = 10
[initial]
nu = 0.0
[[inlet]]
mode = "pour"
x = [0.5, 0.6]
mass_rate = 0.2
[run]
steps = 400
plots = false
progress = false
"""
    scene = write_scene(tmp_path / "flood.toml", text)
    r = mpirun(2, hgd("run", scene, "--output", tmp_path / "out"), timeout=120)
    errors = [line for line in r.stderr.splitlines() if line.startswith("hgd-mpi: error:")]
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    assert len(errors) == 1 and "Traceback" not in r.stderr, r.stderr
    assert "[[inlet]] table 1 overflowed in step" in errors[0] and "mass_rate" in errors[0], errors[0]
    assert "checkpoint written to" in errors[0]
    assert list((tmp_path / "out" / "checkpoints").glob("checkpoint_*.h5"))


def test_the_silo_filling_scene_reports_heap_segregation_and_outflow_grading(tmp_path):
    """The shipped scene at 21 x 24 cells, a 14 s pour and a discharge from
    15 s (measured at this size: angles 32.6 and 32.5 deg, fines 0.50 near
    the pour against 0.32 at the walls, outflow 0.535 fines against a feed
    of 0.473)."""
    import json
    from hgd_mpi.scenes import find_scene
    text = find_scene("silo_filling").read_text()
    for old, new in (("shape = [31, 50]", "shape = [21, 24]"), ("schedule = [0.0, 120.0]", "schedule = [0.0, 14.0]"),
                     ("schedule = [130.0]", "schedule = [15.0]"), ("steps = 70000", "steps = 9000"),
                     ("snapshot_every = 250", "snapshot_every = 150"), ("mass_rate = 0.007", "mass_rate = 0.012"),
                     ("y = [0.0, 0.02]", "y = [0.0, 0.04]")):
        assert old in text, old
        text = text.replace(old, new)
    scene = write_scene(tmp_path / "silo_filling.toml", text)
    r = mpirun(1, hgd("run", scene, "--output", tmp_path / "out", "--no-plots"), timeout=240)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "silo_filling report" in r.stdout and "exact at every snapshot" in r.stdout, r.stdout[-2000:]
    report = json.loads((tmp_path / "out" / "plots" / "report.json").read_text())
    assert report["balance_exact"] and report["grains_delivered"] > 1000 and report["discharged_grains"] > 500
    for side in ("left", "right"):
        assert abs(report[f"heap_angle_{side}_deg"] - 30.0) < 6.0, report
    assert report["surface_fines_near_pour"] > report["surface_fines_far"] + 0.1, report
    assert report["outflow_fines_overall"] > report["feed_fines_delivered"], report   # the corner heaps keep coarse grains
    assert (tmp_path / "out" / "plots" / "silo_filling.png").stat().st_size > 10000
