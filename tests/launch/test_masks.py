"""Masks and outlets under mpirun: no grain is ever inside a mask (masks
that straddle rank boundaries, on 1, 2, 3 ranks and a 2x2 grid), the runs
are byte-identical on any decomposition (masks, an outlet with an opening
below 1, a schedule, refill), grains in the domain plus grains waiting to
go back stay constant exactly with refill, and the outflow recorded by
outlet and size class adds up to the total outflow."""
import h5py
import numpy as np
import pytest

from hgd_mpi.config import load_scene
from hgd_mpi.masks import global_wall

from .mpijobs import hgd, mpirun, read_run, run_on_grids, write_scene

# Masks on the rank boundaries: the box spans x = 10..13 of 24 columns
# (the 2x2 and 2-rank grids cut at x = 12) and rows 9..12 of 20 (cut at
# y = 10 and, for 3 ranks, 7 and 14); the polygon crosses both cuts too.
# Segregation and crushing run as well: masked cells hold no grain, so
# they need no mask test of their own.
BASE = """
[domain]
shape = [24, 20]
M = 24
[physics]
nu_cs = 0.55
alpha = 3.0
repose_angle = 30.0
[grains]
distribution = "bidisperse"
sizes = [0.001, 0.002]
fractions = [0.5, 0.5]
[initial]
kind = "column"
x = [0.0, 1.0]
y = [0.0, 0.8]
nu = 0.5
[kinematics]
profile = "constant"
shear_rate = 2.0
[segregation]
S = 0.0005
[crushing]
stress = "lithostatic"
sigma_ref = 5.0
strain_hazard = 0.2
min_size = 0.0004
[[mask]]
kind = "box"
x = [0.42, 0.56]
y = [0.45, 0.62]
[[mask]]
kind = "polygon"
vertices = [[0.05, 0.2], [0.45, 0.35], [0.3, 0.75]]
[[mask]]
kind = "hopper"
half_angle = 35.0
outlet_width = 0.17
transition_height = 0.3
[[outlet]]
x = [0.4, 0.6]
y = [0.0, 0.05]
opening = 0.6
refill = true
[[outlet]]
x = [0.6, 0.72]
y = [0.3, 0.4]
schedule = [0.0, 0.3, 0.6]
states = ["closed", "open", "closed"]
[run]
steps = 300
snapshot_every = 50
seed = 99
plots = false
progress = false
"""

RUNS = [(1, None), (2, None), (3, None), (4, "2x2")]


def _outlets(folder):
    with h5py.File(folder / "snapshots.h5", "r") as f:
        n = int(f.attrs["n_snapshots"])
        return {name: np.asarray(f["outlets"][name][:n]) for name in f["outlets"]}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("masks")
    scene = write_scene(tmp / "masks.toml", BASE)
    out = run_on_grids(scene, tmp, RUNS, read=lambda folder: (read_run(folder), _outlets(folder)))
    return load_scene(str(scene)), out


def test_no_grain_ever_inside_a_mask(runs):
    scene, out = runs
    wall = global_wall(scene)
    assert wall.sum() > 50 and (~wall).sum() > 150
    for key, (run, _) in out.items():
        lattice = run["lattice"][:, 0]                     # (T, ny, nx, M)
        assert lattice.shape[0] == 7
        assert not lattice[:, wall].any(), f"a grain inside a mask on {key}"
        assert lattice[:, ~wall].any()


def test_byte_identical_on_any_decomposition(runs):
    _, out = runs
    ref, ref_outlets = out[(1, None)]
    assert not np.array_equal(ref["lattice"][0], ref["lattice"][-1])
    assert ref["outflow"][-1] > 0 and ref["broken"][-1] > 0
    for key, (run, outlets) in out.items():
        for field in ("lattice", "grains", "outflow", "broken"):
            assert run[field].tobytes() == ref[field].tobytes(), f"{field} differs on {key}"
        for name, data in ref_outlets.items():
            assert np.array_equal(outlets[name], data, equal_nan=True), f"/outlets/{name} differs on {key}"


def test_refill_conserves_grains_exactly_and_bookkeeping_adds_up(runs):
    scene, out = runs
    run, outlets = out[(1, None)]
    grains = outlets["grains"]                           # (T, outlets, classes), per interval
    # Everything removed, by outlet and class, adds up to the outflow counter.
    assert np.array_equal(np.cumsum(grains.sum(axis=(1, 2))), run["outflow"])
    # Outlet 1 refills: its grains go back or wait; outlet 2 does not.
    refill_out = np.cumsum(grains[:, 0].sum(axis=1))
    other_out = np.cumsum(grains[:, 1].sum(axis=1))
    refilled = np.cumsum(outlets["refilled"][:, 0])
    assert np.array_equal(refill_out, refilled + outlets["waiting"][:, 0])
    assert refilled[-1] > 0 and other_out[-1] > 0
    assert not outlets["refilled"][:, 1].any() and not outlets["waiting"][:, 1].any()
    # In + out = constant, exactly.
    initial = run["grains"][0]
    assert np.array_equal(run["grains"] + outlets["waiting"][:, 0] + other_out, np.full_like(run["grains"], initial))
    # Mass is the grain count times the grain mass; the two sizes land in two classes.
    m = scene.data["kinematics"]["density"] * scene.data["domain"]["cell_size"] ** 3 / scene.M
    assert np.allclose(outlets["mass"], grains.sum(axis=2) * m)
    assert (grains.sum(axis=(0, 1)) > 0).sum() >= 2


def test_schedule_closes_and_opens_the_outlet(runs):
    scene, out = runs
    _, outlets = out[(1, None)]
    dt = scene.dt
    times = np.arange(outlets["grains"].shape[0]) * 50 * dt      # snapshot times
    removed = outlets["grains"][:, 1].sum(axis=1)
    # Open from t = 0.3 s to 0.6 s only: an interval that ends before 0.3 s
    # or begins after 0.6 s + one step removes nothing.
    for t in range(1, len(times)):
        if times[t] < 0.3 or times[t - 1] > 0.6 + dt:
            assert removed[t] == 0, (t, times[t])
    assert removed.sum() > 0


def test_restart_continues_outlets_bit_for_bit(runs, tmp_path):
    """Stopped at step 120 on 2 ranks (a checkpoint holds the outflow totals
    and the grains waiting to go back) and continued on 3: the same
    lattice and /outlets series as the uninterrupted run."""
    _, out = runs
    ref, ref_outlets = out[(1, None)]
    scene = write_scene(tmp_path / "masks.toml", BASE)
    folder = tmp_path / "restarted"
    assert mpirun(2, hgd("run", scene, "--output", folder, "--stop-after", "120")).returncode == 3
    r = mpirun(3, hgd("run", scene, "--output", folder, "--restart", folder / "checkpoints"))
    assert r.returncode == 0, r.stderr[-3000:]
    run, outlets = read_run(folder), _outlets(folder)
    assert run["lattice"].tobytes() == ref["lattice"].tobytes()
    assert run["outflow"].tobytes() == ref["outflow"].tobytes()
    for name, data in ref_outlets.items():
        assert np.array_equal(outlets[name], data, equal_nan=True), name
