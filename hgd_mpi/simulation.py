"""The time loop on one rank's block: sub-steps, halo exchanges, outlet,
and gathering global fields.

A step is the fixed sequence of sub-steps of the mechanisms the scene names
    void migration:  0: y pairs with even lower index   1: y pairs, odd
                     2: x pairs, even                   3: x pairs, odd (2-D)
    grain rules:     8: y pairs, even                   9: y pairs, odd
                     (segregation and mixing, prescribed kinematics)
each preceded by a halo exchange on the sides where a pair of that
sub-step straddles the block boundary.  Then crushing (local to each
column, no halo) and the outlet.  The grain rules also need the horizontally averaged
solid-fraction profile (for the lithostatic pressure): an allreduce of
integer row counts, only when the mixing model or crushing uses it.
"""
import math
import time

import numpy as np
from mpi4py import MPI

from . import sizes as size_codes
from .config import load_scene
from .decomposition import CartesianDecomposition, exchange_axis
from .initial import fill_initial
from . import kinematics
from .kernels.crushing import crush_step
from .kernels.grain_rules import grain_substep
from .kernels.outlet import drain
from .kernels.stats import column_stats
from .kernels.void_migration import lateral_substep, vertical_substep
from .rng import seed_key

Y_AXIS, X_AXIS = 1, 2
VOID_VERTICAL, VOID_LATERAL, GRAIN = "void vertical", "void lateral", "grain"
GRAIN_SUBSTEP_BASE = 8


def smallest_count_at_or_above(fraction, M):
    """Smallest integer n with n / M >= fraction (exact, not float ceil)."""
    n = max(0, math.ceil(fraction * M) - 1)
    while n / M < fraction:
        n += 1
    return n


def largest_count_at_or_below(fraction, M):
    """Largest integer n with n / M <= fraction."""
    n = math.floor(fraction * M) + 1
    while n / M > fraction:
        n -= 1
    return n


class ProbabilityError(RuntimeError):
    """A move probability above 1 was needed (identical on every rank)."""


class Simulation:
    """One scene on the ranks of `comm`.  Every method is collective."""

    def __init__(self, scene, comm=None, grid=None):
        self.scene = load_scene(scene)
        sc = self.scene
        comm = MPI.COMM_WORLD if comm is None else comm
        self.decomp = CartesianDecomposition(comm, sc.shape, sc.periodic, grid or sc.grid)
        d = self.decomp
        self.M = sc.M
        self.key = seed_key(sc.seed)
        self.cells = np.zeros(d.padded_shape + (self.M,), dtype=np.uint16)
        self.counts = np.zeros(d.padded_shape, dtype=np.int32)
        fill_initial(self.cells, self.counts, d, sc, self.key)
        self._build_tables()
        self._build_schedule()
        self._build_outlet()
        self.step_index = 0
        self.outflow_local = 0
        self.broken_local = 0
        self.halo_seconds = 0.0         # wall time in halo exchanges (for scaling studies)
        self._row_cache = None          # see _row_profile
        if self.scene.crushing:
            self._build_crushing()
        # dt bounds the probabilities over the initial size range; crushing
        # makes smaller grains, for which P_up (s_h/s)^e and P_seg (s_b - s_a)/s_mean
        # can grow.  Then every step checks the largest one used.
        self._check_probabilities = self.scene.crushing and (self.scene.void_migration or self.scene.segregation)
        self.initial_grains = self.total_grains()

    # ---------------------------------------------------------- set-up
    def _build_tables(self):
        """Size tables (every mechanism) and the void-migration tables and
        gates (only when void migration runs)."""
        sc, phy = self.scene, self.scene.data["physics"]
        dx = sc.data["domain"]["cell_size"]
        size = size_codes.size_table()
        self.size_of_code = size
        self.inv_size_of_code = size_codes.inverse_size_table()
        if not sc.void_migration:
            return
        e = phy["segregation_exponent"]
        self.exponent = float(e)
        self.pow_neg_e = np.zeros_like(size)
        self.pow_neg_e[1:] = size[1:] ** (-e)
        self.adv_scale = sc.u * sc.dt / dx          # P_up = adv_scale (s_h / s)^e
        # floor(P_lat * 2**32) for every code up to s_max (no larger grain
        # can occur; smaller ones appear when crushing makes fines, and P_lat
        # ~ s is smaller for them); the draw is an integer comparison.
        hi = int(size_codes.encode(sc.s_max))
        p_lat = phy["alpha"] * sc.u * sc.dt / dx ** 2 * size[1:hi + 1]
        self.lat_threshold = np.zeros(size.shape, dtype=np.uint64)
        self.lat_threshold[1:hi + 1] = np.floor(p_lat * 4294967296.0).astype(np.uint64)
        self.cap = smallest_count_at_or_above(phy["nu_cs"], self.M)
        mu = math.tan(math.radians(phy["repose_angle"]))
        self.dnu_lim = phy["nu_cs"] * mu / (1.0 + mu)
        self.grad_lim = largest_count_at_or_below(self.dnu_lim, self.M)

    def _build_schedule(self):
        """The sub-steps of one step, in order: (kind, axis, sub-step id,
        local lower indices, their global indices, need low halo, need high)."""
        d, sc = self.decomp, self.scene
        self.schedule = []
        if sc.void_migration:
            axes = [Y_AXIS] + ([X_AXIS] if sc.shape[2] > 1 else [])
            for n_axis, axis in enumerate(axes):
                kind = VOID_VERTICAL if axis == Y_AXIS else VOID_LATERAL
                for parity in (0, 1):
                    self.schedule.append((kind, axis, 2 * n_axis + parity) + d.pairs(axis, parity))
        if sc.segregation or sc.mixing:
            for parity in (0, 1):
                self.schedule.append((GRAIN, Y_AXIS, GRAIN_SUBSTEP_BASE + parity) + d.pairs(Y_AXIS, parity))
            self._grain_heights = kinematics.interface_heights(sc.shape[1])
            self._grain_uses_pressure = sc.mixing and sc.data["mixing"]["model"] == "shear_inertial"
            self._mix_power = kinematics.mixing_size_power(sc.data["mixing"]["model"]) if sc.mixing else 0.0
        self.owned = d.owned
        self.offset = np.array(d.offset, dtype=np.int64)
        self.gshape = np.array(d.shape, dtype=np.int64)

    def _build_crushing(self):
        cr = self.scene.data["crushing"]
        size = self.size_of_code
        self.crush_volume = (size / cr["s_ref"]) ** 3
        self.crush_min_code = int(size_codes.encode(cr["min_size"]))
        self.crush_inv_two_beta2 = 1.0 / (2.0 * cr["cushioning_width"] ** 2)
        self._row_centres = (np.arange(self.scene.shape[1]) + 0.5) / self.scene.shape[1]
        # The stress the grains have already borne (a lithostatic column
        # starts carrying its own weight).
        self._sigma_old = self.crushing_stress(self.time)

    def crushing_stress(self, t):
        """Vertical stress [Pa] at each global row: the prescribed history at
        time t, or the weight of the grains above the row's centre (collective)."""
        cr = self.scene.data["crushing"]
        ny = self.scene.shape[1]
        if cr["stress"] == "prescribed":
            return np.full(ny, float(np.interp(t, cr["time"], cr["sigma"])))
        nu_row, pressure = self._row_profile()
        sc = self.scene
        half = 0.5 * sc.data["kinematics"]["density"] * sc.data["physics"]["g"] * sc.data["domain"]["cell_size"]
        return pressure + half * nu_row

    def _crush(self, step):
        sc, cr = self.scene, self.scene.data["crushing"]
        w, ref = cr["weibull_modulus"], cr["sigma_ref"]
        sigma_new = self.crushing_stress(self.time + sc.dt)
        static = np.maximum(0.0, (sigma_new / ref) ** w - (self._sigma_old / ref) ** w)
        self._sigma_old = np.maximum(self._sigma_old, sigma_new)
        if cr["strain_hazard"] > 0:
            kin = sc.data["kinematics"]
            gd = kinematics.shear_rate(kin, self._row_centres) * kinematics.time_factor(kin, self.time)
            flow = cr["strain_hazard"] * np.abs(gd) * sc.dt * (sigma_new / ref) ** w
        else:
            flow = np.zeros_like(static)
        self.broken_local += crush_step(self.cells, self.owned, self.offset, self.gshape, self.key[0],
                                        self.key[1], step, static, flow, self.crush_volume,
                                        self.size_of_code, self.crush_min_code,
                                        self.crush_inv_two_beta2, cr["fragment_min"], cr["fragment_max"])

    def _row_profile(self):
        """(nu of each global row averaged over x and z, lithostatic pressure
        at each interface).  Collective; integer row counts are summed over
        ranks, so every rank computes the same bits.  Within a step the grain
        rules and crushing share one evaluation (grain swaps and crushing do
        not change the counts); anything that changes counts clears it."""
        if self._row_cache is not None:
            return self._row_cache
        d, sc = self.decomp, self.scene
        rows = np.zeros(sc.shape[1], dtype=np.int64)
        owned = self.counts[d.owned_slices()]
        rows[d.offset[1]:d.offset[1] + d.local_shape[1]] = owned.sum(axis=(0, 2), dtype=np.int64)
        rows = d.comm.allreduce(rows, op=MPI.SUM)
        nu_row = rows / (sc.shape[0] * sc.shape[2] * self.M)
        above = np.concatenate([np.cumsum(nu_row[::-1])[::-1][1:], [0.0]])
        dy = sc.data["domain"]["cell_size"]
        self._row_cache = nu_row, sc.data["kinematics"]["density"] * sc.data["physics"]["g"] * dy * above
        return self._row_cache

    def lithostatic_pressure(self):
        """Pressure [Pa] at every interface j (between global rows j and j+1):
        rho_s g dy times the solid fraction of all rows above (collective)."""
        return self._row_profile()[1]

    def grain_coefficients(self):
        """(seg, mix) per interface at the current time: P_seg = seg (s_b -
        s_a)/s_mean and P_mix = mix s_mean^power (see kernels.grain_rules)."""
        sc = self.scene
        kin = sc.data["kinematics"]
        dy = sc.data["domain"]["cell_size"]
        gd = kinematics.shear_rate(kin, self._grain_heights) * kinematics.time_factor(kin, self.time)
        seg = (sc.data["segregation"]["S"] * np.abs(gd) * sc.dt / dy if sc.segregation
               else np.zeros_like(gd))
        if sc.mixing:
            pressure = self.lithostatic_pressure() if self._grain_uses_pressure else None
            mix = kinematics.mixing_coefficient(sc.data["mixing"], gd, pressure, kin["density"], sc.dt, dy)
        else:
            mix = np.zeros_like(gd)
        return seg, mix

    def _build_outlet(self):
        d = self.decomp
        self.outlet_columns = np.empty((0, 3), dtype=np.int64)
        if not self.scene.has_outlet:
            return
        (y0, y1), (x0, x1) = self.scene.outlet_cells
        cols = []
        for gy in range(max(y0, d.offset[1]), min(y1, d.offset[1] + d.local_shape[1])):
            for gx in range(max(x0, d.offset[2]), min(x1, d.offset[2] + d.local_shape[2])):
                cols.append((self.owned[0, 0], gy - d.offset[1] + self.owned[1, 0],
                             gx - d.offset[2] + self.owned[2, 0]))
        if cols:
            self.outlet_columns = np.array(cols, dtype=np.int64)

    # ---------------------------------------------------------- stepping
    def _refresh_halo(self, axis, low, high):
        t0 = time.perf_counter()
        for index in exchange_axis(self.cells, self.decomp, axis, low, high):
            sl = [slice(None)] * 3
            sl[axis] = index
            sl = tuple(sl)
            self.counts[sl] = np.count_nonzero(self.cells[sl], axis=-1)
        self.halo_seconds += time.perf_counter() - t0

    def step(self, n=1):
        """Advance n time steps."""
        k0, k1 = self.key
        for _ in range(n):
            step = np.uint64(self.step_index)
            # Void migration moves grains between rows: a new profile.
            self._row_cache = None
            grain = None
            p_max = 0.0
            for kind, axis, substep, lo, gid, need_low, need_high in self.schedule:
                self._refresh_halo(axis, need_low, need_high)
                if kind == GRAIN and grain is None:
                    grain = self.grain_coefficients()
                if lo.size == 0:
                    continue
                if kind == VOID_VERTICAL:
                    p_max = max(p_max, vertical_substep(self.cells, self.counts, lo, gid, self.owned, self.offset,
                                     self.gshape, k0, k1, step, substep, self.cap,
                                     self.adv_scale, self.exponent, self.pow_neg_e,
                                     self.inv_size_of_code))
                elif kind == VOID_LATERAL:
                    lateral_substep(self.cells, self.counts, axis, lo, gid, self.owned,
                                    self.offset, self.gshape, k0, k1, step, substep, self.cap,
                                    self.grad_lim, self.lat_threshold)
                else:
                    p_max = max(p_max, grain_substep(self.cells, self.counts, lo, gid, self.owned,
                                                     self.offset, self.gshape, k0, k1, step, substep,
                                                     grain[0], grain[1], self._mix_power,
                                                     self.size_of_code))
            if self._check_probabilities:
                p_max = self.decomp.comm.allreduce(p_max, op=MPI.MAX)
                if p_max > 1.0:
                    raise ProbabilityError(
                        f"step {self.step_index}: a move needed probability {p_max:.4g} > 1: crushing made "
                        f"grains smaller than the size range dt was chosen for; lower [physics] P_stab "
                        f"(now {self.scene.data['physics']['P_stab']}) or dt, or raise [crushing] min_size")
            if self.scene.crushing:
                self._crush(step)
            if self.outlet_columns.shape[0]:
                self.outflow_local += drain(self.cells, self.counts, self.outlet_columns)
            self._row_cache = None          # the outlet and the next step change counts
            self.step_index += 1

    def restore(self, step, outflow, broken, initial_grains, sigma_borne):
        """Take over counters from a checkpoint whose lattice is already in
        self.cells: integer totals go to rank 0, so global sums are exact."""
        d = self.decomp
        self.counts[d.owned_slices()] = np.count_nonzero(self.cells[d.owned_slices()], axis=-1)
        self._row_cache = None
        self.step_index = step
        self.outflow_local = outflow if d.rank == 0 else 0
        self.broken_local = broken if d.rank == 0 else 0
        self.initial_grains = initial_grains
        if self.scene.crushing and sigma_borne is not None:
            self._sigma_old = sigma_borne

    @property
    def time(self):
        return self.step_index * self.scene.dt

    # ---------------------------------------------------------- global views
    def owned_cells(self):
        """The owned block, (nz, ny, nx, M) uint16 (a view)."""
        return self.cells[self.decomp.owned_slices()]

    def total_grains(self):
        """Solid cells in the whole domain (an exact integer, any rank count)."""
        local = int(self.counts[self.decomp.owned_slices()].sum(dtype=np.int64))
        return self.decomp.allreduce_sum(local)

    def outflow(self):
        """Grains removed by the outlet so far, over all ranks."""
        return self.decomp.allreduce_sum(int(self.outflow_local))

    def broken(self):
        """Grains broken by crushing so far, over all ranks."""
        return self.decomp.allreduce_sum(int(self.broken_local))

    def diagnostics(self):
        """Integer diagnostics, identical for any decomposition."""
        return {"step": self.step_index, "grains": self.total_grains(), "outflow": self.outflow(),
                "broken": self.broken()}

    def _gather(self, block, root):
        d = self.decomp
        parts = d.comm.gather((d.global_slices(), np.ascontiguousarray(block)), root=root)
        if d.rank != root:
            return None
        out = np.empty(tuple(d.shape) + block.shape[3:], dtype=block.dtype)
        for slices, part in parts:
            out[slices] = part
        return out

    def gather(self, root=0, everywhere=False):
        """The global lattice (nz, ny, nx, M) uint16 on `root` (None elsewhere),
        or on every rank with everywhere=True."""
        out = self._gather(self.owned_cells(), root)
        return self.decomp.comm.bcast(out, root=root) if everywhere else out

    def local_fields(self):
        """(nu, mean size, harmonic mean size) of the owned columns."""
        count, mean, harmonic = column_stats(self.cells, self.owned, self.size_of_code,
                                             self.inv_size_of_code)
        return count / self.M, mean, harmonic

    def fields(self, root=0, everywhere=False):
        """Global solid fraction, mean and harmonic mean size, each (nz, ny, nx)
        float64, on root (or everywhere)."""
        nu, mean, harmonic = self.local_fields()
        stacked = np.stack([nu, mean, harmonic], axis=-1)
        out = self._gather(stacked, root)
        if everywhere:
            out = self.decomp.comm.bcast(out, root=root)
        if out is None:
            return None
        return {"nu": out[..., 0], "mean_size": out[..., 1], "harmonic_size": out[..., 2]}
