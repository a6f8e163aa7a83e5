"""Scene reports: compare a finished run with its reference solution and
plot both (SPEC 6).  Chosen by `[run] report`; made on rank 0 from the
HDF5 file after the run.

    mixing       two-layer column under content-blind mixing: the ensemble
                 mean against the exact lattice recursion and Fick's law
                 (cosine series, no-flux walls)
    segregation  bidisperse column: the small-grain fraction against the
                 Gray-Thornton shock solution (no mixing) or the steady
                 segregation-diffusion balance (with mixing)
"""
import json
import math
from pathlib import Path

import numpy as np

from .config import load_scene
from .kinematics import interface_heights, mixing_coefficient, shear_rate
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


def exact_mixing_recursion(c0, p, steps):
    """Expected concentration under the two-parity pair scheme: per
    sub-step, c_j <- (1 - p_j) c_j + p_j c_{j+1} and symmetrically for each
    pair (j, j+1) of that parity.  p: per interface (len ny - 1 or ny)."""
    c = np.asarray(c0, dtype=np.float64).copy()
    out = [c.copy()]
    for _ in range(steps):
        for parity in (0, 1):
            j = np.arange(parity, len(c) - 1, 2)
            a, b = c[j].copy(), c[j + 1].copy()
            c[j] = (1 - p[j]) * a + p[j] * b
            c[j + 1] = (1 - p[j]) * b + p[j] * a
        out.append(c.copy())
    return out


def fick_step_no_flux(y, h, t, d, y_step):
    """c(y, t) for c = 1 below y_step and 0 above at t = 0, no-flux walls at
    0 and h: the cosine series of Fick's law."""
    c = np.full_like(y, y_step / h)
    for n in range(1, 400):
        k = n * math.pi / h
        c += 2.0 / (n * math.pi) * math.sin(k * y_step) * np.cos(k * y) * math.exp(-d * k * k * t)
    return c


def gray_thornton(y, h, t, s_eff, phi0):
    """Small-grain fraction: pure small below a shock rising at s_eff phi0,
    pure large above one falling at s_eff (1 - phi0), phi0 between."""
    lo, hi = s_eff * phi0 * t, h - s_eff * (1 - phi0) * t
    if lo >= hi:
        return (y < phi0 * h).astype(float)
    return np.where(y < lo, 1.0, np.where(y > hi, 0.0, phi0))


def steady_segregation(y, h, s_eff, d, phi0):
    """Zero-flux balance D dphi/dy = -s_eff phi (1 - phi): a logistic profile
    1 / (1 + exp(s_eff (y - y_c) / D)) with y_c fixed by the mass phi0 h."""
    a = s_eff / d

    def mass(yc):
        z = a * (y - yc)
        return np.mean(1.0 / (1.0 + np.exp(np.clip(z, -700, 700)))) * h

    lo, hi = -h, 2 * h
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if mass(mid) < phi0 * h else (lo, mid)
    return 1.0 / (1.0 + np.exp(np.clip(a * (y - 0.5 * (lo + hi)), -700, 700)))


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
    from .kinematics import mixing_size_power
    a = mixing_coefficient(sc.data["mixing"], gd, np.zeros(ny), sc.data["kinematics"]["density"], sc.dt, dy)
    p = a * s_mean ** mixing_size_power(sc.data["mixing"]["model"])
    exact = exact_mixing_recursion(c[0], p, int(steps[-1]))
    y = (np.arange(ny) + 0.5) * dy
    h = ny * dy
    # The two-parity pair scheme diffuses with D = p / (1 - p) dy^2 / dt
    # (exact for its lattice walk; -> p dy^2 / dt as p -> 0).
    p_mean = float(np.mean(p))
    d_lattice = p_mean / (1.0 - p_mean) * dy ** 2 / sc.dt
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
            "max_recursion_minus_fick": worst_fick, "D_lattice_m2_per_s": d_lattice, "plot": str(path)}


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
    if sc.mixing:
        d = sc.data["mixing"]["D"] if sc.data["mixing"]["model"] == "constant" else \
            sc.data["mixing"]["c"] * gd * s_mean0 ** 2
        steady = steady_segregation(y, h, s_eff, d, phi0)
        ax.plot(steady, y, "k-", lw=1.5, label=f"steady balance, Pe = {s_eff * h / d:.3g}")
        result["final_L1_vs_steady"] = float(np.mean(np.abs(phi[-1] - steady)))
        result["Peclet"] = s_eff * h / d
    l1 = []
    for t, time in enumerate(times):
        line, = ax.plot(phi[t], y, ".", ms=3, label=f"t = {time:.3g} s")
        if not sc.mixing:
            gt = gray_thornton(y, h, time, s_eff, phi0)
            ax.plot(gt, y, "-", color=line.get_color(), lw=1)
            l1.append(float(np.mean(np.abs(phi[t] - gt))))
    if l1:
        result["L1_vs_gray_thornton"] = dict(zip([f"{t:.4g}" for t in times], l1))
    ax.set_xlabel("small-grain fraction φ")
    ax.set_ylabel("y [m]")
    ax.set_title("segregation: dots simulation, lines " +
                 ("steady balance" if sc.mixing else "Gray–Thornton"))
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
