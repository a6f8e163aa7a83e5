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
