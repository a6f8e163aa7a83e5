"""Outflow of a run's outlets, read from the snapshot file's /outlets group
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
