"""Halo exchange under mpirun (pytest-mpi): every owned cell holds its
global linear index; after the exchange every halo cell must hold the index
of the cell it mirrors (wrapped on periodic axes) and wall halos stay -1.

Run as:  mpirun -n N python -m pytest --with-mpi tests/mpi
Assertions are reduced over ranks first, so a failure on one rank fails
the test on all of them instead of leaving them waiting.
"""
import itertools

import numpy as np
import pytest
from mpi4py import MPI

from hgd_mpi.decomposition import CartesianDecomposition, choose_grid, exchange_all, exchange_axis

COMM = MPI.COMM_WORLD

SHAPES = [(1, 7, 5), (1, 9, 11), (1, 13, 1), (1, 6, 8)]
PERIODIC = [(False, False, False), (False, True, False), (False, False, True), (False, True, True)]


def grids(shape):
    size = COMM.Get_size()
    out = []
    for dims in itertools.product(range(1, size + 1), repeat=2):
        if dims[0] * dims[1] == size and dims[0] <= shape[1] and dims[1] <= shape[2]:
            out.append((1,) + dims)
    return out


def all_ranks_agree(ok, message):
    bad = COMM.allgather(None if ok else message)
    failures = [m for m in bad if m]
    assert not failures, failures[0]


def filled(decomp, depth):
    arr = np.full(decomp.padded_shape + (depth,), -1, dtype=np.int64)
    nz, ny, nx = decomp.shape
    gz, gy, gx = np.meshgrid(*[np.arange(o, o + n) for o, n in zip(decomp.offset, decomp.local_shape)],
                             indexing="ij")
    gidx = (gz * ny + gy) * nx + gx
    arr[decomp.owned_slices()] = gidx[..., None] * depth + np.arange(depth)
    return arr


def expected(decomp, depth):
    """What every padded cell must hold after a full exchange."""
    exp = np.full(decomp.padded_shape + (depth,), -1, dtype=np.int64)
    nz, ny, nx = decomp.shape
    ranges = []
    for a in range(3):
        h = decomp.halo[a]
        g = np.arange(decomp.offset[a] - h, decomp.offset[a] + decomp.local_shape[a] + h)
        ranges.append(g)
    for iz, gz in enumerate(ranges[0]):
        for iy, gy in enumerate(ranges[1]):
            for ix, gx in enumerate(ranges[2]):
                g = [gz, gy, gx]
                valid = True
                for a in range(3):
                    n = decomp.shape[a]
                    if 0 <= g[a] < n:
                        continue
                    if decomp.periodic[a]:
                        g[a] %= n
                    else:
                        valid = False
                if valid:
                    exp[iz, iy, ix] = ((g[0] * ny + g[1]) * nx + g[2]) * depth + np.arange(depth)
    return exp


@pytest.mark.mpi(min_size=2)
@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("periodic", PERIODIC)
def test_every_halo_cell_holds_its_global_index(shape, periodic):
    if shape[2] == 1 and periodic[2]:
        periodic = (False, periodic[1], False)
    tested = 0
    for dims in grids(shape):
        d = CartesianDecomposition(COMM, shape, periodic, dims)
        arr = filled(d, depth=3)
        exchange_all(arr, d)
        ok = np.array_equal(arr, expected(d, 3))
        all_ranks_agree(ok, f"rank {COMM.rank}: grid {dims}, shape {shape}, periodic {periodic}: halo wrong")
        tested += 1
    all_ranks_agree(tested > 0, f"no grid fits {shape} on {COMM.size} ranks")


@pytest.mark.mpi(min_size=2)
@pytest.mark.parametrize("parity", [0, 1])
def test_sub_step_exchange_fills_exactly_the_sides_its_pairs_need(parity):
    """The engine exchanges only the sides where a pair of the sub-step
    straddles the block boundary; those halos are right, the others untouched."""
    # Blocks of 3 or 4 cells: boundaries of both parities occur in the ring.
    n = 3 * COMM.size + (3 * COMM.size) % 2
    d = CartesianDecomposition(COMM, (1, 5, n), (False, False, True), (1, 1, COMM.size))
    _, _, need_low, need_high = d.pairs(2, parity)
    arr = filled(d, 2)
    exchange_axis(arr, d, 2, need_low, need_high)
    exp = expected(d, 2)
    low_ok = np.array_equal(arr[:, :, 0], exp[:, :, 0]) if need_low else np.all(arr[:, :, 0] == -1)
    high_ok = np.array_equal(arr[:, :, -1], exp[:, :, -1]) if need_high else np.all(arr[:, :, -1] == -1)
    all_ranks_agree(low_ok and high_ok, f"rank {COMM.rank}: sub-step exchange wrong "
                                        f"(need_low={need_low}, need_high={need_high})")
    # Somewhere in the ring a boundary must have been exchanged.
    all_ranks_agree(any(COMM.allgather(need_low or need_high)), "no side exchanged at all")


@pytest.mark.mpi(min_size=2)
def test_pair_lists_agree_across_boundaries():
    """Both ranks of a boundary must agree on whether a pair straddles it,
    or one would wait forever for the other's halo."""
    # Periodic axes of the engine have even lengths (the config insists).
    shape, periodic = (1, 10, 14), (False, True, True)
    for dims in grids(shape):
        d = CartesianDecomposition(COMM, shape, periodic, dims)
        for axis in (1, 2):
            for parity in (0, 1):
                _, _, need_low, need_high = d.pairs(axis, parity)
                lo_rank, hi_rank = d.neighbours[axis]
                # Tell the high neighbour what we need on our high side, and
                # check it against what it needs on its low side.
                reply = d.comm.sendrecv(need_high, dest=hi_rank, source=lo_rank) \
                    if hi_rank != MPI.PROC_NULL or lo_rank != MPI.PROC_NULL else None
                ok = lo_rank == MPI.PROC_NULL or reply == need_low
                all_ranks_agree(ok, f"rank {COMM.rank}: pair lists disagree on axis {axis}")


@pytest.mark.mpi(min_size=2)
def test_lattice_plans_send_what_was_there_at_start_every_time():
    """The lattice's plans (persistent requests, reused): each refresh
    brings the neighbours' slabs as they were when it started, although the
    owned block changes before it finishes (the sends go from buffers), into
    the cells' halo directly and into the counts' halo through a buffer;
    three rounds with new values each, so a reused request that sent stale
    buffers would fail."""
    from hgd_mpi.decomposition.halo import complete_sends, free_halo_plans, lattice_halo_plan
    shape, periodic = (1, 9, 12), (False, True, True)
    tested = 0
    for dims in grids(shape):
        d = CartesianDecomposition(COMM, shape, periodic, dims)
        cells, counts = filled(d, depth=3), filled(d, depth=1)[..., 0].astype(np.int32)
        owned = d.owned_slices()
        for shift in (0, 1000, 2000):
            cells[owned] += 1000 if shift else 0
            counts[owned] += 1000 if shift else 0
            for axis in range(3):
                plan = lattice_halo_plan((cells, counts), d, axis, direct=(True, False))
                if plan is None:
                    continue
                kept = cells[owned].copy(), counts[owned].copy()
                plan.start()
                cells[owned], counts[owned] = -7, -7          # the pairs that run meanwhile
                plan.finish()
                cells[owned], counts[owned] = kept
            complete_sends(d)
            exp = expected(d, 3)
            exp[exp >= 0] += shift
            exp_counts = expected(d, 1)[..., 0]
            exp_counts[exp_counts >= 0] += shift
            ok = np.array_equal(cells, exp) and np.array_equal(counts, exp_counts)
            all_ranks_agree(ok, f"rank {COMM.rank}: grid {dims}, round +{shift}: lattice halo wrong")
        all_ranks_agree(len(d.halo_plans) > 0, f"rank {COMM.rank}: grid {dims} made no plan")
        free_halo_plans(d)
        tested += 1
    all_ranks_agree(tested > 0, f"no grid fits {shape} on {COMM.size} ranks")


@pytest.mark.mpi(min_size=2)
def test_inner_pairs_while_the_halo_travels_change_no_bit():
    """Split along x, the sideways sub-step whose pairs straddle a block
    boundary runs its inner pairs before the halo arrives, then the edge
    pairs: the lattice after 80 steps is the same bit for bit as with the
    whole sub-step after the halo (Simulation.overlap_halo = False).  The
    column fills the first rank's 8 columns, so its flank spreads across
    the first cut, through the pairs that wait for the halo."""
    from hgd_mpi import Simulation
    scene = {"domain": {"shape": [8 * COMM.size, 12], "M": 20},
             "physics": {"nu_cs": 0.5, "repose_angle": 30.0, "alpha": 4.0},
             "grains": {"distribution": "mono", "size": 0.001},
             "initial": {"kind": "column", "x": [0.0, 1.0 / COMM.size], "y": [0.0, 1.0], "nu": 0.5}}
    lattices = []
    for overlap in (True, False):
        sim = Simulation(scene, comm=COMM, grid=(COMM.size, 1))
        sim.overlap_halo = overlap
        split = any(s.split for s in sim.sweeps)
        sim.step(80)
        lattices.append(sim.gather(everywhere=True))
    all_ranks_agree(split, f"rank {COMM.rank}: no sub-step split its pairs on a split along x")
    all_ranks_agree(np.array_equal(*lattices), "the lattice differs with the inner pairs run first")
    all_ranks_agree(np.count_nonzero(lattices[0][:, :, 8:]) > 0, "no grain crossed the first cut")


def test_too_many_ranks_for_the_columns_is_an_error():
    from hgd_mpi.decomposition import DecompositionError
    with pytest.raises(DecompositionError, match="more ranks than columns"):
        choose_grid(7, (1, 2, 3))
