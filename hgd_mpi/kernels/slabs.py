"""Packing the column slabs of a deep halo's meeting
(decomposition/deep_halo.py): only the rows up to the highest occupied one
travel, since a cell with no grains holds voids only."""
import numba


@numba.njit(cache=True)
def pack_slab(cells, counts, x_lo, x_hi, cell_buf, count_buf):
    """Copy the counts of the columns x_lo .. x_hi - 1 (all z and y) into
    count_buf (z, y, x - x_lo), and their cells in the rows below the
    highest occupied one of the slab into the flat cell_buf, in (z, y, x, k)
    order.  Returns the number of cell values packed."""
    nz, ny, M = cells.shape[0], cells.shape[1], cells.shape[3]
    top = 0
    for z in range(nz):
        for y in range(ny):
            for x in range(x_lo, x_hi):
                c = counts[z, y, x]
                count_buf[z, y, x - x_lo] = c
                if c != 0 and y + 1 > top:
                    top = y + 1
    i = 0
    for z in range(nz):
        for y in range(top):
            for x in range(x_lo, x_hi):
                for k in range(M):
                    cell_buf[i] = cells[z, y, x, k]
                    i += 1
    return i


@numba.njit(cache=True)
def unpack_slab(cells, counts, x_lo, x_hi, cell_buf, count_buf):
    """The inverse of pack_slab into the columns x_lo .. x_hi - 1: the rows
    above the highest occupied one are voids (cleared where they held
    grains before)."""
    nz, ny, M = cells.shape[0], cells.shape[1], cells.shape[3]
    top = 0
    for z in range(nz):
        for y in range(ny):
            for x in range(x_lo, x_hi):
                if count_buf[z, y, x - x_lo] != 0 and y + 1 > top:
                    top = y + 1
    i = 0
    for z in range(nz):
        for y in range(ny):
            for x in range(x_lo, x_hi):
                if y < top:
                    for k in range(M):
                        cells[z, y, x, k] = cell_buf[i]
                        i += 1
                elif counts[z, y, x] != 0:
                    for k in range(M):
                        cells[z, y, x, k] = 0
                counts[z, y, x] = count_buf[z, y, x - x_lo]
