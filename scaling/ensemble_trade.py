"""One run at large M, or N members at small M?  The collapse (the shipped
scene at 50 x 25 cells, run until rest) at several repose angles phi, whose
fitted free-surface angle should be phi: `hgd-mpi sweep` at M = M_small
with N seeds against M = M_large = N * M_small (the same cell-updates per
combination for one large run as for the N small ones) with a few seeds.

    python scaling/ensemble_trade.py                  # M 50 x 8 seeds against M 400 x 2 seeds, 2 ranks
    python scaling/ensemble_trade.py --table          # no runs: the table from the sweeps' CSVs

The sweeps go to scaling/results/ensemble_trade/m{M}/ (a rerun continues
them: only unfinished members run).  The table: per phi, the ensemble mean
of the small members +- its standard error and its distance from phi,
next to each large run's angle and distance; the cost columns are the
summed cell-updates and stepping seconds of the members of that phi, and
the sweep's wall time (all angles) as measured around mpirun.
"""
import argparse
import json
import math
import statistics
import sys
import time
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from scaling._common import RESULTS, job_command, read_csv, run_job

ANGLE = "rest.surface.angle"
MAX_STEPS = 1000000        # until rest: a low phi spreads far and takes long to come to rest


def run_sweep(out, M, seeds, phis, ranks, shape):
    cmd = job_command(ranks, [sys.executable, "-m", "hgd_mpi", "sweep", "collapse", "--set", f"domain.shape={shape}",
                              "--set", f"domain.M={M}", "--set", "physics.repose_angle=" + ",".join(phis),
                              "--set", f"run.steps={MAX_STEPS}", "--set", "run.plots=false",
                              "--seeds", seeds, "--output", out],
                      oversubscribe=True)
    t0 = time.perf_counter()
    r = run_job(cmd, timeout=3600)
    wall = time.perf_counter() - t0
    if r.returncode:
        sys.exit(f"sweep failed ({r.returncode}): {' '.join(cmd)}\n{r.stderr[-3000:]}")
    (out / "job_wall_seconds.json").write_text(json.dumps({"wall_seconds": wall, "command": cmd}))
    print(r.stdout.strip().splitlines()[-1])


def per_phi(out):
    rows = [r for r in read_csv(out / "summary.csv") if r["status"] == "done"]
    resting = sum(float(r["rest.at_rest"]) == 1.0 for r in rows)
    if resting < len(rows):
        print(f"note: {len(rows) - resting} of the {len(rows)} runs in {out} did not come to rest")
    by = {}
    for r in rows:
        by.setdefault(r["physics.repose_angle"], []).append(r)
    wall = json.loads((out / "job_wall_seconds.json").read_text())["wall_seconds"]
    return by, wall


def table(base, small, large):
    s_by, s_wall = per_phi(base / f"m{small}")
    l_by, l_wall = per_phi(base / f"m{large}")
    lines = [f"| phi | {len(next(iter(s_by.values())))} members at M = {small}: mean angle ± se | its error "
             f"| cell-updates | stepping s | one run at M = {large}: angle (each seed) | its error (each seed) "
             f"| cell-updates per run | stepping s per run |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for phi in s_by:
        ss, ls = s_by[phi], l_by[phi]
        phi_v = float(phi)
        a = [float(r[ANGLE]) for r in ss]
        mean, se = statistics.fmean(a), statistics.stdev(a) / math.sqrt(len(a))
        cu = sum(float(r["cell_updates"]) for r in ss)
        st = sum(float(r["step_seconds"]) for r in ss)
        la = [float(r[ANGLE]) for r in ls]
        lcu = statistics.fmean(float(r["cell_updates"]) for r in ls)
        lst = statistics.median(float(r["step_seconds"]) for r in ls)
        lines.append(f"| {phi} | {mean:.2f} ± {se:.2f} (sd {statistics.stdev(a):.2f}) | {abs(mean - phi_v):.2f} "
                     f"| {cu:.3g} | {st:.0f} | {', '.join(f'{x:.2f}' for x in la)} "
                     f"| {', '.join(f'{abs(x - phi_v):.2f}' for x in la)} | {lcu:.3g} | {lst:.0f} |")
    lines.append(f"\nsweep wall time (all angles, mpirun included): M = {small}: {s_wall:.0f} s; "
                 f"M = {large}: {l_wall:.0f} s")
    return "\n".join(lines)


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--small", type=int, default=50, help="M of the ensemble members")
    p.add_argument("--members", type=int, default=8, help="seeds of the ensemble at each phi")
    p.add_argument("--large-seeds", default="1-2", help="seeds of the large-M runs")
    p.add_argument("--phi", default="20,30,45", help="repose angles")
    p.add_argument("--ranks", type=int, default=2)
    p.add_argument("--shape", default="[50,25]", help="[nx, ny] of the collapse (the shipped scene is [100,50])")
    p.add_argument("--table", action="store_true", help="no runs: the table from the CSVs")
    p.add_argument("--out", default=str(RESULTS / "ensemble_trade"))
    a = p.parse_args()
    base = Path(a.out)
    large = a.small * a.members
    if not a.table:
        phis = a.phi.split(",")
        run_sweep(base / f"m{a.small}", a.small, f"1-{a.members}", phis, a.ranks, a.shape)
        run_sweep(base / f"m{large}", large, a.large_seeds, phis, a.ranks, a.shape)
    print(table(base, a.small, large))


if __name__ == "__main__":
    main()
