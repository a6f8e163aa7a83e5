"""Where a rank's CPU time goes in a step, halo exchange phase by phase:

    mpirun -n 2 python scaling/halo_phases.py                   # the benchmark collapse, dynamic balance
    mpirun -n 2 python scaling/halo_phases.py --balance off --steps 1000
    mpirun -n 2 python scaling/halo_phases.py --overlap off     # no inner pairs while the halo travels
    mpirun -n 2 python scaling/halo_phases.py --exchange-only 5000    # one halo refresh alone

The collapse of scaling/benchmark.py (100 x 50, M = 100) stepped --steps
steps in one call after --warmup steps, through the one-column engine's
sub-steps (Simulation.deep_halo_steps = 0: the deep halos of
decomposition/deep_halo.py step without Mechanism.apply); every rank records CPU time (time.thread_time:
a shared machine's waits for a core are left out) per step:

- step: the whole step;
- work: inside the mechanisms' sub-steps (Mechanism.apply);
- halo: inside Simulation._refresh_halo (_start_halo and _finish_halo
  with the lattice's halo plans), and of it
  - before the plans: wait, in MPI.Request.Waitall (Open MPI polls while
    it waits, so waiting for a partner that is still computing costs CPU
    time here), and halo_other, the rest: allocating and packing the
    buffers, posting, unpacking, the recount of the received columns;
  - with the plans: start (LatticeHaloPlan.start: completing the last
    step's sends, packing, starting the messages), of it send_wait (the
    completion of the sends, complete_sends, also called once at the end
    of Simulation.step), and finish (waiting for the receives, the counts
    into the halo), halo_other the Python between them;
- other: step - work - halo (the step loop, parities, the balance check).

It also prints, from the per-step work of the two ranks, the mean over the
steps of max(work) - mean(work): what the ranks must wait for each other in
a step when they meet once a step, even with balanced totals (the
within-step imbalance).  One JSON line (rank 0): per rank, the medians over
--rounds rounds of the mean CPU us per step of each phase.
"""
import argparse
import json
import statistics
import sys
import time
from pathlib import Path

if __package__ in (None, ""):          # run as `python scaling/halo_phases.py`
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


class _Clock:
    """CPU seconds added up per phase name."""

    def __init__(self):
        self.seconds = {}

    def add(self, name, seconds):
        self.seconds[name] = self.seconds.get(name, 0.0) + seconds

    def wrap(self, name, function):
        def timed(*args, **kwargs):
            t0 = time.thread_time()
            try:
                return function(*args, **kwargs)
            finally:
                self.add(name, time.thread_time() - t0)
        return timed


class _TimedWaitall:
    """Stands in for the MPI module inside decomposition/halo.py: Waitall
    timed, everything else MPI's own."""

    def __init__(self, mpi, clock):
        self._mpi, self._clock = mpi, clock
        wait = clock.wrap("wait", mpi.Request.Waitall)
        self.Request = type("Request", (), {"Waitall": staticmethod(wait)})

    def __getattr__(self, name):
        return getattr(self._mpi, name)


def _instrument_modules(clock):
    """Wrap the module-level phases once (in this process only)."""
    from mpi4py import MPI

    from hgd_mpi.decomposition import halo
    lattice = getattr(halo, "LatticeHaloPlan", None)
    if lattice is None:                 # before the lattice plans: every Waitall
        halo.MPI = _TimedWaitall(MPI, clock)
        return
    lattice.complete_sends = clock.wrap("send_wait", lattice.complete_sends)
    lattice.start = clock.wrap("start", lattice.start)
    lattice.finish = clock.wrap("finish", lattice.finish)


def _instrument(sim, clock):
    """Wrap one Simulation's phases."""
    if hasattr(sim, "_start_halo"):           # the halo plans: start and finish apart
        sim._start_halo = clock.wrap("halo", sim._start_halo)
        sim._finish_halo = clock.wrap("halo", sim._finish_halo)
    else:
        sim._refresh_halo = clock.wrap("halo", sim._refresh_halo)
    if hasattr(sim, "_recount_halo"):
        sim._recount_halo = clock.wrap("recount", sim._recount_halo)
    for mech in {id(s.mechanism): s.mechanism for s in sim.sweeps}.values():
        mech.apply = clock.wrap("work", mech.apply)


def one_round(comm, clock, balance, steps, warmup, overlap, plain=False):
    from hgd_mpi import Simulation
    from scaling.benchmark import SCENES
    import numpy as np
    scene = dict(SCENES["collapse"][0], run={"balance": balance})
    sim = Simulation(scene, comm=comm)
    sim.deep_halo_steps = 0             # the one-column engine's phases (deep halos call no apply)
    if hasattr(sim, "overlap_halo"):
        sim.overlap_halo = overlap
    sim.step(warmup)
    clock.seconds.clear()
    if plain:
        comm.Barrier()
        t0, wall = time.thread_time(), time.perf_counter()
        sim.step(steps)
        per_step = {"step": 1e6 * (time.thread_time() - t0) / steps}
        comm.Barrier()
        per_step["wall"] = 1e6 * (time.perf_counter() - wall) / steps
        return per_step, sim.decomp.cuts[2]
    _instrument(sim, clock)
    # The work of each step, read at its end (the balance check runs
    # there); the steps run in one call, as the step controller's chunks do
    # (the last sends are completed when Simulation.step returns).
    work, done = np.zeros(steps), [0, 0.0]
    after_step = sim.balancer.after_step

    def record():
        if done[0] < steps:
            now = clock.seconds.get("work", 0.0)
            work[done[0]], done[1] = now - done[1], now
            done[0] += 1
        after_step()
    sim.balancer.after_step = record
    comm.Barrier()
    t0 = time.thread_time()
    sim.step(steps)
    total = time.thread_time() - t0
    per_step = {name: 1e6 * s / steps for name, s in clock.seconds.items()}
    per_step["step"] = 1e6 * total / steps
    per_step["other"] = per_step["step"] - per_step.get("work", 0.0) - per_step.get("halo", 0.0)
    per_step["halo_other"] = per_step.get("halo", 0.0) - sum(per_step.get(k, 0.0)
                                                              for k in ("wait", "start", "finish"))
    works = np.array(comm.allgather(work))
    per_step["within_step_wait"] = 1e6 * float(np.mean(works.max(axis=0) - works.mean(axis=0)))
    return per_step, sim.decomp.cuts[2]


def exchange_only(comm, balance, repeats, warmup):
    """The lattice's halo refresh along x alone, `repeats` times, each after
    a barrier so that both ranks enter it together: the median CPU us of one
    refresh (Simulation._refresh_halo: pack, messages, unpack, recount),
    without the waiting for a partner that a step adds."""
    import numpy as np

    from hgd_mpi import Simulation
    from scaling.benchmark import SCENES
    sim = Simulation(dict(SCENES["collapse"][0], run={"balance": balance}), comm=comm)
    sim.deep_halo_steps = 0
    sim.step(warmup)
    cpu = np.zeros(repeats)
    for k in range(repeats):
        comm.Barrier()
        t0 = time.thread_time()
        sim._refresh_halo(2, True, True)
        cpu[k] = time.thread_time() - t0
    return 1e6 * float(np.median(cpu))


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=2000, help="timed steps per round (default: 2000)")
    p.add_argument("--warmup", type=int, default=100, help="untimed steps first (default: 100)")
    p.add_argument("--rounds", type=int, default=3, help="rounds, each a fresh Simulation (default: 3)")
    p.add_argument("--balance", default="dynamic", choices=("off", "static", "dynamic"),
                   help="[run] balance (default: dynamic)")
    p.add_argument("--overlap", default="on", choices=("on", "off"),
                   help="Simulation.overlap_halo: inner pairs while the halo travels (default: on)")
    p.add_argument("--exchange-only", type=int, metavar="N", default=0,
                   help="instead: N halo refreshes alone after barriers, the median CPU us of one")
    p.add_argument("--plain", action="store_true",
                   help="no phases: the CPU us of a step (and wall us) with nothing wrapped")
    args = p.parse_args()
    from mpi4py import MPI
    comm = MPI.COMM_WORLD
    if args.exchange_only:
        us = comm.gather(exchange_only(comm, args.balance, args.exchange_only, args.warmup), root=0)
        if comm.Get_rank() == 0:
            print(json.dumps({"scene": "collapse 100x50, M = 100", "ranks": comm.Get_size(),
                              "exchange_only": args.exchange_only, "refresh_cpu_us_median": [round(u, 2) for u in us]}))
        return 0
    rounds, cuts, clock = [], None, _Clock()
    if not args.plain:
        _instrument_modules(clock)
    for _ in range(args.rounds):
        per_step, cuts = one_round(comm, clock, args.balance, args.steps, args.warmup, args.overlap == "on",
                                   args.plain)
        rounds.append(per_step)
    everyone = comm.gather(rounds, root=0)
    if comm.Get_rank() == 0:
        names = sorted({k for r in everyone for rnd in r for k in rnd})
        out = {"scene": "collapse 100x50, M = 100", "ranks": comm.Get_size(), "balance": args.balance,
               "steps": args.steps, "rounds": args.rounds, "overlap": args.overlap, "cuts_x_at_end": list(cuts)}
        for rank, r in enumerate(everyone):
            out[f"rank{rank}_cpu_us_per_step"] = {
                k: round(statistics.median(rnd.get(k, 0.0) for rnd in r), 2) for k in names}
        print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
