"""Halo exchange of whole boundary columns, width 1.

A slab sent along an axis spans the full padded extent of the other axes,
so exchanging the axes one after another also fills edge and corner halos.
Non-blocking sends and receives: a periodic ring of blocking Sendrecv calls
made in the same order on every rank would wait on itself.

An exchange runs a HaloPlan: contiguous send and receive buffers and
persistent MPI requests (Send_init / Recv_init), made the first time an
array of that shape and dtype is exchanged along that axis and side, then
reused by every later exchange on the same decomposition (a step of the
collapse on two ranks refreshes the same slab every step: allocating the
buffers and building the requests each time cost more than the copy).
start() packs and starts the messages, finish() waits and unpacks, so a
caller can do work that reads no halo in between (Simulation.step).
"""
import time

import numpy as np
from mpi4py import MPI
from mpi4py.util.dtlib import from_numpy_dtype

_TAG_UP, _TAG_DOWN = 11, 12
_TAG_DIRECT = 40          # DirectHaloPlan: 40 + 2 i (up) and 41 + 2 i (down) for its i-th array


def _slab(array, axis, index):
    sl = [slice(None)] * array.ndim
    sl[axis] = index
    return tuple(sl)


class HaloPlan:
    """The messages of one halo refresh of arrays shaped like `template`
    along `axis`, on the sides asked for (low, high) that have a neighbour.

    received: the halo slab indices this plan fills (padded local indexing
    along axis).  One refresh at a time per plan: start, then finish."""

    def __init__(self, decomp, template, axis, low, high):
        h = decomp.halo[axis]
        n = decomp.local_shape[axis]
        lo_rank, hi_rank = decomp.neighbours[axis]
        comm = decomp.comm
        slab_shape = template[_slab(template, axis, 0)].shape
        self.decomp = decomp
        self.axis = axis
        # (owned slab index sent, halo slab index received, send buffer, receive buffer)
        self.sides = []
        self.requests = []
        if h and low and lo_rank != MPI.PROC_NULL:
            self._add_side(comm, slab_shape, template.dtype, h, 0, lo_rank, _TAG_UP, _TAG_DOWN)
        if h and high and hi_rank != MPI.PROC_NULL:
            self._add_side(comm, slab_shape, template.dtype, h + n - 1, h + n, hi_rank, _TAG_DOWN, _TAG_UP)
        self.received = [side[1] for side in self.sides]
        self.in_flight = False

    def _add_side(self, comm, slab_shape, dtype, send_index, recv_index, peer, recv_tag, send_tag):
        send = np.empty(slab_shape, dtype=dtype)
        recv = np.empty(slab_shape, dtype=dtype)
        self.requests.append(comm.Recv_init(recv, source=peer, tag=recv_tag))
        self.requests.append(comm.Send_init(send, dest=peer, tag=send_tag))
        self.sides.append((send_index, recv_index, send, recv))

    def start(self, array):
        """Copy the owned boundary slabs of `array` into the send buffers and
        start every message of the plan."""
        if self.in_flight:
            raise RuntimeError("a halo plan was started twice without finish()")
        axis = self.axis
        for send_index, _, send, _ in self.sides:
            np.copyto(send, array[_slab(array, axis, send_index)])
        MPI.Prequest.Startall(self.requests)
        self.in_flight = True

    def finish(self, array):
        """Wait for the messages started by start() and copy the received
        slabs into the halo of `array`.  Returns self.received."""
        t0 = time.perf_counter()
        MPI.Request.Waitall(self.requests)
        self.in_flight = False
        count_exchange(self.decomp, time.perf_counter() - t0)
        self.unpack(array)
        return self.received

    def unpack(self, array):
        axis = self.axis
        for _, recv_index, _, recv in self.sides:
            array[_slab(array, axis, recv_index)] = recv

    def free(self):
        for request in self.requests:
            request.Free()
        self.requests, self.sides = [], []


class DirectHaloPlan:
    """The messages of one halo refresh of the given C-contiguous arrays
    themselves (all with the same leading (z, y, x) shape) along `axis`:
    MPI subarray datatypes read the sent slabs from the arrays and write
    the received ones into their halos, so no copy runs in Python.  Its
    persistent requests hold the arrays' memory: the plan keeps references
    to them, and is only for arrays that live as long as the decomposition
    (the lattice and its counts).  Same interface as HaloPlan."""

    def __init__(self, decomp, arrays, axis, low, high):
        h = decomp.halo[axis]
        n = decomp.local_shape[axis]
        lo_rank, hi_rank = decomp.neighbours[axis]
        self.decomp, self.axis, self.arrays = decomp, axis, tuple(arrays)
        self.requests, self.types, self.received = [], [], []
        sides = []
        if h and low and lo_rank != MPI.PROC_NULL:
            sides.append((h, 0, lo_rank, 0, 1))
        if h and high and hi_rank != MPI.PROC_NULL:
            sides.append((h + n - 1, h + n, hi_rank, 1, 0))
        for send_index, recv_index, peer, recv_up, send_up in sides:
            for i, array in enumerate(self.arrays):
                tag = _TAG_DIRECT + 2 * i
                self.requests.append(decomp.comm.Recv_init([array, 1, self._slab_type(array, recv_index)],
                                                           source=peer, tag=tag + recv_up))
                self.requests.append(decomp.comm.Send_init([array, 1, self._slab_type(array, send_index)],
                                                           dest=peer, tag=tag + send_up))
            self.received.append(recv_index)
        self.in_flight = False

    def _slab_type(self, array, index):
        if not array.flags.c_contiguous:
            raise ValueError("a direct halo plan needs C-contiguous arrays")
        base = from_numpy_dtype(array.dtype)
        sizes = list(array.shape)
        subsizes, starts = list(sizes), [0] * len(sizes)
        subsizes[self.axis], starts[self.axis] = 1, index
        slab = base.Create_subarray(sizes, subsizes, starts).Commit()
        if not base.is_predefined:
            base.Free()
        self.types.append(slab)
        return slab

    def start(self, arrays=None):
        if self.in_flight:
            raise RuntimeError("a halo plan was started twice without finish()")
        MPI.Prequest.Startall(self.requests)
        self.in_flight = True

    def finish(self, arrays=None):
        t0 = time.perf_counter()
        MPI.Request.Waitall(self.requests)
        self.in_flight = False
        count_exchange(self.decomp, time.perf_counter() - t0)
        return self.received

    def free(self):
        for request in self.requests:
            request.Free()
        for slab in self.types:
            slab.Free()
        self.requests, self.types, self.arrays = [], [], ()


def direct_halo_plan(arrays, decomp, axis, low=True, high=True):
    """The decomposition's DirectHaloPlan for `arrays` along `axis` (made
    the first time, cached on decomp: the plan holds the arrays, so their
    ids stay theirs), or None when no message is needed."""
    key = ("direct", tuple(id(a) for a in arrays), axis, bool(low), bool(high))
    plans = decomp.halo_plans
    plan = plans.get(key)
    if plan is None:
        plan = plans[key] = DirectHaloPlan(decomp, arrays, axis, low, high)
    return plan if plan.requests else None


def halo_plan(array, decomp, axis, low=True, high=True):
    """The decomposition's plan for refreshing `array` along `axis` (made
    the first time, cached on decomp), or None when no message is needed
    (no halo along axis, or no neighbour on the sides asked for)."""
    key = (array.shape, array.dtype.str, axis, bool(low), bool(high))
    plans = decomp.halo_plans
    plan = plans.get(key)
    if plan is None:
        plan = plans[key] = HaloPlan(decomp, array, axis, low, high)
    return plan if plan.requests else None


def free_halo_plans(decomp):
    """Free the persistent requests of every plan made on `decomp` (when a
    rebalance replaces it)."""
    for plan in decomp.halo_plans.values():
        plan.free()
    decomp.halo_plans.clear()


def exchange_axis(array, decomp, axis, low=True, high=True):
    """Refresh the halos of `array` (leading axes: padded local z, y, x)
    along `axis`.  low/high say which sides to exchange; the neighbour on a
    side must ask for the same side (decomp.pairs guarantees it).  Returns
    the list of halo slab indices that were received."""
    plan = halo_plan(array, decomp, axis, low, high)
    if plan is None:
        return []
    plan.start(array)
    return plan.finish(array)


def count_exchange(decomp, wait_seconds):
    """Count one exchange round that sent a message, and the time spent
    waiting for it (decomp.exchanges, decomp.exchange_wait_seconds: for
    scaling studies, e.g. exchanges per step)."""
    decomp.exchanges = getattr(decomp, "exchanges", 0) + 1
    decomp.exchange_wait_seconds = getattr(decomp, "exchange_wait_seconds", 0.0) + wait_seconds


def exchange_all(array, decomp):
    """Refresh every halo cell, edges and corners included."""
    for axis in range(3):
        exchange_axis(array, decomp, axis)
