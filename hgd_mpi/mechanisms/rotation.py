"""A drum in the lab frame (docs/model.md, "The drum in the lab frame"):
gravity stays along -y, the drum's wall is a fixed [[mask]], and the bed
is carried round by the drum as a prescribed rigid rotation about the
drum's centre c,

    v = Omega x (r - c):   v_x = -Omega (y - y_c),   v_y = Omega (x - x_c)

(counter-clockwise for Omega > 0).  Runs when the scene has a
`[rotation]` section; a scene without it takes none of this.

The rotation moves grains into voids of the neighbour the donor cell's
velocity points to, along x and along y, each grain of a donor with the
flight probability of [inertia] at the speed |v| of the donor's centre
(kernels/void_migration.flight_probability): P_drift(|v| dt/d) M / (M -
n_rec), capped at 1, which moves a lone grain |v| dt/d cells a step
exactly (docs/model.md 4a, "Exact rates") and the material of a cell at
|v| whatever the receiver holds.  Along x the kernel is the inertia
mechanism's sideways flight (kernels/inertia.lateral_advection_substep)
fed the prescribed v_x; along y its twin (kernels/rotation.py).  Every
cell holding grains is carried: the rotation does not know where the
flowing layer is (docs/model.md says what follows from that).

A receiver is filled at most to M grains, not to the cap ceil(nu_cs M):
a bed at the cap has no void a cap-limited move could fill, so it would
not turn at all.  Void migration, which keeps its cap, relaxes the
surface with the angle-of-repose gate along x at phi, as in a heap.

Sub-steps: 15-16 the y pairs of each parity, 17-18 the x pairs (each
axis's parity order drawn per step), after void migration (0-3).  No
state: the speed field follows from the scene.
"""
import math

import numpy as np

from .. import gravity
from ..kernels.rotation import carry_substep
from ..rates import DRIFT
from ..rng import STREAM_MOVE
from ..schema import Key, SceneError
from .base import Mechanism, SubStep
from .void_migration import bulk_min_grains

Z_AXIS, Y_AXIS, X_AXIS = 0, 1, 2
Y_SUBSTEPS = (15, 16)        # after void migration (0-3) and the grain pairs (8-9)
X_SUBSTEPS = (17, 18)


def centre_cells(scene):
    """The drum's centre (x_c, y_c) in cells from the domain's lower left corner."""
    cx, cy = scene.data["rotation"]["centre"]
    return cx * scene.shape[2], cy * scene.shape[1]


class Rotation(Mechanism):
    name = "rotation"
    section = "rotation"
    keys = {
        "rate": Key("float", None, "rad/s", "Omega of the drum turning in the lab frame (counter-clockwise for "
                    "Omega > 0): the bed is carried at v = Omega x (r - c), gravity stays along -y "
                    "(docs/model.md, \"The drum in the lab frame\")", lo=-50.0, hi=50.0,
                    default_text="none: it must be given"),
        "centre": Key("list", [0.5, 0.5], "", "the drum's centre c as [x, y] fractions of the domain's width "
                      "and height", length=(2,), lo=0.0, hi=1.0),
    }
    changes_counts = True
    warmup_alone = True          # it needs a closed mask and no tilt: not the shared warm-up scene
    # (one polygon: a frame, the square's edge and a hole in it, joined by a slit across y = 0.5, between cell centres)
    warmup = {"rotation": {"rate": 1.0}, "physics": {"gravity_angle": 0.0},
              "mask": {"kind": "polygon", "vertices": [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [0.0, 0.52],
                                                      [0.2, 0.52], [0.2, 0.8], [0.8, 0.8], [0.8, 0.2], [0.2, 0.2],
                                                      [0.2, 0.48], [0.0, 0.48]]}}

    # ---------------------------------------------------------- the scene
    @classmethod
    def check(cls, scene):
        where = f"{scene.source}: [rotation]"
        if scene.data["rotation"]["rate"] is None:
            raise SceneError(f"{where} needs rate (rad/s, in [-50, 50]): how fast the drum turns")
        if scene.ndim != 2 or scene.shape[1] < 2 or scene.shape[2] < 2:
            raise SceneError(f"{where} is built for 2-D scenes ([domain] shape = [nx, ny], both at least 2); "
                             f"this scene is {scene.ndim}-D with shape {list(scene.shape[::-1][:scene.ndim])}")
        if gravity.angle(scene) != 0.0 or gravity.rotation(scene) != 0.0:
            raise SceneError(f"{where} turns the drum in the lab frame, where gravity stays along -y: it needs "
                             f"[physics] gravity_angle = 0 and gravity_rotation = 0 (the drum's frame is "
                             f"gravity_rotation without [rotation])")
        for other, why in (("inertia", "both move grains at a speed of their own and keep the step's face "
                                       "counts"),
                           ("dilatancy", "its friction gate reads gravity's tilt, which is 0 in the lab frame, "
                                         "and its shear would read the rotation's flux as shear")):
            if scene.runs(other):
                raise SceneError(f"{where} with [{other}] is not built ({why})")
        from ..masks import global_wall
        wall = global_wall(scene) if scene.masks else np.zeros(scene.shape[1:], dtype=bool)
        edges = np.concatenate([wall[0], wall[-1], wall[:, 0], wall[:, -1]])
        if not edges.all():
            raise SceneError(f"{where} carries the bed round inside the drum's wall: it needs a [[mask]] that "
                             f"covers the domain's outer rows and columns (the drum: the material inside a "
                             f"closed mask)")

    @classmethod
    def rates(cls, scene):
        """The fastest open cell moves its grains with P_drift(|Omega| r_max dt/dx):
        its own group (the carried moves compete for no void of another sweep)."""
        return [("max P_carry", cls._largest_speed(scene) / scene.data["domain"]["cell_size"], DRIFT, 1.0)]

    @classmethod
    def reported_rates(cls, scene):
        return {"max P_carry": (cls._largest_speed(scene) / scene.data["domain"]["cell_size"], DRIFT)}

    @classmethod
    def _largest_speed(cls, scene):
        w_x, w_y = face_speeds(scene)
        return float(max(np.abs(w_x).max(), np.abs(w_y).max()))

    @classmethod
    def substeps(cls, scene):
        return [SubStep(Y_SUBSTEPS[0], STREAM_MOVE, Y_AXIS, 0, flip=True),
                SubStep(Y_SUBSTEPS[1], STREAM_MOVE, Y_AXIS, 1, flip=True),
                SubStep(X_SUBSTEPS[0], STREAM_MOVE, X_AXIS, 0, flip=True),
                SubStep(X_SUBSTEPS[1], STREAM_MOVE, X_AXIS, 1, flip=True)]

    # ---------------------------------------------------------- a run
    def __init__(self, sim):
        super().__init__(sim)
        sc = self.scene
        dx = sc.data["domain"]["cell_size"]
        face_x, face_y = face_speeds(sc)
        # This block's faces (halos included: a pair across a cut is decided
        # by both ranks, with the same speed); 0 beyond the domain.
        self.wx = np.zeros(sim.counts.shape, dtype=np.float32)
        self.wy = np.zeros(sim.counts.shape, dtype=np.float32)
        _, ny, nx = sc.shape
        gy = np.arange(sim.counts.shape[Y_AXIS]) - sim.owned[Y_AXIS, 0] + sim.offset[Y_AXIS]
        gx = np.arange(sim.counts.shape[X_AXIS]) - sim.owned[X_AXIS, 0] + sim.offset[X_AXIS]
        iy, ix = np.flatnonzero((gy >= 0) & (gy < ny)), np.flatnonzero((gx >= 0) & (gx < nx))
        self.wx[0][np.ix_(iy, ix)] = face_x[np.ix_(gy[iy], gx[ix])]
        self.wy[0][np.ix_(iy, ix)] = face_y[np.ix_(gy[iy], gx[ix])]
        wall = sim.wall if sim.wall is not None else np.zeros((0, 0, 0), dtype=np.uint8)
        cap = sim.mechanisms["void_migration"].cap
        # Receivers fill up to M, not to the cap (module docstring); the bed:
        # cells holding half the cap or more.
        self._params = {axis: (np.int64(sc.M), sc.dt / dx, wall, np.int64(bulk_min_grains(cap)), np.int64(line))
                        for axis, line in ((Y_AXIS, Y_SUBSTEPS[0]), (X_AXIS, X_SUBSTEPS[0]))}

    def apply(self, substep, step, pairs):
        sim = self.sim
        w = self.wx if substep.axis == X_AXIS else self.wy
        moved = carry_substep(sim.block, substep.axis, pairs, sim.draw(step, substep.id), self._params[substep.axis],
                              sim.face_counts[substep.axis], w)
        return 0.0, moved


def face_speeds(scene):
    """(w_x, w_y), (ny, nx) each: the speed [m/s] across the face between a
    cell and its +x (+y) neighbour, from the stream function of the rigid
    rotation on the cell corners, psi = -Omega r^2 / 2 (v_x = d psi/dy,
    v_y = -d psi/dx), r from the drum's centre.  Corners that touch a
    masked cell (or lie on the domain's edge) take one value, the mean of
    psi over those on the wall's edge (touching an open cell too), so no grain crosses into the wall and every open cell's
    fluxes add up to zero.  Away from the wall w_x = -Omega (y - y_c) and
    w_y = Omega (x - x_c) at the face's middle."""
    from ..masks import global_wall
    _, ny, nx = scene.shape
    dx = scene.data["domain"]["cell_size"]
    omega = float(scene.data["rotation"]["rate"])
    cx, cy = centre_cells(scene)
    Y, X = np.mgrid[0:ny + 1, 0:nx + 1].astype(np.float64)
    psi = -0.5 * omega * ((X - cx) ** 2 + (Y - cy) ** 2) * dx * dx
    wall = global_wall(scene)
    padded = np.ones((ny + 2, nx + 2), dtype=bool)
    padded[1:-1, 1:-1] = wall
    touches = padded[:-1, :-1] | padded[1:, :-1] | padded[:-1, 1:] | padded[1:, 1:]
    open_by = ~(padded[:-1, :-1] & padded[1:, :-1] & padded[:-1, 1:] & padded[1:, 1:])
    boundary = touches & open_by            # the corners on the wall's edge
    if boundary.any():
        psi[touches] = psi[boundary].mean()
    w_x = np.zeros((ny, nx))
    w_y = np.zeros((ny, nx))
    w_x[:, :-1] = (psi[1:, 1:-1] - psi[:-1, 1:-1]) / dx       # the face x = i + 1, rows j .. j + 1
    w_y[:-1, :] = -(psi[1:-1, 1:] - psi[1:-1, :-1]) / dx      # the face y = j + 1, columns i .. i + 1
    return w_x, w_y


def period(scene):
    """One revolution of the drum [s]."""
    return 2.0 * math.pi / abs(float(scene.data["rotation"]["rate"]))
