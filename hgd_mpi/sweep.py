"""Ensembles and parameter sweeps: ``hgd-mpi sweep SCENE --set
section.key=v1,v2 --seeds 1-8 [--ranks-per-member R] [--output DIR]``, or
the same in a scene's [sweep] section (docs/cluster.md, "Sweeps").

Members are the cartesian product of the value lists and the seeds (seeds
innermost, so the members of one combination are neighbours).  The job's
ranks split into groups of R (MPI sub-communicators of COMM_WORLD); member
k of the still unfinished ones runs on group k mod G, every group taking
its members in order, so who runs what depends only on the plan.  Each
member is an ordinary run (runner.run_scene) on its group's communicator
in DIR/member_NNNN_key=value_seed=S/, so its output is bit-identical to
the same scene run alone on R ranks.

A member is finished once its folder holds member.json, written last (by
the member's rank 0, through a rename): status "done" with every number
of its run summary and report, or "failed" with why.  A rerun into the
same DIR runs only the members without it (a member stopped mid-run
restarts, from its newest checkpoint when its scene writes checkpoints).
Afterwards rank 0 writes summary.csv (a row per member), ensemble.csv
(mean and standard error over the seeds of each combination) and
summary.png.

Failures: errors every rank of a member raises together (scene, memory,
probability, output, checkpoint) are caught on that member's ranks and
recorded; the other groups never notice.  Any other exception is caught
too and the member's ranks then agree on the outcome on a communicator of
their own with a deadline: if some rank of the member does not arrive
(it waits inside a collective the failed rank left), the failure is
recorded and the job is aborted rather than left hanging; a rerun skips
the recorded member and carries on.
"""
import csv
import itertools
import json
import math
import os
import re
import statistics
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

from .schema import SceneError

MARKER = "member.json"          # the completion marker, written last
PLAN = "sweep.json"             # what the folder's sweep is, to refuse a different one on resume
AGREE_SECONDS = 30.0            # how long a member's ranks wait for each other after an unexpected error

# Keys a sweep sets itself.
_RESERVED = {("run", "seed"): "give the seeds with --seeds (or [sweep] seeds)",
             ("run", "output"): "each member writes into its own folder under --output"}


@dataclass
class Axis:
    section: str
    key: str
    values: list            # parsed TOML values
    texts: list             # as written, for folder names

    @property
    def name(self):
        return f"{self.section}.{self.key}"


@dataclass
class Member:
    index: int
    values: dict            # "section.key" -> value
    texts: dict             # "section.key" -> value as written
    seed: int
    folder: Path
    scene: object = field(repr=False, default=None)


@dataclass
class Plan:
    source: str
    base: object            # the scene without [sweep]
    axes: list
    seeds: list             # None: the scene's own seed
    ranks_per_member: int
    output: Path
    members: list

    def describe(self):
        parts = [f"{len(a.values)} value(s) of {a.name}" for a in self.axes]
        parts.append(f"{len(self.seeds)} seed(s)" if self.seeds else f"seed {self.base.seed}")
        return " x ".join(parts)

    def identity(self):
        """What a rerun into the same folder must share with this sweep."""
        return {"scene": self.base.to_toml(), "axes": [[a.name, a.texts] for a in self.axes],
                "seeds": self.seeds, "members": [m.folder.name for m in self.members]}


# ------------------------------------------------------------------ input
def split_values(text):
    """'v1,v2,[a, b],"x,y"' -> the comma-separated items, commas inside
    brackets, braces or quotes kept."""
    items, depth, quote, start = [], 0, None, 0
    for i, ch in enumerate(text):
        if quote:
            if ch == quote:
                quote = None
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            items.append(text[start:i].strip())
            start = i + 1
    items.append(text[start:].strip())
    return items


def parse_axis(text, where="--set"):
    """'section.key=v1,v2,...' -> Axis (each value read as a TOML value)."""
    from .config import parse_assignment
    name, sep, values = text.partition("=")
    name = name.strip()
    if not sep:
        raise SceneError(f"{where} {text!r}: expected section.key=v1,v2,..., e.g. "
                         f"--set physics.repose_angle=20,30,45")
    texts = split_values(values)
    if any(not t for t in texts):
        raise SceneError(f"{where} {text!r}: an empty value in the list (values are separated by commas)")
    parsed = []
    for t in texts:
        (section, keys), = parse_assignment(f"{name}={t}").items()
        (key, value), = keys.items()
        parsed.append(value)
    if (section, key) in _RESERVED:
        raise SceneError(f"{where} {text!r}: [{section}] {key} cannot be swept: {_RESERVED[(section, key)]}")
    if section == "sweep":
        raise SceneError(f"{where} {text!r}: [sweep] keys are options of the sweep, not of its members")
    for i, t in enumerate(texts):
        if t in texts[:i]:
            raise SceneError(f"{where} {text!r}: the value {t} is listed twice")
    return Axis(section, key, parsed, texts)


def parse_seeds(text, where="--seeds"):
    """'1-8', '3', '1,3,10-12' -> a list of seeds (in the order given)."""
    from .config import SCHEMA
    rule = SCHEMA["run"]["seed"]
    seeds = []
    for part in str(text).split(","):
        part = part.strip()
        m = re.fullmatch(r"(\d+)(?:\s*-\s*(\d+))?", part)
        if not m:
            raise SceneError(f"{where} {text!r}: expected seed numbers and ranges, e.g. 1-8 or 1,3,10-12")
        lo = int(m.group(1))
        hi = int(m.group(2)) if m.group(2) is not None else lo
        if hi < lo:
            raise SceneError(f"{where} {text!r}: the range {part} is empty (write low-high with low <= high)")
        if hi > rule.hi:
            raise SceneError(f"{where} {text!r}: seeds must lie in [0, {rule.hi}]")
        seeds.extend(range(lo, hi + 1))
    if len(set(seeds)) != len(seeds):
        raise SceneError(f"{where} {text!r}: a seed is listed twice")
    return seeds


def _short_names(axes):
    """The key names in member folders: the key alone unless two axes share it."""
    keys = [a.key for a in axes]
    return {a.name: (a.key if keys.count(a.key) == 1 else a.name) for a in axes}


def _safe(text):
    return re.sub(r"[^A-Za-z0-9.+-]+", "_", text).strip("_") or "_"


def plan_sweep(scene, sets=(), seeds=None, ranks_per_member=None, output=None, world_size=1):
    """The members of a sweep, every one checked as a scene.  sets: the
    command line's --set texts (an axis here replaces the [sweep] one of
    the same key); seeds, ranks_per_member, output: None for the [sweep]
    values.  Raises SceneError (the same on every rank) for bad input."""
    from .config import Scene, load_scene
    from .scenes import find_scene
    if isinstance(scene, str) and not Path(scene).exists() and find_scene(scene) is not None:
        scene = str(find_scene(scene))          # a shipped scene by name
    scene = load_scene(scene)
    sw = scene.data["sweep"]
    raw = {k: v for k, v in scene.raw.items() if k != "sweep"}
    base = Scene(raw, scene.source)

    axes = {}
    for text in sw["set"]:
        a = parse_axis(text, f"{scene.source}: [sweep] set")
        axes[a.name] = a
    for text in sets:
        a = parse_axis(text)
        axes.pop(a.name, None)            # the command line wins, and comes last
        axes[a.name] = a
    axes = list(axes.values())
    # Each value alone first, so that the message names the one at fault.
    for a in axes:
        for v, t in zip(a.values, a.texts):
            try:
                base.with_changes({a.section: {a.key: v}})
            except SceneError as exc:
                raise SceneError(f"--set {a.name}={t}: {exc}") from None

    if seeds is not None:
        seed_list = parse_seeds(seeds)
    elif sw["seeds"] is not None:
        seed_list = parse_seeds(sw["seeds"], f"{scene.source}: [sweep] seeds")
    else:
        seed_list = None

    rpm = ranks_per_member if ranks_per_member is not None else sw["ranks_per_member"]
    where = "--ranks-per-member" if ranks_per_member is not None else f"{scene.source}: [sweep] ranks_per_member ="
    if rpm < 1:
        raise SceneError(f"{where} {rpm}: expected a number of ranks >= 1")
    if rpm > world_size:
        raise SceneError(f"{where} {rpm}: more than the {world_size} rank(s) of this job; start it with "
                         f"mpirun -n {rpm} (or a multiple) or give fewer ranks per member")
    if world_size % rpm:
        raise SceneError(f"{where} {rpm} does not divide the {world_size} ranks of this job; run on a "
                         f"multiple of {rpm} ranks (mpirun -n {rpm * max(1, world_size // rpm)}) or choose "
                         f"a divisor of {world_size}")

    out = Path(output if output is not None else (sw["output"] or scene.data["run"]["output"]))
    short = _short_names(axes)
    members = []
    combos = list(itertools.product(*[list(zip(a.values, a.texts)) for a in axes]))
    for combo in combos:
        for seed in (seed_list if seed_list is not None else [None]):
            index = len(members)
            values = {a.name: v for a, (v, _) in zip(axes, combo)}
            texts = {a.name: t for a, (_, t) in zip(axes, combo)}
            s = base.seed if seed is None else seed
            # A key with one value is a change to every member: not in the name.
            name = "_".join([f"member_{index:04d}"] + [f"{short[a.name]}={_safe(texts[a.name])}" for a in axes
                                                         if len(a.values) > 1] + [f"seed={s}"])
            folder = out / name
            changes = {}
            for a, (v, _) in zip(axes, combo):
                changes.setdefault(a.section, {})[a.key] = v
            changes.setdefault("run", {}).update(seed=s, output=str(folder), progress=False)
            try:
                member_scene = base.with_changes(changes)
            except SceneError as exc:
                which = ", ".join(f"{k}={t}" for k, t in texts.items())
                raise SceneError(f"sweep member {index} ({which}): {exc}") from None
            members.append(Member(index, values, texts, s, folder, member_scene))
    return Plan(scene.source, base, axes, seed_list, rpm, out, members)


# ------------------------------------------------------------------ running
def read_marker(folder):
    try:
        return json.loads((Path(folder) / MARKER).read_text())
    except (OSError, ValueError):
        return None


def _write_marker(folder, record):
    """member.json through a rename, so that it exists only complete."""
    folder.mkdir(parents=True, exist_ok=True)
    tmp = folder / f".{MARKER}.{os.getpid()}.tmp"
    tmp.write_text(json.dumps(record, indent=1, default=_json_default))
    os.replace(tmp, folder / MARKER)


def _json_default(x):
    try:
        return float(x)
    except (TypeError, ValueError):
        return str(x)


def figures(summary):
    """Every number of a run summary (and its report, rest and surface
    dicts) as {dotted name: float}; strings, lists and None left out."""
    out = {}

    def walk(prefix, d):
        for k, v in d.items():
            name = f"{prefix}{k}"
            if isinstance(v, dict):
                walk(f"{name}.", v)
            elif isinstance(v, bool):
                out[name] = float(v)
            elif isinstance(v, (int, float)) or type(v).__module__ == "numpy" and getattr(v, "ndim", 1) == 0:
                try:
                    out[name] = float(v)
                except (TypeError, ValueError):
                    pass
    walk("", summary or {})
    if "cells" in out and "steps_run" in out:
        out["cell_updates"] = out["cells"] * out["steps_run"]     # the cost, next to the wall time
    return out


def _plot_order(name):
    """Physics first (report, rest, grains), then counts, then timings."""
    if name.startswith(("report.", "rest.")):
        return 0
    if name.endswith("_seconds") or name.startswith("cell_updates_per"):
        return 2
    return 1


def _prepare_folder(plan, comm, retry_failed):
    """Rank 0: the sweep folder, its plan (a different sweep there is
    refused), and which members still have to run.  Agreed."""
    from .outputs import OutputError, on_root

    def prepare():
        out = plan.output
        out.mkdir(parents=True, exist_ok=True)
        plan_path = out / PLAN
        ident = plan.identity()
        if plan_path.exists():
            try:
                before = json.loads(plan_path.read_text())
            except ValueError:
                before = None
            if before != ident:
                raise OutputError(f"{out} holds a different sweep ({plan_path} differs: another scene, other "
                                  f"--set values or seeds); choose another --output, or delete {plan_path} "
                                  f"to run this sweep there (finished members are then kept)")
        else:
            tmp = out / f".{PLAN}.tmp"
            tmp.write_text(json.dumps(ident, indent=1, default=_json_default))
            os.replace(tmp, plan_path)
        todo, done = [], 0
        for m in plan.members:
            rec = read_marker(m.folder)
            if rec is None or (retry_failed and rec.get("status") != "done"):
                todo.append(m.index)
            else:
                done += 1
        return todo, done
    return on_root(comm, prepare)


def run_sweep(plan, comm=None, log=print, retry_failed=False, agree_seconds=AGREE_SECONDS):
    """Run the plan's unfinished members on groups of plan.ranks_per_member
    ranks of comm, then write the summary (rank 0).  Returns the summary
    rows (every rank).  Raises SweepStopped when a signal stopped it (a
    member stopped mid-run wrote a checkpoint a rerun continues from)."""
    from mpi4py import MPI
    from .outputs import OutputLock, on_root
    from .stepping import StopSignals
    comm = MPI.COMM_WORLD if comm is None else comm
    rank, size = comm.Get_rank(), comm.Get_size()
    rpm = plan.ranks_per_member
    n_groups = size // rpm
    lock = OutputLock(plan.output)
    # SIGTERM/SIGUSR1/SIGINT set a flag for the whole sweep (a run inside
    # takes its own and stops with a checkpoint): a group stops before its
    # next member; one that has none left ignores it.
    with StopSignals() as between:
        on_root(comm, lambda: plan.output.mkdir(parents=True, exist_ok=True))
        note = on_root(comm, lock.acquire)
        try:
            todo, done_before = _prepare_folder(plan, comm, retry_failed)
            if rank == 0:
                if note:
                    log(note)
                log(f"hgd-mpi: sweep {plan.source}: {len(plan.members)} members ({plan.describe()}) in "
                    f"{plan.output}/; {n_groups} group(s) of {rpm} rank(s); {len(todo)} to run"
                    + (f", {done_before} finished before" if done_before else ""))
            share = _memory_share(comm)
            group = rank // rpm
            sub = comm.Split(group, rank)
            agree = sub.Dup()              # only for agreeing on a member's outcome
            stopped = False
            try:
                for k in todo[group::n_groups]:
                    if sub.allreduce(between.received or 0, op=MPI.MAX):
                        stopped = True
                        break
                    if _run_member(plan.members[k], sub, agree, log, agree_seconds, share):
                        stopped = True
                        break
            finally:
                agree.Free()
                sub.Free()
            # Every group is done (or stopped): the summary, from the markers.
            stopped = any(comm.allgather(stopped))
            rows = on_root(comm, lambda: write_summary(plan))
            if rank == 0:
                failed = [r for r in rows if r["status"] != "done"]
                log(f"hgd-mpi: sweep {'stopped' if stopped else 'done'}: {len(rows) - len(failed)} of "
                    f"{len(rows)} members finished"
                    + (f", {len(failed)} failed or unfinished ({', '.join(r['member'] for r in failed[:5])}"
                       f"{', ...' if len(failed) > 5 else ''})" if failed else "")
                    + f"; {plan.output / 'summary.csv'}, ensemble.csv, summary.png")
        finally:
            if rank == 0:
                lock.release()
    if stopped:
        unfinished = sum(r["status"] == "not run" for r in rows)
        if rank == 0:
            log(f"hgd-mpi: sweep stopped by a signal with {unfinished} member(s) unfinished (a member stopped "
                f"mid-run wrote a checkpoint); run the same command again to continue")
        raise SweepStopped(unfinished)
    return rows


class SweepStopped(Exception):
    """A signal stopped the sweep; a rerun continues it (exit status 3)."""


def _member_errors():
    """Errors raised on every rank of a member together."""
    from .decomposition import DecompositionError
    from .io.checkpoint import CheckpointError
    from .io.snapshots import ParallelHDF5Missing
    from .memory import NotEnoughMemory
    from .outputs import OutputError
    from .simulation import ProbabilityError
    return (SceneError, DecompositionError, OutputError, ParallelHDF5Missing, ProbabilityError,
            CheckpointError, NotEnoughMemory)


def _memory_share(comm):
    """Memory per rank of the whole job (collective): all groups run at
    once, so a member's ranks get a share of their node's memory for every
    rank on it, not for theirs alone (the run's own check sees its group)."""
    from mpi4py import MPI
    from .memory import available_bytes
    node = comm.Split_type(MPI.COMM_TYPE_SHARED)
    avail = available_bytes()
    share = -1 if avail is None else avail // node.Get_size()
    node.Free()
    known = [x for x in comm.allgather(share) if x >= 0]
    return min(known) if known else None


def _run_member(member, sub, agree, log, agree_seconds, share=None):
    """One member on the group communicator `sub`; writes its marker.
    Returns True when a signal stopped it (with a checkpoint), else None."""
    from .io.checkpoint import CheckpointError, list_checkpoints
    from .runner import StoppedWithCheckpoint, run_scene
    lead = sub.Get_rank() == 0
    folder = member.folder
    label = folder.name

    def member_log(line):           # the run's own lines go to its folder
        with open(folder / "log.txt", "a") as f:
            f.write(line + "\n")

    t0 = time.perf_counter()
    status, error, summary = "done", "", None
    has_checkpoint = started_before = prepared = None
    if lead:
        try:
            folder.mkdir(parents=True, exist_ok=True)
            (folder / MARKER).unlink(missing_ok=True)       # a failed member run again (--retry-failed)
            has_checkpoint = bool(list_checkpoints(folder / member.scene.data["checkpoint"]["folder"]))
            started_before = has_checkpoint or (folder / "scene.toml").exists() or (folder / "snapshots.h5").exists()
        except OSError as exc:
            prepared = f"OSError: cannot prepare the member folder {folder}: {exc.strerror or exc}"
    has_checkpoint, started_before, prepared = sub.bcast((has_checkpoint, started_before, prepared), root=0)
    if prepared:
        if lead:
            log(f"hgd-mpi: sweep: {label} failed: {prepared}")
        return None
    if lead:
        how = "resuming from its checkpoint" if has_checkpoint else ("restarting" if started_before else "")
        log(f"hgd-mpi: sweep: {label} started" + (f" ({how})" if how else ""))
    try:
        from .memory import NotEnoughMemory, bytes_per_rank, memory_message
        too_big = memory_message(bytes_per_rank(member.scene, sub.Get_size()), share)
        if too_big:
            raise NotEnoughMemory(f"{too_big} (the job's ranks share the memory: every group runs at once)")
        try:
            summary = run_scene(member.scene, comm=sub, log=member_log,
                                restart=folder / member.scene.data["checkpoint"]["folder"] if has_checkpoint
                                else None, overwrite=not has_checkpoint)
        except CheckpointError:
            if not has_checkpoint:
                raise
            # No usable checkpoint after all (e.g. one torn by the stop): from the start.
            summary = run_scene(member.scene, comm=sub, log=member_log, overwrite=True)
    except StoppedWithCheckpoint:
        status = None
    except _member_errors() as exc:
        status, error = "failed", f"{type(exc).__name__}: {exc}"
    except Exception as exc:                    # noqa: BLE001 - recorded, see below
        status = "failed"
        error = f"{type(exc).__name__} on rank {sub.Get_rank()} of the member: {exc}"
        if lead:
            member_log(traceback.format_exc())
    seconds = time.perf_counter() - t0
    status, error = _agree(member, sub, agree, status, error, agree_seconds, log)
    if status is None:              # a signal stopped the run (on every rank of it)
        return True
    if lead:
        record = {"member": label, "index": member.index, "values": member.values, "texts": member.texts,
                  "seed": member.seed, "status": status, "error": error, "ranks": sub.Get_size(),
                  "seconds": seconds, "figures": figures(summary) if status == "done" else {}}
        try:
            _write_marker(folder, record)
        except OSError as exc:          # local file work: the member stays unfinished
            error = (error + "; " if error else "") + f"its marker could not be written: {exc.strerror or exc}"
        log(f"hgd-mpi: sweep: {label} {status} in {seconds:.1f} s" + (f": {error}" if error else ""))
    return None


def _agree(member, sub, agree, status, error, agree_seconds, log):
    """The member's outcome, the same on its every rank: failed if any rank
    failed.  A non-blocking gather with a deadline on `agree`, its own
    communicator: a rank still waiting inside a collective of the run (one
    a failed rank left) never arrives, and then the job is aborted after
    recording the failure, instead of hanging."""
    import numpy as np
    from mpi4py import MPI
    if sub.Get_size() == 1:
        return status, error
    code = {"done": 0, "failed": 1, None: 2}[status]
    mine = np.array([code], dtype=np.int64)
    every = np.empty(sub.Get_size(), dtype=np.int64)
    request = agree.Iallgather(mine, every)
    deadline = time.monotonic() + agree_seconds
    while not request.Test():
        if time.monotonic() > deadline:
            why = (f"{error or 'a rank of the member'}; the member's other ranks did not arrive within "
                   f"{agree_seconds:g} s (they wait in a collective the failed rank left), so the job was "
                   f"aborted; a rerun skips this member")
            try:
                _write_marker(member.folder, {"member": member.folder.name, "index": member.index,
                                              "values": member.values, "texts": member.texts,
                                              "seed": member.seed, "status": "failed", "error": why,
                                              "ranks": sub.Get_size(), "seconds": None, "figures": {}})
            finally:
                log(f"hgd-mpi: sweep: {member.folder.name} failed: {why}")
                MPI.COMM_WORLD.Abort(1)
        time.sleep(0.01)
    errors = agree.allgather(error)
    if (every == 1).any():
        first = next(e for e in errors if e)
        return "failed", first
    if (every == 2).any():
        return None, ""
    return "done", ""


# ------------------------------------------------------------------ summary
def ensemble(rows, axis_names):
    """Mean and standard error (sample standard deviation / sqrt(n)) of
    every figure over the finished members of each combination of the
    axis values: a list of {axis: text, ..., "members", "done", "failed",
    "<figure> mean", "<figure> se"} in the order the combinations first
    appear.  se is nan with fewer than two members."""
    groups = {}
    for r in rows:
        groups.setdefault(tuple(r[a] for a in axis_names), []).append(r)
    names = _figure_names(rows)
    out = []
    for combo, members in groups.items():
        done = [m for m in members if m["status"] == "done"]
        row = dict(zip(axis_names, combo))
        row.update(members=len(members), done=len(done), failed=len(members) - len(done))
        for name in names:
            xs = [m[name] for m in done if isinstance(m.get(name), float) and math.isfinite(m[name])]
            row[f"{name} mean"] = statistics.fmean(xs) if xs else math.nan
            row[f"{name} se"] = statistics.stdev(xs) / math.sqrt(len(xs)) if len(xs) > 1 else math.nan
        out.append(row)
    return out


def _figure_names(rows):
    names = []
    for r in rows:
        for k in r.get("_figures", ()):
            if k not in names:
                names.append(k)
    return names


def summary_rows(plan):
    """One dict per member from the markers (a member without one: "not run")."""
    rows = []
    for m in plan.members:
        rec = read_marker(m.folder) or {}
        row = {"member": m.folder.name}
        row.update({a.name: m.texts[a.name] for a in plan.axes})
        row.update(seed=m.seed, status=rec.get("status", "not run"), error=rec.get("error", ""))
        figs = rec.get("figures", {})
        row.update(figs)
        row["_figures"] = list(figs)
        rows.append(row)
    return rows


def write_summary(plan):
    """summary.csv, ensemble.csv and summary.png in plan.output (rank 0);
    returns the rows."""
    rows = summary_rows(plan)
    axis_names = [a.name for a in plan.axes]
    names = _figure_names(rows)
    head = ["member"] + axis_names + ["seed", "status", "error"] + names
    _write_csv(plan.output / "summary.csv", head, rows)
    ens = ensemble(rows, axis_names)
    ens_head = axis_names + ["members", "done", "failed"] + [f"{n} {w}" for n in names for w in ("mean", "se")]
    _write_csv(plan.output / "ensemble.csv", ens_head, ens)
    plot_summary(plan, ens, names, plan.output / "summary.png")
    return [{k: v for k, v in r.items() if k != "_figures"} for r in rows]


def _write_csv(path, head, rows):
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(head)
        for r in rows:
            w.writerow(["" if isinstance(r.get(k), float) and math.isnan(r[k]) else
                        (repr(r[k]) if isinstance(r.get(k), float) else r.get(k, "")) for k in head])
    os.replace(tmp, path)


def _number(text):
    try:
        x = float(text)
        return x if math.isfinite(x) else None
    except (TypeError, ValueError):
        return None


def plot_summary(plan, ens, names, path):
    """Each figure that differs between members against the first key
    with several values (the other such keys as separate lines), mean +-
    standard error over the seeds."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    axis_names = [a.name for a in plan.axes if len(a.values) > 1]     # one value: not a variable
    varying = []
    for n in names:
        vals = {round(r[f"{n} mean"], 12) for r in ens if math.isfinite(r[f"{n} mean"])}
        if len(vals) > 1 or (len(ens) == 1 and vals):
            varying.append(n)
    varying.sort(key=_plot_order)           # stable: the summary's order within each kind
    shown = varying[:30]
    cols = min(4, max(1, len(shown)))
    nrows = max(1, math.ceil(len(shown) / cols))
    fig, axs = plt.subplots(nrows, cols, figsize=(3.6 * cols, 2.8 * nrows), squeeze=False)
    x_name = axis_names[0] if axis_names else None
    numeric_x = x_name is not None and all(_number(r[x_name]) is not None for r in ens)
    rest = axis_names[1:]
    lines = {}
    for r in ens:
        lines.setdefault(tuple(r[a] for a in rest), []).append(r)
    for ax, n in zip(axs.flat, shown):
        for key, rs in lines.items():
            if x_name is None:
                xs = [0.0] * len(rs)
            elif numeric_x:
                xs = [_number(r[x_name]) for r in rs]
            else:
                xs = list(range(len(rs)))
                ax.set_xticks(xs, [r[x_name] for r in rs], rotation=30, fontsize=7)
            ys = [r[f"{n} mean"] for r in rs]
            es = [0.0 if math.isnan(r[f"{n} se"]) else r[f"{n} se"] for r in rs]
            label = ", ".join(f"{a.split('.')[-1]}={v}" for a, v in zip(rest, key)) or None
            ax.errorbar(xs, ys, yerr=es, marker="o", ms=3, capsize=3, label=label)
        ax.set_title(n, fontsize=8)
        ax.tick_params(labelsize=7)
        if x_name is not None:
            ax.set_xlabel(x_name, fontsize=7)
        if rest and ax is axs.flat[0]:
            ax.legend(fontsize=6)
    for ax in list(axs.flat)[len(shown):]:
        ax.axis("off")
    if not shown:
        axs.flat[0].text(0.5, 0.5, "no figure differs between the members (or none finished)",
                         ha="center", va="center", fontsize=9)
    seeds = f"{len(plan.seeds)} seeds" if plan.seeds else "one seed"
    fig.suptitle(f"sweep {Path(plan.source).name}: mean +- standard error over {seeds} per point"
                 + (f" ({len(varying) - len(shown)} more figures in ensemble.csv)" if len(varying) > len(shown)
                    else ""), fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
