"""Inlets on one rank: the feed delivered has the grading asked for (a
statistical test with its tolerance stated), each placement mode puts
grains where docs/model.md says, the schedule's open time, bad input gives
one clear message naming the key, and a scene without an inlet runs no
inlet."""
import math
import re

import numpy as np
import pytest
from mpi4py import MPI

from hgd_mpi import Simulation
from hgd_mpi.config import SceneError, load_scene
from hgd_mpi.mechanisms.inlet import open_time
from hgd_mpi.sizes import decode


def scene(inlet, **sections):
    """An empty 2-D box with void migration off (grains stay where they
    enter), and the given inlet tables."""
    data = {"domain": {"shape": [20, 16], "M": 20}, "physics": {"void_migration": False},
            "initial": {"kind": "filled", "nu": 0.0}, "inlet": inlet, "run": {"steps": 10}}
    data.update(sections)
    return data


def feed_of(grains, grains_wanted=24000, shape=(60, 50), M=40):
    """The sizes [m] of about grains_wanted grains delivered by a region
    inlet over the whole box, and the inlet's per-class totals."""
    data = scene([{"mode": "region", "x": [0.0, 1.0], "mass_rate": 1.0, "grains": grains}],
                 domain={"shape": list(shape), "M": M})
    sim = Simulation(data, comm=MPI.COMM_SELF)
    inlet = sim.mechanisms["inlet"]
    steps = math.ceil(grains_wanted / (inlet.per_second[0] * sim.scene.dt))
    sim.step(steps)
    codes = sim.gather(root=0)
    codes = codes[codes != 0]
    assert codes.size == inlet.delivered()[0] == sim.total_grains()
    return decode(codes), inlet


def ks_statistic(samples, cdf):
    x = np.sort(samples)
    n = x.size
    f = cdf(x)
    return max(np.max(np.arange(1, n + 1) / n - f), np.max(f - np.arange(n) / n))


# Kolmogorov-Smirnov at the 0.1 % level: sqrt(n) D_n exceeds 1.95 with
# probability 0.001 (the asymptotic Kolmogorov distribution), plus 0.002 for
# sizes stored on the code grid (a relative step of 0.068 %: the CDF moves
# by at most p(s) s 0.00034 < 0.001 for these distributions).
def ks_tolerance(n):
    return 1.95 / math.sqrt(n) + 0.002


def test_a_lognormal_feed_has_the_grading_asked_for():
    lo, hi, median, sigma = 5e-4, 4e-3, 1.2e-3, 0.5
    sizes, _ = feed_of({"distribution": "lognormal", "s_min": lo, "s_max": hi, "median": median, "sigma": sigma})
    phi = lambda s: 0.5 * (1 + np.vectorize(math.erf)((np.log(s) - math.log(median)) / (sigma * math.sqrt(2))))
    cdf = lambda s: (phi(s) - phi(lo)) / (phi(hi) - phi(lo))
    assert sizes.size > 20000
    assert ks_statistic(sizes, cdf) < ks_tolerance(sizes.size)


def test_a_powerlaw_feed_has_the_grading_asked_for():
    lo, hi, a = 5e-4, 4e-3, 2.5
    sizes, _ = feed_of({"distribution": "powerlaw", "s_min": lo, "s_max": hi, "exponent": a})
    b = 1 - a
    cdf = lambda s: (s ** b - lo ** b) / (hi ** b - lo ** b)
    assert ks_statistic(sizes, cdf) < ks_tolerance(sizes.size)


def test_a_bidisperse_feed_has_the_fractions_asked_for_and_its_classes_are_counted():
    sizes, inlet = feed_of({"distribution": "bidisperse", "sizes": [1e-3, 3e-3], "fractions": [0.3, 0.7]})
    n = sizes.size
    small = np.mean(sizes < 2e-3)
    # Binomial: 4 standard deviations (a false failure once in 16 000 seeds).
    assert abs(small - 0.3) < 4 * math.sqrt(0.3 * 0.7 / n), small
    by_class = inlet.by_class[0]
    assert by_class[0] == np.sum(sizes < 2e-3) and by_class[-1] == np.sum(sizes > 2e-3)
    assert by_class.sum() == n


def test_the_default_feed_is_the_scene_grains():
    data = scene([{"mode": "region", "x": [0.0, 1.0], "mass_rate": 0.5}],
                 grains={"distribution": "mono", "size": 2e-3})
    sim = Simulation(data, comm=MPI.COMM_SELF)
    sim.step(3)
    codes = sim.gather(root=0)
    assert np.allclose(decode(np.unique(codes[codes != 0])), 2e-3, rtol=1e-3)


def test_a_pour_enters_the_top_open_cell_of_its_columns():
    mask = [{"kind": "box", "x": [0.5, 0.6], "y": [0.8, 1.0]}]     # columns 10, 11 roofed from row 13 up
    data = scene([{"mode": "pour", "x": [0.45, 0.6], "mass_rate": 0.1}], mask=mask)
    sim = Simulation(data, comm=MPI.COMM_SELF)
    sim.step(5)
    counts = (sim.gather(root=0)[0] != 0).sum(axis=-1)          # (ny, nx)
    rows, cols = np.nonzero(counts)
    assert set(cols) <= {9, 10, 11} and counts.sum() == sim.mechanisms["inlet"].delivered()[0] > 0
    assert set(zip(rows, cols)) <= {(15, 9), (12, 10), (12, 11)}


def test_a_charge_lands_on_the_free_surface_at_the_cap():
    # A bed of 4 rows at nu = 0.5 (10 grains a cell, cap 12 at nu_cs = 0.6):
    # a charge first tops up row 3 to the cap, then builds row 4.
    data = scene([{"mode": "charge", "x": [0.0, 1.0], "centre": 0.5, "width": 0.1, "mass_rate": 0.3}],
                 physics={"void_migration": False, "nu_cs": 0.6},
                 initial={"kind": "column", "x": [0.0, 1.0], "y": [0.0, 0.25], "nu": 0.5})
    sim = Simulation(data, comm=MPI.COMM_SELF)
    inlet = sim.mechanisms["inlet"]
    sim.step(40)
    counts = (sim.gather(root=0)[0] != 0).sum(axis=-1)
    assert counts[:3].tolist() == [[10] * 20] * 3                 # nothing enters below the surface
    # Each column builds up from its surface: every cell below its top one at the cap.
    assert counts.max() <= 12
    for column in counts.T:
        top = np.nonzero(column)[0][-1]
        if top > 3:
            assert (column[3:top] == 12).all(), column
    added = counts.sum(axis=0) - 40
    assert added.sum() == inlet.delivered()[0] > 50
    # A Gaussian of width 0.1 (2 columns) about the middle: most lands within 2 widths.
    x = np.arange(20) + 0.5
    assert added[np.abs(x - 10) <= 4].sum() > 0.9 * added.sum()


def test_open_time_follows_the_schedule():
    inlet = {"schedule": [1.0, 2.0, 4.0], "states": ["open", "closed", "open"]}
    assert [open_time(inlet, t) for t in (0.5, 1.5, 3.0, 5.0)] == [0.0, 0.5, 1.0, 2.0]
    assert open_time({"schedule": [], "states": []}, 3.0) == 3.0


def test_a_scene_without_an_inlet_runs_none():
    data = scene([])
    data.pop("inlet")
    assert not load_scene(data).runs("inlet")


BAD = {
    "outside the domain": ({"x": [1.1, 1.3]}, ["x = [1.1, 1.3]", "outside the valid range", "each in [0, 1]"]),
    "no cell centre": ({"x": [0.5, 0.52]}, ["contains no cell centre", "column"]),
    "negative rate": ({"mass_rate": -0.1}, ["mass_rate", "(0, 1000000000000]"]),
    "zero rate": ({"mass_rate": 0.0}, ["mass_rate", "(0, 1000000000000]"]),
    "fractions": ({"grains": {"distribution": "bidisperse", "fractions": [0.6, 0.6]}},
                  ["[[inlet]] table 1 grains", "fractions", "add up to 1"]),
    "unknown distribution": ({"grains": {"distribution": "gaussian"}}, ["distribution", "lognormal"]),
    "grains not a table": ({"grains": 3}, ["grains", "must be a table"]),
    "unsorted schedule": ({"schedule": [2.0, 1.0], "states": ["open", "closed"]}, ["schedule", "ascending"]),
    "schedule without states": ({"schedule": [1.0]}, ["schedule", "states", "same length"]),
    "bad state": ({"schedule": [1.0], "states": ["on"]}, ["states", "\"open\", \"closed\""]),
    "charge without width": ({"mode": "charge"}, ["mode = \"charge\" needs width"]),
    "width with pour": ({"width": 0.2}, ["width is only used with mode = \"charge\""]),
    "centre outside x": ({"mode": "charge", "width": 0.1, "centre": 0.9}, ["centre = 0.9", "must lie in x"]),
    "unknown mode": ({"mode": "spray"}, ["mode", "\"region\", \"charge\", \"pour\""]),
    "unknown key": ({"rate": 1.0}, ["unknown key 'rate'", "mass_rate"]),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_inlets_give_one_clear_message(case):
    change, words = BAD[case]
    inlet = {"mode": "pour", "x": [0.4, 0.6], "mass_rate": 0.1}
    inlet.update(change)
    with pytest.raises(SceneError) as err:
        load_scene(scene([inlet]))
    for word in words:
        assert word in str(err.value), (case, str(err.value))


def test_an_inlet_inside_a_mask_is_an_error():
    mask = [{"kind": "box", "x": [0.3, 0.7], "y": [0.0, 1.0]}]
    with pytest.raises(SceneError, match=r"\[\[inlet\]\] table 1 .* every cell of the inlet is masked"):
        load_scene(scene([{"mode": "region", "x": [0.4, 0.6], "mass_rate": 0.1}], mask=mask))
    for key in ("mode", "x", "mass_rate"):
        inlet = {"mode": "pour", "x": [0.4, 0.6], "mass_rate": 0.1}
        inlet.pop(key)
        with pytest.raises(SceneError, match=f"missing required key '{key}'"):
            load_scene(scene([inlet]))


def scene_3d(inlet, nz=12, **sections):
    """scene() with a z axis of nz cells: 20 x 16 x nz."""
    data = scene(inlet, **sections)
    data["domain"]["shape"] = [20, 16, nz]
    return data


def test_in_3d_each_mode_puts_grains_in_its_box_along_z_too():
    """3-D: a region fills only the cells of its (x, y, z) box; a pour
    enters the top open cell of each of its (z, x) columns (a roof over
    some of them); a charge spreads round: about (centre, centre_z), with
    the same standard deviation along z as along x in cells.  Every
    delivered grain is in the domain."""
    mask = [{"kind": "box", "x": [0.5, 0.6], "y": [0.8, 1.0], "z": [0.0, 0.5]}]   # roofs x 10-11, z 0-5 from row 13
    data = scene_3d([{"mode": "region", "x": [0.1, 0.3], "y": [0.0, 0.25], "z": [0.5, 0.75], "mass_rate": 0.2},
                     {"mode": "pour", "x": [0.45, 0.6], "z": [0.25, 0.75], "mass_rate": 0.05}], mask=mask)
    sim = Simulation(data, comm=MPI.COMM_SELF)
    sim.step(5)
    counts = (sim.gather(root=0) != 0).sum(axis=-1)                 # (nz, ny, nx)
    inlet = sim.mechanisms["inlet"]
    assert counts.sum() == inlet.delivered().sum() == sim.total_grains() and inlet.delivered().min() > 0
    region = counts[:, :, :9]
    zs, ys, xs = np.nonzero(region)
    assert set(zs) <= set(range(6, 9)) and set(ys) <= set(range(0, 4)) and set(xs) <= set(range(2, 6))
    assert len(set(zs)) == 3                                         # spread over the box's z range
    poured = counts[:, :, 9:]
    zs, ys, xs = np.nonzero(poured)
    roofed = lambda z, x: x + 9 in (10, 11) and z < 6
    assert set(zs) <= set(range(3, 9)) and set(xs + 9) <= {9, 10, 11}
    assert all(y == (12 if roofed(z, x) else 15) for z, y, x in zip(zs, ys, xs))
    assert any(roofed(z, x) for z, x in zip(zs, xs)) and not all(roofed(z, x) for z, x in zip(zs, xs))


def test_in_3d_a_charge_spreads_round_about_its_centre():
    """A charge over the whole top of a 40 x 8 x 40 box (width 0.1: 4 cells
    along x and along z), centre 0.5 and centre_z 0.3, void migration off:
    the landed grains' mean column lies within 4 standard errors of (20,
    12) cells along each axis, and their standard deviations along x and
    z within 10 % of 4 cells each (thousands of grains: a standard error
    of the standard deviation about 1.5 %; the cells' discreteness adds
    1/12 of a cell squared)."""
    data = scene([{"mode": "charge", "x": [0.0, 1.0], "centre": 0.5, "centre_z": 0.3, "width": 0.1,
                   "mass_rate": 1.0}], domain={"shape": [40, 8, 40], "M": 20})
    sim = Simulation(data, comm=MPI.COMM_SELF)
    sim.step(60)
    counts = (sim.gather(root=0) != 0).sum(axis=(1, 3)).astype(np.float64)   # (nz, nx)
    n = counts.sum()
    assert n == sim.mechanisms["inlet"].delivered()[0] > 2000
    x = np.arange(40) + 0.5                                           # cell centres, along x or z
    for along, centre, weights in (("x", 20.0, counts.sum(axis=0)), ("z", 12.0, counts.sum(axis=1))):
        mean = (weights * x).sum() / n
        sd = math.sqrt((weights * (x - mean) ** 2).sum() / n)
        assert abs(mean - centre) < 4 * sd / math.sqrt(n), (along, mean)
        assert abs(math.sqrt(sd ** 2 - 1 / 12) - 4.0) < 0.4, (along, sd)


def test_3d_inlet_keys_on_a_2d_scene_or_outside_their_box_are_errors():
    for change, words in (({"z": [0.2, 0.4]}, "z = [0.2, 0.4]: a 2-D domain has no z axis"),
                          ({"mode": "charge", "width": 0.1, "centre_z": 0.5}, "centre_z = 0.5: a 2-D domain")):
        inlet = dict({"mode": "pour", "x": [0.4, 0.6], "mass_rate": 0.1}, **change)
        with pytest.raises(SceneError, match=re.escape(words)):
            load_scene(scene([inlet]))
    for change, words in (({"centre_z": 0.5}, "centre_z is only used with mode = \"charge\""),
                          ({"mode": "charge", "width": 0.1, "z": [0.0, 0.4], "centre_z": 0.5},
                           "centre_z = 0.5: must lie in z = [0.0, 0.4]"),
                          ({"z": [0.5, 0.52]}, "z = [0.5, 0.52] contains no cell centre")):
        inlet = dict({"mode": "pour", "x": [0.4, 0.6], "mass_rate": 0.1}, **change)
        with pytest.raises(SceneError, match=re.escape(words)):
            load_scene(scene_3d([inlet]))
