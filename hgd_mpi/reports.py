"""Scene reports: compare a finished run with its reference solution and
plot both (docs/scenes.md).  Chosen by `[run] report`; made on rank 0 from the
HDF5 file after the run.

    mixing       two-layer column under content-blind mixing: the ensemble
                 mean against the exact lattice recursion and Fick's law
                 (cosine series, no-flux walls)
    segregation  bidisperse column: the small-grain fraction against the
                 Gray-Thornton shock solution (no mixing) or the steady
                 segregation-diffusion balance (with mixing)
    comminution  confined crushing: gradings by mass and their fractal fit
    profiles     1-D flows: mean-size map and GSDs with lognormal fits
    janssen      a silo at rest: the stress model's vertical stress against
                 depth and Janssen's saturation (2-D slot)

    silo         2-D silo with an outlet: the discharge rate W(t), W over the
                 quarters of the deep period against 5 %, the flowing zone
"""
import json
import math
from pathlib import Path

import numpy as np

from .config import cells_in, load_scene
from .rates import diffusion_probability
from .reference import (cumulative_by_mass, exact_mixing_recursion, fick_step_no_flux, fractal_fit_by_mass,
                        gray_thornton, steady_segregation)
from .kinematics import interface_heights, mixing_coefficient, mixing_size_power, shear_rate
from .sizes import decode


def _load(h5_path):
    import h5py
    with h5py.File(h5_path, "r") as f:
        n = int(f.attrs["n_snapshots"])
        scene = load_scene(str(f.attrs["scene"]))
        lattice = np.asarray(f["lattice"][:n, 0, :, 0, :])   # (T, ny, M): 1-D scenes
        times = np.asarray(f["time"][:n])
        steps = np.asarray(f["step"][:n])
    return scene, lattice, times, steps


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def mixing_report(h5_path, out_dir):
    scene, lattice, times, steps = _load(h5_path)
    sc = scene
    ny, M = lattice.shape[1], lattice.shape[2]
    dy = sc.data["domain"]["cell_size"]
    tracer = lattice[0][lattice[0] > 0].min()          # the bottom layer's (smaller) code
    c = (lattice == tracer).mean(axis=2)                 # (T, ny)
    sizes = decode(lattice[0])
    s_mean = sizes[sizes > 0].mean()
    gd = shear_rate(sc.data["kinematics"], interface_heights(ny))
    a = mixing_coefficient(sc.data["mixing"], gd, np.zeros(ny), sc.data["kinematics"]["density"], sc.dt, dy)
    rate = a * s_mean ** mixing_size_power(sc.data["mixing"]["model"])     # D dt / dy^2
    p = diffusion_probability(rate)               # the swap probability that delivers it
    exact = exact_mixing_recursion(c[0], p, int(steps[-1]))
    y = (np.arange(ny) + 0.5) * dy
    h = ny * dy
    # The swap probability delivers the set D exactly (hgd_mpi/rates.py):
    # Fick's law with the user's D.
    d_lattice = float(np.mean(rate)) * dy ** 2 / sc.dt
    y_step = float(c[0].sum()) * dy
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 6), constrained_layout=True)
    worst_se, worst_fick = 0.0, 0.0
    for t, (time, step) in enumerate(zip(times, steps)):
        e = exact[int(step)]
        se = np.sqrt(np.clip(e * (1 - e), 1e-12, None) / M)
        worst_se = max(worst_se, float(np.max(np.abs(c[t] - e) / se)))
        fick = fick_step_no_flux(y, h, time, d_lattice, y_step)
        if t:
            worst_fick = max(worst_fick, float(np.max(np.abs(e - fick))))
        line, = ax.plot(c[t], y, ".", ms=3)
        ax.plot(e, y, "-", color=line.get_color(), lw=1, label=f"t = {time:.3g} s")
        ax.plot(fick, y, ":", color="k", lw=0.8)
    ax.set_xlabel("fraction of bottom-layer grains")
    ax.set_ylabel("y [m]")
    ax.set_title(f"mixing: dots simulation, lines exact recursion,\ndotted Fick (D = {d_lattice:.3g} m²/s)")
    ax.legend(fontsize="small")
    path = Path(out_dir) / "mixing_profiles.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return {"report": "mixing", "M": M, "max_deviation_in_standard_errors": worst_se,
            "max_recursion_minus_fick": worst_fick, "D_m2_per_s": d_lattice, "plot": str(path)}


def segregation_report(h5_path, out_dir):
    scene, lattice, times, steps = _load(h5_path)
    sc = scene
    ny = lattice.shape[1]
    dy = sc.data["domain"]["cell_size"]
    h = ny * dy
    y = (np.arange(ny) + 0.5) * dy
    grains = lattice[0][lattice[0] > 0]
    small_code, large_code = grains.min(), grains.max()
    s_small, s_large = decode(np.array([small_code, large_code]))
    phi = (lattice == small_code).sum(axis=2) / np.maximum((lattice > 0).sum(axis=2), 1)
    phi0 = float(np.mean(lattice[0] == small_code) / np.mean(lattice[0] > 0))
    gd = float(shear_rate(sc.data["kinematics"], [0.5])[0])
    s_mean0 = phi0 * s_small + (1 - phi0) * s_large
    s_eff = sc.data["segregation"]["S"] * gd * (s_large - s_small) / s_mean0
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 6), constrained_layout=True)
    result = {"report": "segregation", "S_eff_m_per_s": s_eff, "t_seg_s": h / s_eff}
    if sc.runs("mixing"):
        d = sc.data["mixing"]["D"] if sc.data["mixing"]["model"] == "constant" else \
            sc.data["mixing"]["c"] * gd * s_mean0 ** 2
        steady = steady_segregation(y, h, s_eff, d, phi0)
        ax.plot(steady, y, "k-", lw=1.5, label=f"steady balance, Pe = {s_eff * h / d:.3g}")
        result["final_L1_vs_steady"] = float(np.mean(np.abs(phi[-1] - steady)))
        result["Peclet"] = s_eff * h / d
    l1 = []
    for t, time in enumerate(times):
        line, = ax.plot(phi[t], y, ".", ms=3, label=f"t = {time:.3g} s")
        if not sc.runs("mixing"):
            gt = gray_thornton(y, h, time, s_eff, phi0)
            ax.plot(gt, y, "-", color=line.get_color(), lw=1)
            l1.append(float(np.mean(np.abs(phi[t] - gt))))
    if l1:
        result["L1_vs_gray_thornton"] = dict(zip([f"{t:.4g}" for t in times], l1))
    ax.set_xlabel("small-grain fraction φ")
    ax.set_ylabel("y [m]")
    ax.set_title("segregation: dots simulation, lines " +
                 ("steady balance" if sc.runs("mixing") else "Gray–Thornton"))
    ax.legend(fontsize="small")
    path = Path(out_dir) / "segregation_profiles.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    result["plot"] = str(path)
    return result


REPORTS = {"mixing": mixing_report, "segregation": segregation_report}


def make_report(kind, h5_path, out_dir):
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    result = REPORTS[kind](h5_path, out_dir)
    (out_dir / "report.json").write_text(json.dumps(result, indent=2))
    return result


def comminution_report(h5_path, out_dir):
    """Confined (K0) comminution, 0-D: the grading by mass at each snapshot
    stress, its fractal fit F(d) = A (d/d_max)^(3 - D) over a fixed range
    (reference.fractal_fit_by_mass: d_max, the initial largest size, down
    two decades), and the porosity from the relative breakage B_r (Einav
    2007): n = n0 - (n0 - n_u) B_r, where B_r is the area between the
    current and initial cumulative gradings (log size axis) over that
    between the ultimate fractal (D = 2.5) grading and the initial one."""
    import h5py
    with h5py.File(h5_path, "r") as f:
        n = int(f.attrs["n_snapshots"])
        scene = load_scene(str(f.attrs["scene"]))
        codes = np.asarray(f["lattice"][:n]).reshape(n, -1)
        times = np.asarray(f["time"][:n])
    cr = scene.data["crushing"]
    sigma = np.interp(times, cr["time"], cr["sigma"])
    s0 = decode(codes[0][codes[0] > 0])
    d_max = float(s0.max())
    d_min = cr["min_size"]
    grid = np.geomspace(d_min, d_max, 400)
    log_grid = np.log(grid)
    f0 = cumulative_by_mass(s0, grid)
    f_ult = (grid / d_max) ** (3 - 2.5)
    b_p = np.trapezoid(f_ult - f0, log_grid)
    n0, n_u = cr["porosity_initial"], cr["porosity_ultimate"]
    plt = _plt()
    fig, (ax, dx, bx) = plt.subplots(1, 3, figsize=(15, 4.6), constrained_layout=True)
    rows, fits = [], []
    for t in range(n):
        s = decode(codes[t][codes[t] > 0])
        f = cumulative_by_mass(s, grid)
        b_r = float(np.clip(np.trapezoid(f - f0, log_grid) / b_p, 0.0, 1.0))
        fit = fractal_fit_by_mass(s, d_max, d_min)
        fits.append(fit)
        rows.append({"sigma_Pa": float(sigma[t]), "relative_breakage": b_r,
                     "porosity": n0 - (n0 - n_u) * b_r, "fractal_dimension": fit["D"],
                     "fractal_prefactor": fit["prefactor"], "fractal_misfit": fit["misfit"],
                     "never_broken": float(np.mean(s >= d_max)), "mean_size_m": float(s.mean())})
        if t:
            ax.loglog(grid * 1e3, np.where(f > 0, f, np.nan), lw=1, label=f"σ = {sigma[t] / 1e6:.3g} MPa")
    last = fits[-1]
    lo, hi = last["range_m"]
    d_line = np.geomspace(lo, hi, 50)
    ax.loglog(d_line * 1e3, last["prefactor"] * (d_line / d_max) ** (3 - last["D"]), "k--", lw=1.5,
              label=f"fit at {sigma[-1] / 1e6:.3g} MPa: D = {last['D']:.3f}")
    ax.axvspan(lo * 1e3, hi * 1e3, color="0.92", zorder=0)
    ax.set_xlabel("grain size [mm]")
    ax.set_ylabel("cumulative fraction by mass F(d)")
    ax.legend(fontsize="x-small")
    ax.set_title(f"grading by mass; fit F = A (d/d_max)^(3-D)\nover {lo * 1e3:.3g}–{hi * 1e3:.3g} mm (shaded), "
                 f"A = {last['prefactor']:.3f}, misfit {last['misfit']:.3f}")
    stressed = rows[1:]
    dx.semilogx([r["sigma_Pa"] / 1e6 for r in stressed], [r["fractal_dimension"] for r in stressed], "o-")
    dx.axhspan(2.4, 2.7, color="0.92", zorder=0)
    dx.set_xlabel("vertical stress [MPa]")
    dx.set_ylabel("fractal dimension D (by mass)")
    dx.set_title("D of the fit at each stress (shaded: 2.4–2.7)")
    bx.semilogx([r["sigma_Pa"] / 1e6 for r in stressed], [r["porosity"] for r in stressed], "o-")
    bx.set_xlabel("vertical stress [MPa]")
    bx.set_ylabel("porosity n (from relative breakage)")
    bx.set_title(f"porosity: n0 = {n0:.2f}, n_u = {n_u:.2f}")
    path = Path(out_dir) / "comminution.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    d_change = abs(rows[-1]["fractal_dimension"] - rows[-2]["fractal_dimension"]) if n > 2 else float("nan")
    return {"report": "comminution", "snapshots": rows, "plot": str(path),
            "fit": "F(d) = A (d/d_max)^(3 - D) by mass, least squares of ln F on ln d "
                   f"at {last['points']} log-spaced sizes",
            "fit_range_lo_m": lo, "fit_range_hi_m": hi, "fit_decades": last["decades"],
            "final_fractal_dimension": last["D"], "final_prefactor": last["prefactor"],
            "final_misfit": last["misfit"], "fractal_dimension_change_last_two": d_change}


def truncated_lognormal_fit(s, cdf, s_max):
    """(mu, sigma, model CDF at s) of the lognormal truncated at s_max (no
    grain on the lattice is ever larger than the largest initial size)
    closest to the empirical CDF in the largest difference, the misfit the
    report quotes: a grid over (mu, sigma) around the moments of ln s,
    refined three times."""
    from math import erf
    ln = np.log(s)
    phi = np.vectorize(lambda z: 0.5 * (1 + erf(z / math.sqrt(2))))

    def model(mu, sd):
        return phi((ln - mu) / sd) / phi((math.log(s_max) - mu) / sd)

    mu0, sd0 = float(ln.mean()), float(ln.std() or 1e-9)
    best = (np.inf, mu0, sd0)
    span_mu, span_sd = 3 * sd0, 0.9 * sd0
    for _ in range(4):
        c_mu, c_sd = best[1], best[2]
        for mu in np.linspace(c_mu - span_mu, c_mu + span_mu, 13):
            for sd in np.linspace(max(1e-6, c_sd - span_sd), c_sd + span_sd, 13):
                m = float(np.max(np.abs(cdf - model(mu, sd))))
                if m < best[0]:
                    best = (m, float(mu), float(sd))
        span_mu, span_sd = span_mu / 4, span_sd / 4
    return best[1], best[2], model(best[1], best[2])


def profiles_report(h5_path, out_dir):
    """1-D flows (faulting, avalanching): a space-time map of the mean
    grain size, and cumulative GSDs at three heights at the end with
    best-fit lognormal curves."""
    import h5py
    with h5py.File(h5_path, "r") as f:
        n = int(f.attrs["n_snapshots"])
        s_max = load_scene(str(f.attrs["scene"])).s_max      # no grain ever grows past it
        dy = float(f.attrs["cell_size"])
        mean = np.asarray(f["mean_size"][:n, 0, :, 0], dtype=np.float64)   # (T, ny)
        times = np.asarray(f["time"][:n])
        last = np.asarray(f["lattice"][n - 1, 0, :, 0, :])
    ny = mean.shape[1]
    plt = _plt()
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.5), constrained_layout=True)
    # (pcolormesh: one cell per snapshot and row, axes free to stretch)
    img = ax.pcolormesh(times, (np.arange(ny) + 0.5) * dy, mean.T * 1e3, shading="nearest", cmap="viridis")
    fig.colorbar(img, ax=ax, label="mean grain size [mm]")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("y [m]")
    ax.set_title("mean grain size")
    fits = []
    for j, colour in zip((ny // 10, ny // 2, 9 * ny // 10), ("C0", "C1", "C2")):
        s = np.sort(decode(last[j][last[j] > 0]))
        if s.size < 5:
            continue
        cdf = np.arange(1, s.size + 1) / s.size
        mu, sd, model = truncated_lognormal_fit(s, cdf, s_max)
        bx.semilogx(s * 1e3, cdf, ".", ms=2, color=colour, label=f"y = {(j + 0.5) * dy:.3g} m")
        bx.semilogx(s * 1e3, model, "-", color=colour, lw=1)
        ax.plot([times[-1]], [(j + 0.5) * dy], "o", color=colour, mfc="none", ms=9)
        fits.append({"y_m": (j + 0.5) * dy, "lognormal_median_m": math.exp(mu), "lognormal_sigma": sd,
                     "max_cdf_misfit": float(np.max(np.abs(cdf - model)))})
    bx.set_xlabel("grain size [mm]")
    bx.set_ylabel("cumulative fraction by mass")
    bx.set_title("final GSD (dots) and best-fit lognormals\n(truncated at s_max, least max CDF distance)")
    bx.legend(fontsize="small")
    path = Path(out_dir) / "profiles_report.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return {"report": "profiles", "lognormal_fits": fits, "plot": str(path)}


REPORTS.update(comminution=comminution_report, profiles=profiles_report)


# A cell flows in a window when at least this fraction of its layers holds
# something else at the end of the window than at its start.
FLOWING_CHANGE = 0.1


def hopper_report(h5_path, out_dir):
    """Hoppers ([[mask]] kind = "hopper", one [[outlet]] each, in order):
    the discharge rate W(t) of each outlet and the flowing fraction, the
    share of the filled open cells of a hopper's band in which at least
    FLOWING_CHANGE of the layers changed between two successive snapshots
    (mass flow: close to 1; funnel flow: only a core above the outlet
    moves), averaged over the windows of the first half of the run."""
    import h5py
    from .masks import global_wall
    from .outflow import read_outflow
    with h5py.File(h5_path, "r") as f:
        n = int(f.attrs["n_snapshots"])
        scene = load_scene(str(f.attrs["scene"]))
        lattice = f["lattice"]
        half = max(2, n // 2 + 1)
        frames = [np.asarray(lattice[t, 0]) for t in range(half)]     # (ny, nx, M) each
        nu = np.asarray(f["nu"][:n, 0])
    flow = read_outflow(h5_path)
    _, ny, nx = scene.shape
    wall = global_wall(scene)
    hoppers = [m for m in scene.masks if m["kind"] == "hopper"]
    nu_cs = scene.data["physics"]["nu_cs"]
    changed = [np.mean(frames[t] != frames[t + 1], axis=2) for t in range(len(frames) - 1)]
    rows = []
    for i, m in enumerate(hoppers):
        x0, x1 = cells_in(m["x"], nx)
        band = np.zeros((ny, nx), dtype=bool)
        band[:, x0:x1] = True
        band &= ~wall
        fractions = []
        for t, ch in enumerate(changed):
            filled = band & (nu[t] >= nu_cs / 2)
            if filled.any():
                fractions.append(float(np.mean(ch[filled] >= FLOWING_CHANGE)))
        w = flow["rate"][1:, i] if flow is not None and i < flow["rate"].shape[1] else np.array([])
        early = w[: max(1, len(w) // 2)]
        rows.append({"half_angle_deg": m["half_angle"], "band_x": m["x"],
                     "flowing_fraction": float(np.mean(fractions)) if fractions else float("nan"),
                     "flowing_fraction_per_window": fractions,
                     "W_kg_per_s_first_half_mean": float(np.mean(early)) if early.size else float("nan"),
                     "W_kg_per_s": [float(x) for x in w],
                     "grains_out": int(flow["grains"][:, i].sum()) if flow is not None else 0})
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.8), constrained_layout=True)
    dx = scene.data["domain"]["cell_size"]
    extent = (0, nx * dx, 0, ny * dx)
    t_map = min(len(changed) - 1, max(0, len(changed) // 2))
    shown = np.ma.masked_where(wall, nu[t_map])
    img = axes[0].imshow(shown, origin="lower", extent=extent, vmin=0, vmax=1, cmap="viridis")
    axes[0].imshow(np.ma.masked_where(~wall, wall), origin="lower", extent=extent, cmap="gray_r", vmin=0, vmax=2)
    fig.colorbar(img, ax=axes[0], label="solid fraction ν")
    axes[0].set_title(f"ν at snapshot {t_map} (walls grey)")
    img = axes[1].imshow(np.ma.masked_where(wall, changed[t_map]), origin="lower", extent=extent, cmap="magma",
                         vmin=0, vmax=1)
    fig.colorbar(img, ax=axes[1], label="fraction of layers changed")
    axes[1].set_title(f"motion between snapshots {t_map} and {t_map + 1}\n(flowing: ≥ {FLOWING_CHANGE:g})")
    times = flow["time"] if flow is not None else np.array([0.0])
    for r in rows:
        axes[2].step(times[1:len(r["W_kg_per_s"]) + 1], r["W_kg_per_s"], where="pre",
                     label=f"half-angle {r['half_angle_deg']:g}°: flowing fraction {r['flowing_fraction']:.2f}")
    axes[2].set_xlabel("t [s]")
    axes[2].set_ylabel("W [kg/s per cell of depth]")
    axes[2].set_ylim(bottom=0)
    axes[2].set_title("discharge rate W(t)")
    axes[2].legend(fontsize="small")
    for ax in axes[:2]:
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
    path = Path(out_dir) / "hopper_report.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    result = {"report": "hopper", "hoppers": rows, "flowing_change_threshold": FLOWING_CHANGE, "plot": str(path)}
    for r in rows:
        result[f"flowing_fraction_{r['half_angle_deg']:g}deg"] = r["flowing_fraction"]
        result[f"W_first_half_{r['half_angle_deg']:g}deg"] = r["W_kg_per_s_first_half_mean"]
    return result


REPORTS.update(hopper=hopper_report)

JANSSEN_CRITERION = 0.05        # the largest relative difference the janssen scene allows


def janssen_report(h5_path, out_dir):
    """A silo at rest (the janssen scene): the vertical stress against depth
    from the scene's [stress] model, recomputed from the last snapshot's
    lattice with the same functions the run uses (hgd_mpi/stress.py), and
    Janssen's saturation for a slot of width W between two walls,

        sigma_v(z) = (rho_b g W / (2 mu_w K)) (1 - exp(-2 mu_w K z / W)).

    Geometry: a slice dz of the slot (width W, unit thickness) carries its
    weight rho_b g W dz against the change of W sigma_v and the friction of
    its two walls, 2 mu_w K sigma_v dz, so the hydraulic radius (area over
    wetted perimeter) is W / 2; a round silo of diameter D has D / 4
    (rho_b g D / (4 mu_w K)).  z is measured from the free surface, the top
    face of the highest row holding a grain; rho_b = rho_s times the mean
    solid fraction of the bed.  The model's sigma_v is the mean of sigma_yy
    across the width (Janssen's is a slice average).  Prints the largest
    relative difference over the bed next to JANSSEN_CRITERION."""
    import h5py

    from .mechanisms.stress import Stress
    from .stress import Propagation, janssen, janssen_saturation_profile, lithostatic
    with h5py.File(h5_path, "r") as f:
        n = int(f.attrs["n_snapshots"])
        scene = load_scene(str(f.attrs["scene"]))
        counts = (np.asarray(f["lattice"][n - 1, 0]) > 0).sum(axis=-1)     # (ny, nx)
    sc, st = scene, scene.data["stress"]
    ny, nx = counts.shape
    M, dy = sc.M, sc.data["domain"]["cell_size"]
    rho_s, g = sc.data["kinematics"]["density"], sc.data["physics"]["g"]
    K, mu_w, width = Stress.ratio(sc), st["wall_friction"], nx * dy
    weight = rho_s * g * dy / M
    no_grains_above = np.zeros(nx, dtype=np.int64)
    if st["model"] == "propagation":
        model = Propagation(K, mu_w, weight, sc.periodic[2])
        sigma_yy = model.band(counts, model.fresh_rays(nx))[0]
    elif st["model"] == "janssen":
        rows = np.where(counts > 0, np.arange(ny)[:, None], -1)
        sigma_yy = janssen(counts, no_grains_above, rows.max(axis=0), 0, weight, dy, width, mu_w, K,
                           (np.arange(nx) + 0.5) * dy)[0]
    else:
        sigma_yy = lithostatic(counts, no_grains_above, weight)
    filled = np.flatnonzero(counts.sum(axis=1) > 0)
    top = int(filled.max())
    bed = slice(0, top + 1)
    nu_bed = float(counts[bed].sum()) / (M * nx * (top + 1))
    rho_b = rho_s * nu_bed
    depth = (top + 0.5 - np.arange(top + 1)) * dy             # cell centres below the surface
    profile = sigma_yy[bed].mean(axis=1)
    reference = janssen_saturation_profile(depth, rho_b, g, width, mu_w, K)
    relative = np.abs(profile - reference) / reference
    worst = int(np.argmax(relative))
    saturation = rho_b * g * width / (2 * mu_w * K) if mu_w * K > 0 else float("inf")
    plt = _plt()
    fig, (ax, rx, mx) = plt.subplots(1, 3, figsize=(15, 5.5), constrained_layout=True)
    kpa = 1e-3
    ax.plot(rho_b * g * depth * kpa, depth, ":", color="0.5", label="lithostatic ρ_b g z")
    ax.plot(reference * kpa, depth, "k--", lw=2, label="Janssen (slot, W/2 hydraulic radius)")
    ax.plot(profile * kpa, depth, "C0-", lw=1.5, label=f"{st['model']}: mean across the width")
    ax.plot(sigma_yy[bed, 0] * kpa, depth, "C1-", lw=0.8, label="at the wall column")
    ax.plot(sigma_yy[bed, nx // 2] * kpa, depth, "C2-", lw=0.8, label="at the centre column")
    if np.isfinite(saturation):
        ax.axvline(saturation * kpa, color="k", lw=0.6, alpha=0.5)
    ax.set_xlim(0, 1.3 * float(max(reference.max(), profile.max())) * kpa)
    ax.invert_yaxis()
    ax.set_xlabel("vertical stress σ_v [kPa]")
    ax.set_ylabel("depth below the free surface z [m]")
    ax.set_title(f"W = {width:g} m, μ_w = {mu_w:g}, K = {K:.3g} ({st['closure']}),\n"
                 f"ρ_b = {rho_b:.0f} kg/m³; saturation ρ_b g W/(2 μ_w K) = {saturation * kpa:.3g} kPa")
    ax.legend(fontsize="small", loc="lower left")
    rx.plot(100 * (profile - reference) / reference, depth, "C0-")
    rx.axvspan(-100 * JANSSEN_CRITERION, 100 * JANSSEN_CRITERION, color="0.92", zorder=0)
    rx.axvline(0, color="k", lw=0.6)
    rx.plot([100 * (profile[worst] - reference[worst]) / reference[worst]], [depth[worst]], "o", mfc="none")
    rx.invert_yaxis()
    rx.set_xlabel("(model − Janssen) / Janssen [%]")
    rx.set_ylabel("z [m]")
    rx.set_title(f"largest |difference| {100 * relative[worst]:.2f} % at z = {depth[worst]:.2f} m\n"
                 f"(criterion {100 * JANSSEN_CRITERION:g} %, shaded)")
    ratio = sigma_yy[bed] / reference[:, None]
    img = mx.pcolormesh((np.arange(nx) + 0.5) * dy, depth, ratio, shading="nearest", cmap="coolwarm",
                        vmin=0.8, vmax=1.2)
    mx.invert_yaxis()
    fig.colorbar(img, ax=mx, label="σ_yy / Janssen σ_v(z)")
    mx.set_xlabel("x [m]")
    mx.set_ylabel("z [m]")
    mx.set_title("the rays: σ_yy over Janssen's slice average")
    path = Path(out_dir) / "janssen.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return {"report": "janssen", "model": st["model"],
            "max_relative_difference": float(relative[worst]), "criterion": JANSSEN_CRITERION,
            "within_criterion": bool(relative[worst] <= JANSSEN_CRITERION),
            "depth_of_max_m": float(depth[worst]),
            "bottom_model_Pa": float(profile[0]), "bottom_janssen_Pa": float(reference[0]),
            "saturation_Pa": float(saturation), "K": K, "wall_friction": mu_w, "width_m": width,
            "bulk_density": rho_b,
            "geometry": "2-D slot of width W with two walls: sigma_sat = rho_b g W / (2 mu_w K)",
            "plot": str(path)}


REPORTS["janssen"] = janssen_report

def silo_report(h5_path, out_dir):
    """Silo discharge (scenes silo, silo_reference): the discharge rate W(t)
    from the outflow counter between snapshots; the deep period, while the
    fill height (grains / (nx cap), cells) stays above twice the width, cut
    into four quarters of whole snapshot intervals, with W of each against
    the 5 % criterion; and the width of the flowing zone (the lateral
    standard deviation of the time-mean deficit nu_cs - nu over the deep
    period) at heights of 1/2, 1 and 3/2 widths."""
    import h5py
    from .mechanisms.void_migration import smallest_count_at_or_above
    with h5py.File(h5_path, "r") as f:
        n = int(f.attrs["n_snapshots"])
        scene = load_scene(str(f.attrs["scene"]))
        times = np.asarray(f["time"][:n])
        outflow = np.asarray(f["outflow"][:n], dtype=np.float64)
        grains = np.asarray(f["grains"][:n], dtype=np.float64)
        _, ny, nx = scene.shape
        nu_cs = scene.data["physics"]["nu_cs"]
        cap = smallest_count_at_or_above(nu_cs, scene.M)
        height = grains / (nx * cap)               # fill height in cells
        deep = int(np.sum(height > 2 * nx))        # snapshots 0 .. deep-1 are deep
        per_quarter = max(deep - 1, 0) // 4        # whole intervals in each quarter
        deficit = np.zeros((ny, nx))
        for t in range(min(deep, 4 * per_quarter + 1)):
            deficit += np.clip(nu_cs - np.asarray(f["nu"][t, 0], dtype=np.float64), 0.0, None)
        last = np.asarray(f["nu"][n - 1, 0], dtype=np.float64)
    dt_snap = np.diff(times)
    W = np.diff(outflow) / np.where(dt_snap > 0, dt_snap, np.nan)        # grains per second
    result = {"report": "silo", "stability": scene.data["physics"]["stability"], "width_cells": nx,
              "deep_until_s": float(times[deep - 1]) if deep else 0.0, "criterion": 0.05}
    quarters = []
    if per_quarter >= 1:
        for q in range(4):
            a, b = q * per_quarter, (q + 1) * per_quarter
            quarters.append((outflow[b] - outflow[a]) / (times[b] - times[a]))
        mean = float(np.mean(quarters))
        spread = max(abs(w / mean - 1.0) for w in quarters)
        result.update({f"W_quarter_{q + 1}_grains_per_s": float(w) for q, w in enumerate(quarters)})
        result["W_quarter_spread"] = float(spread)
        result["W_steady"] = bool(spread <= 0.05)
    x = np.arange(nx) + 0.5
    widths = {}
    for frac in (0.5, 1.0, 1.5):
        row = deficit[min(int(frac * nx), ny - 1)]
        if row.sum() > 0:
            mu = (row * x).sum() / row.sum()
            widths[frac] = float(np.sqrt((row * (x - mu) ** 2).sum() / row.sum()))
    result["flowing_zone_sd_cells"] = {f"y = {k:g} W": v for k, v in widths.items()}
    # The heaps left in the two corners at the end: one flank each.
    from .deposit import surface_fit
    dx = scene.data["domain"]["cell_size"]
    heaps = [surface_fit(last[:, :nx // 2], nu_cs, dx)["angle"], surface_fit(last[:, nx // 2:], nu_cs, dx)["angle"]]
    result["final_heap_angles_deg"] = heaps
    result["repose_angle_deg"] = scene.data["physics"]["repose_angle"]
    # Printed on rank 0 with the run's output: the figures next to their criterion.
    print(f"silo report ({result['stability']}): W over the quarters of the deep period "
          f"(fill height > 2 x width = {2 * nx} cells, t < {result['deep_until_s']:.3g} s):")
    for q, w in enumerate(quarters):
        print(f"  quarter {q + 1}: W = {w:.1f} grains/s ({100 * (w / np.mean(quarters) - 1):+.1f} % of their mean)")
    if quarters:
        print(f"  largest difference from the mean {100 * result['W_quarter_spread']:.1f} %, criterion 5 %: "
              f"{'met' if result['W_steady'] else 'NOT met'}")
    else:
        print("  the deep period spans fewer than four snapshot intervals: no quarters")
    print("  flowing zone (sd of the mean deficit across x): " +
          ", ".join(f"{v:.2f} cells at y = {k:g} W" for k, v in widths.items()))
    print(f"  heaps in the corners at the end: {heaps[0]:.1f} and {heaps[1]:.1f} deg "
          f"(repose_angle {result['repose_angle_deg']:g} deg)")
    plt = _plt()
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 5), constrained_layout=True,
                                 width_ratios=[2.2, 1])
    ax.step(times[1:], W, where="pre", color="C0", lw=1, label="W between snapshots")
    if deep:
        ax.axvspan(0, times[deep - 1], color="0.9", label=f"deep period (fill > {2 * nx} cells)")
    for q, w in enumerate(quarters):
        a, b = times[q * per_quarter], times[(q + 1) * per_quarter]
        ax.plot([a, b], [w, w], "k-", lw=2, label="W per quarter" if q == 0 else None)
    if quarters:
        mean = np.mean(quarters)
        ax.fill_between([times[0], times[4 * per_quarter]], 0.95 * mean, 1.05 * mean, color="C2", alpha=0.2,
                        label="mean of the quarters ± 5 %")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("W [grains/s]")
    ax.set_ylim(bottom=0)
    ax.set_title(f"silo discharge, stability = \"{result['stability']}\"")
    ax.legend(fontsize="small", loc="upper right")
    # Rows up to twice the width lie below the surface throughout the deep
    # period (apart from a crater's tip): the flowing zone, not the empty top.
    below = deficit[:2 * nx] / max(1, min(deep, 4 * per_quarter + 1))
    img = bx.imshow(below, origin="lower", cmap="magma", extent=(0, nx, 0, below.shape[0]),
                    vmin=0.0, vmax=max(float(np.percentile(below, 99)), 1e-6))
    fig.colorbar(img, ax=bx, label="mean ν_cs − ν over the deep period")
    for frac, sd in widths.items():
        bx.plot([nx / 2 - sd, nx / 2 + sd], [frac * nx] * 2, "c-", lw=1.5)
    bx.set_xlabel("x [cells]")
    bx.set_ylabel("y [cells]")
    bx.set_title("flowing zone (cyan: ±1 sd)")
    path = Path(out_dir) / "silo_discharge.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    result["plot"] = str(path)
    return result


REPORTS.update(silo=silo_report)
