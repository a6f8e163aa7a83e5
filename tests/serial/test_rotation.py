"""[rotation], the drum in the lab frame (docs/model.md, "The drum in the
lab frame"), on one rank: the carried field has no divergence, a small
drum rolls with a steady surface near phi and sends small grains to its
core, and scenes it cannot run are one clear error each."""
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

from hgd_mpi import Simulation
from hgd_mpi.config import load_scene
from hgd_mpi.drum import centroid_angle
from hgd_mpi.masks import global_wall
from hgd_mpi.mechanisms.rotation import face_speeds
from hgd_mpi.schema import SceneError
from tests.launch.test_gravity import drum_masks


def lab_drum(n=16, M=8, rate=0.15, seed=1, extra=""):
    return f"""
[domain]
shape = [{n}, {n}]
M = {M}
[physics]
repose_angle = 30.0
alpha = 4.0
[grains]
distribution = "bidisperse"
sizes = [0.001, 0.002]
[initial]
kind = "layers"
[[initial.layers]]
y = [0.0, 0.5]
nu = 0.5
[rotation]
rate = {rate}
{extra}""" + drum_masks(n) + f"""
[run]
seed = {seed}
plots = false
progress = false
"""


def test_the_carried_field_has_no_divergence_and_is_the_rigid_rotation_inside():
    scene = load_scene(str(Path(__file__).resolve().parents[2] / "hgd_mpi" / "scenes" / "drum_lab.toml"))
    w_x, w_y = face_speeds(scene)
    wall = global_wall(scene)
    out = -w_x - w_y
    out[:, 1:] += w_x[:, :-1]
    out[1:, :] += w_y[:-1, :]
    assert np.abs(out[~wall]).max() < 1e-15            # every open cell gives what it receives
    assert (w_x[wall] == 0).all() and (w_x[:, :-1][wall[:, 1:]] == 0).all()   # nothing into the wall
    dx, omega = scene.data["domain"]["cell_size"], scene.data["rotation"]["rate"]
    # Away from the wall: v_x = -Omega (y - y_c) at the face's middle (row 24, centre at 20 cells).
    assert w_x[24, 15:25] == pytest.approx(-omega * (24.5 - 20.0) * dx, rel=1e-12)


def test_a_slow_small_drum_rolls_near_phi_and_sends_small_grains_to_its_core():
    # 16 cells across, 3/4 of a revolution to reach the steady surface,
    # then 10 snapshots over half a revolution.  The angle is the one
    # between g and the direction from the drum's centre to the bed's
    # centroid (a flat surface's angle without a fit: hgd_mpi/drum.py).
    # Measured (seeds 1, 2): 27.1 +- 2.5 and 28.6 +- 2.0 deg; core 0.549 / 0.626
    # against 0.496 / 0.529 outside.  Bands: the lattice resolves slopes in
    # steps of atan(1/cap) = 14 deg at cap 4 on single columns, averaged here
    # over the chord; a stick-slip surface (the drum frame) swings by 15-25 deg.
    sim = Simulation(tomllib.loads(lab_drum()), comm=MPI.COMM_SELF)
    sc = sim.scene
    wall = global_wall(sc)
    period = 2 * math.pi / sc.data["rotation"]["rate"] / sc.dt
    first = sim.gather()[0]
    small_code = int(first[first > 0].min())          # the 1 mm grains
    sim.step(int(0.75 * period))
    yy, xx = np.mgrid[0:16, 0:16] + 0.5
    angles, core, outside = [], [0, 0], [0, 0]
    for _ in range(10):
        sim.step(int(0.05 * period))
        lat = sim.gather()[0]
        grains = (lat > 0).sum(axis=-1)
        angles.append(abs(centroid_angle(grains / sc.M, ~wall, 0.0)))
        small = (lat == small_code).sum(axis=-1)
        cx, cy = (grains * xx).sum() / grains.sum(), (grains * yy).sum() / grains.sum()
        r = np.hypot(xx - cx, yy - cy)
        inner = (r < r[grains > 0].max() / 3.0) & (grains > 0)
        outer = ~inner & (grains > 0)
        core = [core[0] + small[inner].sum(), core[1] + grains[inner].sum()]
        outside = [outside[0] + small[outer].sum(), outside[1] + grains[outer].sum()]
    phi = sc.data["physics"]["repose_angle"]
    assert np.std(angles) < 4.0, angles                 # steady, not sticking and slipping
    assert phi - 6.0 < np.mean(angles) < phi + 10.0, angles
    # The core's share of small grains above the rest's by more than the
    # binomial scatter of ~40 grains in the core a snapshot (0.08, over 10
    # correlated snapshots about 0.03).
    assert core[0] / core[1] - outside[0] / outside[1] > 0.03, (core, outside)


@pytest.mark.parametrize("change, words", [
    ("", "[rotation] needs rate"),
    ("shape3d", "is built for 2-D scenes"),
    ("tilt", "gravity_angle = 0 and gravity_rotation = 0"),
    ("inertia", "[rotation] with [inertia] is not built"),
    ("dilatancy", "[rotation] with [dilatancy] is not built"),
    ("nomask", "needs a [[mask]] that covers the domain's outer rows and columns"),
])
def test_scenes_the_rotation_cannot_run_are_one_clear_error(change, words):
    data = tomllib.loads(lab_drum())
    if change == "":
        del data["rotation"]["rate"]
    elif change == "shape3d":
        data["domain"]["shape"] = [16, 16, 4]
    elif change == "tilt":
        data["physics"]["gravity_rotation"] = 1.0       # the drum frame and the lab frame at once
    elif change in ("inertia", "dilatancy"):
        data[change] = {}
    elif change == "nomask":
        del data["mask"]
    with pytest.raises(SceneError) as err:
        Simulation(data, comm=MPI.COMM_SELF)
    assert words in str(err.value)


def test_a_lab_drum_without_its_mask_is_one_error_line_and_exit_status_2(tmp_path, capsys):
    # The command line on this process's one rank; a scene error is raised
    # by scene checking on every rank alike, before any collective, so
    # under mpirun it takes the path tests/launch/test_bad_input.py runs.
    from hgd_mpi.cli import main
    data = lab_drum()
    bad = tmp_path / "bad.toml"
    bad.write_text(data[:data.index("[[mask]]")] + data[data.index("[run]"):])
    assert main(["run", str(bad), "--output", str(tmp_path / "o")]) == 2
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("hgd-mpi: error:"), lines
    assert "[rotation]" in lines[0] and "[[mask]]" in lines[0], lines
