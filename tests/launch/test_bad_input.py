"""Bad input under mpirun -n 2: one clear message from rank 0 naming the
key and the valid range, exit status 2, and no rank left running (every
job has a timeout; a hang fails the test).  The bad scenes run one after
the other in one job (mpijobs.run_commands_in_one_job: the command line's
own code, hgd_mpi.cli.main, on every rank); the unwritable output folder
is a job of its own, `hgd-mpi` as a user starts it."""
import numpy as np
import pytest

from .mpijobs import hgd, mpirun, one_error, run_commands_in_one_job, write_scene

GOOD = """
[domain]
shape = [10, 8]
M = 10
[run]
steps = 5
plots = false
progress = false
"""


CASES = {
    "unknown key": (GOOD + "[physics]\nnu_critical = 0.5\n", ["nu_critical", "valid keys", "nu_cs"]),
    "negative size": (GOOD + "[grains]\nsize = -0.001\n", ["size", "(0, 1000]"]),
    "nu_cs above 1": (GOOD + "[physics]\nnu_cs = 1.2\n", ["nu_cs", "(0, 1]"]),
    "nu_cs zero": (GOOD + "[physics]\nnu_cs = 0.0\n", ["nu_cs", "(0, 1]"]),
    "dt needs P > 1": (GOOD + "[physics]\ndt = 0.5\n", ["dt", "> 1", "largest valid dt"]),
    "more ranks than columns": (GOOD.replace("[10, 8]", "[1, 1]"), ["more ranks than columns"]),
    "not TOML": ("[domain\nshape = [", ["not valid TOML"]),
}


@pytest.mark.parametrize("case", list(CASES))
def test_bad_scene(case, bad_runs):
    message = one_error(bad_runs[case])
    for w in CASES[case][1]:
        assert w in message, message


def test_grid_that_does_not_fit(bad_runs):
    assert "needs 3 ranks" in one_error(bad_runs["grid 3x1"])


def test_unwritable_output_folder(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    scene = write_scene(tmp_path / "ok.toml", GOOD)
    message = one_error(mpirun(2, hgd("run", scene, "--output", blocker / "out"), timeout=120))
    assert "output" in message and "cannot be written" in message


# Masks and outlets ([[mask]], [[outlet]]): one clear error each.
OUTLET = "[[outlet]]\nx = [0.4, 0.6]\ny = [0.0, 0.2]\n"
MASK_CASES = {
    "mask covers the outlet": (GOOD + OUTLET + "[[mask]]\nkind = \"box\"\nx = [0.3, 0.7]\ny = [0.0, 0.3]\n",
                               ["[[outlet]] table 1", "every cell of the outlet is masked"]),
    "mask covers the inlet": (GOOD + "[[inlet]]\nmode = \"region\"\nx = [0.4, 0.6]\ny = [0.0, 0.2]\nmass_rate = 0.1\n"
                              "[[mask]]\nkind = \"box\"\nx = [0.3, 0.7]\ny = [0.0, 0.3]\n",
                              ["[[inlet]] table 1", "every cell of the inlet is masked"]),
    "mask covers every cell": (GOOD + "[[mask]]\nkind = \"box\"\nx = [0.0, 1.0]\ny = [0.0, 1.0]\n",
                               ["[[mask]]", "cover every cell"]),
    "polygon intersects itself": (GOOD + "[[mask]]\nkind = \"polygon\"\n"
                                  "vertices = [[0.1, 0.1], [0.9, 0.9], [0.9, 0.1], [0.1, 0.9]]\n",
                                  ["[[mask]] table 1", "vertices", "intersects itself"]),
    "polygon outside the domain": (GOOD + "[[mask]]\nkind = \"polygon\"\n"
                                   "vertices = [[0.1, 0.1], [1.2, 0.2], [0.5, 0.9]]\n",
                                   ["[[mask]] table 1", "vertices", "[0, 1]"]),
    "opening above 1": (GOOD + "[[outlet]]\nx = [0.4, 0.6]\ny = [0.0, 0.2]\nopening = 1.5\n",
                        ["[[outlet]] table 1", "opening", "[0, 1]"]),
    "opening below 0": (GOOD + "[[outlet]]\nx = [0.4, 0.6]\ny = [0.0, 0.2]\nopening = -0.1\n",
                        ["opening", "[0, 1]"]),
    "schedule not ascending": (GOOD + OUTLET + "schedule = [0.0, 2.0, 1.0]\nstates = [\"open\", \"closed\", \"open\"]\n",
                               ["schedule", "ascending"]),
    "image missing": (GOOD + "[[mask]]\nkind = \"image\"\nfile = \"no_such_mask.png\"\n",
                      ["[[mask]] table 1", "no_such_mask.png", "no such file"]),
    "image unreadable": (GOOD + "[[mask]]\nkind = \"image\"\nfile = \"garbage.png\"\n",
                         ["garbage.png", "cannot be read"]),
    "image the wrong size": (GOOD + "[[mask]]\nkind = \"image\"\nfile = \"small.npy\"\n",
                             ["small.npy", "(ny, nx) = (8, 10)", "no resampling"]),
}


@pytest.mark.parametrize("case", list(MASK_CASES))
def test_bad_mask_or_outlet(case, bad_runs):
    message = one_error(bad_runs[case])
    for w in MASK_CASES[case][1]:
        assert w in message, message


@pytest.fixture(scope="module")
def bad_runs(tmp_path_factory):
    """Every bad scene of this file, each in a folder of its own (with the
    mask files the image cases name), run in one job on 2 ranks."""
    folder = tmp_path_factory.mktemp("bad_input")
    commands = {}
    for i, (case, (text, _)) in enumerate({**CASES, "grid 3x1": (GOOD, None), **MASK_CASES}.items()):
        case_folder = folder / f"case{i}"
        case_folder.mkdir()
        (case_folder / "garbage.png").write_bytes(b"this is not a picture")
        np.save(case_folder / "small.npy", np.zeros((4, 10)))
        scene = write_scene(case_folder / "bad.toml", text)
        commands[case] = ["run", scene, "--output", case_folder / "out"] + (["--grid", "3x1"] if case == "grid 3x1" else [])
    return run_commands_in_one_job(2, commands, folder / "job")
