"""Command line: ``hgd-mpi run SCENE`` (also ``python -m hgd_mpi``).

Errors a user can make (scene, decomposition, output folder) are found
identically on every rank; rank 0 prints one message and every rank exits
with status 2.  Anything unexpected aborts the whole MPI job (status 1)
so that no rank is left waiting in a collective.
"""
import argparse
import sys
import traceback

EXIT_USER_ERROR = 2


def _parser():
    p = argparse.ArgumentParser(prog="hgd-mpi", description="Heterarchical Granular Dynamics on MPI ranks")
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run a scene (a TOML file, or the name of a shipped scene)")
    r.add_argument("scene")
    r.add_argument("--output", help="output folder (overrides [run] output)")
    r.add_argument("--steps", type=int, help="number of steps (overrides [run] steps)")
    r.add_argument("--seed", type=int, help="random seed (overrides [run] seed)")
    r.add_argument("--grid", help="process grid PXxPY (2-D) or PY (1-D), overrides [decomposition] grid")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    r.add_argument("--no-plots", action="store_true", help="no PNG plots")
    c = sub.add_parser("check", help="check a scene and print what it derives (dt, probabilities)")
    c.add_argument("scene")
    sub.add_parser("keys", help="print the table of scene keys (markdown)")
    sub.add_parser("scenes", help="list the shipped scenes")
    sub.add_parser("warmup", help="compile and cache every Numba kernel (run once, on one process, "
                                  "before a parallel job)")
    return p


def _resolve_scene(name):
    from .scenes import find_scene
    from pathlib import Path
    if not Path(name).exists() and find_scene(name) is not None:
        return str(find_scene(name))
    return name


def _overrides(args):
    changes = {}
    if args.steps is not None:
        changes.setdefault("run", {})["steps"] = args.steps
    if args.seed is not None:
        changes.setdefault("run", {})["seed"] = args.seed
    if args.grid is not None:
        try:
            grid = [int(v) for v in args.grid.lower().split("x")]
        except ValueError:
            grid = args.grid
        changes.setdefault("decomposition", {})["grid"] = grid
    return changes


def main(argv=None):
    args = _parser().parse_args(argv)
    if args.command == "keys":
        from .docs import keys_markdown
        print(keys_markdown())
        return 0
    if args.command == "scenes":
        from .scenes import shipped_scenes
        print("\n".join(shipped_scenes()))
        return 0

    if args.command == "warmup":
        from .warmup import warm_kernels
        seconds = warm_kernels()
        print(f"hgd-mpi: kernels compiled and cached in {seconds:.1f} s")
        return 0

    from mpi4py import MPI
    comm = MPI.COMM_WORLD
    rank = comm.Get_rank()
    from .config import SceneError, load_scene
    from .decomposition import DecompositionError
    from .io.snapshots import ParallelHDF5Missing
    from .runner import OutputError, run_scene
    from .simulation import ProbabilityError
    try:
        scene = load_scene(_resolve_scene(args.scene))
        if args.command == "check":
            if rank == 0:
                print(f"{scene.source}: ok; dt = {scene.dt:.6g} s, max P_up = {scene.max_p_up:.4g}, "
                      f"max P_lat = {scene.max_p_lat:.4g}, {scene.cells} lattice cells")
            return 0
        if comm.Get_size() > 1:
            # Rank 0 compiles (or loads) the kernels first, so that the ranks
            # do not all compile at once and race on Numba's disk cache.
            if rank == 0:
                from .warmup import warm_kernels
                warm_kernels()
            comm.Barrier()
        changes = _overrides(args)
        if changes:
            scene = scene.with_changes(**changes)
        run_scene(scene, output=args.output, progress=False if args.no_progress else None,
                  plots=False if args.no_plots else None, comm=comm)
        return 0
    except (SceneError, DecompositionError, OutputError, ParallelHDF5Missing, ProbabilityError) as exc:
        if rank == 0:
            print(f"hgd-mpi: error: {exc}", file=sys.stderr, flush=True)
        return EXIT_USER_ERROR
    except Exception:
        sys.stderr.write(f"hgd-mpi: internal error on rank {rank}:\n{traceback.format_exc()}")
        sys.stderr.flush()
        comm.Abort(1)


if __name__ == "__main__":
    sys.exit(main())
