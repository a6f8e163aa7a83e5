"""The stress field under real mpirun jobs of `hgd-mpi run`: a flowing bed
whose crushing reads the propagation field gives byte-identical output on
1, 2 and 3 ranks and a 2x2 grid; the janssen scene's report meets its 5 %
criterion; bad [stress] input is one clear error on two ranks."""
import json

import numpy as np
import pytest

from .mpijobs import hgd, mpirun, run_on_grids, write_scene

FLOWING = """
[domain]
shape = [16, 14]
M = 24
[physics]
nu_cs = 0.55
alpha = 3.0
repose_angle = 30.0
[grains]
distribution = "bidisperse"
sizes = [0.001, 0.002]
[initial]
kind = "column"
x = [0.0, 0.5]
y = [0.0, 0.9]
nu = 0.75
[kinematics]
profile = "constant"
shear_rate = 2.0
[stress]
model = "propagation"
closure = "passive"
wall_friction = 0.3
every = 2
[crushing]
stress = "field"
sigma_ref = 150.0
strain_hazard = 0.2
min_size = 0.0002
[run]
steps = 200
snapshot_every = 50
seed = 31
plots = false
progress = false
"""


def test_crushing_by_the_stress_field_is_rank_invariant(tmp_path):
    scene = write_scene(tmp_path / "flowing.toml", FLOWING)
    results = run_on_grids(scene, tmp_path)
    ref = results[(1, None)]
    assert not np.array_equal(ref["lattice"][0], ref["lattice"][-1])
    assert ref["broken"][-1] > 0
    for key, res in results.items():
        for field in ("lattice", "grains", "broken"):
            assert res[field].tobytes() == ref[field].tobytes(), f"{field} differs for {key}"


def test_janssen_scene_meets_janssens_saturation_within_5_percent(tmp_path):
    out = tmp_path / "janssen"
    r = mpirun(2, hgd("run", "janssen", "--output", out, "--no-progress"), timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    report = json.loads((out / "plots" / "report.json").read_text())
    assert (out / "plots" / "janssen.png").stat().st_size > 10000
    assert report["model"] == "propagation" and report["criterion"] == 0.05
    assert report["max_relative_difference"] <= 0.05 and report["within_criterion"]
    # The silo is tall enough to saturate: the bottom is within 2 % of
    # rho_b g W / (2 mu_w K), far below the lithostatic weight.
    assert report["bottom_model_Pa"] == pytest.approx(report["saturation_Pa"], rel=0.02)
    assert report["bottom_model_Pa"] < 0.3 * report["bulk_density"] * 9.81 * 4.0
    # The figure and its criterion are printed where the user sees them.
    assert "max_relative_difference = " in r.stderr + r.stdout and "criterion = 0.05" in r.stderr + r.stdout


BAD = {
    "janssen in 1-D": ("[domain]\nshape = [30]\n[stress]\nmodel = \"janssen\"\n",
                       ["[stress] model = \"janssen\" needs a 2-D scene"]),
    "unknown closure": ("[domain]\nshape = [10, 20]\n[stress]\nmodel = \"propagation\"\nclosure = \"rankine\"\n",
                        ["closure = 'rankine'", "\"jaky\", \"isotropic\", \"active\", \"passive\""]),
    "wall friction above 1": ("[domain]\nshape = [10, 20]\n[stress]\nmodel = \"janssen\"\nwall_friction = 2.0\n",
                              ["wall_friction = 2.0", "[0, 1]"]),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_stress_input_is_one_clear_error(case, tmp_path):
    text, words = BAD[case]
    scene = write_scene(tmp_path / "bad.toml", text + "[run]\nsteps = 3\nplots = false\nprogress = false\n")
    r = mpirun(2, hgd("run", scene, "--output", tmp_path / "out"), timeout=120)
    errors = [line for line in r.stderr.splitlines() if line.startswith("hgd-mpi: error:")]
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    assert len(errors) == 1 and "Traceback" not in r.stderr, r.stderr
    for w in words:
        assert w in errors[0], errors[0]
