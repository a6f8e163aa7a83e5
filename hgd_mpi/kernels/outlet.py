"""Outlets: grains in the outlet cells are removed after every step, all of
them or each with the outlet's opening probability, and counted by size
class; an outlet with refill puts them back on top (mechanisms/outlet.py)."""
import numba
import numpy as np

from ..rng import STREAM_OUTLET, philox4x32
from .columns import local_column

_MASK32 = np.uint64(0xFFFFFFFF)
ALL = 4294967296.0          # threshold meaning "every grain": no draw


@numba.njit(cache=True)
def drain(cells, counts, columns):
    """Empty the listed (local z, y, x) columns; return the grains removed."""
    removed = 0
    for c in range(columns.shape[0]):
        z, y, x = columns[c, 0], columns[c, 1], columns[c, 2]
        n = counts[z, y, x]
        if n:
            cells[z, y, x, :] = 0
            counts[z, y, x] = 0
            removed += n
    return removed


@numba.njit(cache=True)
def drain_outlets(cells, counts, columns, outlet_of, gids, threshold, class_of_code, by_class,
                  record, taken, key0, key1, step):
    """Remove grains from the listed (local z, y, x) columns.  Column c
    belongs to outlet outlet_of[c] and has global linear index gids[c];
    threshold[o] = opening * 2**32 of outlet o this step (< 0: closed,
    >= 2**32: every grain, without a draw).  Grain k of a column goes when
    word (k mod 4) of philox4x32(key, counter = (gid mod 2**32, k // 4 |
    (gid >> 32) << 16, step, STREAM_OUTLET << 24 | o)) + 1 <= threshold[o],
    the same test wherever the column is computed.  by_class[o, class of
    its code] += 1 per grain removed; with record[o], its (gid, k, code, o)
    goes to taken.  Returns (grains removed, rows of taken used)."""
    removed = 0
    n_taken = 0
    M = cells.shape[3]
    for c in range(columns.shape[0]):
        o = outlet_of[c]
        x = threshold[o]
        if x < 0.0:
            continue
        z, y, lx = columns[c, 0], columns[c, 1], columns[c, 2]
        if counts[z, y, lx] == 0:
            continue
        col = cells[z, y, lx]
        gid = np.uint64(gids[c])
        c0 = gid & _MASK32
        hi = (gid >> np.uint64(32)) << np.uint64(16)
        c3 = np.uint64((STREAM_OUTLET << 24) | o)
        w = (np.uint64(0), np.uint64(0), np.uint64(0), np.uint64(0))
        for k in range(M):
            code = col[k]
            if x < ALL:
                if k % 4 == 0:
                    w = philox4x32(c0, hi | np.uint64(k // 4), step, c3, key0, key1)
                if code == 0:
                    continue
                j = k % 4
                word = w[0] if j == 0 else w[1] if j == 1 else w[2] if j == 2 else w[3]
                if np.float64(word) + 1.0 > x:
                    continue
            elif code == 0:
                continue
            by_class[o, class_of_code[code]] += 1
            if record[o]:
                taken[n_taken, 0] = gid
                taken[n_taken, 1] = k
                taken[n_taken, 2] = code
                taken[n_taken, 3] = o
                n_taken += 1
            col[k] = 0
            removed += 1
        counts[z, y, lx] = np.count_nonzero(col)
    return removed, n_taken


@numba.njit(cache=True)
def refill(cells, counts, grains, open_cols, top, nx, owned, offset, local_shape, key0, key1, step, placed):
    """Put grains (rows (gid, k, code, outlet), in order) back on top of the
    domain: each into the top open cell of a column drawn uniformly from
    open_cols (global columns c = gz * nx + gx, nx the domain's width,
    so c = gx in 1-D and 2-D; top[c] = the global row of its top open
    cell) with word 0 of philox4x32(key, counter = (gid mod 2**32, k |
    (gid >> 32) << 16, step, STREAM_OUTLET << 24 | 1 << 16 | outlet)), in
    layer k if it is void, else in the first void layer after k
    (cyclically).  Only cells owned by this rank are written; placed[i] = 1
    for each grain put back here.  A grain whose cell is full is left for
    the next step (and drawn again)."""
    M = cells.shape[3]
    n = np.uint64(open_cols.shape[0])
    for i in range(grains.shape[0]):
        gid = grains[i, 0]
        k0 = np.int64(grains[i, 1])
        c3 = np.uint64((STREAM_OUTLET << 24) | (1 << 16)) | grains[i, 3]
        w = philox4x32(gid & _MASK32, ((gid >> np.uint64(32)) << np.uint64(16)) | np.uint64(k0),
                       step, c3, key0, key1)
        c = open_cols[np.int64((w[0] * n) >> np.uint64(32))]     # uniform over the columns
        gy = top[c]
        lz, lx = local_column(c, nx, offset, local_shape)
        ly = gy - offset[1]
        if lz < 0 or ly < 0 or ly >= local_shape[1]:
            continue
        z = lz + owned[0, 0]
        col = cells[z, ly + owned[1, 0], lx + owned[2, 0]]
        for d in range(M):
            k = k0 + d
            if k >= M:
                k -= M
            if col[k] == 0:
                col[k] = np.uint16(grains[i, 2])
                counts[z, ly + owned[1, 0], lx + owned[2, 0]] += 1
                placed[i] = 1
                break
