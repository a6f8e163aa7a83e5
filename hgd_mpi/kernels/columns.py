"""Small per-column helpers shared by the kernels."""
import numba


@numba.njit(inline="always", cache=True)
def column_sum(col, M, table):
    """Sum of table[col[k]] over the M cells of a column, as four partial
    sums in a fixed order: the same bits on every rank (no reassociation),
    without one long floating-point dependency chain."""
    s0 = s1 = s2 = s3 = 0.0
    k = 0
    while k + 4 <= M:
        s0 += table[col[k]]
        s1 += table[col[k + 1]]
        s2 += table[col[k + 2]]
        s3 += table[col[k + 3]]
        k += 4
    while k < M:
        s0 += table[col[k]]
        k += 1
    return (s0 + s1) + (s2 + s3)


@numba.njit(inline="always", cache=True)
def local_column(c, nx, offset, local_shape):
    """(z, x) in this rank's block (unpadded local indices) of the global
    column c = gz * nx + gx (nx the domain's width; c = gx in 1-D and 2-D),
    or (-1, -1) when another rank owns it."""
    lz = c // nx - offset[0]
    lx = c % nx - offset[2]
    if lz < 0 or lz >= local_shape[0] or lx < 0 or lx >= local_shape[2]:
        return -1, -1
    return lz, lx
