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
    # The velocity field (the scene writes [output] fields = ["velocity"]),
    # averaged over the windows of the first half: the whole band moves in
    # the steep hopper, dead zones rest on the shallow one's walls.
    assert report["velocity_windows"] and "velocity_reason" not in report
    for h in hoppers:
        assert 0.0 < h["flowing_fraction_velocity"] <= 1.0
        assert 0.0 <= h["wall_to_centre_speed"] < 1.0
        assert 0.0 < h["mean_speed_m_per_s"] < h["largest_speed_m_per_s"] < np.inf
    steep, shallow = hoppers
    assert steep["wall_to_centre_speed"] > shallow["wall_to_centre_speed"]
    assert steep["flowing_fraction_velocity"] > shallow["flowing_fraction_velocity"]
    assert "hopper report" in r.stdout and "wall/centre speed" in r.stdout

def run_small_silo(name, tmp_path, steps):
    """The silo scenes at 24 x 96, M = 20 (a 4-cell outlet), stopped after
    `steps` steps, past the deep period; returns the report."""
    out = tmp_path / name
    r = mpirun(2, hgd("run", name, "--output", out, "--no-progress", "--steps", str(steps),
                      "--set", "domain.shape=[24,96]", "--set", "domain.M=20", "--set", "run.until=\"steps\"",
                      "--set", "run.snapshot_every=50"), timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "silo report" in r.stdout and "criterion 5 %" in r.stdout, r.stdout[-2000:]
    assert "B / (alpha s_bar) = " in r.stdout, r.stdout[-2000:]
    report = json.loads((out / "plots" / "report.json").read_text())
    for png in ("silo_discharge.png", "silo_velocity.png"):
        assert (out / "plots" / png).stat().st_size > 10000
    return report


@pytest.fixture(scope="module")
def small_silo(tmp_path_factory):
    return run_small_silo("silo", tmp_path_factory.mktemp("silo"), 4000)          # deep until step ~3200


@pytest.fixture(scope="module")
def small_silo_reference(tmp_path_factory):
    return run_small_silo("silo_reference", tmp_path_factory.mktemp("silo"), 6000)   # deep until step ~5550


def kinematic_figures(report):
    """The kinematic-model figures of a silo report, checked to be finite."""
    import math
    kin = report["kinematic"]
    assert "reason" not in kin, kin.get("reason")
    assert kin["weighting"] and kin["walls"] and kin["fit_range_widths"] == [0.25, 1.5]
    # Every row from 1/4 to 3/2 widths lies below the surface over the deep
    # period (24 x 96: rows 6-36), and each is fitted.
    assert len(kin["rows_fitted"]) >= 25, kin["rows_fitted"]
    sigmas = [report[f"sigma_cells_at_{h}W"] for h in ("0.5", "1", "1.5")]
    figures = [report["B_cells"], report["B_m"], report["B_over_alpha_s_bar"], kin["B_stderr_cells"]] + sigmas
    assert all(math.isfinite(x) for x in figures), figures
    assert report["B_m"] == pytest.approx(report["B_cells"] * 0.01)
    assert report["alpha_s_bar_cells"] == pytest.approx(4.0 * 0.1, rel=1e-3)      # alpha 4, s/dx 0.1
    assert report["B_over_alpha_s_bar"] == pytest.approx(report["B_cells"] / report["alpha_s_bar_cells"])
    return sigmas


def test_silo_scene_drains_steadily_through_a_widening_zone(small_silo):
    report = small_silo
    assert report["stability"] == "surface"
    # Measured at this size: 0.6 % (the shipped size: 1.5 %).
    assert report["W_steady"] and report["W_quarter_spread"] <= 0.05
    widths = list(report["flowing_zone_sd_cells"].values())
    assert widths[0] < widths[1] < widths[2], widths
    # The kinematic model: the velocity profile widens upwards, sigma^2
    # grows with height along a line (B well above its error), and each
    # row is a Gaussian with its wall images to a few % of its peak.
    sigmas = kinematic_figures(report)
    assert sigmas[0] < sigmas[1] < sigmas[2], sigmas
    assert report["B_cells"] > 5 * report["kinematic"]["B_stderr_cells"] > 0
    assert report["kinematic_largest_misfit"] < 0.1


def test_silo_reference_scene_drains_through_a_rat_hole(small_silo_reference, small_silo):
    report = small_silo_reference
    assert report["stability"] == "gradient"
    # Measured at this size: 63 % (the shipped size: 101 %).
    assert not report["W_steady"] and report["W_quarter_spread"] > 0.25
    # The rat-hole: the flowing zone is narrower at every height, and
    # widens upwards more slowly, than with the default stability.
    sigmas = kinematic_figures(report)
    default = kinematic_figures(small_silo)
    assert all(a < b for a, b in zip(sigmas, default)), (sigmas, default)
    assert report["B_cells"] < small_silo["B_cells"]


def test_silo_at_rest_reports_its_corner_heaps_not_one_surface(tmp_path):
    """A silo run until rest: the one-line surface fit of a run until rest
    is skipped (an outlet leaves two heaps), the report's corner heaps are
    printed instead and stand near phi."""
    out = tmp_path / "silo"
    r = mpirun(2, hgd("run", "silo", "--output", out, "--no-progress", "--set", "domain.shape=[20,40]",
                      "--set", "domain.M=12", "--set", "outlet.y=[0.0,0.025]", "--set", "run.snapshot_every=200"),
               timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "at rest at step" in r.stdout and "surface angle not fitted: the scene has an outlet" in r.stdout
    assert "surface angle " not in r.stdout.replace("surface angle not fitted", "")
    assert not (out / "plots" / "deposit.png").exists()
    report = json.loads((out / "plots" / "report.json").read_text())
    assert f"heaps in the corners at the end: {report['final_heap_left_deg']:.1f} and " \
           f"{report['final_heap_right_deg']:.1f} deg" in r.stdout
    # 10 columns a heap, 7 of them fitted (measured 30.8 and 29.0 deg).
    for angle in report["final_heap_angles_deg"]:
        assert abs(angle - 30.0) <= 3.0, report["final_heap_angles_deg"]
    # No deep period at 20 x 40: the velocity fit says why instead of failing.
    assert "B_cells" not in report and report["kinematic"]["reason"]
