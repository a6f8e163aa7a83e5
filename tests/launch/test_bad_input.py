"""Bad input under mpirun -n 2: one clear message from rank 0 naming the
key and the valid range, exit status 2, and no rank left running (every
job has a timeout; a hang fails the test)."""
import pytest

from .mpijobs import hgd, mpirun, write_scene

GOOD = """
[domain]
shape = [10, 8]
M = 10
[run]
steps = 5
plots = false
progress = false
"""


def run_bad(tmp_path, text, *extra):
    scene = write_scene(tmp_path / "bad.toml", text)
    r = mpirun(2, hgd("run", scene, "--output", tmp_path / "out", *extra), timeout=120)
    errors = [line for line in r.stderr.splitlines() if line.startswith("hgd-mpi: error:")]
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    assert len(errors) == 1, r.stderr          # one message, from rank 0 only
    assert "Traceback" not in r.stderr
    return errors[0]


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
def test_bad_scene(case, tmp_path):
    text, words = CASES[case]
    message = run_bad(tmp_path, text)
    for w in words:
        assert w in message, message


def test_grid_that_does_not_fit(tmp_path):
    message = run_bad(tmp_path, GOOD, "--grid", "3x1")
    assert "needs 3 ranks" in message


def test_unwritable_output_folder(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    scene = write_scene(tmp_path / "ok.toml", GOOD)
    r = mpirun(2, hgd("run", scene, "--output", blocker / "out"), timeout=120)
    errors = [line for line in r.stderr.splitlines() if line.startswith("hgd-mpi: error:")]
    assert r.returncode == 2 and len(errors) == 1, r.stderr
    assert "output" in errors[0] and "cannot be written" in errors[0]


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
def test_bad_mask_or_outlet(case, tmp_path):
    import numpy as np
    (tmp_path / "garbage.png").write_bytes(b"this is not a picture")
    np.save(tmp_path / "small.npy", np.zeros((4, 10)))
    text, words = MASK_CASES[case]
    message = run_bad(tmp_path, text)
    for w in words:
        assert w in message, message
