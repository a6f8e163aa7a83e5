"""Grain sizes are stored as 16-bit codes on a fixed logarithmic grid.

    code 0            a void
    code c in 1..65535   a grain of diameter  2 ** ((c - 32768) / 1024)  metres

so sizes from 2.3e-10 m to 4.3e9 m are representable, 1024 codes per factor
of two: a stored size is within 0.034 % of the requested one (relative step
2**(1/1024) - 1 = 0.068 %).  Powers of two (in metres) are exact.

Why codes and not floats: a lattice cell costs 2 bytes instead of 4 or 8
(the dense-bed target is 4 bytes per cell with halos and everything), the
grid is the same on every rank and in every restart, and crushing (a later
issue) can produce any smaller size on the same grid.  Kernels never take
logarithms: they look sizes up in tables indexed by code.
"""
import numpy as np

VOID = 0
CODE_ZERO = 32768          # code of a 1 m grain
CODES_PER_OCTAVE = 1024
N_CODES = 65536
MIN_SIZE = 2.0 ** ((1 - CODE_ZERO) / CODES_PER_OCTAVE)
MAX_SIZE = 2.0 ** ((N_CODES - 1 - CODE_ZERO) / CODES_PER_OCTAVE)


def encode(size):
    """Nearest code for size(s) in metres (array or scalar); sizes must be > 0."""
    s = np.asarray(size, dtype=np.float64)
    if np.any(~(s > 0)):
        raise ValueError("grain sizes must be positive")
    c = np.rint(np.log2(s) * CODES_PER_OCTAVE) + CODE_ZERO
    if np.any(c < 1) or np.any(c > N_CODES - 1):
        raise ValueError(f"grain size outside the representable range "
                         f"[{MIN_SIZE:.3g}, {MAX_SIZE:.3g}] m")
    return c.astype(np.uint16)


def decode(codes):
    """Sizes in metres for codes; voids (code 0) become 0."""
    c = np.asarray(codes)
    s = size_table()[c.astype(np.intp)]
    return s


_TABLE = None


def size_table():
    """float64[65536]: size in metres of each code, 0 for the void code."""
    global _TABLE
    if _TABLE is None:
        c = np.arange(N_CODES, dtype=np.float64)
        t = np.exp2((c - CODE_ZERO) / CODES_PER_OCTAVE)
        t[VOID] = 0.0
        t.setflags(write=False)
        _TABLE = t
    return _TABLE


def inverse_size_table():
    """float64[65536]: 1/size of each code, 0 for the void code."""
    t = size_table()
    inv = np.zeros_like(t)
    inv[1:] = 1.0 / t[1:]
    return inv
