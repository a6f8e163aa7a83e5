"""The speed/accuracy trade: error against a known answer, and wall time,
as the resolution ny, the layers M and the time step (P_stab) vary.

    python scaling/accuracy.py                 # the default grid: results/accuracy.csv and .png
    python scaling/accuracy.py --quick         # a few points per case (a smoke test, < 1 min)
    python scaling/accuracy.py --cases collapse    # rerun one case, keep the other rows of the CSV
    python scaling/accuracy.py --table         # the docs/performance.md table and the figure, from the CSV

Four cases with known answers (the rules and their continuum limits are in
docs/model.md; the cell size is 0.01 m throughout, so ny is the number of
cells across the problem):

* gray_thornton: a bidisperse 50/50 column of ny cells, sizes 2 % apart
  (so the local mean size, and with it the segregation speed, is nearly
  constant, as the continuum theory assumes), under uniform shear, no
  mixing, every k-layer exactly half small.  Error: the L1 distance of the
  small-grain fraction from the Gray & Thornton (2005, Proc. R. Soc. A 461)
  shock solution at t_seg / 2.
* steady_state: the same column with constant-D mixing at Peclet number
  S_eff h / D = 10.  Each layer starts exactly half small, drawn about the
  steady profile (systematic sampling, so each cell is small with the
  profile's probability); the run relaxes to the scheme's own steady
  state for 3 t_seg / 4 (measured: from t_seg / 2 on the error no longer
  grows, at ny = 40 to 200) and then averages 50 samples over t_seg / 2.
  Error: the largest difference of the time-averaged small-grain fraction
  from the logistic profile of Gray & Chugunov (2006, J. Fluid Mech. 569).
* falling_slab: a slab at nu = 0.5 in the upper half of a box of 20 x ny
  cells, nothing holding it (nu_cs = 1, alpha = 0).  Error: the relative
  difference of its centre-of-mass settling speed, while it falls ny / 8
  cells, from the same slab at P_stab = 0.02 (M = max(100, 40000 / ny),
  two seeds; the collective splitting error falls about as P_stab^2, 1.4 %
  at 0.25 and 5 % at 0.5, so 0.02 is within 0.01 % of the P_stab -> 0
  limit).
* collapse: the default scene scaled to 2 ny x ny cells (a bidisperse
  column ny / 2 wide at nu = 0.5 against the left wall, repose_angle 30
  deg), run until rest exactly as `[run] until = "rest"` runs it (the same
  step controller and rest window K).  Error: |surface angle - 30 deg|,
  the angle fitted by hgd_mpi.deposit.surface_fit, as the run summary
  prints it.

Every point is one rank (MPI.COMM_SELF) and several seeds: its error is the
mean of the seeds' errors (the error of one run), its wall time the median
of the seeds' stepping times (set-up and analysis not included).
"""
import argparse
import math
import statistics
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

if __package__ in (None, ""):          # run as `python scaling/accuracy.py`
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import numpy as np
from mpi4py import MPI

from hgd_mpi import Simulation, sizes_from_codes
from hgd_mpi.deposit import surface_fit
from hgd_mpi.reference import gray_thornton, steady_segregation
from hgd_mpi.sizes import encode
from hgd_mpi.stepping import StepController, StopSignals
from scaling._common import RESULTS, format_row, read_csv, write_study

CELL = 0.01                                  # m, every case
# Segregation cases: sizes 2 % apart, so s_mean varies by 2 % between the phases.
SEG_S, SEG_SHEAR, SEG_SIZES = 0.1, 10.0, (1e-3, 1.02e-3)
PECLET = 10.0
# The slab's reference: M ny >= 40000, so that each counts as many grains.
SLAB_REF_P_STAB, SLAB_REF_M_NY, SLAB_REF_SEEDS = 0.02, 40000, 2
REPOSE = 30.0


def timed_steps(sim, n):
    """Advance n steps; the wall seconds they took."""
    t0 = time.perf_counter()
    sim.step(n)
    return time.perf_counter() - t0


# ------------------------------------------------------------------ segregation
def segregation_column(ny, M, p_stab, seed, mixing_d=None):
    """The bidisperse column under constant shear, and its S_eff from the
    stored (log-grid) sizes."""
    data = {"domain": {"shape": [ny], "M": M, "cell_size": CELL},
            "physics": {"void_migration": False, "P_stab": p_stab},
            "grains": {"distribution": "bidisperse", "sizes": list(SEG_SIZES)},
            "initial": {"kind": "filled", "nu": 1.0},
            "kinematics": {"profile": "constant", "shear_rate": SEG_SHEAR},
            "segregation": {"S": SEG_S}, "run": {"seed": seed}}
    if mixing_d is not None:
        data["mixing"] = {"model": "constant", "D": mixing_d}
    small, large = sizes_from_codes(encode(list(SEG_SIZES)))
    s_eff = SEG_S * SEG_SHEAR * (large - small) / (0.5 * (small + large))
    return Simulation(data, comm=MPI.COMM_SELF), s_eff


def place_small(sim, small_rows):
    """Set the lattice: small grains where small_rows (ny, M) is true,
    large elsewhere."""
    small, large = (int(c) for c in encode(list(SEG_SIZES)))
    block = sim.owned_cells().copy()
    block[0, :, 0, :] = np.where(small_rows, small, large)
    sim.set_owned_cells(block)


def small_fraction(sim):
    s = sizes_from_codes(sim.gather()[0, :, 0, :])
    return np.mean(s < 0.5 * sum(SEG_SIZES), axis=1)


def gray_thornton_case(ny, M, p_stab, seed):
    sim, s_eff = segregation_column(ny, M, p_stab, seed)
    rng = np.random.default_rng(seed)
    place_small(sim, np.array([rng.permutation(ny) < ny // 2 for _ in range(M)]).T)
    h = ny * CELL
    steps = max(1, round(h / s_eff / 2 / sim.scene.dt))
    wall = timed_steps(sim, steps)
    y = (np.arange(ny) + 0.5) * CELL
    error = float(np.mean(np.abs(small_fraction(sim) - gray_thornton(y, h, sim.time, s_eff, 0.5))))
    return {"error": error, "wall": wall, "steps": steps, "cells": ny * M}


def steady_state_case(ny, M, p_stab, seed, samples=50):
    h = ny * CELL
    small, large = sizes_from_codes(encode(list(SEG_SIZES)))
    s_eff = SEG_S * SEG_SHEAR * (large - small) / (0.5 * (small + large))
    d = s_eff * h / PECLET
    sim, _ = segregation_column(ny, M, p_stab, seed, mixing_d=d)
    y = (np.arange(ny) + 0.5) * CELL
    ref = steady_segregation(y, h, s_eff, d, 0.5)
    # Systematic sampling per layer: cell j is small with probability ref[j]
    # and every layer holds round(sum(ref)) = ny / 2 small grains.
    rng = np.random.default_rng(seed)
    edges = np.concatenate([[0.0], np.cumsum(ref)])
    offsets = rng.random(M)
    small_rows = (np.floor(edges[1:, None] - offsets) > np.floor(edges[:-1, None] - offsets))
    place_small(sim, small_rows)
    t_seg_steps = h / s_eff / sim.scene.dt
    per_sample = max(1, round(0.5 * t_seg_steps / samples))
    wall = timed_steps(sim, max(1, round(0.75 * t_seg_steps)))
    phi = np.zeros(ny)
    for _ in range(samples):
        wall += timed_steps(sim, per_sample)
        phi += small_fraction(sim) / samples
    return {"error": float(np.abs(phi - ref).max()), "wall": wall, "steps": sim.step_index,
            "cells": ny * M}


# ------------------------------------------------------------------ falling slab
SLAB_NX = 20


def falling_slab(ny, M, p_stab, seed):
    return Simulation({"domain": {"shape": [SLAB_NX, ny], "M": M, "cell_size": CELL, "boundary_x": "periodic"},
                       "physics": {"nu_cs": 1.0, "alpha": 0.0, "repose_angle": 0.0, "P_stab": p_stab},
                       "grains": {"size": 1e-3},
                       "initial": {"kind": "column", "x": [0.0, 1.0], "y": [0.5, 0.9], "nu": 0.5},
                       "run": {"seed": seed}}, comm=MPI.COMM_SELF)


def slab_speed(ny, M, p_stab, seed):
    """Centre-of-mass settling speed [cells/s] over the time a free grain
    needs to fall ny / 8 cells (at u), the wall time and steps."""
    sim = falling_slab(ny, M, p_stab, seed)
    nu0 = sim.fields()["nu"][0].mean(axis=1)
    rows = np.arange(ny)
    steps = max(1, round(ny / 8 * CELL / sim.scene.u / sim.scene.dt))
    wall = timed_steps(sim, steps)
    nu = sim.fields()["nu"][0].mean(axis=1)
    drop = (nu0 * rows).sum() / nu0.sum() - (nu * rows).sum() / nu.sum()
    return drop / (steps * sim.scene.dt), wall, steps


_slab_reference = {}


def slab_reference(ny):
    """The small-time-step speed of the slab with ny rows (once per run)."""
    if ny not in _slab_reference:
        M = max(100, SLAB_REF_M_NY // ny)
        speeds = [slab_speed(ny, M, SLAB_REF_P_STAB, 1000 + s)[0] for s in range(SLAB_REF_SEEDS)]
        _slab_reference[ny] = float(np.mean(speeds))
    return _slab_reference[ny]


def falling_slab_case(ny, M, p_stab, seed):
    speed, wall, steps = slab_speed(ny, M, p_stab, seed)
    ref = slab_reference(ny)
    return {"error": abs(speed / ref - 1), "wall": wall, "steps": steps, "cells": SLAB_NX * ny * M,
            "measured": speed, "reference": ref}


# ------------------------------------------------------------------ collapse
def collapse_case(ny, M, p_stab, seed):
    sim = Simulation({"domain": {"shape": [2 * ny, ny], "M": M, "cell_size": CELL,
                                 "boundary_x": "wall", "boundary_y": "wall"},
                      "physics": {"alpha": 4.0, "nu_cs": 0.5, "repose_angle": REPOSE, "P_stab": p_stab},
                      "grains": {"distribution": "bidisperse", "sizes": [0.001, 0.002], "fractions": [0.5, 0.5]},
                      "initial": {"kind": "column", "x": [0.0, 0.25], "y": [0.0, 1.0], "nu": 0.5},
                      "run": {"seed": seed, "until": "rest", "steps": 10 ** 8}}, comm=MPI.COMM_SELF)
    k = sim.scene.rest_steps
    # The runner's controller: the rest step is the first K-step quiet spell.
    controller = StepController(MPI.COMM_SELF, check_seconds=1e9, max_chunk=k, rest_steps=k)
    t0 = time.perf_counter()
    with StopSignals() as signals:
        sig, _ = controller.advance(sim, sim.scene.steps, signals)
    wall = time.perf_counter() - t0
    if sig:                        # Ctrl-C or a kill: stop the study, not just this run
        sys.exit(f"accuracy study stopped by signal {sig} (the CSV holds the cases finished before)")
    fit = surface_fit(sim.fields()["nu"][0], 0.5, CELL)
    return {"error": abs(fit["angle"] - REPOSE), "wall": wall, "steps": sim.step_index,
            "cells": 2 * ny * ny * M, "measured": fit["angle"], "reference": REPOSE,
            "at_rest": controller.at_rest(sim.step_index)}


# ------------------------------------------------------------------ the grid
@dataclass
class Case:
    run: object
    title: str                     # plot title
    error: str                     # what the error is, for the table
    ny: list
    M: list
    P_stab: list
    quick: dict                    # the same three lists for --quick
    thresholds: list               # error levels of the table
    skip: object = None            # (ny, M, P) -> True: left out of the default grid (too dear)
    seeds: object = field(default=lambda ny, M: 3 if M <= 100 else 1)   # per point, default grid


CASES = {
    "gray_thornton": Case(
        gray_thornton_case, "Gray-Thornton shocks (L1 at t_seg/2)", "L1 of the small-grain fraction",
        ny=[25, 50, 100, 200, 400], M=[10, 30, 100, 300, 1000], P_stab=[0.1, 0.25, 0.5, 1.0],
        quick={"ny": [25, 50], "M": [10, 30], "P_stab": [0.25]}, thresholds=[0.08, 0.05, 0.04, 0.03]),
    "steady_state": Case(
        steady_state_case, f"segregation-mixing steady state (max error, Pe = {PECLET:g})",
        "max error of the small-grain fraction",
        ny=[25, 50, 100, 200], M=[30, 100, 300, 1000], P_stab=[0.1, 0.25, 0.5, 1.0],
        quick={"ny": [25], "M": [30], "P_stab": [0.25, 0.5]}, thresholds=[0.1, 0.05, 0.03, 0.02],
        skip=lambda ny, M, p: ny >= 200 and (p < 0.25 or M >= 1000)),
    "falling_slab": Case(
        falling_slab_case, "falling slab (settling speed vs P_stab -> 0)", "relative settling-speed error",
        ny=[25, 50, 100, 200, 400], M=[10, 30, 100, 300], P_stab=[0.1, 0.25, 0.5, 1.0],
        quick={"ny": [25], "M": [10], "P_stab": [0.25, 0.5]}, thresholds=[0.1, 0.03, 0.01, 0.005]),
    "collapse": Case(
        collapse_case, f"collapse to rest (|angle - {REPOSE:g} deg|)", "distance of the surface angle from phi, degrees",
        ny=[25, 50, 100], M=[10, 30, 100], P_stab=[0.1, 0.25, 0.5],
        quick={"ny": [25], "M": [10], "P_stab": [0.25, 0.5]}, thresholds=[6.0, 4.0, 2.0, 1.0],
        # M = 10 cannot hold the slope (a one-grain step is too steep; it
        # stays near 19 deg at ny = 25 and 50), so ny = 100 starts at M = 30.
        skip=lambda ny, M, p: ny >= 100 and (p < 0.25 or M < 30),
        seeds=lambda ny, M: 2 if ny * M <= 1500 else 1),
}

COLUMNS = ["case", "ny", "M", "P_stab", "seeds", "steps", "cells", "error", "error_sd", "measured",
           "reference", "at_rest", "wall_seconds", "us_per_cell", "ns_per_cell_update", "on_front"]


def grid(case, quick):
    lists = case.quick if quick else {"ny": case.ny, "M": case.M, "P_stab": case.P_stab}
    for ny in lists["ny"]:
        for M in lists["M"]:
            for p in lists["P_stab"]:
                if quick or case.skip is None or not case.skip(ny, M, p):
                    yield ny, M, p


def measure(name, ny, M, p_stab, seeds):
    runs = [CASES[name].run(ny, M, p_stab, seed) for seed in range(1, seeds + 1)]
    errors = [r["error"] for r in runs]
    wall = statistics.median(r["wall"] for r in runs)
    cells, steps = runs[0]["cells"], statistics.median(r["steps"] for r in runs)
    mean_of = lambda key: float(np.mean([r[key] for r in runs])) if key in runs[0] else ""
    return {"case": name, "ny": ny, "M": M, "P_stab": p_stab, "seeds": seeds, "steps": steps, "cells": cells,
            "error": float(np.mean(errors)), "error_sd": float(np.std(errors)),
            "measured": mean_of("measured"), "reference": mean_of("reference"),
            "at_rest": all(r["at_rest"] for r in runs) if "at_rest" in runs[0] else "",
            "wall_seconds": wall, "us_per_cell": wall / cells * 1e6,
            "ns_per_cell_update": wall / (cells * steps) * 1e9, "on_front": False}


def mark_front(rows):
    """on_front: no other point of the case is both faster and more accurate
    (the points a user picks from)."""
    for name in {r["case"] for r in rows}:
        best = math.inf
        for r in sorted((r for r in rows if r["case"] == name), key=lambda r: (r["wall_seconds"], r["error"])):
            r["on_front"] = r["error"] < best
            best = min(best, r["error"])


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="a few points per case (a smoke test)")
    p.add_argument("--cases", nargs="+", choices=list(CASES), default=list(CASES),
                   help="run only these; the other cases' rows of an existing CSV are kept")
    p.add_argument("--out", default=str(RESULTS))
    p.add_argument("--table", action="store_true",
                   help="no runs: print the speed/accuracy table of docs/performance.md from OUT/accuracy.csv "
                        "and redraw OUT/accuracy.png from it")
    args = p.parse_args()
    out = Path(args.out)
    if args.table:
        rows = read_rows(out / "accuracy.csv")
        print(table(rows))
        plot(rows, out / "accuracy.png")
        return
    out.mkdir(parents=True, exist_ok=True)
    kept = []
    if set(args.cases) != set(CASES) and (out / "accuracy.csv").exists():
        kept = [r for r in read_rows(out / "accuracy.csv") if r["case"] not in args.cases]
    t_start = time.perf_counter()
    rows = []
    for name in args.cases:
        case = CASES[name]
        case.run(25, 4, 0.5, 99)                     # loads the kernels before anything is timed
        t_case = time.perf_counter()
        for ny, M, p_stab in grid(case, args.quick):
            row = measure(name, ny, M, p_stab, 1 if args.quick else case.seeds(ny, M))
            rows.append(row)
            print(format_row(row), flush=True)
        print(f"{name}: {time.perf_counter() - t_case:.0f} s", flush=True)
        # After every case, so that a study stopped later keeps what it has.
        done = sorted(kept + rows, key=lambda r: list(CASES).index(r["case"]))
        mark_front(done)
        write_study([{k: r[k] for k in COLUMNS} for r in done], out, "accuracy", plot)
    print(f"study: {time.perf_counter() - t_start:.0f} s")


# ------------------------------------------------------------------ reading back
def read_rows(path):
    """accuracy.csv as rows with numbers, as main() wrote them."""
    rows = []
    for r in read_csv(path):
        row = dict(r)
        for k in ("ny", "M", "seeds", "cells"):
            row[k] = int(r[k])
        for k in ("P_stab", "steps", "error", "error_sd", "wall_seconds", "us_per_cell", "ns_per_cell_update"):
            row[k] = float(r[k])
        row["on_front"] = r["on_front"] == "True"
        rows.append(row)
    return rows


def safe_corner(points, limit):
    """The cheapest measured point (ny*, M*, P*) such that every measured
    point with ny >= ny*, M >= M*, P_stab <= P* has error <= limit, and
    the points of that box; None if there is none."""
    best = None
    for c in points:
        box = [r for r in points if r["ny"] >= c["ny"] and r["M"] >= c["M"] and r["P_stab"] <= c["P_stab"]]
        if all(r["error"] <= limit for r in box):
            if best is None or c["wall_seconds"] < best[0]["wall_seconds"]:
                best = (c, box)
    return best


def table(rows):
    """Markdown: per case and error level, the box of the grid read off by
    safe_corner() and what its corner point cost."""
    lines = ["| case (error) | error ≤ | M ≥ | ny ≥ | P_stab ≤ | points in the box (their ny) | corner: wall s "
             "(one rank) | µs per cell | ns per cell-update |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for name, case in CASES.items():
        points = [r for r in rows if r["case"] == name]
        if not points:
            continue
        for limit in case.thresholds:
            found = safe_corner(points, limit)
            if found is None:
                lowest = min(r["error"] for r in points)
                lines.append(f"| {name} ({case.error}) | {limit:g} | – | – | – | no box on this grid "
                             f"(lowest single error {lowest:.3g}) | | | |")
                continue
            c, box = found
            nys = sorted({r["ny"] for r in box})
            lines.append(f"| {name} ({case.error}) | {limit:g} | {c['M']} | {c['ny']} | {c['P_stab']:g} | "
                         f"{len(box)} ({nys[0]}–{nys[-1]}) | "
                         f"{c['wall_seconds']:.3g} | {c['us_per_cell']:.3g} | {c['ns_per_cell_update']:.3g} |")
    return "\n".join(lines)


# ------------------------------------------------------------------ the figure
def plot(rows, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    markers = {0.1: "v", 0.25: "o", 0.5: "s", 1.0: "D"}
    nys = sorted({r["ny"] for r in rows})
    colours = dict(zip(nys, plt.cm.viridis(np.linspace(0.0, 0.9, len(nys)))))
    names = [n for n in CASES if any(r["case"] == n for r in rows)]
    fig, axes = plt.subplots(2, 2, figsize=(13, 10), constrained_layout=True)
    for ax, name in zip(axes.flat, names):
        rs = [r for r in rows if r["case"] == name]
        for r in rs:
            ax.scatter(r["wall_seconds"], max(r["error"], 1e-4), marker=markers.get(r["P_stab"], "x"),
                       s=12 + 10 * math.log10(r["M"]) ** 2, color=colours[r["ny"]], alpha=0.8,
                       edgecolors="k" if r["on_front"] else "none", linewidths=0.8)
        front = sorted((r for r in rs if r["on_front"]), key=lambda r: r["wall_seconds"])
        ax.step([r["wall_seconds"] for r in front], [max(r["error"], 1e-4) for r in front], "k-",
                where="post", lw=0.8, alpha=0.6)
        for i, r in enumerate(front):              # labels alternate above and below the front
            ax.annotate(f"({r['ny']}, {r['M']}, {r['P_stab']:g})", (r["wall_seconds"], max(r["error"], 1e-4)),
                        fontsize=7, textcoords="offset points", xytext=(4, 3) if i % 2 else (-10, -11))
        for limit in CASES[name].thresholds:
            ax.axhline(limit, color="0.8", lw=0.6, ls=":", zorder=0)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("wall time [s], one rank (median over seeds)")
        ax.set_ylabel(CASES[name].error)
        ax.set_title(CASES[name].title, fontsize=10)
    for ax in axes.flat[len(names):]:
        ax.axis("off")
    handles = ([Line2D([], [], ls="", marker="o", color=colours[n], label=f"ny = {n}") for n in nys] +
               [Line2D([], [], ls="", marker=m, color="0.4", label=f"P_stab = {p:g}") for p, m in markers.items()] +
               [Line2D([], [], ls="", marker="o", color="0.4", markersize=math.sqrt(12 + 10 * math.log10(m) ** 2),
                       label=f"M = {m}") for m in (10, 100, 1000)] +
               [Line2D([], [], color="k", lw=0.8, label="front: (ny, M, P_stab)")])
    fig.legend(handles=handles, loc="outside lower center", ncol=7, fontsize="small")
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
