"""3-D scenes without MPI: the schema, the masks and outlets of a round
silo, the sub-step order, and the heap fit of deposit.py."""
import math

import numpy as np
import pytest

from hgd_mpi.config import SceneError, load_scene
from hgd_mpi.deposit import heap_fit
from hgd_mpi.masks import global_wall
from hgd_mpi.mechanisms.outlet import outlet_mask

BOX = {"domain": {"shape": [12, 6, 10], "M": 8}}


def test_shape_is_nx_ny_nz_and_grid_px_py_pz():
    sc = load_scene(dict(BOX, decomposition={"grid": [2, 1, 3]}))
    assert sc.shape == (10, 6, 12) and sc.ndim == 3 and sc.grid == (3, 1, 2)
    assert sc.lattice_cells == 12 * 6 * 10 * 8


@pytest.mark.parametrize("data, words", [
    (dict(BOX, decomposition={"grid": [2, 1]}), ["grid", "expected 3 number(s)"]),
    ({"domain": {"shape": [12, 6, 9], "boundary_z": "periodic"}}, ["boundary_z", "even", "got 9"]),
    ({"domain": {"shape": [12, 6]}, "initial": {"kind": "column", "z": [0.0, 0.5]}}, ["z", "no z axis"]),
    ({"domain": {"shape": [12, 6]}, "mask": [{"kind": "cylinder", "centre": [0.5, 0.5], "radius": 0.3}]},
     ["cylinder", "3-D"]),
    ({"domain": {"shape": [12, 6]}, "outlet": {"y": [0, 0.2], "centre": [0.5, 0.5], "radius": 0.2}},
     ["disc outlet", "3-D"]),
    (dict(BOX, stress={"model": "lithostatic"}), ["stress", "3-D"]),
    (dict(BOX, run={"report": "silo"}), ["report", "1-D and 2-D", "silo_3d"]),
    ({"domain": {"shape": [12, 6]}, "run": {"report": "silo_3d"}}, ["silo_3d", "3-D"]),
    (dict(BOX, run={"report": "silo_3d"}), ["silo_3d", "[outlet]"]),
])
def test_bad_3d_input(data, words):
    with pytest.raises(SceneError) as info:
        load_scene(data)
    for w in words:
        assert w in str(info.value), str(info.value)


def test_round_silo_mask_and_disc_outlet():
    sc = load_scene({"domain": {"shape": [20, 8, 20]},
                     "mask": [{"kind": "cylinder", "centre": [0.5, 0.5], "radius": 0.5},
                              {"kind": "box", "x": [0.0, 0.25], "y": [0.5, 1.0], "z": [0.75, 1.0]}],
                     "outlet": {"y": [0.0, 0.1], "centre": [0.5, 0.5], "radius": 0.15}})
    wall = global_wall(sc)
    assert wall.shape == (20, 8, 20)
    # The cylinder: open where the cell centre lies within 10 cells of the axis.
    z, x = np.meshgrid(np.arange(20) + 0.5 - 10, np.arange(20) + 0.5 - 10, indexing="ij")
    assert np.array_equal(wall[:, 0], z ** 2 + x ** 2 > 100)
    # The box: x cells 0-4, y rows 4-7, z cells 15-19 (centres inside the ranges).
    box = np.zeros_like(wall)
    box[15:, 4:, :5] = True
    assert np.array_equal(wall, wall[:, :1] | box)
    disc = outlet_mask(sc, sc.data["outlet"][0], np.arange(20), np.arange(20))
    assert np.array_equal(disc, z ** 2 + x ** 2 <= 9) and disc.sum() == 32


def test_x_and_z_sweeps_in_an_order_drawn_per_step():
    from hgd_mpi.simulation import Simulation
    sim = Simulation(load_scene(BOX))
    assert [s.substep.id for s in sim.sweeps] == [0, 1, 2, 3, 4, 5]
    assert [s.substep.id for s in sim._z_first] == [0, 1, 4, 5, 2, 3]
    flat = Simulation(load_scene({"domain": {"shape": [12, 6], "M": 8}}))
    assert flat._z_first is None                       # 2-D: no draw, the bits of 2-D runs stay


def test_heap_fit_of_a_diamond_heap():
    # h = H - tan(phi) (|x| + |z|) cells on a 41 x 41 plan: flanks at phi
    # along the axes, atan(sqrt(2) tan phi) along the diagonals.
    phi, H, n = 30.0, 20, 41
    mu = math.tan(math.radians(phi))
    z, x = np.meshgrid(np.arange(n) - 20, np.arange(n) - 20, indexing="ij")
    height = np.clip(H - mu * (np.abs(x) + np.abs(z)), 0, None)
    rows = np.arange(H + 2)[None, :, None]
    nu = (rows + 1 <= height[:, None, :]).astype(float) * 0.5          # full cells below the surface
    fit = heap_fit(nu, 0.5, 1.0)
    assert fit["peak"] == (20, 20)
    assert abs(fit["axis"] - phi) < 1.5
    assert abs(fit["diagonal"] - math.degrees(math.atan(math.sqrt(2) * mu))) < 1.5
