"""choose_cuts (hgd_mpi/decomposition/balance.py): equal shares of the work,
at least one slab a block, and the uniform cuts for uniform work."""
import numpy as np
import pytest

from hgd_mpi.decomposition.balance import choose_cuts
from hgd_mpi.decomposition.cartesian import uniform_cuts


def shares(work, cuts):
    return [int(np.sum(work[a:b])) for a, b in zip(cuts, cuts[1:])]


def test_uniform_work_gives_equal_blocks():
    for n, p in ((10, 2), (100, 3), (7, 7), (50, 4)):
        cuts = choose_cuts(np.ones(n, dtype=np.int64), p)
        assert max(shares(np.ones(n), cuts)) - min(shares(np.ones(n), cuts)) <= 1
        assert cuts[0] == 0 and cuts[-1] == n and len(cuts) == p + 1
    assert choose_cuts(np.ones(10, dtype=np.int64), 2) == uniform_cuts(10, 2)


def test_a_heavy_quarter_gets_its_own_rank():
    # The collapse: a column on a quarter of the width costs 32 times an empty slab.
    work = np.array([32] * 25 + [1] * 75, dtype=np.int64)
    cuts = choose_cuts(work, 2)
    assert 10 <= cuts[1] <= 15
    s = shares(work, cuts)
    assert max(s) / np.mean(s) < 1.05


def test_every_block_keeps_a_slab_even_without_work():
    work = np.zeros(6, dtype=np.int64)
    work[0] = 100
    cuts = choose_cuts(work, 4)
    assert all(b > a for a, b in zip(cuts, cuts[1:])) and cuts[-1] == 6
    with pytest.raises(ValueError):
        choose_cuts(work, 7)
