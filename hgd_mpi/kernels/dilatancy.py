"""Dilatancy (mechanisms/dilatancy.py, docs/model.md "Dilatancy"): shear
lifts grains against gravity, so a sheared cell falls below the cap and
its voids become mobile.

Two kernels:

* `shear_rates`: gamma_dot = |d v_x / d y| of every owned cell from the
  time-averaged sideways velocity of the cells above and below (central
  differences; one-sided where a neighbour has no velocity; the floor and
  masked cells are at rest: a rough, no-slip base);
* `lift_substep`: on the vertical pairs of one parity, a grain of the
  donor (the cell towards g) swaps with a void at the same k of the
  receiver (the cell against g) while the donor holds more than its
  target n_t = M (nu_cs - b I), I = gamma_dot s_mean / sqrt(P / rho_s)
  (P the lithostatic pressure at the donor's row), and the receiver
  stays below its cap (the gate of section 3 holds for lifts
  too, so no cell is pushed past the cap).  Each candidate (grain below,
  void above, same k) moves with

      P = min(1, (n_d - n_t) (1 - exp(-gamma_dot dt / strain)) / n_cand),

  so a cell relaxes to its target over a shear strain `strain`; at most
  ceil(n_d - n_t) and cap_r - n_r of them, taken in cyclic order from a
  random start when more were accepted (as void migration does).

Random numbers: the words of the pair's lower cell's global index on
STREAM_MOVE with the sub-step's own id (kernels/void_migration.py's
layout), so a pair draws the same on every rank that computes it.
"""
import math

import numba
import numpy as np

from .void_migration import (_accept, _candidates, _draw_words, _global_linear, _move, _new_scratch, _MASK32,
                             _TWO32, substep_words)


@numba.njit(cache=True)
def shear_rates(v, owned, dy, out):
    """out[z, y, x] (owned cells, local indices from 0) = |d v / d y| from
    the padded velocity v (NaN where a cell has none: empty, or beyond
    the top); cells at rest (the floor's halo, masks) hold 0, set by the
    caller."""
    for lz in range(owned[0, 0], owned[0, 1]):
        for ly in range(owned[1, 0], owned[1, 1]):
            for lx in range(owned[2, 0], owned[2, 1]):
                c = v[lz, ly, lx]
                lo = v[lz, ly - 1, lx]
                hi = v[lz, ly + 1, lx]
                g = 0.0
                if not math.isnan(c):
                    if not math.isnan(lo) and not math.isnan(hi):
                        g = abs(hi - lo) / (2.0 * dy)
                    elif not math.isnan(hi):
                        g = abs(hi - c) / dy
                    elif not math.isnan(lo):
                        g = abs(c - lo) / dy
                out[lz - owned[0, 0], ly - owned[1, 0], lx - owned[2, 0]] = g


@numba.njit(cache=True)
def lift_substep(block, pairs, draw, params, faces, gamma):
    """One parity's lifts.  pairs = (local y of the lower cells, their
    global y); params = (cap, caps, wall, full, b, inv_speed, strain_dt,
    size_of_code, up, dense): full = M nu_cs; inv_speed[ly] = sqrt(rho_s /
    P) of the padded row ly (0 beyond the domain); strain_dt = dt / strain;
    up = gravity points up (a rotating drum: the donor is then the upper
    cell); dense = half the cap, the least a donor holds (dense material
    dilates: a free surface is no donor), while a receiver needs a grain
    (nothing is thrown into the empty cells above a surface); caps and wall
    as for void migration (empty: one cap, no masks).  gamma: the shear
    rate of the padded block (halos along y fresh).  faces: the y-face
    counts of [output] fields or 0-size.  Returns (largest probability
    used, number of lifts)."""
    cells, counts, owned, offset, gshape = block
    pair_lo, pair_gid = pairs
    key0, key1, step, substep = draw
    cap, caps, wall, full, b, inv_speed, strain_dt, size_of_code, up, dense = params
    has_wall = wall.size > 0
    per_cell_cap = caps.size > 0
    count_faces = faces.shape[0] > 0
    M = cells.shape[3]
    c3, order_c3 = substep_words(substep)
    mask, cand, accepted, rand = _new_scratch(M)
    every_layer = np.ones(mask.shape[0], dtype=np.uint8)
    p_max = 0.0
    total = 0
    for p in range(pair_lo.shape[0]):
        lj = pair_lo[p]
        gy = pair_gid[p]
        for lz in range(owned[0, 0], owned[0, 1]):
            gz = offset[0] + lz - owned[0, 0]
            for lx in range(owned[2, 0], owned[2, 1]):
                if has_wall and (wall[lz, lj, lx] or wall[lz, lj + 1, lx]):
                    continue
                don, rec = (lj + 1, lj) if up else (lj, lj + 1)
                g = gamma[lz, don, lx]
                n_d = counts[lz, don, lx]
                n_r = counts[lz, rec, lx]
                cap_r = caps[lz, rec, lx] if per_cell_cap else cap
                if g <= 0.0 or n_d < dense or n_r == 0 or n_r >= cap_r:
                    continue
                donor = cells[lz, don, lx]
                s_sum = 0.0
                for k in range(M):
                    s_sum += size_of_code[donor[k]]
                inertial = g * (s_sum / n_d) * inv_speed[don]
                excess = n_d - (full - b * inertial * M)
                if excess <= 0.0:
                    continue
                n_cand = _candidates(cells, lz, rec, lx, lz, don, lx, every_layer, M, mask, cand)
                if n_cand == 0:
                    continue
                prob = min(1.0, excess * (1.0 - math.exp(-g * strain_dt)) / n_cand)
                p_max = max(p_max, prob)
                gx = offset[2] + lx - owned[2, 0]
                gid = _global_linear(gz, gy, gx, gshape)
                c0 = gid & _MASK32
                hi = (gid >> np.uint64(32)) << np.uint64(16)
                _draw_words(n_cand, c0, hi, step, c3, key0, key1, rand)
                x = prob * _TWO32
                n_acc = 0
                for i in range(n_cand):
                    n_acc = _accept(i, x, n_acc, rand, accepted)
                room = min(int(math.ceil(excess)), cap_r - n_r)
                moved = _move(cells, lz, don, lx, lz, rec, lx, n_acc, room, n_cand, c0, hi, step, order_c3, key0, key1,
                              cand, accepted)
                if moved:
                    counts[lz, don, lx] -= moved
                    counts[lz, rec, lx] += moved
                    total += moved
                    if count_faces and lj >= owned[1, 0]:     # counted once: by the owner of the lower cell
                        faces[lz, lj, lx, 0] += -moved if up else moved   # net grains up across the face
                        faces[lz, lj, lx, 1] += moved
    return p_max, total
