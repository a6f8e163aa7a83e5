"""The study commands of scaling/ run and write what they promise (small
versions: --quick)."""
import csv
import subprocess
import sys

from .mpijobs import REPO, mpi_env


def run(script, *args):
    r = subprocess.run([sys.executable, str(REPO / "scaling" / script), *map(str, args)],
                       capture_output=True, text=True, env=mpi_env(), timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    return r.stdout


def test_scaling_study_writes_csv_and_plot(tmp_path):
    run("scaling.py", "--quick", "--ranks", 1, 2, "--out", tmp_path)
    rows = list(csv.DictReader(open(tmp_path / "scaling.csv")))
    assert [(r["series"], r["ranks"]) for r in rows] == [("strong", "1"), ("strong", "2"), ("weak", "1"), ("weak", "2")]
    for r in rows:
        assert float(r["cell_updates_per_second_per_core"]) > 0 and float(r["io_write_MB_per_s"]) > 0
        assert 0 < float(r["io_fraction_at_1_per_100_steps"]) < 1
    assert int(rows[3]["cells"]) == 2 * int(rows[2]["cells"])          # weak: cells grow with ranks
    # Process grid, x by y: 40 x 200 columns are cut across y (40-column faces).
    assert [r["grid"] for r in rows] == ["1x1", "1x2", "1x1", "1x2"]
    assert float(rows[1]["halo_seconds"]) > 0 and float(rows[0]["parallel_efficiency"]) == 1.0
    assert (tmp_path / "scaling.png").stat().st_size > 10000


def test_accuracy_study_shows_the_time_step_floor(tmp_path):
    run("accuracy.py", "--quick", "--out", tmp_path)
    rows = list(csv.DictReader(open(tmp_path / "accuracy.csv")))
    assert {r["case"] for r in rows} == {"segregation", "voids"}
    # The void rise of the sub-step scheme is 2P/(2 - P) per step, so the
    # relative error against the continuum is P/(2 - P): 1/3 at P = 0.5
    # (M = 100 voids; statistical sd about 0.02).
    void_p = {float(r["P_stab"]): float(r["error"]) for r in rows if r["case"] == "voids" and r["swept"] == "P_stab"}
    assert abs(void_p[0.5] - 0.5 / 1.5) < 0.08, void_p
    assert void_p[0.5] > void_p[0.1]
    assert (tmp_path / "accuracy.png").stat().st_size > 10000
