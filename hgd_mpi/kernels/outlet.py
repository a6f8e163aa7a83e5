"""Outlets: grains in the outlet cells are removed after every step."""
import numba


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
