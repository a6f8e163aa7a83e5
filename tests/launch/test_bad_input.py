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
