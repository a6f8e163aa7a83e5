"""Inertia (docs/model.md, "Inertia"): the kernels of the velocity field.

Every spatial cell carries a downward speed vy >= 0 and a sideways speed
vx (m/s, float32 in the padded block, arithmetic in float64).  Three
kernels use them:

* void migration's vertical sub-step (kernels.void_migration.vertical_substep,
  given the speeds as its `flight` argument): a grain above a void falls
  with the larger of the void-migration probability and the flight
  probability of its cell's speed, P_fl = min(1, P_drift(vy dt/dy) M / (M -
  n_rec)) (flight_probability): the factor M / (M - n_rec) turns "a grain
  above a void" into "a grain", so that the material of a cell moves at vy
  whatever the receiver holds (below its cap);
* lateral_advection_substep moves grains of a column with vx > 0 into
  voids of the column to the right (vx < 0: to the left) with the same
  flight probability along x, up to the receiver's cap;
* update_velocity, once per step after every move: the momentum the moves
  carried (mass-weighted mixing in the receiving cell, from the step's face
  counts), then gravity in flight, inelastic contact, deflection and
  Coulomb friction.

Random numbers: the vertical kernel draws exactly the words void migration
draws; the sideways kernel draws on its own sub-step ids (6, 7), the
leftward direction on the FREE_SLOT bit, all by global pair index, so the
result does not depend on the ranks.
"""

import numba
import numpy as np

from .void_migration import (FREE_SLOT, _MASK32, _TWO32, _accept, _candidates, _draw_words, _global_linear,
                             _move, _new_scratch, flight_probability, substep_words)


# What carries material in contact ([inertia] contact): the slowest solid
# cell of the three below, the one straight below, their mean speed, or
# the one straight below with the free-fall-arch bound across the row.
CONTACT_SLOWEST, CONTACT_COLUMN, CONTACT_MEAN, CONTACT_ARCH = 0, 1, 2, 3
CONTACT_RULES = ("slowest", "column", "mean", "arch")


@numba.njit(cache=True)
def lateral_advection_substep(block, pairs, draw, params, faces, vx):
    """Sideways flight across the x pairs (pair_lo[p], pair_lo[p] + 1) of
    one parity: the grains of the left column move into voids of the right
    one with flight_probability(vx_left dt/dx) when vx_left > 0, those of
    the right column into voids of the left one when vx_right < 0; both
    directions' candidates are taken from the cells at the start of the
    pair (disjoint layers), and a receiver takes at most what keeps it
    below its cap (cyclic order from a random start when more were
    accepted).  params = (cap, step_per_cell = dt/dx, wall, caps) as for
    void migration.  Returns the number of moves."""
    cells, counts, owned, offset, gshape = block
    pair_lo, pair_gid = pairs
    key0, key1, step, substep = draw
    cap, step_per_cell, wall, caps = params
    has_wall = wall.size > 0
    per_cell_cap = caps.size > 0
    count_faces = faces.shape[0] > 0
    M = cells.shape[3]
    c3, order_c3 = substep_words(substep)
    back_c3 = c3 | np.uint64(FREE_SLOT)
    back_order_c3 = order_c3 | np.uint64(FREE_SLOT)
    mask, cand_r, accepted_r, rand_r = _new_scratch(M)       # the rightward moves' (and both's mask pass)
    _, cand_l, accepted_l, rand_l = _new_scratch(M)          # the leftward moves'
    every_layer = np.ones(4 * ((M + 3) // 4), dtype=np.uint8)
    total = 0
    for p in range(pair_lo.shape[0]):
        x = pair_lo[p]
        gx = pair_gid[p]
        for z in range(owned[0, 0], owned[0, 1]):
            gz = offset[0] + z - owned[0, 0]
            for y in range(owned[1, 0], owned[1, 1]):
                if has_wall and (wall[z, y, x] or wall[z, y, x + 1]):
                    continue
                va = np.float64(vx[z, y, x])
                vb = np.float64(vx[z, y, x + 1])
                if va <= 0.0 and vb >= 0.0:
                    continue
                n_a = counts[z, y, x]
                n_b = counts[z, y, x + 1]
                cap_a = caps[z, y, x] if per_cell_cap else cap
                cap_b = caps[z, y, x + 1] if per_cell_cap else cap
                gid = _global_linear(gz, offset[1] + y - owned[1, 0], gx, gshape)
                c0 = gid & _MASK32
                hi = (gid >> np.uint64(32)) << np.uint64(16)
                # Both directions' candidates and draws from the cells at the start of the pair.
                n_ab = 0
                n_right = 0
                if va > 0.0 and n_a > 0 and n_b < cap_b:
                    n_right = _candidates(cells, z, y, x + 1, z, y, x, every_layer, M, mask, cand_r)
                    if n_right:
                        _draw_words(n_right, c0, hi, step, c3, key0, key1, rand_r)
                        x_ab = flight_probability(va * step_per_cell, n_b, M) * _TWO32
                        for i in range(n_right):
                            n_ab = _accept(i, x_ab, n_ab, rand_r, accepted_r)
                n_ba = 0
                n_left = 0
                if vb < 0.0 and n_b > 0 and n_a < cap_a:
                    n_left = _candidates(cells, z, y, x, z, y, x + 1, every_layer, M, mask, cand_l)
                    if n_left:
                        _draw_words(n_left, c0, hi, step, back_c3, key0, key1, rand_l)
                        x_ba = flight_probability(-vb * step_per_cell, n_a, M) * _TWO32
                        for i in range(n_left):
                            n_ba = _accept(i, x_ba, n_ba, rand_l, accepted_l)
                ab = 0
                if n_ab:
                    ab = _move(cells, z, y, x, z, y, x + 1, n_ab, cap_b - n_b, n_right, c0, hi, step, order_c3,
                               key0, key1, cand_r, accepted_r)
                ba = 0
                if n_ba:
                    ba = _move(cells, z, y, x + 1, z, y, x, n_ba, cap_a - n_a, n_left, c0, hi, step, back_order_c3,
                               key0, key1, cand_l, accepted_l)
                if ab or ba:
                    counts[z, y, x] += ba - ab
                    counts[z, y, x + 1] += ab - ba
                    total += ab + ba
                    if count_faces and x >= owned[2, 0]:
                        faces[z, y, x, 0] += ab - ba
                        faces[z, y, x, 1] += ab + ba
    return total


@numba.njit(cache=True)
def arch_bound(counts, vy, wall, z, y, x, gx, nx, periodic_x, n_contact, arch_rise):
    """The largest downward speed of a cell in contact under the free-fall
    arch (contact = "arch"), from v_s, the slower of its two row neighbours
    that can carry (solid, or a mask at speed 0; beyond a smooth side wall
    nothing carries; inf when neither can).  Material at rest beside a
    flowing channel is the foot of a 45-degree arch standing on its face,
    so the centre of the channel's i-th cell in from it (i = 0, 1, ...)
    lies s = (i + 1/2) dx under the arch and has fallen from rest over s at
    most: v <= sqrt(2 g s), whatever the height of the material above (the
    arch carries it).  Column by column: sqrt(g dx) beside material at
    rest (v_s = 0), else sqrt(v_s^2 + 2 g dx); arch_rise = 2 g dx."""
    has_wall = wall.size > 0
    slower = np.inf
    for dxs in (-1, 1):
        gxs = gx + dxs
        if (gxs < 0 or gxs >= nx) and not periodic_x:
            continue
        if has_wall and wall[z, y, x + dxs] != 0:
            slower = 0.0
        elif counts[z, y, x + dxs] >= n_contact:
            slower = min(slower, max(np.float64(vy[z, y, x + dxs]), 0.0))
    if slower == np.inf:
        return np.inf
    if slower == 0.0:
        return np.sqrt(0.5 * arch_rise)          # half a cell from the arch's foot
    return np.sqrt(slower * slower + arch_rise)


@numba.njit(cache=True)
def update_velocity(counts, vy, vx, faces_y, faces_x, owned, offset, gshape, periodic, wall, n_contact,
                    cap, g_dt, max_speed, friction_dv, deflection, new_vy, new_vx, contact_rule=0,
                    arch_rise=0.0):
    """The velocity of every owned cell after the step's moves
    (docs/model.md, "Inertia"), into new_vy, new_vx (owned shape, float64).
    counts: this step's final counts, halos fresh; vy, vx: the speeds at
    the start of the step, halos fresh; faces_y[.., 1]: the grains that fell
    into the cell across its top face this step; faces_x[.., 0/1]: net
    (+x) and total moves across the right face of the cell, halos fresh;
    periodic: (y, x) flags; wall: masked cells of the padded block (empty
    without masks); contact_rule: CONTACT_SLOWEST, CONTACT_COLUMN,
    CONTACT_MEAN or CONTACT_ARCH ([inertia] contact); arch_rise: 2 g dx,
    the growth of v_y^2 allowed from one column to the next under
    CONTACT_ARCH.  Returns the number of cells whose speed was clipped at
    max_speed."""
    has_wall = wall.size > 0
    has_y = faces_y.shape[0] > 0
    has_x = faces_x.shape[0] > 0
    clipped = 0
    for z in range(owned[0, 0], owned[0, 1]):
        for y in range(owned[1, 0], owned[1, 1]):
            gy = offset[1] + y - owned[1, 0]
            for x in range(owned[2, 0], owned[2, 1]):
                gx = offset[2] + x - owned[2, 0]
                oz, oy, ox = z - owned[0, 0], y - owned[1, 0], x - owned[2, 0]
                n = counts[z, y, x]
                if n <= 0:
                    new_vy[oz, oy, ox] = 0.0
                    new_vx[oz, oy, ox] = 0.0
                    continue
                # Momentum carried by the grains that arrived (at their donor's speed).
                inflow = 0
                py = 0.0
                px = 0.0
                if has_y:
                    f = faces_y[z, y, x, 1]
                    inflow += f
                    py += f * np.float64(vy[z, y + 1, x])
                    px += f * np.float64(vx[z, y + 1, x])
                if has_x:
                    from_left = (faces_x[z, y, x - 1, 1] + faces_x[z, y, x - 1, 0]) // 2
                    from_right = (faces_x[z, y, x, 1] - faces_x[z, y, x, 0]) // 2
                    inflow += from_left + from_right
                    py += from_left * np.float64(vy[z, y, x - 1]) + from_right * np.float64(vy[z, y, x + 1])
                    px += from_left * np.float64(vx[z, y, x - 1]) + from_right * np.float64(vx[z, y, x + 1])
                stay = max(n - inflow, 0)
                total = stay + inflow
                v_down = (stay * np.float64(vy[z, y, x]) + py) / total
                v_side = (stay * np.float64(vx[z, y, x]) + px) / total
                # Support: the cell below and the two diagonally below (an arch
                # rests on its feet), each solid when it holds at least
                # n_contact grains (speed: its own) or is the floor or a mask
                # (speed 0); beyond a smooth side wall nothing carries.
                support = np.inf
                if gy == 0 and not periodic[0]:
                    support = 0.0
                elif contact_rule == CONTACT_COLUMN or contact_rule == CONTACT_ARCH:
                    # Only the cell straight below carries, at its speed.
                    if has_wall and wall[z, y - 1, x] != 0:
                        support = 0.0
                    elif counts[z, y - 1, x] >= n_contact:
                        support = max(np.float64(vy[z, y - 1, x]), 0.0)
                else:
                    n_solid = 0
                    speed_sum = 0.0
                    for dxs in range(-1, 2):
                        gxs = gx + dxs
                        if dxs != 0 and (gshape[2] == 1 or
                                         ((gxs < 0 or gxs >= gshape[2]) and not periodic[1])):
                            continue
                        if has_wall and wall[z, y - 1, x + dxs] != 0:
                            support = 0.0
                            n_solid += 1
                        elif counts[z, y - 1, x + dxs] >= n_contact:
                            speed = max(np.float64(vy[z, y - 1, x + dxs]), 0.0)
                            support = min(support, speed)
                            speed_sum += speed
                            n_solid += 1
                    if contact_rule == CONTACT_MEAN and n_solid > 0:
                        support = speed_sum / n_solid
                if support == np.inf:
                    v_down = v_down + g_dt                  # in flight
                else:
                    # In contact: it falls with what carries it, never faster.
                    landed = min(v_down + g_dt, support)
                    lost = max(v_down - landed, 0.0)
                    v_down = landed
                    if lost > 0.0 and deflection > 0.0 and gshape[2] > 1:
                        # Towards the side whose cell in this row holds fewer grains
                        # (a wall or a mask reads as a full cell).
                        n_l = cap if ((gx == 0 and not periodic[1]) or (has_wall and wall[z, y, x - 1] != 0)) \
                            else counts[z, y, x - 1]
                        n_r = cap if ((gx == gshape[2] - 1 and not periodic[1]) or
                                      (has_wall and wall[z, y, x + 1] != 0)) else counts[z, y, x + 1]
                        if n_r < n_l:
                            v_side += deflection * lost
                        elif n_l < n_r:
                            v_side -= deflection * lost
                    if contact_rule == CONTACT_ARCH and gshape[2] > 1:
                        v_down = min(v_down, arch_bound(counts, vy, wall, z, y, x, gx, gshape[2], periodic[1],
                                                        n_contact, arch_rise))
                    # Coulomb friction on the material it rests on: |vx| falls by mu g dt.
                    if v_side > 0.0:
                        v_side = max(v_side - friction_dv, 0.0)
                    else:
                        v_side = min(v_side + friction_dv, 0.0)
                if v_down > max_speed:
                    v_down = max_speed
                    clipped += 1
                if abs(v_side) > max_speed:
                    v_side = max_speed if v_side > 0.0 else -max_speed
                    clipped += 1
                new_vy[oz, oy, ox] = v_down
                new_vx[oz, oy, ox] = v_side
    return clipped
