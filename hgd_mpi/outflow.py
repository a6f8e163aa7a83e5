"""Outflow of a run's outlets and inflow of its inlets, read from the
snapshot file's /outlets and /inlets groups
(mechanisms/outlet.py), and its plot: the discharge rate W(t) of each
outlet and the grading of what came out."""
from pathlib import Path

import numpy as np


def read_outflow(h5_path):
    """dict of the /outlets datasets (first n_snapshots entries), their
    attributes, and time; None if the file has no outlets."""
    import h5py
    with h5py.File(h5_path, "r") as f:
        if "outlets" not in f:
            return None
        n = int(f.attrs["n_snapshots"])
        g = f["outlets"]
        out = {name: np.asarray(g[name][:n]) for name in g}
        out.update({name: np.asarray(v) for name, v in g.attrs.items()})
        out["time"] = np.asarray(f["time"][:n])
        out["shape"] = np.asarray(f.attrs["shape"])
    return out


def plot_outflow(h5_path, out_dir):
    """outflow.png: W(t) per outlet (mass per snapshot interval over its
    length) and the grading by mass of everything each outlet let out (by
    number of solid cells = by solid volume: cells have equal volume).
    Returns the path, or None without outlets."""
    data = read_outflow(h5_path)
    if data is None or data["time"].size < 2:
        return None
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    t, rate, grains, edges = data["time"], data["rate"], data["grains"], data["class_edges"]
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.2), constrained_layout=True)
    for o in range(rate.shape[1]):
        label = f"outlet {o + 1}: x = [{data['x'][o][0]:g}, {data['x'][o][1]:g}]"
        ax.step(t[1:], rate[1:, o], where="pre", label=label)
        total = grains[:, o].sum(axis=0)
        if total.sum():
            cumulative = np.concatenate([[0.0], np.cumsum(total) / total.sum()])
            bx.semilogx(edges * 1e3, cumulative, "o-", ms=3, label=f"outlet {o + 1}: {int(total.sum())} grains")
    ax.set_xlabel("t [s]")
    three_d = int(data["shape"][0]) > 1
    # 2-D: a slab one cell deep (the grain mass is rho_s dx^3 / M); 3-D: the whole outlet.
    ax.set_ylabel("discharge rate W [kg/s]" if three_d else "discharge rate W [kg/s per cell of depth]")
    ax.set_title("W(t): mass out per snapshot interval")
    ax.set_ylim(bottom=0)
    ax.legend(fontsize="small")
    bx.set_xlabel("grain size [mm] (class edges)")
    bx.set_ylabel("cumulative fraction by mass")
    bx.set_title("grading of the outflow (whole run)")
    bx.set_ylim(0, 1.02)
    if bx.lines:
        bx.legend(fontsize="small")
    path = Path(out_dir) / "outflow.png"
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def read_inflow(h5_path):
    """dict of the /inlets datasets (first n_snapshots entries), their
    attributes, time and grains; the /outlets ones under "out_" names when
    the run has outlets; None if the file has no inlets."""
    import h5py
    with h5py.File(h5_path, "r") as f:
        if "inlets" not in f:
            return None
        n = int(f.attrs["n_snapshots"])
        g = f["inlets"]
        out = {name: np.asarray(g[name][:n]) for name in g}
        out.update({name: np.asarray(v) for name, v in g.attrs.items()})
        out["time"] = np.asarray(f["time"][:n])
        out["inside"] = np.asarray(f["grains"][:n])
        if "outlets" in f:
            out.update({f"out_{name}": np.asarray(f["outlets"][name][:n]) for name in f["outlets"]})
    return out


def grain_balance(data):
    """(in, out, inside, initial + in - out + refilled) per snapshot, in
    grains, from read_inflow's dict: the bookkeeping the inlets keep exact."""
    grains_in = np.cumsum(data["grains"].sum(axis=(1, 2)))
    if "out_grains" in data:
        grains_out = np.cumsum(data["out_grains"].sum(axis=(1, 2)))
        refilled = np.cumsum(data["out_refilled"].sum(axis=1))
    else:
        grains_out = refilled = np.zeros_like(grains_in)
    initial = data["inside"][0] - grains_in[0] + grains_out[0] - refilled[0]
    return grains_in, grains_out, data["inside"], initial + grains_in - grains_out + refilled


def plot_inflow(h5_path, out_dir):
    """inflow.png: the feed rate of each inlet and the discharge rate of
    each outlet per snapshot interval; the grain balance (in, out, inside,
    and initial + in - out, which must lie on inside); the grading by
    number (= by solid volume) of what each inlet delivered.  Returns the
    path, or None without inlets."""
    data = read_inflow(h5_path)
    if data is None or data["time"].size < 2:
        return None
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    t, edges, modes = data["time"], data["class_edges"], str(data["mode"]).split(",")
    fig, (ax, bx, cx) = plt.subplots(1, 3, figsize=(15, 4.2), constrained_layout=True)
    for o in range(data["rate"].shape[1]):
        ax.step(t[1:], data["rate"][1:, o], where="pre", label=f"inlet {o + 1} ({modes[o]})")
    for o in range(data["out_rate"].shape[1] if "out_rate" in data else 0):
        ax.step(t[1:], data["out_rate"][1:, o], where="pre", ls="--", label=f"outlet {o + 1}")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("rate [kg/s per cell of depth]")
    ax.set_title("feed in and discharge out, per snapshot interval")
    ax.set_ylim(bottom=0)
    ax.legend(fontsize="small")
    grains_in, grains_out, inside, balance = grain_balance(data)
    bx.plot(t, grains_in, label="delivered by the inlets")
    bx.plot(t, grains_out, label="removed by the outlets")
    bx.plot(t, inside, lw=3, alpha=0.5, label="in the domain")
    bx.plot(t, balance, "k:", label="initial + in - out (+ refilled)")
    exact = bool(np.array_equal(balance, inside))
    bx.set_title(f"grain balance ({'exact' if exact else 'NOT exact'} at every snapshot)")
    bx.set_xlabel("t [s]")
    bx.set_ylabel("grains (solid cells)")
    bx.legend(fontsize="small")
    for o in range(data["grains"].shape[1]):
        total = data["grains"][:, o].sum(axis=0)
        if total.sum():
            cumulative = np.concatenate([[0.0], np.cumsum(total) / total.sum()])
            cx.semilogx(edges * 1e3, cumulative, "o-", ms=3, label=f"inlet {o + 1}: {int(total.sum())} grains")
    cx.set_xlabel("grain size [mm] (class edges)")
    cx.set_ylabel("cumulative fraction by number (= by volume)")
    cx.set_title("grading of the feed delivered (whole run)")
    cx.set_ylim(0, 1.02)
    if cx.lines:
        cx.legend(fontsize="small")
    path = Path(out_dir) / "inflow.png"
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
