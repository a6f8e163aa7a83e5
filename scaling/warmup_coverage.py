"""Which compiled kernel versions does `hgd-mpi warmup` leave out?

    python scaling/warmup_coverage.py [--steps N] [--scenes NAME ...] [--tests FILE ...] [--keep DIR]

In a fresh, empty Numba cache (a temporary folder, or DIR with --keep),
it runs `hgd-mpi warmup`, lists the kernel versions in the cache (one
index file `.nbi` per jitted function, holding one entry per compiled
signature), then runs every shipped scene (or the --scenes given) for
N steps (default 2) with `hgd-mpi run`: all of them in one job on one
rank, again in one job on 2 ranks, and the 3-D scenes once more on 2 ranks
split along z (--grid 1x1x2).  After each run it prints the versions that
appeared in the cache (function, kernel file, signature).  With --tests,
each test file then runs under pytest (any other script, such as
tests/golden.py, with python) with the same cache, and the versions it
added are printed the same way.

A version missing from the warm-up is one that the ranks of a parallel
job compile at the same time, racing on the cache: the list should be
empty for the shipped scenes.  tests/launch/test_warmup.py asserts that.

The scenes run with plots and their reports off (the reports read a whole
run and run on rank 0 alone, after the ranks are done).
"""
import argparse
import importlib
import json
import os
import pickle
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

if __package__ in (None, ""):          # run as `python scaling/warmup_coverage.py`
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from scaling._common import REPO, job_command


def cache_versions(cache_dir):
    """{(kernel file, function, signature)} of every version compiled into
    the Numba cache folder `cache_dir`.  The index file of a function is a
    pickled format version followed by a pickle of (source stamp,
    {(signature, target, code hashes): data file name})."""
    importlib.import_module("numba")        # the signatures unpickle into numba types
    found = set()
    for index in Path(cache_dir).rglob("*.nbi"):
        # "<module>.<function>-<line>.py311.nbi" in "<folder>_<hash of its path>"
        module, _, rest = index.name.partition(".")
        function = rest.split(".py")[0].rsplit("-", 1)[0]
        where = f"{index.parent.name.rsplit('_', 1)[0]}/{module}.py"
        with open(index, "rb") as f:
            pickle.load(f)
            _stamp, overloads = pickle.loads(f.read())
        for key in overloads:
            found.add((where, function, str(key[0])))
    return found


def job_env(cache_dir):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache_dir), PYTHONPATH=str(REPO))
    env.update(OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
               OMPI_MCA_mpi_yield_when_idle="1", OMP_NUM_THREADS="1", NUMBA_NUM_THREADS="1")
    return env


def warm(cache_dir):
    """`hgd-mpi warmup` in cache_dir; returns its wall seconds."""
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "hgd_mpi", "warmup"], check=True, capture_output=True,
                   env=job_env(cache_dir))
    return time.perf_counter() - t0


def scene_commands(names, steps, folder, grid=None):
    """{label: the `hgd-mpi run` arguments} running each shipped scene for
    `steps` steps into its own folder, without plots and report."""
    commands = {}
    for name in names:
        label = name + (f" --grid {grid}" if grid else "")
        out = Path(folder) / label.replace(" ", "_")
        commands[label] = ["run", name, "--output", str(out), "--overwrite", "--no-progress", "--no-plots",
                           "--steps", str(steps), "--set", 'run.report="none"'] + (["--grid", grid] if grid else [])
    return commands


# The ranks of one job run each command line with hgd_mpi.cli.main; after
# each, rank 0 lists the cache and writes {label: [status, [new versions]]}
# to OUT (one job loads the kernels once for every scene).
WORKER = """
import json, sys
from mpi4py import MPI
from hgd_mpi.cli import main
sys.path.insert(0, sys.argv[3])
from scaling.warmup_coverage import cache_versions
comm = MPI.COMM_WORLD
commands = json.load(open(sys.argv[1]))
cache = __import__("os").environ["NUMBA_CACHE_DIR"]
seen = cache_versions(cache) if comm.Get_rank() == 0 else None
results = {}
for label, argv in commands.items():
    status = main(argv)
    comm.Barrier()
    if comm.Get_rank() == 0:
        now = cache_versions(cache)
        results[label] = [status, sorted(now - seen)]
        seen = now
if comm.Get_rank() == 0:
    json.dump(results, open(sys.argv[2], "w"))
"""


def run_commands(ranks, commands, cache_dir, folder, seconds_per_command=120):
    """Run the command lines in one job of `ranks` ranks; returns
    {label: (status, new versions)}."""
    folder = Path(folder)
    listing, result, script = folder / "commands.json", folder / "new_versions.json", folder / "worker.py"
    listing.write_text(json.dumps(commands))
    script.write_text(WORKER)
    cmd = job_command(ranks, [sys.executable, script, listing, result, REPO], oversubscribe=True)
    proc = subprocess.run(cmd, capture_output=True, text=True, env=job_env(cache_dir),
                          timeout=60 + seconds_per_command * len(commands))
    if proc.returncode:
        sys.exit(f"job failed: {' '.join(map(str, cmd))}\n{proc.stderr[-3000:]}")
    return {label: (status, [tuple(v) for v in new]) for label, (status, new) in json.loads(result.read_text()).items()}


def three_d(name):
    from hgd_mpi.config import load_scene
    from hgd_mpi.scenes import find_scene
    return load_scene(str(find_scene(name))).ndim == 3


def print_new(label, versions):
    print(f"{label}: {len(versions)} new version(s)")
    for where, function, signature in versions:
        print(f"    {function}  ({where})  {signature}")


def main():
    from hgd_mpi.scenes import shipped_scenes
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=2)
    p.add_argument("--scenes", nargs="*", default=None, help="shipped scenes (default: all)")
    p.add_argument("--tests", nargs="*", default=[], help="test files to run with the same cache afterwards")
    p.add_argument("--keep", help="use (and keep) this cache folder instead of a temporary one; emptied first")
    a = p.parse_args()
    names = a.scenes if a.scenes is not None else shipped_scenes()
    work = Path(tempfile.mkdtemp(prefix="hgd_warmup_coverage_"))
    cache = Path(a.keep) if a.keep else work / "numba_cache"
    shutil.rmtree(cache, ignore_errors=True)
    try:
        seconds = warm(cache)
        warmed = cache_versions(cache)
        print(f"hgd-mpi warmup: {seconds:.1f} s, {len(warmed)} kernel versions in the cache\n")
        jobs = [(1, None, names), (2, None, names), (2, "1x1x2", [n for n in names if three_d(n)])]
        missing = set()
        for ranks, grid, chosen in jobs:
            if not chosen:
                continue
            print(f"--- {ranks} rank(s){', grid ' + grid if grid else ''}: {len(chosen)} scene(s)")
            for label, (status, new) in run_commands(ranks, scene_commands(chosen, a.steps, work / "runs", grid),
                                                     cache, work).items():
                if status == 2 and ranks > 1:
                    # (a 0-D scene has one column: nothing to split)
                    print(f"  {label}: refused on {ranks} ranks (status 2), left out")
                elif status:
                    sys.exit(f"hgd-mpi {label} exited with status {status}")
                if new:
                    print_new(f"  {label}", new)
                missing.update(new)
        print(f"\nshipped scenes: {len(missing)} kernel version(s) not compiled by the warm-up\n")
        for test in a.tests:
            before = cache_versions(cache)
            t0 = time.perf_counter()
            # (a test file under pytest; any other script, e.g. tests/golden.py, as it is)
            pytest = ["-m", "pytest", "-q", "-x", "-p", "no:cacheprovider"] if Path(test).name.startswith("test_") else []
            r = subprocess.run([sys.executable, *pytest, test], capture_output=True, text=True,
                               env=job_env(cache), cwd=REPO)
            new = sorted(cache_versions(cache) - before)
            outcome = r.stdout.strip().splitlines()[-1] if r.stdout.strip() else f"status {r.returncode}"
            print_new(f"{test} ({outcome}, {time.perf_counter() - t0:.0f} s)", new)
            missing.update(new)
        if a.tests:
            print(f"\nscenes and tests: {len(missing)} kernel version(s) not compiled by the warm-up")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
