"""Inlets: `[inlet]` (one) or `[[inlet]]` tables (any number) feed grains
into the domain at a mass rate, with sizes drawn from a feed distribution
(any of the [grains] distributions; the scene's [grains] by default).

Each table has a box (x, y: fractions of the width and height, as an
outlet's; in 3-D also z, the whole depth by default) and a placement mode
(in 3-D a column is a (z, x) column, numbered gz * nx + gx):

    region  each grain goes into a cell of the box drawn uniformly among its
            open (unmasked) cells: the box fills where it has voids;
    pour    a point or line above the heap: a column of the box (x: one cell
            wide for a point) drawn uniformly, the grain enters its top open
            cell inside y and falls from there;
    charge  a Gaussian spread over the free surface: a column drawn with the
            weight of a normal law (centre, width: fractions of the width)
            over the box's columns (in 3-D times one along z about
            centre_z, with the same standard deviation in cells), the grain lands on that column's free
            surface inside y (the highest cell holding a grain while it holds
            fewer than the cap ceil(nu_cs M), else the void above it; the
            cell above a masked one).

Inside the chosen cell the grain takes a layer k drawn uniformly, or the
first void layer after it.  A grain whose cell is full waits and is drawn
again the next step.

Rate: mass_rate [kg/s] (per cell of depth in 2-D, as the outflow's W; all of it in 3-D) is
R = mass_rate / m_g grains per second, m_g = rho_s dx^3 / M the mass of one
grain (one solid microstructural cell).  By the end of step n an inlet has
made N(n) = floor(R T_open((n + 1) dt)) grains, T_open(t) the time it has
been open in [0, t] (a schedule as the outlet's: ascending times, the state
"open" or "closed" from each to the next, closed before the first; always
open without one).  The counts are integers of the step number alone, so a
restart or any rank count makes the same grains.

Every draw comes from the counter RNG on STREAM_INLET, keyed on the inlet,
the grain's serial number and the step (kernels/inlet.py): the lattice is
bit-identical on any rank count and process grid.

Bookkeeping (exact integers, the same on every rank): grains in the domain =
initial + delivered by the inlets - removed by the outlets + put back by
refilling outlets, at every step.  Grains that wait are not in the domain.
Written to the snapshot file's /inlets group:

    /inlets/grains     int64   (T, n_inlets, n_classes)  grains delivered in the
                                                         interval ending at snapshot t
    /inlets/mass       float64 (T, n_inlets)             their mass [kg]
    /inlets/rate       float64 (T, n_inlets)             mass / interval [kg/s] (NaN at t = 0)
    /inlets/made       int64   (T, n_inlets)             grains made so far (delivered + waiting)
    /inlets/waiting    int64   (T, n_inlets)             grains waiting to enter
    attributes: class_edges [m] (the outlets' classes), grain_mass [kg], x, y
    (n_inlets, 2): the boxes, mode (the modes, comma-separated).

Overflow: an inlet whose waiting grains exceed what its target cells hold
(the box's open cells for region, one cell per column for pour and charge;
M grains a cell, the cap for charge) cannot deliver its rate; the run says when, writes a
checkpoint and stops (InletOverflow, a user error: exit status 2).
"""
import bisect
import math

import numpy as np
from mpi4py import MPI

from .. import sizes as size_codes
from ..kernels.inlet import BLOCKED_ROW, CHARGE, feed_codes, place, surface_rows
from ..schema import FRACTION, Key, SceneError, cells_in
from .base import Mechanism, SubStep
from .outlet import class_edges

MODES = ("region", "charge", "pour")        # in the order of kernels/inlet.py's codes
NO_WALL = np.zeros((0, 0, 0), dtype=np.uint8)


class InletOverflow(SceneError):
    """An inlet cannot deliver its rate: raised on every rank at the same
    step boundary (the waiting grains are the same everywhere)."""


def inlet_cells(scene, inlet):
    """((y first, stop), (x first, stop)) of an inlet's global cells."""
    _, ny, nx = scene.shape
    return cells_in(inlet["y"], ny), cells_in(inlet["x"], nx)


def inlet_z_cells(scene, inlet):
    """(z first, stop) of an inlet's global cells: its z range in 3-D (the
    whole depth by default), (0, 1) in 1-D and 2-D."""
    nz = scene.shape[0]
    return cells_in(inlet["z"], nz) if inlet.get("z") is not None else (0, nz)


def open_time(inlet, t):
    """Seconds the inlet has been open in [0, t] (its schedule)."""
    times = inlet["schedule"]
    if not times:
        return t
    total = 0.0
    for i, (start, state) in enumerate(zip(times, inlet["states"])):
        if start >= t:
            break
        end = times[i + 1] if i + 1 < len(times) else math.inf
        if state == "open":
            total += min(t, end) - start
    return total


def is_open(inlet, t):
    """Is the inlet open at time t?"""
    if not inlet["schedule"]:
        return True
    i = bisect.bisect_right(inlet["schedule"], t) - 1
    return i >= 0 and inlet["states"][i] == "open"


def grain_mass(scene):
    """Mass [kg] of one grain: a solid microstructural cell."""
    return scene.data["kinematics"]["density"] * scene.data["domain"]["cell_size"] ** 3 / scene.M


def _where(scene, n):
    return (f"{scene.source}: [inlet]" if isinstance(scene.raw["inlet"], dict)
            else f"{scene.source}: [[inlet]] table {n + 1}")


def _open_cells(scene, gz, rows, gx):
    """(len(gz), len(rows), len(gx)) bools: open (unmasked) cells."""
    if not scene.masks:
        return np.ones((len(gz), len(rows), len(gx)), dtype=bool)
    from ..masks import wall_cells
    return ~wall_cells(scene.masks, scene.shape, np.asarray(gz), np.asarray(rows), np.asarray(gx))


def _normal_cdf(x):
    return 0.5 * (1.0 + math.erf(x / math.sqrt(2.0)))


def _cell_weights(first, stop, n_cells, centre, width):
    """The normal law's mass (centre and standard deviation in fractions
    of the axis's n_cells) over each cell [g, g + 1) of first .. stop - 1."""
    return np.array([_normal_cdf(((g + 1) / n_cells - centre) / width) - _normal_cdf((g / n_cells - centre) / width)
                     for g in range(first, stop)])


def targets_of(scene, inlet):
    """(targets (n, 2) int64 of (row, column), weights (n,) or None): the
    open cells of a region; per column with an open cell inside y its top
    open row (pour); per column whose top cell inside y is open its lowest
    open row and the normal law's weight (charge).  A column is its global
    index c = gz * nx + gx (c = gx in 1-D and 2-D), in the order of (gz, gx)."""
    (y0, y1), (x0, x1) = inlet_cells(scene, inlet)
    z0, z1 = inlet_z_cells(scene, inlet)
    nx = scene.shape[2]
    rows = np.arange(y0, y1)
    # (z, x) columns of the box, flat, and its open cells (z, y, x).
    cols = (np.arange(z0, z1)[:, None] * nx + np.arange(x0, x1)[None, :]).ravel()
    cells = _open_cells(scene, np.arange(z0, z1), rows, np.arange(x0, x1))
    if inlet["mode"] == "region":
        iz, iy, ix = np.nonzero(cells)              # in (gz, gy, gx) order, as the 2-D (gy, gx)
        return np.stack([rows[iy], cols[iz * (x1 - x0) + ix]], axis=1).astype(np.int64), None
    opened = cells.transpose(1, 0, 2).reshape(rows.size, cols.size)       # (y, column)
    if inlet["mode"] == "pour":
        has = opened.any(axis=0)
        top = rows[::-1][np.argmax(opened[::-1], axis=0)]
        return np.stack([top[has], cols[has]], axis=1).astype(np.int64), None
    # A charge falls from above: only columns whose top cell inside y is open.
    has = opened[-1]
    lowest = rows[np.argmax(opened, axis=0)]
    centre = inlet["centre"] if inlet["centre"] is not None else 0.5 * (inlet["x"][0] + inlet["x"][1])
    weights = _cell_weights(x0, x1, nx, centre, inlet["width"])[None, :]
    if scene.ndim == 3:
        # Round: the same standard deviation in cells along z as along x.
        nz = scene.shape[0]
        centre_z = inlet["centre_z"] if inlet["centre_z"] is not None else 0.5 * (z0 + z1) / nz
        weights = _cell_weights(z0, z1, nz, centre_z, inlet["width"] * nx / nz)[:, None] * weights
    return np.stack([lowest[has], cols[has]], axis=1).astype(np.int64), weights.ravel()[has]


class Inlet(Mechanism):
    name = "inlet"
    section = "inlet"
    keys = {
        "mode": Key("choice", None, "", "where grains enter: \"region\" (voids of the box), \"charge\" "
                    "(a Gaussian over the free surface), \"pour\" (top open cell of a column of the box)",
                    choices=MODES, required=True),
        "x": Key("range", None, "fraction of width", "the box's x range (pour: the columns poured into, "
                 "one cell wide for a point; charge: the columns a grain may land in)", length=(2,),
                 required=True, **FRACTION),
        "y": Key("range", [0.0, 1.0], "fraction of height", "the box's y range (region: its rows; pour: "
                 "grains enter the top open cell inside it; charge: the surface is looked for inside it)",
                 length=(2,), **FRACTION),
        "mass_rate": Key("float", None, "kg/s", "feed rate while open, per cell of depth in 2-D, in all in 3-D "
                         "(grains per second = mass_rate / (rho_s cell_size^3 / M))", lo=0.0, lo_open=True,
                         hi=1e12, required=True),
        "grains": Key("grains", None, "", "the feed's size distribution: a table of [grains] keys "
                      "(distribution, sizes, fractions, ...)", default_text="the scene's [grains]"),
        "centre": Key("float", None, "fraction of width", "charge: centre of the Gaussian spread",
                      default_text="the middle of x", **FRACTION),
        "z": Key("range", None, "fraction of depth", "3-D: the box's z range", length=(2,),
                 default_text="the whole depth", **FRACTION),
        "centre_z": Key("float", None, "fraction of depth", "3-D charge: the Gaussian's centre along z (its "
                        "standard deviation is `width` along z too, in cells of the width: a round spread)",
                        default_text="the middle of z", **FRACTION),
        "width": Key("float", None, "fraction of width", "charge: standard deviation of the Gaussian spread",
                     lo=0.0, lo_open=True, hi=10.0, default_text="required with charge"),
        "schedule": Key("list", [], "s", "times at which the inlet takes the next of `states` "
                        "(ascending; closed before the first)", lo=0.0, hi=1e12, length=tuple(range(1, 1025))),
        "states": Key("list", [], "", "the state from each time of `schedule` to the next",
                      choices=("open", "closed"), length=tuple(range(1, 1025))),
    }
    changes_counts = True
    warmup = {"inlet": {"mode": "charge", "x": [0.0, 1.0], "width": 0.3, "mass_rate": 0.1}}
    benchmark = {"inlet": {"mode": "pour", "x": [0.45, 0.55], "mass_rate": 0.01}}
    snapshot_group = "inlets"

    @classmethod
    def check(cls, scene):
        """Each table's box, feed, mode keys and schedule.  The feed's sizes
        widen the scene's size range (s_min, s_max), which the time step
        and a restart's size check use."""
        from ..config import _check_grains, size_range
        for n, inlet in enumerate(scene.data["inlet"]):
            where = _where(scene, n)
            for key in ("z", "centre_z"):
                if inlet[key] is not None and scene.ndim != 3:
                    raise SceneError(f"{where} {key} = {inlet[key]}: a {scene.ndim}-D domain has no z axis")
            if inlet["grains"] is None:
                inlet["grains"] = dict(scene.data["grains"])
            else:
                inlet["grains"] = _check_grains(f"{where} grains", inlet["grains"])
            (y0, y1), (x0, x1) = inlet_cells(scene, inlet)
            if x0 >= x1 or y0 >= y1:
                nx = scene.shape[2]
                c = min(nx - 1, max(0, round(0.5 * (inlet["x"][0] + inlet["x"][1]) * nx - 0.5)))
                raise SceneError(f"{where} x = {inlet['x']}, y = {inlet['y']} contains no cell centre "
                                 f"(a point pour needs an x range holding one cell centre, e.g. "
                                 f"[{(c + 0.1) / nx:.4g}, {(c + 0.9) / nx:.4g}] for column {c})")
            z0, z1 = inlet_z_cells(scene, inlet)
            if z0 >= z1:
                raise SceneError(f"{where} z = {inlet['z']} contains no cell centre")
            opened = _open_cells(scene, np.arange(z0, z1), np.arange(y0, y1), np.arange(x0, x1))
            if not opened.any():
                raise SceneError(f"{where} x = {inlet['x']}, y = {inlet['y']}: every cell of the inlet is "
                                 f"masked ([[mask]]), so no grain can enter")
            if inlet["mode"] == "charge" and not opened[:, -1].any():
                raise SceneError(f"{where} x = {inlet['x']}, y = {inlet['y']}: the top cell of every column "
                                 f"is masked ([[mask]]), so a charge from above reaches no surface")
            if len(inlet["schedule"]) != len(inlet["states"]):
                raise SceneError(f"{where} schedule = {inlet['schedule']} and states = {inlet['states']} must "
                                 f"have the same length (one state per time)")
            if any(b <= a for a, b in zip(inlet["schedule"], inlet["schedule"][1:])):
                raise SceneError(f"{where} schedule = {inlet['schedule']}: the times must be ascending "
                                 f"(each larger than the one before)")
            if inlet["mode"] == "charge":
                if inlet["width"] is None:
                    raise SceneError(f"{where} mode = \"charge\" needs width (the Gaussian's standard "
                                     f"deviation, a fraction of the width in (0, 10])")
                c = inlet["centre"]
                if c is not None and not inlet["x"][0] <= c <= inlet["x"][1]:
                    raise SceneError(f"{where} centre = {c}: must lie in x = {inlet['x']}")
                c = inlet["centre_z"]
                if c is not None and inlet["z"] is not None and not inlet["z"][0] <= c <= inlet["z"][1]:
                    raise SceneError(f"{where} centre_z = {c}: must lie in z = {inlet['z']}")
            else:
                for key in ("centre", "width", "centre_z"):
                    if inlet[key] is not None:
                        raise SceneError(f"{where} {key} is only used with mode = \"charge\" "
                                         f"(mode = \"{inlet['mode']}\")")
            lo, hi = size_range(inlet["grains"])
            scene.s_min, scene.s_max = min(scene.s_min, lo), max(scene.s_max, hi)

    @classmethod
    def substeps(cls, scene):
        # First in a step: an overflow found in step n stops the run before
        # step n + 1 changes anything, so the checkpoint holds step n's end.
        return [SubStep(-2, None)]

    def __init__(self, sim):
        super().__init__(sim)
        sc = self.scene
        from ..initial import distribution_params
        self.inlets = sc.data["inlet"]
        n_in = len(self.inlets)
        self.grain_mass = grain_mass(sc)
        self.per_second = [inlet["mass_rate"] / self.grain_mass for inlet in self.inlets]
        self.mode = np.array([MODES.index(inlet["mode"]) for inlet in self.inlets], dtype=np.int64)
        self.feeds = [distribution_params(inlet["grains"]) for inlet in self.inlets]
        found = [targets_of(sc, inlet) for inlet in self.inlets]
        width = max(t.shape[0] for t, _ in found)
        self.targets = np.full((n_in, width, 2), -1, dtype=np.int64)
        self.rows = np.full((n_in, 1 + width), -1, dtype=np.int64)
        self.cumulative = np.ones((n_in, width), dtype=np.float64)
        for o, (t, weights) in enumerate(found):
            self.targets[o, :t.shape[0]] = t
            self.rows[o, 0] = t.shape[0]
            if weights is not None:
                c = np.cumsum(weights)
                self.cumulative[o, :c.size] = c / c[-1]
        from .void_migration import smallest_count_at_or_above
        self.cap = smallest_count_at_or_above(sc.data["physics"]["nu_cs"], sc.M)     # a charge's packing
        self.limit = np.where(self.mode == CHARGE, self.cap, sc.M).astype(np.int64)
        self.capacity = self.rows[:, 0] * self.limit
        self.charges = [o for o in range(n_in) if self.mode[o] == CHARGE]
        self.y_range = [inlet_cells(sc, inlet)[0] for inlet in self.inlets]
        self.nx = np.int64(sc.shape[2])             # a target column is gz * nx + gx
        self.edges = class_edges(sc)
        self.class_of_code = np.clip(np.searchsorted(self.edges, size_codes.size_table(), side="right") - 1,
                                     0, len(self.edges) - 2).astype(np.int64)
        # Global and identical on every rank: grains made per inlet, those
        # delivered by inlet and size class, the waiting ones (serial,
        # code, inlet), the totals at the last snapshot.
        self.made = np.zeros(n_in, dtype=np.int64)
        self.by_class = np.zeros((n_in, len(self.edges) - 1), dtype=np.int64)
        self.waiting = np.zeros((0, 3), dtype=np.uint64)
        self.at_snapshot, self.time_at_snapshot = None, 0.0
        self.overflow = None

    # ---------------------------------------------------------- a step
    def _local_shape(self):
        # Read from the decomposition at every call: every table of the
        # inlet is global, so only this ties it to the block (which a
        # rebalancing may move).
        return np.array(self.sim.decomp.local_shape, dtype=np.int64)

    def made_by(self, o, step):
        """Grains inlet o has made by the start of `step`."""
        return int(math.floor(self.per_second[o] * open_time(self.inlets[o], step * self.scene.dt)))

    def _new_grains(self, step):
        parts = []
        for o in range(len(self.inlets)):
            total = self.made_by(o, step + 1)
            n = total - int(self.made[o])
            if n <= 0:
                continue
            dist, params = self.feeds[o]
            codes = np.empty(n, dtype=np.uint16)
            feed_codes(np.uint64(self.made[o]), n, o, self.sim.key[0], self.sim.key[1], dist, params, codes)
            rows = np.empty((n, 3), dtype=np.uint64)
            rows[:, 0] = np.arange(self.made[o], total, dtype=np.uint64)
            rows[:, 1] = codes
            rows[:, 2] = o
            parts.append(rows)
            self.made[o] = total
        return parts

    def _charge_rows(self, grains):
        """The surface row of every charge inlet's columns this step
        (collective: one allreduce, only when a charge has grains)."""
        if not self.charges or not np.isin(grains[:, 2], self.charges).any():
            return
        sim = self.sim
        found = []
        for o in self.charges:
            n = int(self.rows[o, 0])
            out = np.empty(n, dtype=np.int64)
            y0, y1 = self.y_range[o]
            surface_rows(sim.counts, np.int32(self.cap), sim.wall if sim.wall is not None else NO_WALL,
                         np.ascontiguousarray(self.targets[o, :n, 1]), self.nx, y0, y1, sim.owned, sim.offset,
                         self._local_shape(), out)
            found.append(out)
        found = np.concatenate(found)
        sim.decomp.comm.Allreduce(MPI.IN_PLACE, found, op=MPI.MAX)
        at = 0
        for o in self.charges:
            n = int(self.rows[o, 0])
            row = found[at:at + n]
            at += n
            row = np.where(row < 0, self.targets[o, :n, 0], row)          # an empty column: its lowest open row
            self.rows[o, 1:1 + n] = np.where(row == BLOCKED_ROW, -1, row)

    def apply(self, substep, step, pairs):
        if self.overflow is not None:
            raise InletOverflow(self.overflow)
        sim = self.sim
        parts = self._new_grains(int(step))
        grains = np.concatenate([self.waiting] + parts) if parts else self.waiting
        if grains.shape[0] == 0:
            return 0.0, 0
        self._charge_rows(grains)
        placed = np.zeros(grains.shape[0], dtype=np.int32)
        cells, counts = sim.block[:2]
        place(cells, counts, grains, self.mode, self.limit, self.targets, self.cumulative, self.rows, self.nx, sim.owned,
              sim.offset, self._local_shape(), sim.key[0], sim.key[1], np.uint64(step), placed)
        here = int(placed.sum())
        sim.decomp.comm.Allreduce(MPI.IN_PLACE, placed, op=MPI.MAX)
        done = placed.astype(bool)
        np.add.at(self.by_class, (grains[done, 2].astype(np.int64),
                                  self.class_of_code[grains[done, 1].astype(np.int64)]), 1)
        self.waiting = grains[~done]
        self._check_overflow(int(step))
        return 0.0, here

    def _check_overflow(self, step):
        waiting = np.bincount(self.waiting[:, 2].astype(np.int64), minlength=len(self.inlets))
        for o in np.nonzero(waiting > self.capacity)[0]:
            inlet, dt = self.inlets[o], self.scene.dt
            self.overflow = (
                f"{_where(self.scene, int(o))} overflowed in step {step} (t = {(step + 1) * dt:.6g} s): "
                f"{int(waiting[o])} grains wait to enter, more than its {int(self.rows[o, 0])} target "
                f"cell(s) hold ({int(self.capacity[o])}, {int(self.limit[o])} each), which are full; it feeds "
                f"{self.per_second[o] * dt:.4g} grains per step (mass_rate = {inlet['mass_rate']:g} kg/s); "
                f"lower mass_rate or close the inlet earlier (schedule)")
            break

    # ---------------------------------------------------------- totals
    def delivered(self):
        """Grains delivered so far, per inlet (global)."""
        return self.by_class.sum(axis=1)

    # ---------------------------------------------------------- snapshots
    def snapshot_layout(self):
        n_in, n_cls = self.by_class.shape
        return {"grains": ((n_in, n_cls), np.int64), "mass": ((n_in,), np.float64),
                "rate": ((n_in,), np.float64), "made": ((n_in,), np.int64), "waiting": ((n_in,), np.int64)}

    def snapshot_attrs(self):
        attrs = {"class_edges": self.edges, "grain_mass": self.grain_mass,
                 "x": np.array([i["x"] for i in self.inlets]), "y": np.array([i["y"] for i in self.inlets]),
                 "mode": ",".join(i["mode"] for i in self.inlets)}
        if self.scene.ndim == 3:
            attrs["z"] = np.array([i["z"] if i["z"] is not None else [0.0, 1.0] for i in self.inlets])
        return attrs

    def snapshot_values(self):
        total = self.by_class.copy()
        previous = self.at_snapshot
        interval = total - previous if previous is not None else total
        now = self.sim.time
        dt_snap = now - self.time_at_snapshot if previous is not None else np.nan
        self.at_snapshot, self.time_at_snapshot = total, now
        mass = interval.sum(axis=1) * self.grain_mass
        with np.errstate(invalid="ignore", divide="ignore"):
            rate = mass / dt_snap if dt_snap and dt_snap > 0 else np.full(mass.shape, np.nan)
        waiting = np.bincount(self.waiting[:, 2].astype(np.int64), minlength=len(self.inlets))
        return {"grains": interval, "mass": mass, "rate": rate, "made": self.made.copy(), "waiting": waiting}

    def state(self):
        at = self.at_snapshot if self.at_snapshot is not None else np.full_like(self.by_class, -1)
        return {"made": self.made, "by_class": self.by_class, "at_snapshot": at,
                "time_at_snapshot": np.array([self.time_at_snapshot]),
                "waiting": self.waiting if self.waiting.shape[0] else np.zeros((0, 3), dtype=np.uint64)}

    def load_state(self, state):
        if not state:
            return
        self.made = np.asarray(state["made"], dtype=np.int64).copy()
        self.by_class = np.asarray(state["by_class"], dtype=np.int64).copy()
        at = np.asarray(state["at_snapshot"])
        self.at_snapshot = None if (at < 0).any() else at.astype(np.int64)
        self.time_at_snapshot = float(state["time_at_snapshot"][0])
        self.waiting = np.asarray(state["waiting"], dtype=np.uint64).reshape(-1, 3).copy()
