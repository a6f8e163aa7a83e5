"""Strong and weak scaling of the engine, with time in halo exchange and
in snapshot I/O.

    python scaling/scaling.py                       # ranks 1 2 (this machine)
    python scaling/scaling.py --ranks 1 2 4 8 16    # on a cluster allocation
    python scaling/scaling.py --launcher srun       # inside a Slurm job

Writes scaling/results/scaling.csv and scaling.png (speed-up and
efficiency against the ideal line).  Scene: the dense bed of
benchmark.py (every column active, bidisperse, walls), M = 100.

    strong  a fixed lattice of 500 x 200 x 100 = 1e7 cells
    weak    250 x 200 x 100 = 5e6 cells per rank (nx grows with the ranks)

Each point is a separate job of this script in worker mode, which runs
the scene through the normal runner with one snapshot per 100 steps, so
the I/O share is that of a production run.  Ranks beyond the cores of the
machine are run oversubscribed and marked so (their timings mean little).
"""
import argparse
import csv
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent


def scene(nx, steps):
    return {
        "domain": {"shape": [nx, 200], "M": 100},
        "physics": {"nu_cs": 0.5, "repose_angle": 30.0, "alpha": 4.0},
        "grains": {"distribution": "bidisperse", "sizes": [0.001, 0.002], "fractions": [0.5, 0.5]},
        "initial": {"kind": "filled", "nu": 0.45},
        "run": {"steps": steps, "snapshot_every": 100, "plots": False, "progress": False, "seed": 1},
    }


def worker(nx, steps, output):
    from mpi4py import MPI

    from hgd_mpi.runner import run_scene
    comm = MPI.COMM_WORLD
    s = run_scene(scene(nx, steps), output=output, comm=comm, log=lambda *a: None)
    total_bytes = comm.allreduce(s["snapshot_bytes"])
    if comm.Get_rank() == 0:
        s["snapshot_bytes_total"] = total_bytes
        print(json.dumps(s))


def launch(launcher, ranks, nx, steps, cores):
    with tempfile.TemporaryDirectory() as out:
        if launcher == "srun":
            cmd = ["srun", "-n", str(ranks)]
        else:
            cmd = ["mpirun", "-n", str(ranks)] + (["--oversubscribe"] if ranks > cores else [])
        cmd += [sys.executable, __file__, "--worker", str(nx), str(steps), out]
        env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
                   OMPI_MCA_mpi_yield_when_idle="1", OMP_NUM_THREADS="1", NUMBA_NUM_THREADS="1")
        r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=3600)
        if r.returncode:
            sys.exit(f"scaling job failed: {' '.join(cmd)}\n{r.stderr[-3000:]}")
        return json.loads(r.stdout.strip().splitlines()[-1])


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--ranks", type=int, nargs="+", default=[1, 2])
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--launcher", choices=["mpirun", "srun"], default="mpirun")
    p.add_argument("--cores", type=int, default=os.cpu_count(), help="cores available (oversubscription mark)")
    p.add_argument("--out", default=str(HERE / "results"))
    p.add_argument("--quick", action="store_true", help="small lattices and 20 steps (a smoke test)")
    p.add_argument("--worker", nargs=3, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.worker:
        worker(int(args.worker[0]), int(args.worker[1]), args.worker[2])
        return
    subprocess.run([sys.executable, "-m", "hgd_mpi", "warmup"], check=True, capture_output=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    strong_nx, weak_nx = (40, 20) if args.quick else (500, 250)
    if args.quick:
        args.steps = 20
    rows = []
    for series in ("strong", "weak"):
        base = None
        for ranks in args.ranks:
            nx = strong_nx if series == "strong" else weak_nx * ranks
            s = launch(args.launcher, ranks, nx, args.steps, args.cores)
            rate = s["cell_updates_per_second_per_core"]
            base = base or rate
            per_snapshot = s["io_seconds"] / max(s["snapshots"], 1)
            row = {
                "series": series, "ranks": ranks, "grid": s["grid"], "cells": s["cells"], "steps": s["steps"],
                "wall_seconds": round(s["wall_seconds"], 3), "step_seconds": round(s["step_seconds"], 3),
                "cell_updates_per_second_per_core": round(rate),
                "parallel_efficiency": round(rate / base, 4),
                "speed_up": round(rate * ranks / base, 3) if series == "strong" else "",
                "halo_seconds": round(s["halo_seconds"], 4), "io_seconds": round(s["io_seconds"], 3),
                "io_write_MB_per_s": round(s["snapshot_bytes_total"] / 1e6 / max(s["io_seconds"], 1e-9), 1),
                "io_fraction_at_1_per_100_steps": round(
                    per_snapshot / (per_snapshot + s["step_seconds"] * 100 / max(s["steps"], 1)), 4),
                "oversubscribed": ranks > args.cores,
            }
            rows.append(row)
            print(", ".join(f"{k}={v}" for k, v in row.items()), flush=True)
    with open(out / "scaling.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    plot(rows, out / "scaling.png")
    print(f"wrote {out / 'scaling.csv'} and {out / 'scaling.png'}")


def plot(rows, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(10, 4.2), constrained_layout=True)
    strong = [r for r in rows if r["series"] == "strong"]
    ranks = [r["ranks"] for r in strong]
    ax.plot(ranks, [r["speed_up"] for r in strong], "o-", label=f"strong ({strong[0]['cells']:.2g} cells)")
    ax.plot(ranks, ranks, "k--", lw=1, label="ideal")
    for r in strong:
        if r["oversubscribed"]:
            ax.annotate("oversubscribed", (r["ranks"], r["speed_up"]), fontsize=7)
    ax.set_xlabel("ranks")
    ax.set_ylabel("speed-up")
    ax.set_title("strong scaling")
    ax.legend()
    for series in ("strong", "weak"):
        rs = [r for r in rows if r["series"] == series]
        bx.plot([r["ranks"] for r in rs], [r["parallel_efficiency"] for r in rs], "o-", label=series)
    bx.axhline(1.0, color="k", ls="--", lw=1, label="ideal")
    bx.set_ylim(0, 1.15)
    bx.set_xlabel("ranks")
    bx.set_ylabel("parallel efficiency")
    weak = [r for r in rows if r["series"] == "weak"]
    bx.set_title(f"efficiency (weak: {weak[0]['cells']:.2g} cells per rank)")
    bx.legend()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
