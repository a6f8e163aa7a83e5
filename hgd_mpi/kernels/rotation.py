"""[rotation] (docs/model.md, "The drum in the lab frame"): the kernel that
carries the bed across the faces of one axis at a prescribed speed.

The speed across each face comes from a stream function on the cell
corners (mechanisms/rotation.py), so the face fluxes of every cell add up
to zero: the carried field has no divergence, also where the drum's wall
cuts the lattice in steps.  Across a face of speed w (m/s, +axis), the
donor (the lower cell for w > 0, the upper for w < 0) gives

    m = floor(n_donor |w| dt/d + U)

of its grains to voids of the receiver (cyclic candidate order from a
random start), U uniform in (0, 1).  m is n_donor |w| dt/d on average:
the material of the cell moves at |w| exactly.  U is one draw per line
of faces (a row for x faces, a column for y faces) and step, the same
for the step's two parity sub-steps: in a bed of equal counts every face
of a line then moves the same number of grains, so a cell gives what it
receives and the bed keeps its density; independent draws per face would
make the counts random walks as the bed turns (docs/model.md says what
that did).  A pair takes part only when both its cells hold at least
bed_min grains at the start of the pair (the bed: the drum carries no
grain into the air above it), and a receiver is filled at most to
`limit` grains.

Random numbers: U by the line's global index and the step on the
sub-step field `line_id` (STREAM_MOVE), the start of the candidate order
by the global index of the pair's lower cell on the sub-step's own id
(STREAM_ORDER), so the result does not depend on the ranks.
"""
import math

import numba
import numpy as np

from ..rng import philox4x32, uniform01
from .void_migration import _MASK32, _candidates, _global_linear, _move, _new_scratch, substep_words


@numba.njit(cache=True)
def carry_substep(block, axis, pairs, draw, params, faces, w):
    """The carried moves across the pairs (pair_lo[p], pair_lo[p] + 1) of
    one parity along axis (1 = y, 2 = x).  params = (limit, step_per_cell
    = dt/d, wall, bed_min, side_min, line_id): a donor gives only when it
    holds at least bed_min grains, an x receiver takes only when it holds
    at least side_min (a y receiver: any); w: float32 of the padded block, the
    speed across the face between a cell and its +axis neighbour (m/s);
    faces: the axis's face move counts of [output] fields, or a 0-size
    array.  Returns the number of moves."""
    cells, counts, owned, offset, gshape = block
    pair_lo, pair_gid = pairs
    key0, key1, step, substep = draw
    limit, step_per_cell, wall, bed_min, side_min, line_id = params
    has_wall = wall.size > 0
    count_faces = faces.shape[0] > 0
    M = cells.shape[3]
    line_c3, _ = substep_words(line_id)     # the lines' uniforms on the move stream of line_id
    _, order_c3 = substep_words(substep)
    scratch = _new_scratch(M)
    every_layer = np.ones(4 * ((M + 3) // 4), dtype=np.uint8)
    accepted = scratch.accepted
    other = 2 if axis == 1 else 1          # the axis along a line of faces
    n_other = owned[other, 1] - owned[other, 0]
    # One uniform per line of faces: a row (x faces) or a column (y faces).
    shared = np.empty((owned[0, 1] - owned[0, 0], n_other))
    for z in range(owned[0, 0], owned[0, 1]):
        gz = offset[0] + z - owned[0, 0]
        for i in range(owned[other, 0], owned[other, 1]):
            line = np.uint64(gz) * np.uint64(gshape[other]) + np.uint64(offset[other] + i - owned[other, 0])
            u = philox4x32(line & _MASK32, (line >> np.uint64(32)) << np.uint64(16), step, line_c3, key0, key1)
            shared[z - owned[0, 0], i - owned[other, 0]] = uniform01(u[0])
    total = 0
    for p in range(pair_lo.shape[0]):
        lo = pair_lo[p]
        for z in range(owned[0, 0], owned[0, 1]):
            gz = offset[0] + z - owned[0, 0]
            for i in range(owned[other, 0], owned[other, 1]):
                if axis == 1:
                    ya, xa, yb, xb = lo, i, lo + 1, i
                else:
                    ya, xa, yb, xb = i, lo, i, lo + 1
                speed = np.float64(w[z, ya, xa])
                if speed == 0.0 or (has_wall and (wall[z, ya, xa] or wall[z, yb, xb])):
                    continue
                n_a = counts[z, ya, xa]
                n_b = counts[z, yb, xb]
                if speed > 0.0:
                    yd, xd, yr, xr, n_d, n_r = ya, xa, yb, xb, n_a, n_b
                else:
                    yd, xd, yr, xr, n_d, n_r = yb, xb, ya, xa, n_b, n_a
                if n_d < bed_min or n_d == 0 or n_r >= limit or (axis == 2 and n_r < side_min):
                    continue
                m = int(math.floor(n_d * abs(speed) * step_per_cell + shared[z - owned[0, 0], i - owned[other, 0]]))
                if m == 0:
                    continue
                n_cand = _candidates(cells, z, yr, xr, z, yd, xd, every_layer, M, scratch.mask, scratch.cand)
                if n_cand == 0:
                    continue
                for k in range(n_cand):
                    accepted[k] = k
                if axis == 1:
                    gid = _global_linear(gz, pair_gid[p], offset[2] + i - owned[2, 0], gshape)
                else:
                    gid = _global_linear(gz, offset[1] + i - owned[1, 0], pair_gid[p], gshape)
                c0 = gid & _MASK32
                hi = (gid >> np.uint64(32)) << np.uint64(16)
                moved = _move(cells, z, yd, xd, z, yr, xr, n_cand, min(m, limit - n_r), n_cand, c0, hi, step,
                              order_c3, key0, key1, scratch.cand, accepted)
                counts[z, yd, xd] -= moved
                counts[z, yr, xr] += moved
                total += moved
                if count_faces and lo >= owned[axis, 0]:     # counted once: by the owner of the lower cell
                    faces[z, ya, xa, 0] += moved if speed > 0.0 else -moved   # net grains across, +axis
                    faces[z, ya, xa, 1] += moved
    return total
