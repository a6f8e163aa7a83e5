"""Sweeps on one process: parsing of value lists and seeds, the members
a plan makes, bad input (one SceneError naming the key), the ensemble's
mean and standard error for known figures, and the folder rules of a
rerun (a different sweep is refused; --retry-failed).  The MPI side is
tests/launch/test_sweep.py."""
import csv
import json
import math

import pytest
from mpi4py import MPI

from hgd_mpi import SceneError, load_scene
from hgd_mpi.cli import main
from hgd_mpi.sweep import ensemble, parse_seeds, plan_sweep, run_sweep, split_values

BED = {"domain": {"shape": [12, 8], "M": 10},
       "physics": {"repose_angle": 30.0},
       "initial": {"kind": "column", "x": [0.0, 0.5], "nu": 0.8},
       "run": {"steps": 20, "snapshot_every": 10, "seed": 4, "plots": False, "progress": False}}


def test_value_lists_and_seeds():
    assert split_values("20, 30,45") == ["20", "30", "45"]
    assert split_values('[1e-3, 2e-3],[1e-3,3e-3], "a,b"') == ["[1e-3, 2e-3]", "[1e-3,3e-3]", '"a,b"']
    assert parse_seeds("1-4") == [1, 2, 3, 4]
    assert parse_seeds("7, 1-2,10") == [7, 1, 2, 10]
    assert parse_seeds("3") == [3]


def test_members_are_the_product_of_values_and_seeds(tmp_path):
    plan = plan_sweep(BED, ["physics.repose_angle=20,45", "grains.sizes=[1e-3,2e-3],[1e-3,4e-3]",
                            "grains.distribution=\"bidisperse\""], "1-3", output=tmp_path)
    assert len(plan.members) == 2 * 2 * 1 * 3
    m = plan.members[4]                          # seeds innermost
    assert (m.values["physics.repose_angle"], m.values["grains.sizes"], m.seed) == (20, [1e-3, 4e-3], 2)
    # (distribution has one value: a change to every member, not in the name)
    assert m.folder.name == "member_0004_repose_angle=20_sizes=1e-3_4e-3_seed=2"
    assert m.scene.data["grains"]["distribution"] == "bidisperse"
    assert m.scene.data["physics"]["repose_angle"] == 20.0 and m.scene.seed == 2
    assert m.scene.data["run"]["output"] == str(tmp_path / m.folder.name)
    assert "sweep" not in m.scene.raw                       # a member is a plain scene
    # No seeds: the scene's own; no --set: one member.
    plan = plan_sweep(BED, output=tmp_path)
    assert [(p.folder.name, p.seed) for p in plan.members] == [("member_0000_seed=4", 4)]


def test_the_sweep_section_and_the_command_line_that_overrides_it(tmp_path):
    scene = dict(BED, sweep={"set": ["physics.repose_angle=20,30", "physics.alpha=1.0,2.0"], "seeds": "5-6",
                             "ranks_per_member": 2, "output": str(tmp_path / "from_scene")})
    plan = plan_sweep(scene, world_size=4)
    assert (len(plan.members), plan.ranks_per_member, plan.output) == (8, 2, tmp_path / "from_scene")
    plan = plan_sweep(scene, ["physics.repose_angle=40"], "1", 1, tmp_path / "cli", world_size=4)
    assert [m.folder.name for m in plan.members] == ["member_0000_alpha=1.0_seed=1", "member_0001_alpha=2.0_seed=1"]
    assert [m.scene.data["physics"]["repose_angle"] for m in plan.members] == [40.0, 40.0]
    with pytest.raises(SceneError, match=r"\[sweep\] ranks_per_member = 2 does not divide the 3 ranks"):
        plan_sweep(scene, world_size=3)
    with pytest.raises(SceneError, match=r"\[sweep\] set = \[3\]: expected a list of"):
        load_scene(dict(BED, sweep={"set": [3]}))


BAD = {
    "unknown key": (["physics.repose=20,30"], None, r"unknown key 'repose'; valid keys: .*repose_angle"),
    "unknown section": (["fysics.alpha=1"], None, r"unknown section \[fysics\]"),
    "a value the key rejects": (["physics.repose_angle=20,95"], None,
                                r"--set physics.repose_angle=95: .*repose_angle = 95: outside the valid "
                                r"range \[0, 90\)"),
    "a value of the wrong type": (["physics.repose_angle=20,steep"], None,
                                  r"repose_angle = 'steep': expected a number"),
    "an empty value": (["physics.repose_angle=20,,30"], None, "an empty value"),
    "no values": (["physics.repose_angle"], None, "expected section.key=v1,v2"),
    "a value twice": (["physics.repose_angle=20,20"], None, "listed twice"),
    "the seed swept by --set": (["run.seed=1,2"], None, "give the seeds with --seeds"),
    "the output swept by --set": (["run.output=a,b"], None, "its own folder"),
    "empty seed range": ([], "8-1", r"--seeds '8-1': the range 8-1 is empty"),
    "seeds that are not numbers": ([], "one-two", "expected seed numbers and ranges"),
    "a seed twice": ([], "1-3,2", "a seed is listed twice"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_input_is_one_scene_error(case):
    sets, seeds, message = BAD[case]
    with pytest.raises(SceneError, match=message):
        plan_sweep(BED, sets, seeds)


def test_bad_input_on_the_command_line_is_one_error_line_and_exit_2(tmp_path, capsys):
    scene = tmp_path / "bed.toml"
    scene.write_text("[domain]\nshape = [12, 8]\nM = 10\n")
    assert main(["sweep", str(scene), "--seeds", "5-2", "--output", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["hgd-mpi: error: --seeds '5-2': the range 5-2 is empty (write low-high with low <= high)"]
    assert not (tmp_path / "out").exists()


def test_ensemble_mean_and_standard_error_of_known_figures():
    rows = [{"a": "1", "status": "done", "x": 1.0, "y": 10.0, "_figures": ["x", "y"]},
            {"a": "1", "status": "done", "x": 2.0, "y": 10.0, "_figures": ["x", "y"]},
            {"a": "1", "status": "done", "x": 3.0, "_figures": ["x"]},
            {"a": "1", "status": "done", "x": 6.0, "_figures": ["x"]},
            {"a": "1", "status": "failed", "_figures": []},
            {"a": "2", "status": "done", "x": 5.0, "y": math.nan, "_figures": ["x", "y"]}]
    one, two = ensemble(rows, ["a"])
    assert (one["members"], one["done"], one["failed"]) == (5, 4, 1)
    assert one["x mean"] == 3.0
    # sample variance of 1, 2, 3, 6: (4 + 1 + 0 + 9) / 3; se = sqrt(14/3) / 2
    assert one["x se"] == pytest.approx(math.sqrt(14 / 3) / 2, rel=1e-15)
    assert (one["y mean"], one["y se"]) == (10.0, 0.0)        # only the members that have y
    assert two["x mean"] == 5.0 and math.isnan(two["x se"])   # one member: no error bar
    assert math.isnan(two["y mean"])                          # a nan figure is left out


def test_a_rerun_refuses_another_sweep_and_retries_failed_members(tmp_path):
    out = tmp_path / "sw"
    # A valid shape whose lattice this machine cannot hold: the member fails
    # at run time (the memory check), the other runs.
    plan = plan_sweep(BED, ["domain.shape=[12,8],[400000,100000]"], output=out)
    rows = run_sweep(plan, MPI.COMM_SELF, log=lambda line: None)
    assert [r["status"] for r in rows] == ["done", "failed"]
    assert rows[1]["error"].startswith("NotEnoughMemory: ")
    with open(out / "summary.csv") as f:
        table = list(csv.DictReader(f))
    assert table[1]["status"] == "failed" and "NotEnoughMemory" in table[1]["error"]
    marker = out / plan.members[0].folder.name / "member.json"
    written = marker.stat().st_mtime_ns
    lines = []
    run_sweep(plan, MPI.COMM_SELF, log=lines.append, retry_failed=True)
    assert "1 to run, 1 finished before" in lines[0]
    assert marker.stat().st_mtime_ns == written
    assert json.loads((out / plan.members[1].folder.name / "member.json").read_text())["status"] == "failed"
    # A member stopped mid-run without checkpoints (no marker, its output
    # left behind) runs again from the start, over its old output.
    import h5py
    import numpy as np
    first = out / plan.members[0].folder.name
    with h5py.File(first / "snapshots.h5") as f:
        before = f["lattice"][:]
    marker.unlink()
    lines = []
    run_sweep(plan, MPI.COMM_SELF, log=lines.append)
    assert f"hgd-mpi: sweep: {first.name} started (restarting)" in lines
    assert "replacing the previous run" in (first / "log.txt").read_text()
    with h5py.File(first / "snapshots.h5") as f:
        assert np.array_equal(f["lattice"][:], before)
    assert json.loads(marker.read_text())["status"] == "done"
    other = plan_sweep(BED, ["domain.M=10,12"], output=out)
    from hgd_mpi.outputs import OutputError
    with pytest.raises(OutputError, match="holds a different sweep"):
        run_sweep(other, MPI.COMM_SELF, log=lambda line: None)
