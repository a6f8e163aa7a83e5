"""Work-balanced block boundaries ([run] balance; docs/parallel.md, "Work-balanced ranks").

The process grid stays what cartesian.py chose; what moves are the cuts
along each of its axes.  A rank's work is estimated from the lattice.  The
kernels skip a pair with nothing to move after a few integer tests, so a
pair costs little unless a grain can move in it: a vertical pair with
grains above and room below the cap, a sideways pair not empty on both
sides and not at the cap on both sides (a dense bed at the cap is as
cheap as an empty cell).  A cell costs EMPTY_WORK, OCCUPIED_WORK more if
it holds grains (the grain-pair and crushing sweeps act on every grain),
and MOBILE_WORK more for every such pair it is the lower cell of
(docs/parallel.md has the measured costs).  Along every axis the estimate
is summed over the other two axes into a profile of the global slabs,
summed over ranks on rank 0, whose cuts split that profile into equal
shares of the total (choose_cuts) and go to every rank.

    off      equal blocks (cartesian.py), nothing measured
    static   cuts from the estimate on the initial lattice (and on a
             restored one), once
    dynamic  static, then every balance_every steps the measured imbalance
             (max / mean of the ranks' wall time inside sub-steps since the
             last check) is compared with balance_threshold; above it the
             cuts are chosen again from the measured time of every block,
             spread over its slabs as the estimate says, and, where they
             differ, the blocks move

Moving is the in-memory equivalent of a checkpoint and a restart on the
new cuts (rebalance): the owned lattice goes to its new owners by
point-to-point messages, counts and halos are rebuilt; the state a
mechanism keeps between steps is handed over through its state() (the
same that a checkpoint holds, global), and the per-cell arrays it keeps
that a checkpoint does not hold move with the lattice: the held stress
field, the nu_cs caps computed from it, the output fields' face counts
and grain-step sums.  Arrays that are a function of the geometry alone
(the masks' walls, outlet columns) are rebuilt on the new block.  Every
random draw depends on global indices, step and sub-step only, so the
results are bit-identical to those of equal blocks.
"""
import time

import numpy as np
from mpi4py import MPI

from ..kernels.stats import count_columns
from .cartesian import CartesianDecomposition
from .halo import exchange_all, exchange_axis, free_halo_plans
from .owned_block import OwnedBlock

# Work units of one cell per step (docs/parallel.md: kernel time of a
# cell in a pair that can move against an empty cell, about 30 to 1).
EMPTY_WORK = 1
OCCUPIED_WORK = 1
MOBILE_WORK = 32

_TAG_MOVE = 41


# ---------------------------------------------------------------- cuts
def choose_cuts(work, parts):
    """The parts+1 boundaries that split the slabs 0..n-1 with the given
    work (non-negative numbers) into `parts` contiguous runs of at least
    one slab: cut k goes where the prefix sum of the work is nearest to
    k/parts of the total (the lower one on a tie)."""
    work = np.asarray(work)
    n = work.size
    if parts > n:
        raise ValueError(f"{parts} blocks cannot split {n} slabs")
    prefix = np.concatenate([[0], np.cumsum(work)])
    total = prefix[-1]
    cuts = [0]
    for k in range(1, parts):
        lo, hi = cuts[-1] + 1, n - (parts - k)       # leave a slab for every later block
        miss = np.abs(prefix[lo:hi + 1] * parts - total * k)
        cuts.append(lo + int(np.argmin(miss)))
    cuts.append(n)
    return tuple(cuts)


def cell_work(sim):
    """int64 work estimate of every owned cell of sim's block (the pairs
    that straddle a block boundary read the halo as it is: the estimate
    need not be exact, only summed the same way on every rank)."""
    d, counts = sim.decomp, sim.counts
    owned = d.owned_slices()
    here = counts[owned]
    voids = sim.mechanisms.get("void_migration")
    cap = voids.cap if voids is not None else sim.M + 1
    work = np.where(here > 0, EMPTY_WORK + OCCUPIED_WORK, EMPTY_WORK).astype(np.int64)
    if voids is None:
        return work
    for axis in range(3):
        if d.halo[axis] == 0:
            continue
        shifted = list(owned)
        shifted[axis] = slice(owned[axis].start + 1, owned[axis].stop + 1)
        other = counts[tuple(shifted)]
        if axis == 1:                   # grains above, room below
            mobile = (here < cap) & (other > 0)
        else:
            mobile = ((here > 0) | (other > 0)) & ((here < cap) | (other < cap))
        work += MOBILE_WORK * mobile
    return work


def work_profiles(sim, seconds=None):
    """Per axis, the work of every global slab, on rank 0 (None elsewhere;
    collective).  Without `seconds`: the estimate of every cell, summed.
    With seconds (this rank's measured time in sub-steps since the last
    check): each cell's estimate times its rank's seconds per unit of
    estimate, so the profile carries the measured time of every block,
    spread over its slabs as the estimate says."""
    d = sim.decomp
    work = cell_work(sim)
    scale = 1 if seconds is None else seconds / max(int(work.sum(dtype=np.int64)), 1)
    parts = []
    for a in range(3):
        profile = np.zeros(d.shape[a], dtype=np.int64 if seconds is None else np.float64)
        others = tuple(b for b in range(3) if b != a)
        profile[d.offset[a]:d.offset[a] + d.local_shape[a]] = work.sum(axis=others) * scale
        parts.append(profile)
    flat = np.concatenate(parts)
    total = np.empty_like(flat) if d.rank == 0 else None
    d.comm.Reduce(flat, total, op=MPI.SUM, root=0)
    return np.split(total, np.cumsum(d.shape)[:-1]) if d.rank == 0 else None


def balanced_cuts(sim, seconds=None):
    """The cuts of every axis of the process grid from the work profiles
    (collective): chosen on rank 0 and sent to all, so every rank moves to
    the same cuts whatever the order floating-point sums took."""
    d = sim.decomp
    profiles = work_profiles(sim, seconds)
    cuts = tuple(choose_cuts(profiles[a], d.dims[a]) for a in range(3)) if d.rank == 0 else None
    return d.comm.bcast(cuts, root=0)


def estimated_imbalance(sim):
    """max / mean of the ranks' estimated work under the current cuts
    (collective; 1.0 when perfectly even)."""
    d = sim.decomp
    mine = int(cell_work(sim).sum(dtype=np.int64))
    every = np.array(d.comm.allgather(mine), dtype=np.int64)
    return float(every.max() * every.size / every.sum()) if every.sum() else 1.0


def measured_imbalance(comm, seconds):
    """max / mean over ranks of `seconds` (each rank's time in sub-steps)."""
    every = np.array(comm.allgather(float(seconds)))
    return float(every.max() / every.mean()) if every.sum() > 0 else 1.0


# ---------------------------------------------------------------- moving blocks
def _block(decomp, coords):
    """[(start, stop)] per axis of the block of the rank at coords."""
    return [(decomp.cuts[a][coords[a]], decomp.cuts[a][coords[a] + 1]) for a in range(3)]


def _overlap(first, second):
    box = [(max(a0, b0), min(a1, b1)) for (a0, a1), (b0, b1) in zip(first, second)]
    return box if all(lo < hi for lo, hi in box) else None


def _local(box, block):
    return tuple(slice(lo - b0, hi - b0) for (lo, hi), (b0, _) in zip(box, block))


def move_block(source, old, new, out):
    """Copy an owned block array from decomposition `old` to `new`
    (collective): source is this rank's owned block under old ((z, y, x)
    local extent first, any trailing axes), out the one under new, filled
    from every rank that owned part of it.  Point-to-point: only the cells
    that change owner travel."""
    comm = old.comm
    coords = [tuple(comm.Get_coords(r)) for r in range(comm.Get_size())]
    mine_old, mine_new = _block(old, coords[old.rank]), _block(new, coords[new.rank])
    requests, keep = [], []
    for r, c in enumerate(coords):
        box = _overlap(mine_old, _block(new, c))          # what rank r gets from me
        if box is not None and r != old.rank:
            requests.append(comm.Isend(np.ascontiguousarray(source[_local(box, mine_old)]), dest=r,
                                       tag=_TAG_MOVE))
        box = _overlap(_block(old, c), mine_new)          # what I get from rank r
        if box is None:
            continue
        if r == old.rank:
            out[_local(box, mine_new)] = source[_local(box, mine_old)]
        else:
            buf = np.empty(tuple(hi - lo for lo, hi in box) + source.shape[3:], dtype=source.dtype)
            requests.append(comm.Irecv(buf, source=r, tag=_TAG_MOVE))
            keep.append((_local(box, mine_new), buf))
    MPI.Request.Waitall(requests)
    for where, buf in keep:
        out[where] = buf


def _moved(source, old, new):
    out = np.empty(tuple(new.local_shape) + source.shape[3:], dtype=source.dtype)
    move_block(source, old, new, out)
    return out


def _free_communicators(mechanism, keep):
    """Free the sub-communicators a mechanism's set-up made (it makes new
    ones on the new decomposition)."""
    for value in vars(mechanism).values():
        if isinstance(value, MPI.Comm) and value != MPI.COMM_NULL and value not in keep:
            value.Free()


def rebalance(sim, cuts):
    """Put sim on the decomposition with `cuts` (collective; the same cuts
    on every rank), between two steps.  See the module doc for what moves
    and what is rebuilt."""
    old = sim.decomp
    if tuple(tuple(c) for c in cuts) == old.cuts:
        return False
    new = CartesianDecomposition(old.comm, old.shape, old.periodic, old.dims, cuts=cuts, cart=old.comm)
    # What must survive, taken on the old blocks (state() may be collective).
    states = {name: m.state() for name, m in sim.mechanisms.items()}
    counters = {name: dict(m.local_counters) for name, m in sim.mechanisms.items()}
    stress = sim.mechanisms.get("stress")
    held = stress.field if stress is not None else None
    voids = sim.mechanisms.get("void_migration")
    caps = None
    if voids is not None and voids.law is not None and held is not None and voids._caps_of is held:
        caps = np.ascontiguousarray(voids.cell_caps[old.owned_slices()])
    window = sim.field_window
    if window is not None:
        faces = [f[old.owned_slices()] if f.shape[0] else None for f in window.faces]
        grain_steps, window_steps = window.grain_steps, window.steps

    # The lattice, counts and halos on the new blocks.
    cells = np.zeros(new.padded_shape + (sim.M,), dtype=sim.cells.dtype)
    move_block(sim.cells[old.owned_slices()], old, new, cells[new.owned_slices()])
    exchange_all(cells, new)
    free_halo_plans(old)
    sim.decomp = new
    # The scaling studies' exchange counters (halo.count_exchange) run on.
    for counter in ("exchanges", "exchange_wait_seconds"):
        setattr(new, counter, getattr(new, counter, 0) + getattr(old, counter, 0))
    sim.cells = cells
    # Halos included, without np.count_nonzero's lattice-size temporary.
    sim.counts = np.zeros(cells.shape[:3], dtype=np.int32)
    count_columns(cells, sim.counts, np.array([[0, n] for n in cells.shape[:3]], dtype=np.int64))
    sim.owned = new.owned
    sim.offset = np.array(new.offset, dtype=np.int64)
    sim.block = (sim.cells, sim.counts, sim.owned, sim.offset, sim.gshape)
    sim.counts_changed()
    if sim.scene.masks:
        from ..masks import local_wall
        sim.wall = local_wall(sim.scene, new)
    # The last change of the whole lattice, so run-until-rest sees it whoever owns the cells now.
    sim.last_change_step = old.comm.allreduce(int(sim.last_change_step), op=MPI.MAX)
    if window is not None:
        type(window).__init__(window, sim)
        for f, part in zip(window.faces, faces):
            if part is not None:
                move_block(part, old, new, f[new.owned_slices()])
        move_block(grain_steps, old, new, window.grain_steps)
        window.steps = window_steps
        sim.face_counts = window.faces

    # Mechanisms: set up again on the new blocks (the objects stay the
    # same: snapshot writers hold them), then given back their state.
    for m in sim.mechanisms.values():
        _free_communicators(m, (old.comm,))
        type(m).__init__(m, sim)
    if held is not None:
        stress.field = {name: _moved(part, old, new) for name, part in held.items()}
    if caps is not None:
        move_block(caps, old, new, voids.cell_caps[new.owned_slices()])
        for axis in (1, 2):
            exchange_axis(voids.cell_caps, new, axis, True, True)
        voids._caps_of = stress.field
    for name, m in sim.mechanisms.items():
        m.load_state({k: OwnedBlock(_moved(v.data, old, new)) if isinstance(v, OwnedBlock) else v
                      for k, v in states[name].items()})
        m.local_counters = counters[name]    # per rank: their sums over ranks stay exact
    sim.counts_changed()
    sim._build_sweeps()
    return True


# ---------------------------------------------------------------- the policy
class Balancer:
    """[run] balance of one Simulation: when to choose cuts and move."""

    def __init__(self, sim):
        run = sim.scene.data["run"]
        self.sim = sim
        self.mode = run["balance"]
        self.threshold = float(run["balance_threshold"])
        self.every = int(run["balance_every"])
        self.moves = 0                    # rebalances that moved blocks
        self.checks = 0
        self.last_imbalance = None        # measured, at the last check
        self.active = self.mode != "off" and any(p > 1 for p in sim.decomp.dims)
        self._busy_at_check = 0.0

    def start(self):
        """static and dynamic: cuts from the initial lattice (collective)."""
        if self.active:
            self._move(balanced_cuts(self.sim))

    def after_step(self):
        """dynamic: every `every` steps, the measured imbalance of the steps
        since the last check (max / mean of the ranks' time in sub-steps,
        one allgather: the same numbers, so the same decision, on every
        rank); above the threshold, cuts from the measured time and move."""
        sim = self.sim
        if not self.active or self.mode != "dynamic" or sim.step_index % self.every:
            return
        self.checks += 1
        seconds = sim.busy_seconds - self._busy_at_check
        self._busy_at_check = sim.busy_seconds
        self.last_imbalance = measured_imbalance(sim.decomp.comm, seconds)
        if self.last_imbalance > self.threshold:
            self._move(balanced_cuts(sim, seconds))

    def steps_to_check(self):
        """Steps until the next step after which after_step may move the
        blocks (a large number when it never will)."""
        if not self.active or self.mode != "dynamic":
            return 1 << 62
        return self.every - self.sim.step_index % self.every

    def _move(self, cuts):
        t0 = time.perf_counter()
        if rebalance(self.sim, cuts):
            self.moves += 1
        self.sim.balance_seconds += time.perf_counter() - t0

    def summary(self):
        """{mode, moves, estimated and measured imbalance, cuts along x and
        y, seconds}: collective.  The measured imbalance is max / mean of
        the ranks' time in sub-steps since the start (a rank that waits for
        a neighbour inside a sub-step counts that wait as work)."""
        sim = self.sim
        d = sim.decomp
        return {"mode": self.mode, "moves": self.moves, "checks": self.checks,
                "estimated_imbalance": estimated_imbalance(sim),
                "measured_imbalance": measured_imbalance(d.comm, sim.busy_seconds),
                "cuts_x": list(d.cuts[2]), "cuts_y": list(d.cuts[1]), "cuts_z": list(d.cuts[0]),
                "seconds": d.comm.allreduce(sim.balance_seconds, op=MPI.MAX)}
