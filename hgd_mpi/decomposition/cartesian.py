"""Cartesian block decomposition of the (z, y, x) lattice over MPI ranks."""
import numpy as np
from mpi4py import MPI

AXIS_NAMES = ("z", "y", "x")


class DecompositionError(ValueError):
    """The process grid does not fit the lattice (a user error, identical on
    every rank, so every rank can raise it without a collective)."""


def _factorizations(size, ndim):
    """All ordered ndim-tuples of positive integers whose product is size."""
    if ndim == 1:
        yield (size,)
        return
    for d in range(1, size + 1):
        if size % d == 0:
            for rest in _factorizations(size // d, ndim - 1):
                yield (d,) + rest


def choose_grid(size, shape):
    """Process grid (pz, py, px) for `size` ranks over a lattice of `shape`
    (nz, ny, nx): the one with the fewest halo columns in total.  Axes with a
    single cell get one rank.  Raises DecompositionError when no grid fits."""
    best, best_cost = None, None
    for dims in _factorizations(size, 3):
        if any(p > n for p, n in zip(dims, shape)):
            continue
        local = [n / p for n, p in zip(shape, dims)]
        # Columns received per sub-step pair of faces, summed over axes.
        cost = sum(2 * np.prod([local[b] for b in range(3) if b != a])
                   for a in range(3) if dims[a] > 1)
        # Tie-break towards splitting the slowest axis (contiguous slabs).
        key = (cost, tuple(-d for d in dims))
        if best_cost is None or key < best_cost:
            best, best_cost = dims, key
    if best is None:
        raise DecompositionError(
            f"{size} ranks cannot share a lattice of {_describe(shape)}: "
            f"there are more ranks than columns (at most {int(np.prod(shape))} "
            f"rank{'s' if int(np.prod(shape)) > 1 else ''})")
    return best


def uniform_cuts(n, p):
    """The p+1 boundaries of p equal blocks of n cells (the first n % p one
    cell longer)."""
    base, extra = divmod(n, p)
    return tuple(c * base + min(c, extra) for c in range(p + 1))


def _describe(shape):
    return " x ".join(f"{n} ({name})" for n, name in zip(shape, AXIS_NAMES) if n > 1) or "1 cell"


class CartesianDecomposition:
    """Which block of the global (z, y, x) lattice this rank owns.

    shape     global cells per axis (nz, ny, nx)
    periodic  per axis
    grid      ranks per axis (pz, py, px), or None to choose automatically
    cuts      per axis, the pz+1 (py+1, px+1) block boundaries in global
              cells (0 first, n last), or None for equal blocks; work-
              balanced cuts come from decomposition/balance.py
    cart      the Cartesian communicator of an earlier decomposition with
              the same grid, reused (no collective) when only the cuts change
    """

    def __init__(self, comm, shape, periodic, grid=None, cuts=None, cart=None):
        self.shape = tuple(int(n) for n in shape)
        self.periodic = tuple(bool(p) for p in periodic)
        size = comm.Get_size()
        if grid is None:
            dims = choose_grid(size, self.shape)
        else:
            dims = tuple(int(p) for p in grid)
            if int(np.prod(dims)) != size:
                raise DecompositionError(
                    f"process grid {'x'.join(map(str, dims[::-1]))} (x, y, z) needs "
                    f"{int(np.prod(dims))} ranks but {size} were started")
            for a in range(3):
                if dims[a] > self.shape[a]:
                    raise DecompositionError(
                        f"process grid puts {dims[a]} ranks along {AXIS_NAMES[a]}, "
                        f"which has only {self.shape[a]} cells: more ranks than columns")
        self.dims = dims
        self.comm = cart if cart is not None else comm.Create_cart(list(dims), periods=list(self.periodic),
                                                                     reorder=False)
        self.rank = self.comm.Get_rank()
        self.size = size
        self.coords = tuple(self.comm.Get_coords(self.rank))
        self.halo = tuple(1 if n > 1 else 0 for n in self.shape)
        self.cuts = tuple(tuple(int(b) for b in cuts[a]) if cuts is not None else uniform_cuts(self.shape[a], dims[a])
                          for a in range(3))
        self.offset = tuple(self.cuts[a][self.coords[a]] for a in range(3))
        self.local_shape = tuple(self.cuts[a][self.coords[a] + 1] - self.offset[a] for a in range(3))
        # (low, high) neighbour ranks per axis; MPI.PROC_NULL at a wall.
        self.neighbours = tuple(self.comm.Shift(a, 1) for a in range(3))
        # Halo exchange plans (buffers and persistent requests) made on this
        # decomposition, by array shape, dtype, axis and sides (halo.py).
        self.halo_plans = {}

    @property
    def padded_shape(self):
        """Local (z, y, x) extent including halos."""
        return tuple(n + 2 * h for n, h in zip(self.local_shape, self.halo))

    @property
    def owned(self):
        """int64[3, 2]: [start, stop) of owned cells in padded local indices."""
        return np.array([[h, h + n] for n, h in zip(self.local_shape, self.halo)],
                        dtype=np.int64)

    def owned_slices(self):
        return tuple(slice(h, h + n) for n, h in zip(self.local_shape, self.halo))

    def global_slices(self):
        return tuple(slice(o, o + n) for o, n in zip(self.offset, self.local_shape))

    def gather_whole(self, local, dtype, first_axis=0):
        """The whole domain's array on every rank (collective), from each
        rank's owned part `local`: an array over the global axes from
        first_axis on (0: z, y, x; 1: y, x).  For checkpoint state that
        every rank writes whole."""
        out = np.zeros(self.shape[first_axis:], dtype=dtype)
        parts = self.comm.allgather((self.global_slices()[first_axis:], np.ascontiguousarray(local)))
        for where, part in parts:
            out[where] = part
        return out

    def pairs(self, axis, parity):
        """The pairs (c, c+1) along axis with c of the given parity that touch
        this rank's owned cells.

        Returns (local_lower, global_lower, need_low_halo, need_high_halo):
        local indices of the lower cell (padded indexing), its global index
        (mod n for the periodic wrap pair), and whether a pair straddles the
        low or high boundary of the block (so that halo must be fresh)."""
        n_glob = self.shape[axis]
        o, n, h = self.offset[axis], self.local_shape[axis], self.halo[axis]
        if n_glob < 2:
            return np.empty(0, np.int64), np.empty(0, np.int64), False, False
        local, glob = [], []
        need_low = need_high = False
        for c in range(o - 1, o + n):
            if (c - parity) % 2:
                continue
            if not self.periodic[axis] and (c < 0 or c + 1 > n_glob - 1):
                continue
            local.append(c - o + h)
            glob.append(c % n_glob)
            if c == o - 1:
                need_low = True
            if c == o + n - 1:
                need_high = True
        return (np.array(local, dtype=np.int64), np.array(glob, dtype=np.int64),
                need_low, need_high)

    def allreduce_sum(self, value):
        return self.comm.allreduce(value, op=MPI.SUM)

    def describe(self):
        grid = "x".join(str(self.dims[a]) for a in (2, 1, 0) if self.shape[a] > 1)
        axes = " by ".join(AXIS_NAMES[a] for a in (2, 1, 0) if self.shape[a] > 1) if self.shape[0] > 1 else "x by y"
        return f"{self.size} rank(s), process grid {grid or '1'} ({axes})"
