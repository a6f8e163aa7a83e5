"""The shipped scenes run under mpirun -n 2 and their reports meet the
references they are compared with."""
import json
import subprocess

import h5py
import pytest

from hgd_mpi.scenes import shipped_scenes

from .mpijobs import hgd, mpi_env, mpirun


@pytest.mark.parametrize("name", shipped_scenes())
def test_shipped_scene_is_valid(name):
    r = subprocess.run(hgd("check", name), capture_output=True, text=True, env=mpi_env())
    assert r.returncode == 0 and "ok; dt" in r.stdout, r.stderr


def run_scene(name, tmp_path, ranks=2):
    """Run a shipped scene; return its output folder."""
    out = tmp_path / name
    r = mpirun(ranks, hgd("run", name, "--output", out, "--no-progress"), timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    return out


def run_report(name, tmp_path, ranks=2):
    out = run_scene(name, tmp_path, ranks)
    report = json.loads((out / "plots" / "report.json").read_text())
    assert (out / "plots" / report["plot"].split("/")[-1]).stat().st_size > 10000
    return report


def test_mixing_scene_matches_the_exact_recursion_and_fick(tmp_path):
    report = run_report("mixing", tmp_path)
    # Ensemble of M = 1000 k-layers, 60 rows x 7 snapshots: 4 standard errors.
    assert report["max_deviation_in_standard_errors"] <= 4.0
    # The recursion is Fick's law with the scheme's D = p/(1-p) dy^2/dt.
    assert report["max_recursion_minus_fick"] <= 0.01


def test_segregation_scene_follows_gray_thornton(tmp_path):
    report = run_report("segregation", tmp_path)
    l1 = report["L1_vs_gray_thornton"]
    # The initial mix is random per cell (binomial noise ~0.02 in L1); the
    # shocks stay within 0.06 of Gray-Thornton throughout.
    assert max(l1.values()) <= 0.06, l1


def test_segregation_with_mixing_reaches_the_steady_balance(tmp_path):
    report = run_report("segregation_mixing", tmp_path)
    assert report["Peclet"] == pytest.approx(10, rel=0.01)
    assert report["final_L1_vs_steady"] <= 0.05


def test_comminution_scene_grades_to_a_fractal_by_mass(tmp_path):
    report = run_report("comminution", tmp_path, ranks=1)     # 0-D: one column, one rank
    snaps = report["snapshots"]
    sizes = [s["mean_size_m"] for s in snaps]
    porosity = [s["porosity"] for s in snaps]
    assert all(b <= a for a, b in zip(sizes, sizes[1:])), sizes          # grains only get smaller
    assert all(b <= a + 1e-12 for a, b in zip(porosity, porosity[1:]))    # porosity falls with stress
    # The fit by mass spans d_max down two decades (at least the 1.5 the
    # issue asks for), and the report says so.
    assert report["fit_decades"] >= 1.5
    assert report["fit_range_hi_m"] / report["fit_range_lo_m"] >= 10 ** 1.5
    # At the last three stress levels (36-100 MPa) D lies in 2.4-2.7 (crushed
    # sands and gouges, Einav 2007) and has stopped changing (by 0.05 at
    # most); the misfit (largest |F - fit|) stays below 0.15, the top size
    # class holding the quarter of the grains that never broke.
    last = snaps[-3:]
    dims = [s["fractal_dimension"] for s in last]
    assert all(2.4 <= d <= 2.7 for d in dims), dims
    assert max(dims) - min(dims) <= 0.05, dims
    assert all(s["fractal_misfit"] <= 0.15 for s in last), last
    assert report["final_fractal_dimension"] == dims[-1]
    assert report["fractal_dimension_change_last_two"] <= 0.05


def test_avalanche_scene_crushes_at_the_base_and_segregates(tmp_path):
    out = run_scene("avalanche", tmp_path)
    with h5py.File(out / "snapshots.h5", "r") as f:
        n = int(f.attrs["n_snapshots"])
        mean = f["mean_size"][n - 1, 0, :, 0]
        assert f["broken"][n - 1] > 0
    assert mean[:5].mean() < 0.6 * mean[-5:].mean()      # fines below, coarse on top
    report = json.loads((out / "plots" / "report.json").read_text())
    assert len(report["lognormal_fits"]) == 3
    assert all(fit["max_cdf_misfit"] < 0.1 for fit in report["lognormal_fits"])


def test_faulting_scene_comminutes_the_band_only(tmp_path):
    out = run_scene("faulting", tmp_path)
    with h5py.File(out / "snapshots.h5", "r") as f:
        n = int(f.attrs["n_snapshots"])
        mean0 = f["mean_size"][0, 0, :, 0]
        mean = f["mean_size"][n - 1, 0, :, 0]
    ny = mean.size
    band = slice(int(0.45 * ny), int(0.55 * ny))
    outside = list(range(0, int(0.3 * ny))) + list(range(int(0.7 * ny), ny))
    assert mean[band].mean() < 0.5 * mean0[band].mean()
    assert abs(mean[outside].mean() / mean0[outside].mean() - 1) < 0.01


def test_hopper_scene_reports_discharge_and_flowing_fraction(tmp_path):
    import numpy as np
    from hgd_mpi.config import load_scene
    from hgd_mpi.masks import global_wall
    out = tmp_path / "hopper"
    r = mpirun(2, hgd("run", "hopper", "--output", out, "--no-progress", "--set", "domain.M=12",
                      "--set", "run.steps=1500", "--set", "run.snapshot_every=300"), timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    report = json.loads((out / "plots" / "report.json").read_text())
    hoppers = report["hoppers"]
    assert [h["half_angle_deg"] for h in hoppers] == [20.0, 60.0]
    for h in hoppers:
        assert h["grains_out"] > 0 and h["W_kg_per_s_first_half_mean"] > 0
        assert 0.0 < h["flowing_fraction"] <= 1.0
    for png in ("hopper_report.png", "outflow.png"):
        assert (out / "plots" / png).stat().st_size > 10000
    with h5py.File(out / "snapshots.h5", "r") as f:
        scene = load_scene(str(f.attrs["scene"]))
        lattice = f["lattice"][:, 0]
        by_outlet = f["outlets"]["grains"][...].sum(axis=(0, 2))
        assert by_outlet.sum() == f["outflow"][-1]
    assert not lattice[:, global_wall(scene)].any()
    assert list(by_outlet) == [h["grains_out"] for h in hoppers]

def run_small_silo(name, tmp_path, steps):
    """The silo scenes at 24 x 96, M = 20 (a 4-cell outlet), stopped after
    `steps` steps, past the deep period; returns the report."""
    out = tmp_path / name
    r = mpirun(2, hgd("run", name, "--output", out, "--no-progress", "--steps", str(steps),
                      "--set", "domain.shape=[24,96]", "--set", "domain.M=20", "--set", "run.until=\"steps\"",
                      "--set", "run.snapshot_every=50"), timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "silo report" in r.stdout and "criterion 5 %" in r.stdout, r.stdout[-2000:]
    report = json.loads((out / "plots" / "report.json").read_text())
    assert (out / "plots" / "silo_discharge.png").stat().st_size > 10000
    return report


def test_silo_scene_drains_steadily_through_a_widening_zone(tmp_path):
    report = run_small_silo("silo", tmp_path, 4000)          # deep until step ~3200
    assert report["stability"] == "surface"
    # Measured at this size: 0.6 % (the shipped size: 1.5 %).
    assert report["W_steady"] and report["W_quarter_spread"] <= 0.05
    widths = list(report["flowing_zone_sd_cells"].values())
    assert widths[0] < widths[1] < widths[2], widths


def test_silo_reference_scene_drains_through_a_rat_hole(tmp_path):
    report = run_small_silo("silo_reference", tmp_path, 6000)   # deep until step ~5550
    assert report["stability"] == "gradient"
    # Measured at this size: 63 % (the shipped size: 101 %).
    assert not report["W_steady"] and report["W_quarter_spread"] > 0.25
