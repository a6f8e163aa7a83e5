"""Pressure-dependent nu_cs ([physics] nu_cs_law = "critical_state") under
real mpirun jobs of `hgd-mpi run`: byte-identical output on 1, 2 and 3
ranks and a 2x2 grid (each cell's cap comes from its own pressure, and a
pair straddling a block boundary reads its owner's cap from the halo), in
2-D with both stability models and in a 1-D column; the law without
[stress] is one clear error on two ranks."""
import numpy as np
import pytest

from .mpijobs import hgd, mpirun, run_on_grids, write_scene

RUN = """
[run]
steps = 240
snapshot_every = 80
seed = 47
plots = false
progress = false
"""

# 10 cm cells: the bed's pressures reach tens of kPa, and lambda = 1 lifts
# the deep cells' caps well above ceil(nu_cs M) (14 of 24).
DRAINING = """
[domain]
shape = [18, 16]
M = 24
cell_size = 0.1
[physics]
nu_cs = 0.55
alpha = 3.0
repose_angle = 30.0
stability = "%s"
nu_cs_law = "%s"
nu_cs_lambda = 1.0
nu_cs_xi = 0.7
[grains]
distribution = "bidisperse"
sizes = [0.02, 0.04]
[initial]
kind = "column"
x = [0.0, 0.7]
y = [0.0, 0.9]
nu = 0.8
[outlet]
x = [0.75, 0.9]
y = [0.0, 0.07]
[stress]
model = "propagation"
closure = "passive"
every = 2
"""


def run_all(tmp_path, text, runs):
    return run_on_grids(write_scene(tmp_path / "scene.toml", text), tmp_path, runs)


@pytest.mark.parametrize("stability", ["surface", "gradient"])
def test_the_critical_state_law_is_rank_invariant(stability, tmp_path):
    results = run_all(tmp_path, DRAINING % (stability, "critical_state") + RUN,
                      [(1, None), (2, None), (3, None), (4, "2x2")])
    ref = results[(1, None)]
    assert not np.array_equal(ref["lattice"][0], ref["lattice"][-1])
    assert ref["outflow"][-1] > 0
    for key, res in results.items():
        for field in ("lattice", "step", "grains", "outflow"):
            assert res[field].tobytes() == ref[field].tobytes(), f"{field} differs for {key}"
    # The law changes the run (or the comparison would not test it): with
    # the constant cap (14) no cell ever holds more than the fill put there,
    # with the law deep cells fill beyond it.
    (tmp_path / "constant").mkdir()
    constant = run_all(tmp_path / "constant", DRAINING % (stability, "constant") + RUN, [(1, None)])[(1, None)]
    assert not np.array_equal(constant["lattice"][-1], ref["lattice"][-1])
    fill = np.count_nonzero(ref["lattice"][0], axis=-1).max()
    assert np.count_nonzero(constant["lattice"][-1], axis=-1).max() <= fill
    assert np.count_nonzero(ref["lattice"][-1], axis=-1).max() > fill


def test_the_law_in_a_1d_column_is_rank_invariant(tmp_path):
    text = """
[domain]
shape = [41]
M = 60
cell_size = 0.1
[physics]
nu_cs = 0.5
nu_cs_law = "critical_state"
nu_cs_lambda = 0.8
[initial]
kind = "column"
y = [0.1, 0.9]
nu = 0.5
[stress]
model = "lithostatic"
"""
    results = run_all(tmp_path, text + RUN, [(1, None), (2, None), (3, None)])
    ref = results[(1, None)]
    counts = np.count_nonzero(ref["lattice"][-1], axis=-1).ravel()
    assert counts.max() > 30                       # compacted beyond ceil(0.5 * 60) at the bottom
    for key, res in results.items():
        assert res["lattice"].tobytes() == ref["lattice"].tobytes(), f"lattice differs for {key}"
        assert res["grains"].tobytes() == ref["grains"].tobytes()


def test_the_law_without_stress_is_one_clear_error(tmp_path):
    scene = write_scene(tmp_path / "bad.toml", "[domain]\nshape = [10, 8]\nM = 10\n[physics]\n"
                        "nu_cs_law = \"critical_state\"\n" + RUN)
    r = mpirun(2, hgd("run", scene, "--output", tmp_path / "out"), timeout=120)
    errors = [line for line in r.stderr.splitlines() if line.startswith("hgd-mpi: error:")]
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    assert len(errors) == 1 and "Traceback" not in r.stderr, r.stderr
    assert "[physics] nu_cs_law = \"critical_state\"" in errors[0] and "[stress]" in errors[0], errors[0]


def test_a_law_parameter_out_of_range_is_one_clear_error(tmp_path):
    scene = write_scene(tmp_path / "bad.toml", "[domain]\nshape = [10, 8]\nM = 10\n[stress]\n[physics]\n"
                        "nu_cs_law = \"critical_state\"\nnu_cs_xi = 1.5\n" + RUN)
    r = mpirun(2, hgd("run", scene, "--output", tmp_path / "out"), timeout=120)
    errors = [line for line in r.stderr.splitlines() if line.startswith("hgd-mpi: error:")]
    assert r.returncode == 2 and len(errors) == 1, r.stderr
    assert "[physics] nu_cs_xi = 1.5" in errors[0] and "(0, 1]" in errors[0], errors[0]
