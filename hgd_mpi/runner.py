"""A whole run: output folder, snapshots, progress bar, plots, summary."""
import os
import time
from pathlib import Path

from mpi4py import MPI

from .config import SceneError, load_scene
from .io import SnapshotWriter, require_parallel_h5py, write_xdmf
from .simulation import Simulation


class OutputError(RuntimeError):
    """The output folder cannot be used (decided on rank 0, told to all)."""


def prepare_output(folder, comm):
    """Create the folder on rank 0 and check it is writable; every rank
    raises the same OutputError if not."""
    message = None
    if comm.Get_rank() == 0:
        try:
            path = Path(folder)
            path.mkdir(parents=True, exist_ok=True)
            probe = path / f".write-test-{os.getpid()}"
            probe.write_text("ok")
            probe.unlink()
        except OSError as exc:
            message = (f"[run] output = {str(folder)!r}: the folder cannot be written "
                       f"({exc.strerror or exc}); choose a writable path")
    message = comm.bcast(message, root=0)
    if message:
        raise OutputError(message)
    return Path(folder)


def snapshot_steps(steps, every):
    marks = list(range(0, steps + 1, every))
    if marks[-1] != steps:
        marks.append(steps)
    return marks


def run_scene(scene, output=None, progress=None, plots=None, comm=None, grid=None, log=print):
    """Run a scene to the end and write its output; returns a summary dict
    (on every rank)."""
    comm = MPI.COMM_WORLD if comm is None else comm
    scene = load_scene(scene)
    run = scene.data["run"]
    require_parallel_h5py()
    folder = prepare_output(output or run["output"], comm)
    progress = run["progress"] if progress is None else progress
    plots = run["plots"] if plots is None else plots
    rank = comm.Get_rank()

    t_start = time.perf_counter()
    sim = Simulation(scene, comm=comm, grid=grid)
    t_setup = time.perf_counter() - t_start
    if rank == 0:
        (folder / "scene.toml").write_text(scene.to_toml())
        log(f"hgd-mpi: {scene.source}: {scene.shape[2]} x {scene.shape[1]} cells x M = {scene.M}, "
            f"{sim.decomp.describe()}, dt = {scene.dt:.4g} s, {scene.steps} steps "
            f"(max P_up = {scene.max_p_up:.3g}, max P_lat = {scene.max_p_lat:.3g})")
    marks = snapshot_steps(scene.steps, run["snapshot_every"])
    h5_path = folder / "snapshots.h5"
    writer = SnapshotWriter(h5_path, sim, len(marks))
    times = []
    t_io = 0.0
    t_step = 0.0

    def snapshot():
        nonlocal t_io
        t0 = time.perf_counter()
        writer.write()
        times.append(sim.time)
        if rank == 0:
            write_xdmf(folder / "snapshots.xdmf", h5_path.name, scene.shape,
                       scene.data["domain"]["cell_size"], times, len(marks))
        t_io += time.perf_counter() - t0

    bar = None
    if progress and rank == 0:
        from tqdm import tqdm
        bar = tqdm(total=scene.steps, unit="step", mininterval=0.5, dynamic_ncols=True)
    try:
        snapshot()
        for target in marks[1:]:
            t0 = time.perf_counter()
            while sim.step_index < target:
                chunk = min(target - sim.step_index, 50)
                sim.step(chunk)
                if bar is not None:
                    bar.update(chunk)
            t_step += time.perf_counter() - t0
            snapshot()
    finally:
        if bar is not None:
            bar.close()
        writer.close()
    diag = sim.diagnostics()
    written = []
    report = None
    if plots and rank == 0:
        from .plots import make_plots
        written = make_plots(h5_path, folder / "plots")
    if run["report"] != "none" and rank == 0:
        from .reports import make_report
        report = make_report(run["report"], h5_path, folder / "plots")
        written.append(Path(report["plot"]))
        figures = ", ".join(f"{k} = {v:.4g}" for k, v in report.items() if isinstance(v, float))
        log(f"hgd-mpi: report in {folder / 'plots' / 'report.json'}" + (f": {figures}" if figures else ""))
    comm.Barrier()
    wall = time.perf_counter() - t_start
    summary = {
        "steps": scene.steps, "ranks": comm.Get_size(), "cells": scene.cells,
        "wall_seconds": wall, "setup_seconds": t_setup, "step_seconds": t_step, "io_seconds": t_io,
        "cell_updates_per_second_per_core": (scene.cells * scene.steps / t_step / comm.Get_size()
                                             if t_step > 0 else float("nan")),
        "grains": diag["grains"], "outflow": diag["outflow"],
        "output": str(folder), "plots": [str(p) for p in written], "report": report,
    }
    if rank == 0:
        log(f"hgd-mpi: done in {wall:.1f} s ({t_step:.1f} s stepping, {t_io:.1f} s writing); "
            f"{summary['cell_updates_per_second_per_core'] / 1e6:.0f} million cell-updates/s per core; "
            f"grains {diag['grains']}, outflow {diag['outflow']}; output in {folder}/")
    return summary
