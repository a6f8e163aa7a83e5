"""Inlets: the feed's sizes, where each grain goes, and putting it there
(mechanisms/inlet.py).

Every draw is a pure function of the seed and of global names: the inlet
o, the grain's serial number n (0, 1, 2, ... in the order the inlet makes
its grains) and, for where it goes, the step.  Counter words of
philox4x32 (STREAM_INLET in the top byte of word 3):

    size      (n mod 2**32, n >> 32 | attempt << 16, 0,    STREAM_INLET << 24 | o)
    position  (n mod 2**32, n >> 32,                 step, STREAM_INLET << 24 | 1 << 16 | o)

so every rank, on any grid, computes the same sizes and the same target
cells, and a grain that waits (its cell was full) is drawn again the next
step with new words.
"""
import numba
import numpy as np

from ..rng import STREAM_INLET, philox4x32, uniform01
from .columns import local_column
from .size_draws import LOGNORMAL, LOGNORMAL_ATTEMPTS, lognormal_size, size_code, size_code_from_uniform

_MASK32 = np.uint64(0xFFFFFFFF)
POSITION = 1 << 16          # word 3 of a position draw (a size draw has 0 there)

# Placement modes (mechanisms/inlet.py MODES, in this order).
REGION, CHARGE, POUR = 0, 1, 2


@numba.njit(cache=True)
def _size_words(serial, o, attempt, key0, key1):
    """The size words of grain `serial` of inlet o, rejection attempt
    `attempt` (the counter of the module's docstring)."""
    return philox4x32(serial & _MASK32, (serial >> np.uint64(32)) | np.uint64(attempt << 16), 0,
                      np.uint64((STREAM_INLET << 24) | o), key0, key1)


@numba.njit(cache=True)
def _feed_size(serial, o, key0, key1, dist, p):
    """The size code of grain `serial` of inlet o, from the distribution
    (dist, p) of initial.distribution_params: the inverse CDF of word 0 of
    attempt 0; a truncated lognormal by rejection, attempt a from words 1
    and 2 of its size words, the median's code when every attempt falls
    outside.  (The attempts are written out here: a function passed to a
    kernel as an argument keeps numba from caching it, and a later process
    then fails to save its cache index.)"""
    if dist == LOGNORMAL:
        for attempt in range(LOGNORMAL_ATTEMPTS):
            w = _size_words(serial, o, attempt, key0, key1)
            s = lognormal_size(p, uniform01(w[1]), uniform01(w[2]))
            if s > 0.0:
                return size_code(s)
        return size_code(p[2])
    return size_code_from_uniform(dist, p, uniform01(_size_words(serial, o, 0, key0, key1)[0]))


@numba.njit(cache=True)
def feed_codes(first, n, o, key0, key1, dist, p, out):
    """out[:n] = the size codes of grains first .. first + n - 1 of inlet o."""
    for i in range(n):
        out[i] = _feed_size(np.uint64(first + i), o, key0, key1, dist, p)


@numba.njit(cache=True)
def place(cells, counts, grains, mode, limit, targets, cumulative, rows, nx, owned, offset, local_shape,
          key0, key1, step, placed):
    """Put grains (rows (serial, code, inlet), in order) into the lattice.

    For grain i of inlet o = grains[i, 2] the position words choose:
      REGION  a cell (gy, c) = targets[o][j], j uniform over the inlet's
              open cells (targets[o, :n_o], n_o = rows[o, 0]);
      POUR    a column c = targets[o, j, 1], j uniform over its columns,
              and its row targets[o, j, 0] (the top open cell);
      CHARGE  a column j by inverting cumulative[o] (a Gaussian's weights
              per column), its row rows[o, 1 + j] (the cell on the free
              surface this step, < 0 when the column has no room);
    (a column c is the global gz * nx + gx: c = gx in 1-D and 2-D) and a
    layer k0 uniform over the M layers: the grain goes into layer k0
    if it is void, else the first void layer after k0 (cyclically).  Only
    cells this rank owns are written; placed[i] = 1 for a grain put in
    here.  A grain whose cell holds limit[o] grains (M; a charge: the cap)
    stays out: it waits, and is drawn again next step."""
    M = cells.shape[3]
    for i in range(grains.shape[0]):
        serial = grains[i, 0]
        o = np.int64(grains[i, 2])
        w = philox4x32(serial & _MASK32, serial >> np.uint64(32), step,
                       np.uint64((STREAM_INLET << 24) | POSITION | o), key0, key1)
        n_o = rows[o, 0]
        if mode[o] == CHARGE:
            u = uniform01(w[0])
            j = np.searchsorted(cumulative[o, :n_o], u)
            if j >= n_o:
                j = n_o - 1
            gy = rows[o, 1 + j]
            c = targets[o, j, 1]
        else:
            j = np.int64((w[0] * np.uint64(n_o)) >> np.uint64(32))
            gy = targets[o, j, 0]
            c = targets[o, j, 1]
        if gy < 0:
            continue
        z, lx = local_column(c, nx, offset, local_shape)
        ly = gy - offset[1]
        if z < 0 or ly < 0 or ly >= local_shape[1]:
            continue
        ly += owned[1, 0]
        lx += owned[2, 0]
        z += owned[0, 0]
        if counts[z, ly, lx] >= limit[o]:
            continue
        col = cells[z, ly, lx]
        k0 = np.int64((w[1] * np.uint64(M)) >> np.uint64(32))
        for d in range(M):
            k = k0 + d
            if k >= M:
                k -= M
            if col[k] == 0:
                col[k] = np.uint16(grains[i, 1])
                counts[z, ly, lx] += 1
                placed[i] = 1
                break


BLOCKED_ROW = 2**40      # larger than any row, so it wins the MAX: "no room"


@numba.njit(cache=True)
def surface_rows(counts, cap, wall, columns, nx, y_lo, y_hi, owned, offset, local_shape, out):
    """The cell a charge puts a grain into, for each listed global column
    (c = gz * nx + gx; this rank's part of it; an allreduce MAX over the ranks gives the
    answer).  Scanning the column from row y_hi - 1 down to y_lo (the
    inlet's rows), the first cell that is masked or holds a grain is the
    surface: the grain goes into it when it is open and holds fewer than
    `cap` grains (ceil(nu_cs M): a charge builds its layer at the critical
    packing), else into the cell above (a void, as the scan came down through it).  out[c] =
    that row; BLOCKED (a full or masked top, no room inside the rows) when
    it lies at y_hi or above; -1 where this rank saw nothing (the grain then
    goes to the lowest open row, which the caller knows)."""
    for c in range(columns.shape[0]):
        out[c] = -1
        lz, lx = local_column(columns[c], nx, offset, local_shape)
        if lz < 0:
            continue
        z = lz + owned[0, 0]
        top = min(y_hi, offset[1] + local_shape[1]) - 1
        bottom = max(y_lo, offset[1])
        for gy in range(top, bottom - 1, -1):
            ly = gy - offset[1] + owned[1, 0]
            px = lx + owned[2, 0]
            masked = wall.shape[0] > 0 and wall[z, ly, px]
            n = counts[z, ly, px]
            if masked or n > 0:
                row = gy if (not masked and n < cap) else gy + 1
                out[c] = row if row < y_hi else BLOCKED_ROW
                break
