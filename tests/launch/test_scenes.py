"""The shipped scenes run under mpirun -n 2 and their reports meet the
references they are compared with."""
import json
import subprocess

import pytest

from hgd_mpi.scenes import shipped_scenes

from .mpijobs import hgd, mpi_env, mpirun


@pytest.mark.parametrize("name", shipped_scenes())
def test_shipped_scene_is_valid(name):
    r = subprocess.run(hgd("check", name), capture_output=True, text=True, env=mpi_env())
    assert r.returncode == 0 and "ok; dt" in r.stdout, r.stderr


def run_report(name, tmp_path):
    out = tmp_path / name
    r = mpirun(2, hgd("run", name, "--output", out, "--no-progress"), timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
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
