"""The silo_filling report (`[run] report = "silo_filling"`): a silo filled
by a pour from a point, then discharged through an outlet (scene
silo_filling; docs/model.md, "Inlets").  Made on rank 0 from the snapshot
file after the run.

    heap angle     while the pour runs, deposit.surface_fit on each flank:
                   the columns left of the pour column and those right of
                   it (the pour column, which holds the falling stream, in
                   neither), each against repose_angle; the figure is the
                   median over the second half of the filling, and the
                   angles at the last snapshot before the outlet opens
    segregation    at the last snapshot before the outlet opens: the mean
                   size and the fraction of fines of the TOP_CELLS top cells
                   of every column (from its free surface down) against the
                   distance from the pour column, with a line fit
    outflow GSD    during the discharge: the fraction of fines (by number =
                   by volume) of what the outlets let out in each snapshot
                   interval, from /outlets/grains
    balance        initial + in - out = inside at every snapshot (exact)

"Fines": the grains below the geometric mean of the feed's smallest and
largest sizes.
"""
import math
from pathlib import Path

import numpy as np

TOP_CELLS = 2           # the cells of a column, from its free surface down, that make its "surface"
NEAR_CELLS = 3          # columns within this distance of the pour column are "near"


def _phase_times(scene):
    """(time the pour stops, time the first outlet opens) from the
    schedules (inf when there is none)."""
    stop = math.inf
    for inlet in scene.data["inlet"]:
        for t, state in zip(inlet["schedule"], inlet["states"]):
            if state == "closed" and t > 0:
                stop = min(stop, t)
    opens = math.inf
    for out in scene.data["outlet"]:
        if not out["schedule"]:
            opens = 0.0
        for t, state in zip(out["schedule"], out["states"]):
            if state == "open":
                opens = min(opens, t)
    return stop, opens


def surface_cells(lattice, nu, nu_cs, fine_code, top_cells=TOP_CELLS):
    """Per column: (mean size code-decoded [m], fines fraction) of the
    `top_cells` cells from the free surface (the highest row with nu >=
    nu_cs / 2) down; NaN for a column without one."""
    from .sizes import decode
    ny, nx, _ = lattice.shape
    mean, fines = np.full(nx, np.nan), np.full(nx, np.nan)
    for x in range(nx):
        rows = np.nonzero(nu[:, x] >= 0.5 * nu_cs)[0]
        if rows.size == 0:
            continue
        j = rows[-1]
        codes = lattice[max(0, j - top_cells + 1):j + 2, x].ravel()     # + the loose cell above
        codes = codes[codes != 0]
        if codes.size:
            mean[x] = float(decode(codes).mean())
            fines[x] = float(np.mean(codes <= fine_code))
    return mean, fines


def silo_filling_report(h5_path, out_dir):
    import h5py
    from .config import load_scene
    from .deposit import surface_fit
    from .mechanisms.inlet import inlet_cells
    from .outflow import grain_balance, read_inflow
    from .sizes import decode, encode
    with h5py.File(h5_path, "r") as f:
        n = int(f.attrs["n_snapshots"])
        scene = load_scene(str(f.attrs["scene"]))
        times = np.asarray(f["time"][:n])
        nu = np.asarray(f["nu"][:n, 0], dtype=np.float64)
        index = np.asarray(f["lattice_index"][...]) if "lattice_index" in f else np.zeros(0, dtype=np.int64)
        out_grains = np.asarray(f["outlets/grains"][:n]) if "outlets" in f else None
        edges = np.asarray(f["outlets"].attrs["class_edges"]) if "outlets" in f else None
        t_stop, t_open = _phase_times(scene)
        before = [t for t in range(n) if times[t] < t_open]
        pre = before[-1] if before else 0
        # The lattice at (or just before) the last snapshot before discharge.
        held = [i for i, t in enumerate(index) if t <= pre]
        lattice_at = int(index[held[-1]]) if held else None
        lattice = np.asarray(f["lattice"][held[-1], 0]) if held else None
    _, ny, nx = scene.shape
    dx = scene.data["domain"]["cell_size"]
    phy = scene.data["physics"]
    nu_cs, phi = phy["nu_cs"], phy["repose_angle"]
    inlet = scene.data["inlet"][0]
    (_, _), (x0, x1) = inlet_cells(scene, inlet)
    pour = 0.5 * (x0 + x1 - 1)                       # the pour column's centre, in cells
    cx = int(round(pour))
    feed = inlet["grains"]
    lo, hi = ((feed["sizes"][0], feed["sizes"][1]) if feed["distribution"] == "bidisperse"
              else (feed.get("s_min", scene.s_min), feed.get("s_max", scene.s_max)))
    split = math.sqrt(lo * hi)
    fine_code = int(encode(split))

    result = {"report": "silo_filling", "repose_angle_deg": phi, "pour_column": cx,
              "pour_stops_s": t_stop, "outlet_opens_s": t_open, "fines_below_m": split}
    # Heap angle per flank while the pour runs (and while the heap is a heap).
    # Every snapshot before the outlet opens: the pour, then the settling.
    filling = [t for t in range(1, n) if times[t] < t_open]
    pouring = [i for i, t in enumerate(filling) if times[t] <= t_stop]
    angles = np.full((len(filling), 2), np.nan)
    for i, t in enumerate(filling):
        left = surface_fit(nu[t][:, :cx], nu_cs, dx)
        right = surface_fit(nu[t][:, cx + 1:], nu_cs, dx)
        angles[i] = left["angle"], right["angle"]
    late = angles[pouring][len(pouring) // 2:]
    for side, name in enumerate(("left", "right")):
        good = late[:, side][np.isfinite(late[:, side])]
        result[f"heap_angle_{name}_deg"] = float(np.median(good)) if good.size else math.nan
    result["heap_angle_snapshots"] = int(np.isfinite(late).all(axis=1).sum())
    final_fits = [surface_fit(nu[pre][:, :cx], nu_cs, dx), surface_fit(nu[pre][:, cx + 1:], nu_cs, dx)]
    result["heap_angle_before_discharge_deg"] = [float(fit["angle"]) for fit in final_fits]

    # Segregation along the surface before the discharge.
    distance = np.abs(np.arange(nx) - pour)
    if lattice is not None:
        mean_size, fines = surface_cells(lattice, nu[pre], nu_cs, fine_code)
        ok = np.isfinite(mean_size)
        near = ok & (distance <= NEAR_CELLS)
        far = ok & (distance >= distance[ok].max() - NEAR_CELLS) if ok.any() else ok
        result["surface_fines_near_pour"] = float(np.mean(fines[near])) if near.any() else math.nan
        result["surface_fines_far"] = float(np.mean(fines[far])) if far.any() else math.nan
        result["surface_mean_size_near_mm"] = float(np.mean(mean_size[near]) * 1e3) if near.any() else math.nan
        result["surface_mean_size_far_mm"] = float(np.mean(mean_size[far]) * 1e3) if far.any() else math.nan
        if ok.sum() >= 3:
            slope, _ = np.polyfit(distance[ok], mean_size[ok] * 1e3, 1)
            result["surface_size_slope_mm_per_cell"] = float(slope)
        result["surface_snapshot_time_s"] = float(times[lattice_at])
    # Outflow grading against time.
    fines_t, out_t, out_n = [], [], []
    if out_grains is not None:
        fine_classes = np.nonzero(edges[1:] <= split * (1 + 1e-9))[0]
        for t in range(1, n):
            total = int(out_grains[t].sum())
            if times[t] > t_open and total:
                out_t.append(float(times[t]))
                out_n.append(total)
                fines_t.append(float(out_grains[t][:, fine_classes].sum() / total))
        if fines_t:
            k = max(1, len(fines_t) // 4)
            w = np.array(out_n, dtype=np.float64)
            result["outflow_fines_first_quarter"] = float(np.average(fines_t[:k], weights=w[:k]))
            result["outflow_fines_last_quarter"] = float(np.average(fines_t[-k:], weights=w[-k:]))
            result["outflow_fines_overall"] = float(np.average(fines_t, weights=w))
            result["discharged_grains"] = int(w.sum())
    inflow = read_inflow(h5_path)
    grains_in, grains_out, inside, balance = grain_balance(inflow)
    result["grains_delivered"] = int(grains_in[-1])
    result["grains_removed"] = int(grains_out[-1])
    result["balance_exact"] = bool(np.array_equal(balance, inside))
    delivered = inflow["grains"].sum(axis=(0, 1))
    fine_in = np.nonzero(inflow["class_edges"][1:] <= split * (1 + 1e-9))[0]
    result["feed_fines_delivered"] = float(delivered[fine_in].sum() / max(1, delivered.sum()))

    print(f"silo_filling report: pour at column {cx} until t = {t_stop:g} s, outlet open from t = {t_open:g} s")
    print(f"  heap angle while pouring (median of the second half): left {result['heap_angle_left_deg']:.1f}, "
          f"right {result['heap_angle_right_deg']:.1f} deg; before the discharge "
          f"{result['heap_angle_before_discharge_deg'][0]:.1f} and {result['heap_angle_before_discharge_deg'][1]:.1f} "
          f"deg (repose_angle {phi:g} deg)")
    if lattice is not None:
        print(f"  surface before discharge (t = {result['surface_snapshot_time_s']:.4g} s): fines "
              f"{result['surface_fines_near_pour']:.3f} within {NEAR_CELLS} cells of the pour, "
              f"{result['surface_fines_far']:.3f} at the walls; mean size {result['surface_mean_size_near_mm']:.3f} "
              f"-> {result['surface_mean_size_far_mm']:.3f} mm")
    if fines_t:
        print(f"  outflow fines: first quarter {result['outflow_fines_first_quarter']:.3f}, last quarter "
              f"{result['outflow_fines_last_quarter']:.3f}, overall {result['outflow_fines_overall']:.3f} "
              f"(feed {result['feed_fines_delivered']:.3f}), {result['discharged_grains']} grains")
    print(f"  grain balance: {result['grains_delivered']} in, {result['grains_removed']} out, "
          f"{'exact' if result['balance_exact'] else 'NOT EXACT'} at every snapshot")

    from .reports import _plt
    plt = _plt()
    fig, axes = plt.subplots(2, 2, figsize=(12, 9), constrained_layout=True)
    ax, bx, cx_ax, dx_ax = axes.ravel()
    ft = times[filling]
    ax.plot(ft, angles[:, 0], "o-", ms=3, label="left flank")
    ax.plot(ft, angles[:, 1], "s-", ms=3, label="right flank")
    ax.axhline(phi, color="k", ls="--", label=f"repose_angle φ = {phi:g}°")
    if math.isfinite(t_stop):
        ax.axvline(t_stop, color="0.5", ls=":", label="the pour stops")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("heap angle [deg]")
    ax.set_title("heap angle while pouring and settling (line fit of each flank)")
    ax.set_ylim(0, max(60.0, phi + 15))
    ax.legend(fontsize="small")
    if lattice is not None:
        solid = (lattice != 0).sum(axis=-1)
        fine_map = np.where(solid > 0, ((lattice != 0) & (lattice <= fine_code)).sum(axis=-1)
                            / np.maximum(solid, 1), np.nan)
        img = bx.imshow(fine_map, origin="lower", cmap="coolwarm_r", vmin=0, vmax=1, interpolation="nearest",
                        extent=(0, nx, 0, ny))
        fig.colorbar(img, ax=bx, label="fraction of fines in the cell")
        h = np.asarray(final_fits[0]["heights"] + [math.nan] + final_fits[1]["heights"]) / dx
        bx.plot(np.arange(h.size) + 0.5, h, "k.", ms=3, label="surface (ν = ν_cs/2)")
        bx.axvline(pour + 0.5, color="k", ls=":", label="pour column")
        bx.set_xlabel("x [cells]")
        bx.set_ylabel("y [cells]")
        bx.set_title(f"the fill before discharge (t = {times[lattice_at]:.4g} s)")
        bx.legend(fontsize="x-small", loc="upper right")
        cx_ax.plot(distance[ok], mean_size[ok] * 1e3, "o", ms=4, label="mean size of the top cells")
        if "surface_size_slope_mm_per_cell" in result:
            d_line = np.array([0, distance[ok].max()])
            b, a = np.polyfit(distance[ok], mean_size[ok] * 1e3, 1)
            cx_ax.plot(d_line, a + b * d_line, "k-", label=f"line fit: {b:+.4f} mm per cell")
        cx_ax.axhline(decode(fine_code) * 1e3, color="0.6", ls=":")
        cx_ax.set_xlabel("distance from the pour column [cells]")
        cx_ax.set_ylabel("mean grain size [mm]")
        cx_ax.set_title(f"segregation along the heap surface (top {TOP_CELLS} cells of each column)")
        cx_ax.legend(fontsize="small")
    if fines_t:
        dx_ax.plot(out_t, fines_t, "o-", ms=3, label="outflow, per snapshot interval")
        dx_ax.axhline(result["feed_fines_delivered"], color="k", ls="--", label="the feed delivered")
        dx_ax.set_ylim(0, 1)
        dx_ax.legend(fontsize="small")
    dx_ax.set_xlabel("t [s]")
    dx_ax.set_ylabel(f"fraction of fines (< {split * 1e3:.3g} mm) by number")
    dx_ax.set_title("grading of the outflow during discharge")
    path = Path(out_dir) / "silo_filling.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    result["plot"] = str(path)
    result["plots"] = [str(path)]
    return result
