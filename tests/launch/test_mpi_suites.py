"""Run the collective tests of tests/mpi under mpirun on 2, 3 and 4 ranks."""
import sys

import pytest

from .mpijobs import REPO, mpirun


@pytest.mark.parametrize("ranks", [2, 3, 4])
def test_collective_suite(ranks):
    result = mpirun(ranks, [sys.executable, "-m", "pytest", "--with-mpi", "-q", "-p", "no:cacheprovider",
                            "--color=no", str(REPO / "tests" / "mpi")], timeout=300, cwd=REPO)
    assert result.returncode == 0, result.stdout[-6000:] + result.stderr[-3000:]
    assert " passed" in result.stdout and " failed" not in result.stdout
