"""Outlets: `[outlet]` (one) or `[[outlet]]` tables (any number).  After
each step an open outlet removes grains from its cells: every grain
(opening = 1, the default) or each grain with probability `opening`, drawn
from the counter RNG per cell and layer (kernels/outlet.py), so the result
does not depend on the ranks.  An optional schedule opens and closes it:
`schedule` = ascending times t_i [s], `states` = "open"/"closed" from each
t_i to the next; before the first time it is closed.  With refill = true
the removed grains are put back, with their sizes, on top of the domain:
each into the top open cell of a column (x, or (z, x) in 3-D) drawn
uniformly from the counter RNG (a rain over the top), and a grain whose cell is full waits and is
drawn again next step (docs/model.md, "Masks and outlets"): grains in the
domain plus grains waiting to go back stay constant exactly.

Outflow is counted per outlet and size class (integers, summed over ranks
at each snapshot) and written to the snapshot file's /outlets group:

    /outlets/grains    int64   (T, n_outlets, n_classes)  grains removed in the
                                                          interval ending at snapshot t
    /outlets/mass      float64 (T, n_outlets)             their mass [kg]
    /outlets/rate      float64 (T, n_outlets)             mass / interval [kg/s] (NaN at t = 0)
    /outlets/refilled  int64   (T, n_outlets)             grains put back in the interval
    /outlets/waiting   int64   (T, n_outlets)             grains waiting to go back
    attributes: class_edges [m] (n_classes + 1, log-spaced from s_min to
    s_max; smaller grains count in the first class, larger in the last),
    grain_mass [kg] = rho_s cell_size^3 / M (a solid cell of a slab one cell
    thick), x, y (n_outlets, 2): the outlets' ranges.

In 3-D an outlet is a box (x, y and z ranges, z by default the whole
depth) or a disc: y range, centre = [x, z] and radius (fraction of the
width), the cells whose centres lie within the radius of the vertical
axis through centre (docs/model.md, "Three dimensions").
"""
import bisect

import numpy as np
from mpi4py import MPI

from .. import sizes as size_codes
from ..kernels.outlet import ALL, drain_outlets, refill
from ..schema import FRACTION, Key, SceneError, cells_in
from .base import Mechanism, SubStep

N_CLASSES = 16          # size classes of the outflow's grading


def outlet_cells(scene, out):
    """((y first, stop), (x first, stop)) of an outlet's global cells (the
    bounding box of a disc in x)."""
    _, ny, nx = scene.shape
    if out["radius"] is not None:
        return cells_in(out["y"], ny), cells_in(_disc_range(out, 0), nx)
    return cells_in(out["y"], ny), cells_in(out["x"], nx)


def _disc_range(out, a):
    """The fraction range [centre - radius, centre + radius] of a disc along
    x (a = 0, the radius is a fraction of the width) in fractions of x."""
    c, r = out["centre"][a], out["radius"]
    return [max(0.0, c - r), min(1.0, c + r)]


def outlet_mask(scene, out, gz, gx):
    """bools (len(gz), len(gx)): the (z, x) columns of the outlet (3-D and
    2-D; in 2-D gz = [0])."""
    nz, _, nx = scene.shape
    gz, gx = np.asarray(gz), np.asarray(gx)
    if out["radius"] is not None:
        dz = (gz + 0.5) - out["centre"][1] * nz
        dx = (gx + 0.5) - out["centre"][0] * nx
        return dz[:, None] ** 2 + dx[None, :] ** 2 <= (out["radius"] * nx) ** 2
    (x0, x1) = cells_in(out["x"], nx)
    (z0, z1) = cells_in(out["z"], nz) if out["z"] is not None else (0, nz)
    return ((gz >= z0) & (gz < z1))[:, None] & ((gx >= x0) & (gx < x1))[None, :]


def class_edges(scene):
    """Edges [m] of the outflow's size classes."""
    if scene.s_max > scene.s_min:
        return np.geomspace(scene.s_min, scene.s_max, N_CLASSES + 1)
    return np.array([scene.s_min / 2 ** 0.5, scene.s_min * 2 ** 0.5])


def is_open(out, time):
    """Is the outlet open at `time` (its schedule; always without one)?"""
    if not out["schedule"]:
        return True
    i = bisect.bisect_right(out["schedule"], time) - 1
    return i >= 0 and out["states"][i] == "open"


class Outlet(Mechanism):
    name = "outlet"
    section = "outlet"
    keys = {
        "x": Key("range", None, "fraction of width", "grains whose cell centre lies in this x range ...",
                 length=(2,), default_text="required with [outlet]", **FRACTION),
        "y": Key("range", None, "fraction of height", "... and this y range are removed after each step "
                 "and counted", length=(2,), default_text="required with [outlet]", **FRACTION),
        "opening": Key("float", 1.0, "", "fraction of the outlet's grains removed per step (each grain "
                       "with this probability, from the counter RNG)", **FRACTION),
        "schedule": Key("list", [], "s", "times at which the outlet takes the next of `states` "
                        "(ascending; closed before the first)", lo=0.0, hi=1e12, length=tuple(range(1, 1025))),
        "states": Key("list", [], "", "the state from each time of `schedule` to the next",
                      choices=("open", "closed"), length=tuple(range(1, 1025))),
        "z": Key("range", None, "fraction of depth", "3-D: ... and this z range (default the whole depth)",
                 length=(2,), default_text="the whole depth", **FRACTION),
        "centre": Key("list", None, "fraction of width, depth", "3-D disc outlet: its centre [x, z] "
                      "(with radius, instead of x and z)", length=(2,), default_text="none", **FRACTION),
        "radius": Key("float", None, "fraction of width", "3-D disc outlet: the cells whose centres lie within "
                      "radius * nx cells of the vertical line through centre", lo=0.0, lo_open=True, hi=1.0,
                      default_text="none"),
        "refill": Key("bool", False, "", "put removed grains back, with their sizes, on top: each into the "
                      "top open cell of a column drawn at random (steady-state studies)"),
    }
    changes_counts = True
    counters = ("outflow",)
    # Under the warm-up's column of grains (x < 0.5), so that it drains in
    # the first step and the refill kernel runs.
    warmup = {"outlet": {"x": [0.0, 0.5], "y": [0.0, 0.2], "refill": True}}
    benchmark = {"outlet": {"x": [0.4, 0.6], "y": [0.0, 0.05]}}
    snapshot_group = "outlets"

    @classmethod
    def check(cls, scene):
        for n, out in enumerate(scene.data["outlet"]):
            where = f"{scene.source}: [outlet]" if isinstance(scene.raw["outlet"], dict) else \
                f"{scene.source}: [[outlet]] table {n + 1}"
            disc = out["radius"] is not None or out["centre"] is not None
            if disc and (scene.ndim != 3 or out["radius"] is None or out["centre"] is None
                         or out["x"] is not None or out["z"] is not None):
                raise SceneError(f"{where} a disc outlet needs a 3-D domain and both centre = [x, z] and radius, "
                                 f"without x or z ranges")
            if out["z"] is not None and scene.ndim != 3:
                raise SceneError(f"{where} z = {out['z']}: a {scene.ndim}-D domain has no z axis")
            if (out["x"] is None and not disc) or out["y"] is None:
                raise SceneError(f"{where} needs both x and y ranges (fractions of the "
                                 f"width and height, e.g. x = [0.4, 0.6], y = [0.0, 0.1])")
            (y0, y1), (x0, x1) = outlet_cells(scene, out)
            nz = scene.shape[0]
            if x0 >= x1 or y0 >= y1 or not outlet_mask(scene, out, np.arange(nz), np.arange(x0, x1)).any():
                raise SceneError(f"{where} x = {out['x']}, y = {out['y']}"
                                 + (f", z = {out['z']}" if out["z"] is not None else "")
                                 + (f", centre = {out['centre']}, radius = {out['radius']}" if disc else "")
                                 + " contains no cell centre")
            if len(out["schedule"]) != len(out["states"]):
                raise SceneError(f"{where} schedule = {out['schedule']} and states = {out['states']} must "
                                 f"have the same length (one state per time)")
            if any(b <= a for a, b in zip(out["schedule"], out["schedule"][1:])):
                raise SceneError(f"{where} schedule = {out['schedule']}: the times must be ascending "
                                 f"(each larger than the one before)")
            if scene.masks:
                from ..masks import wall_cells
                gz, gx = np.arange(nz), np.arange(x0, x1)
                walled = wall_cells(scene.masks, scene.shape, gz, np.arange(y0, y1), gx)
                if (walled | ~outlet_mask(scene, out, gz, gx)[:, None, :]).all():
                    raise SceneError(f"{where} x = {out['x']}, y = {out['y']}: every cell of the outlet is "
                                     f"masked ([[mask]]), so no grain can reach it")

    @classmethod
    def substeps(cls, scene):
        return [SubStep(30, None)]

    def __init__(self, sim):
        super().__init__(sim)
        sc, d, owned = self.scene, sim.decomp, sim.owned
        nz, ny, nx = sc.shape
        self.outlets = sc.data["outlet"]
        n_out = len(self.outlets)
        cols, which, gids = [], [], []
        my_z = np.arange(d.offset[0], d.offset[0] + d.local_shape[0])
        for o, out in enumerate(self.outlets):
            (y0, y1), (x0, x1) = outlet_cells(sc, out)
            my_x = np.arange(max(x0, d.offset[2]), min(x1, d.offset[2] + d.local_shape[2]))
            inside = outlet_mask(sc, out, my_z, my_x)
            for gz, gx in zip(my_z[np.nonzero(inside)[0]], my_x[np.nonzero(inside)[1]]):
                for gy in range(max(y0, d.offset[1]), min(y1, d.offset[1] + d.local_shape[1])):
                    cols.append((gz - d.offset[0] + owned[0, 0], gy - d.offset[1] + owned[1, 0],
                                 gx - d.offset[2] + owned[2, 0]))
                    which.append(o)
                    gids.append((int(gz) * ny + gy) * nx + int(gx))
        self.columns = np.array(cols, dtype=np.int64).reshape(-1, 3)
        self.outlet_of = np.array(which, dtype=np.int64)
        self.gids = np.array(gids, dtype=np.uint64)
        self.edges = class_edges(sc)
        sizes = size_codes.size_table()
        self.class_of_code = np.clip(np.searchsorted(self.edges, sizes, side="right") - 1,
                                     0, len(self.edges) - 2).astype(np.int64)
        n_cls = len(self.edges) - 1
        # Removed grains by outlet and class: this rank's, since the start
        # (rank 0 holds a restart's totals), and the global totals at the last snapshot.
        self.by_class = np.zeros((n_out, n_cls), dtype=np.int64)
        self.at_snapshot, self.time_at_snapshot = None, 0.0
        self.record = np.array([out["refill"] for out in self.outlets], dtype=np.bool_)
        self.refills = bool(self.record.any())
        self.refilled = np.zeros(n_out, dtype=np.int64)            # global, identical everywhere
        self.refilled_at_snapshot = np.zeros(n_out, dtype=np.int64)
        self.waiting = np.zeros((0, 4), dtype=np.uint64)           # global, identical everywhere
        self.taken = np.zeros((self.columns.shape[0] * sim.M if self.refills else 0, 4), dtype=np.uint64)
        self.grain_mass = sc.data["kinematics"]["density"] * sc.data["domain"]["cell_size"] ** 3 / sc.M
        if self.refills:
            # The global row of the top open cell of every column (z, x),
            # flat as gz * nx + gx, and the columns that have one (identical
            # on every rank; in 1-D and 2-D nz = 1 and a column is its gx).
            nz = sc.shape[0]
            top = np.full((nz, nx), ny - 1, dtype=np.int64)
            if sc.masks:
                from ..masks import wall_cells
                rows = np.arange(ny)
                top[...] = -1
                for gz in range(nz):
                    for x0 in range(0, nx, 4096):
                        gx = np.arange(x0, min(nx, x0 + 4096))
                        wall = wall_cells(sc.masks, sc.shape, [gz], rows, gx)[0]
                        top[gz, gx] = np.where(~wall, rows[:, None], -1).max(axis=0)
            self.top = top.ravel()
            self.open_cols = np.nonzero(self.top >= 0)[0].astype(np.int64)
            self.local_shape = np.array(d.local_shape, dtype=np.int64)

    def _thresholds(self, step):
        t = int(step) * self.scene.dt
        return np.array([(-1.0 if not is_open(out, t) else
                          ALL if out["opening"] >= 1.0 else out["opening"] * ALL)
                         for out in self.outlets], dtype=np.float64)

    def apply(self, substep, step, pairs):
        sim = self.sim
        cells, counts = sim.block[:2]
        removed, n_taken = drain_outlets(cells, counts, self.columns, self.outlet_of, self.gids,
                                         self._thresholds(step), self.class_of_code, self.by_class,
                                         self.record, self.taken, sim.key[0], sim.key[1], step)
        self.local_counters["outflow"] += removed
        changed = removed
        if self.refills:
            changed += self._refill(cells, counts, n_taken)
        return 0.0, changed

    def _refill(self, cells, counts, n_taken):
        """Collective: the grains every rank took, in one order (waiting
        ones first, then by outlet, cell and layer), go back on top; those
        whose top cell is full wait (identical on every rank)."""
        d = self.sim.decomp
        parts = d.comm.allgather(self.taken[:n_taken].copy())
        new = np.concatenate(parts) if parts else np.zeros((0, 4), dtype=np.uint64)
        if new.shape[0]:
            new = new[np.lexsort((new[:, 1], new[:, 0], new[:, 3]))]
        grains = np.concatenate([self.waiting, new]) if self.waiting.shape[0] else new
        if grains.shape[0] == 0:
            return 0
        placed = np.zeros(grains.shape[0], dtype=np.int32)
        refill(cells, counts, grains, self.open_cols, self.top, np.int64(self.scene.shape[2]), self.sim.owned,
               self.sim.offset, self.local_shape, self.sim.key[0], self.sim.key[1], np.uint64(self.sim.step_index),
               placed)
        placed_here = int(placed.sum())
        d.comm.Allreduce(MPI.IN_PLACE, placed, op=MPI.MAX)
        done = placed.astype(bool)
        self.refilled += np.bincount(grains[done, 3].astype(np.int64), minlength=len(self.outlets))
        self.waiting = grains[~done]
        return placed_here

    # ---------------------------------------------------------- snapshots
    def snapshot_layout(self):
        n_out, n_cls = self.by_class.shape
        return {"grains": ((n_out, n_cls), np.int64), "mass": ((n_out,), np.float64),
                "rate": ((n_out,), np.float64), "refilled": ((n_out,), np.int64),
                "waiting": ((n_out,), np.int64)}

    def snapshot_attrs(self):
        return {"class_edges": self.edges, "grain_mass": self.grain_mass,
                "x": np.array([o["x"] if o["x"] is not None else _disc_range(o, 0) for o in self.outlets]),
                "y": np.array([o["y"] for o in self.outlets])}

    def _totals(self):
        return self.sim.decomp.comm.allreduce(self.by_class, op=MPI.SUM)

    def snapshot_values(self):
        """The values of the snapshot being written (collective)."""
        total = self._totals()
        previous = self.at_snapshot
        interval = total - previous if previous is not None else total
        step_time = self.sim.time
        dt_snap = step_time - self.time_at_snapshot if previous is not None else np.nan
        self.at_snapshot, self.time_at_snapshot = total, step_time
        mass = interval.sum(axis=1) * self.grain_mass
        refilled = self.refilled - self.refilled_at_snapshot
        self.refilled_at_snapshot = self.refilled.copy()
        waiting = np.bincount(self.waiting[:, 3].astype(np.int64), minlength=len(self.outlets))
        with np.errstate(invalid="ignore", divide="ignore"):
            rate = mass / dt_snap if dt_snap and dt_snap > 0 else np.full(mass.shape, np.nan)
        return {"grains": interval, "mass": mass, "rate": rate, "refilled": refilled, "waiting": waiting}

    def state(self):
        """Global (collective): totals, the last snapshot's, waiting grains."""
        n_out = len(self.outlets)
        at = self.at_snapshot if self.at_snapshot is not None else np.full_like(self.by_class, -1)
        return {"by_class": self._totals(), "at_snapshot": at,
                "time_at_snapshot": np.array([self.time_at_snapshot]),
                "refilled": self.refilled, "refilled_at_snapshot": self.refilled_at_snapshot,
                "waiting": self.waiting if self.waiting.shape[0] else np.zeros((0, 4), dtype=np.uint64),
                "outlets": np.array([n_out])}

    def load_state(self, state):
        if not state:
            return
        self.by_class[...] = state["by_class"] if self.sim.decomp.rank == 0 else 0
        at = np.asarray(state["at_snapshot"])
        self.at_snapshot = None if (at < 0).any() else at.astype(np.int64)
        self.time_at_snapshot = float(state["time_at_snapshot"][0])
        self.refilled = np.asarray(state["refilled"], dtype=np.int64).copy()
        self.refilled_at_snapshot = np.asarray(state["refilled_at_snapshot"], dtype=np.int64).copy()
        self.waiting = np.asarray(state["waiting"], dtype=np.uint64).reshape(-1, 4).copy()
