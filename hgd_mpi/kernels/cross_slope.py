"""The angle-of-repose threshold of a sideways pair in 3-D, lowered by the
slope across it (docs/model.md, "Three dimensions").

In 3-D the slope that must not exceed tan(phi) is the gradient's
magnitude, sqrt(h_x^2 + h_z^2), not each component alone.  The gate of an
x pair (columns x, x+1 at z) therefore also reads the z-differences of the
columns around it: for each of its two columns the window mass (rows
j-2 .. j+2 of `wide`, the counts at the start of the sub-step) at z+1
minus that at z-1, a central difference over two cells (one-sided, doubled,
next to a wall or a mask).  D, the sum of the two, is four times the cross
slope in grains per cell; of it the gate counts c = max(|D|/4 - delta, 0)
with delta = half a grain (CROSS_ROUNDING of mechanisms/void_migration.py):
neighbouring columns at rest along the other axis stand floor(q) or
floor(q) + 1 grains apart, so the mean of two such pairs reads up to half
a grain above q on a flank at phi, and without the allowance the pairs
across it would erode that flank below phi (measured: 28.5 deg along the
axes for 30).  With S the pair's own window difference the pair moves while

    |S| > T_eff(g),  T_eff(g) = floor(g q + q') - floor(g q),
    q' = q |S| / sqrt(S^2 + c^2),

that is while S^2 + c^2 > q^2 (the slope's magnitude exceeds tan(phi)),
and at most down to q': the slope is brought back to tan(phi) along its
own direction, as a flow down the steepest descent would, rather than
by this component alone (which would level a pair beside a steep face
across it, and leave the heap below phi).  T_eff is T(g) = floor((g+1) q)
- floor(g q) with its step q shortened to q' from the pair's own edge
floor(g q) (g the pair's global index along its axis): T(g) - 1 <= T_eff
<= T(g) while q' > q - 1, with the lowered pairs (q - q' of them per
pair) as frequent near the g = 0 wall as far from it, so a run of pairs
at the same q' rests at q' per pair on average; with D = 0 it is T(g),
bit for bit.  (The staircase floor((g+1) q') - floor(g q') from g = 0
drifts from T(g) by g (q - q') grains along the axis, and raises or
lowers pairs far from the wall by a grain in a pattern that is the same
in every run: docs/model.md section 12.)  A z pair reads the
x-differences alike.  Everything is read from the counts at the start
of the sub-step and computed in the same floating point operations
everywhere, so the result is the same on every rank.

Under a tilted gravity (`[physics] gravity_direction`, -g = a, a unit
vector with a_y > 0) a surface rests while its normal makes at most phi
with a (docs/model.md, "Tilted gravity").  In grains per cell, with s =
(S, C) the pair's slope descending along its axis and across it (C the
signed cross slope, counted as above), the plane normal to g has the
slope s0 = cap (a_own, a_cross) / a_y.  tilted_thresholds brings s back
along the ray from s0: with d = s - s0, k = a_own d_own + a_cross d_cross,
the ray leaves the cone of rest at

    lambda* = q / (a_y (sqrt(|d|^2 - k^2) - k tan(phi)))

(no crossing when the denominator is <= 0: the whole ray rests), so the
pair moves while lambda* < 1, towards S* = s0_own + lambda* d_own, by the
same anchored staircase T_eff.  Untilted (a = (0, 1, 0)) this is the rule
above, q' = q |S| / sqrt(S^2 + c^2); on a level chute steeper than phi the
downhill threshold is negative, as in 2-D.
"""
import math

import numba
import numpy as np

NO_TILT = np.zeros(0)       # the tilt argument of an untilted gravity
NEVER = np.int64(1 << 40)   # a threshold no window difference reaches: that direction never moves


@numba.njit(inline="always", cache=True)
def _window_mass(wide, z, w, x):
    m = 0
    for i in range(5):
        m += wide[z, w + i - 2, x]
    return m


@numba.njit(inline="always", cache=True)
def _open(wall_rows, has_wall, valid, axis, index, z, w, x):
    """Is the neighbour column (z, x) (padded local indices; `index` its
    index along `axis`) inside the domain and unmasked in the window?"""
    if index < valid[axis, 0] or index >= valid[axis, 1]:
        return False
    if has_wall:
        for i in range(5):
            if wall_rows[z, w + i - 2, x]:
                return False
    return True


@numba.njit(inline="always", cache=True)
def _column_cross(wide, wall_rows, has_wall, valid, cross_axis, z, w, x):
    """Twice the cross slope at column (z, x), row w of wide, in grains per
    cell: the central difference of the window masses across cross_axis
    (0 = z, 2 = x), one-sided and doubled where one neighbour is beyond a
    wall or masked, 0 where both are."""
    if cross_axis == 0:
        zl, xl, zh, xh, index = z - 1, x, z + 1, x, z
    else:
        zl, xl, zh, xh, index = z, x - 1, z, x + 1, x
    lo_open = _open(wall_rows, has_wall, valid, cross_axis, index - 1, zl, w, xl)
    hi_open = _open(wall_rows, has_wall, valid, cross_axis, index + 1, zh, w, xh)
    if lo_open and hi_open:
        return _window_mass(wide, zh, w, xh) - _window_mass(wide, zl, w, xl)
    if hi_open:
        return 2 * (_window_mass(wide, zh, w, xh) - _window_mass(wide, z, w, x))
    if lo_open:
        return 2 * (_window_mass(wide, z, w, x) - _window_mass(wide, zl, w, xl))
    return 0


@numba.njit(inline="always", cache=True)
def _pair_rise(wide, wall_rows, has_wall, valid, axis, z, w, x, z2, x2):
    """D of the pair (z, x)-(z2, x2) along `axis`: the two columns'
    _column_cross across the other horizontal axis, summed (four times the
    rise towards +cross in grains per cell)."""
    cross_axis = 2 if axis == 0 else 0
    return (_column_cross(wide, wall_rows, has_wall, valid, cross_axis, z, w, x)
            + _column_cross(wide, wall_rows, has_wall, valid, cross_axis, z2, w, x2))


@numba.njit(inline="always", cache=True)
def _anchored(g, q, target):
    """The staircase of T(g) advanced by `target` from the pair's own step
    floor(g q): anchored at the pair, not at g = 0, where a step g q_eff
    would drift from g q by g (q - q_eff) and the far side of the domain
    would get thresholds unrelated to its T(g)."""
    return np.int64(math.floor(g * q + target + 1e-9)) - np.int64(math.floor(g * q + 1e-9))


@numba.njit(inline="always", cache=True)
def cross_threshold(threshold, diff, g, q, delta, wide, wall_rows, has_wall, valid, axis, z, w, x, z2, x2):
    """T_eff of the pair (z, x)-(z2, x2) along `axis` at row w of wide, with
    window difference diff (S, not 0), global index g along its axis, table
    threshold T(g) = `threshold` and rounding allowance delta (grains per
    cell; module docstring).  valid[a] = the
    padded local index range of the domain's columns along a (the whole
    range when periodic)."""
    cross = max(abs(_pair_rise(wide, wall_rows, has_wall, valid, axis, z, w, x, z2, x2)) / 4.0 - delta, 0.0)
    if cross == 0.0:
        return threshold
    q_eff = q * abs(diff) / math.sqrt(diff * diff + cross * cross)
    return _anchored(g, q, q_eff)           # <= T(g)


@numba.njit(inline="always", cache=True)
def tilted_thresholds(diff, g, q, delta, tilt, cap, wide, wall_rows, has_wall, valid, axis, z, w, x, z2, x2):
    """(t_ab, t_ba) of the pair (z, x)-(z2, x2) along `axis` at row w of wide
    under a tilted gravity (module docstring): window difference diff (S,
    any sign), global index g along its axis, q = cap tan(phi), rounding
    allowance delta, tilt = (a along the axis, a_y, a across it), cap the
    scalar cap.  The direction the pair does not move in gets NEVER."""
    d = _pair_rise(wide, wall_rows, has_wall, valid, axis, z, w, x, z2, x2)
    cross = max(abs(d) / 4.0 - delta, 0.0)
    if d > 0:
        cross = -cross          # d counts the rise towards +cross; s the descent
    a_own, a_y, a_cross = tilt[0], tilt[1], tilt[2]
    d_own = diff - cap * a_own / a_y
    d_cross = cross - cap * a_cross / a_y
    k = a_own * d_own + a_cross * d_cross
    denominator = a_y * (math.sqrt(max(d_own * d_own + d_cross * d_cross - k * k, 0.0)) - k * q / cap)
    if denominator <= q or d_own == 0.0:
        return NEVER, NEVER             # lambda* >= 1 (or no crossing): at rest
    target = cap * a_own / a_y + q / denominator * d_own
    if d_own > 0.0:                     # a donates until S = target
        return _anchored(g, q, target), NEVER
    return NEVER, _anchored(g, q, -target)
