"""The fixed cost of a step on one rank, and what it allows a second rank
to gain, for the benchmark collapse of scaling/benchmark.py:

    python scaling/step_overhead.py                  # 2000 steps after 100, 5 rounds
    python scaling/step_overhead.py --steps 500 --rounds 3

Two lattices, one process, CPU time (time.process_time: a shared machine's
waits for a core are left out):

- the collapse itself (100 x 50 columns, M = 100): CPU us per step, and of
  it the time inside the void-migration kernel calls (each call's Numba
  dispatch and set-up included) and outside them (Python: the step loop,
  parities, halo calls, the gate window's copy of the counts);
- the same scene on 2 x 2 columns: the kernels have next to nothing to
  do, so its step is the fixed cost F that every rank pays whatever its
  block.

With C = collapse step - F, the compute that two balanced ranks share, no
split of the lattice on two ranks can run faster than F + C / 2 a step, so
the 1 -> 2 rank speed-up is at most (F + C) / (F + C / 2), before any halo
exchange or waiting is counted.  This is the one-column engine of
Simulation's sub-steps (deep_halo_steps = 0); the deep halos of
decomposition/deep_halo.py fuse a step's kernel calls.  One JSON line: the medians over the rounds
(each round runs both lattices once, so both see the same machine).
"""
import argparse
import json
import statistics
import sys
import time
from pathlib import Path

if __package__ in (None, ""):          # run as `python scaling/step_overhead.py`
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _cpu_per_step(sim, steps):
    t0 = time.process_time()
    sim.step(steps)
    return (time.process_time() - t0) / steps


def _inside_kernels(sim, steps):
    """(CPU s per step inside the void-migration kernel calls, in all)."""
    from hgd_mpi.mechanisms import void_migration as vm
    inside = [0.0]
    originals = {name: getattr(vm, name) for name in ("vertical_substep", "lateral_substep", "stamp_rows")}

    def timed(kernel):
        def call(*args):
            t0 = time.process_time()
            result = kernel(*args)
            inside[0] += time.process_time() - t0
            return result
        return call
    try:
        for name, kernel in originals.items():
            setattr(vm, name, timed(kernel))
        total = _cpu_per_step(sim, steps)
    finally:
        for name, kernel in originals.items():
            setattr(vm, name, kernel)
    return inside[0] / steps, total


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=2000, help="timed steps per lattice and round (default: 2000)")
    p.add_argument("--warmup", type=int, default=100, help="untimed steps first (default: 100)")
    p.add_argument("--rounds", type=int, default=5, help="rounds (default: 5)")
    args = p.parse_args()
    from hgd_mpi import Simulation
    from scaling.benchmark import SCENES
    collapse = SCENES["collapse"][0]
    tiny = dict(collapse, domain=dict(collapse["domain"], shape=[2, 2]))
    rows = {"step_us": [], "fixed_us": [], "inside_us": [], "outside_us": []}
    for _ in range(args.rounds):
        sim = Simulation(collapse)
        sim.deep_halo_steps = 0         # the sub-steps' kernel calls (deep halos fuse them)
        sim.step(args.warmup)
        rows["step_us"].append(1e6 * _cpu_per_step(sim, args.steps))
        sim = Simulation(collapse)      # the same steps again, with the kernel calls timed
        sim.deep_halo_steps = 0
        sim.step(args.warmup)
        inside, total = _inside_kernels(sim, args.steps)
        rows["inside_us"].append(1e6 * inside)
        rows["outside_us"].append(1e6 * (total - inside))
        small = Simulation(tiny)
        small.deep_halo_steps = 0
        small.step(args.warmup)
        rows["fixed_us"].append(1e6 * _cpu_per_step(small, args.steps))
    med = {k: statistics.median(v) for k, v in rows.items()}
    compute = med["step_us"] - med["fixed_us"]
    bound = med["step_us"] / (med["fixed_us"] + compute / 2)
    print(json.dumps({"scene": "collapse 100x50, M = 100", "steps": args.steps, "rounds": args.rounds,
                      **{f"{k}_median": round(v, 1) for k, v in med.items()},
                      **{f"{k}_all": [round(x, 1) for x in v] for k, v in rows.items()},
                      "speedup_bound_2_ranks": round(bound, 3)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
