"""Pressure-dependent nu_cs ([physics] nu_cs_law = "critical_state",
docs/model.md "Pressure-dependent nu_cs"): the integer caps are the law's
nu_cs(p) rounded up to whole grains, a tall bed compacts until every cell
holds the cap of its own pressure (so the solid fraction rises with depth
as the law says), lambda = 0 gives the bits of the constant law through
the per-cell path of the kernels, and bad input is one clear error."""
import math

import numpy as np
import pytest
from mpi4py import MPI

from hgd_mpi import Simulation, load_scene
from hgd_mpi.config import SceneError
from hgd_mpi.io.checkpoint import read_checkpoint, write_checkpoint
from hgd_mpi.mechanisms.void_migration import (ATMOSPHERIC_PRESSURE, CriticalStateCaps, critical_state_nu,
                                               mean_pressure, smallest_count_at_or_above)

RHO, G, DY = 2650.0, 9.81, 0.1          # 10 cm cells: a bed of 48 rows reaches p ~ 40 kPa


def test_the_law_is_li_and_wangs_line_with_nu_cs_at_zero_pressure():
    nu_cs, lam, xi = 0.55, 0.3, 0.7
    p = np.array([0.0, 1e3, 5e4, ATMOSPHERIC_PRESSURE, 1e7])
    e = (1 / nu_cs - 1) - lam * (p / ATMOSPHERIC_PRESSURE) ** xi
    expected = np.where(e > 0, 1 / (1 + e), 1.0)
    assert np.allclose(critical_state_nu(p, nu_cs, lam, xi), expected, rtol=1e-15)
    assert critical_state_nu(0.0, nu_cs, lam, xi) == pytest.approx(nu_cs, rel=1e-15)
    # At p_a the void ratio has fallen by lambda exactly.
    assert 1 / critical_state_nu(ATMOSPHERIC_PRESSURE, nu_cs, lam, xi) - 1 == pytest.approx(1 / nu_cs - 1 - lam)
    assert critical_state_nu(1e7, nu_cs, lam, xi) == 1.0           # e <= 0: clipped to a full column
    assert np.all(np.diff(critical_state_nu(np.linspace(0, 3e5, 50), nu_cs, lam, xi)) > 0)


@pytest.mark.parametrize("nu_cs, lam, xi, M", [(0.5, 0.5, 0.7, 100), (0.55, 0.019, 0.7, 24),
                                                (0.62, 2.0, 1.0, 37), (0.3, 0.1, 0.25, 1000)])
def test_each_cap_is_the_smallest_count_at_or_above_the_laws_nu(nu_cs, lam, xi, M):
    law = CriticalStateCaps(nu_cs, lam, xi, M)
    assert law.cap_ref == smallest_count_at_or_above(nu_cs, M)
    rng = np.random.default_rng(4)
    p = np.concatenate([[0.0, -5.0], rng.uniform(0, 4 * ATMOSPHERIC_PRESSURE, 3000),
                        10 ** rng.uniform(-2, 8, 3000)])
    caps = law.of_pressure(p)
    nu = critical_state_nu(p, nu_cs, lam, xi)
    by_hand = np.array([smallest_count_at_or_above(v, M) for v in nu])
    # The table inverts the law in floating point; a value within a few
    # ulps of a grain boundary may round to either side of it.
    close = (np.abs(nu * M - np.rint(nu * M)) < 1e-9) & (p > 0) & (nu < 1.0)
    assert np.array_equal(caps[~close], by_hand[~close])
    assert close.sum() < 20 and np.all(np.abs(caps[close] - by_hand[close]) <= 1)
    assert np.all(caps[p <= 0] == law.cap_ref) and np.all(caps[nu == 1.0] == M)
    assert caps.min() == law.cap_ref and caps.max() <= M
    # Caps step up by one grain at each tabulated pressure.
    for n, p_n in zip(range(law.cap_ref, M), law.pressures):
        if math.isfinite(p_n):
            assert law.of_pressure(np.array([p_n]))[0] == n
            assert law.of_pressure(np.array([np.nextafter(p_n, np.inf)]))[0] == n + 1


def column(law, lam=0.5, xi=0.7, steps=2000):
    """A 60-row column filled to 80 % of its height at nu = nu_cs = 0.5,
    lithostatic stress, run until nothing moves."""
    sim = Simulation({"domain": {"shape": [60], "M": 100, "cell_size": DY},
                      "physics": {"nu_cs": 0.5, "nu_cs_law": law, "nu_cs_lambda": lam, "nu_cs_xi": xi},
                      "initial": {"kind": "column", "y": [0.0, 0.8], "nu": 0.5},
                      "stress": {"model": "lithostatic"}, "run": {"seed": 3}}, comm=MPI.COMM_SELF)
    sim.step(steps)
    assert sim.last_change_step < steps - 500, "the bed must come to rest"
    return sim, sim.counts[sim.decomp.owned_slices()][0, :, 0].astype(np.int64)


def test_a_tall_bed_at_rest_holds_the_laws_solid_fraction_at_every_depth():
    lam, xi = 0.5, 0.7
    sim, counts = column("critical_state", lam, xi)
    M = 100
    # The pressure of each cell by hand: the weight of the grains above its
    # centre, sigma_xx = K sigma_yy with Jaky's K = 1 - sin 30 deg.
    above = np.concatenate([np.cumsum(counts[::-1])[::-1][1:], [0]]) + counts / 2
    sigma_yy = RHO * G * DY * above / M
    p = (sigma_yy + 2 * (1 - math.sin(math.radians(30))) * sigma_yy) / 3
    expected = np.array([smallest_count_at_or_above(v, M) for v in critical_state_nu(p, 0.5, lam, xi)])
    top = np.flatnonzero(counts)[-1]
    # Every cell holds exactly its cap but those of the surface: its k-layers
    # end at different heights, and a cell below its cap is at rest when
    # the column above holds no grain on any of its void layers.
    assert np.all(counts <= expected)
    below = np.flatnonzero(counts < expected)
    assert below.min() >= top - 3, (counts, expected)
    cells = sim.owned_cells()[0, :, 0]
    for j in below:
        assert not np.any((cells[j] == 0) & np.any(cells[j + 1:] != 0, axis=0)), j
    assert counts.sum() == 48 * 50                                  # nothing lost
    # The solid fraction rises with depth, from nu_cs near the surface to
    # the law's value at the bottom's ~40 kPa (0.577: e = 1 - 0.5 (0.41)^0.7).
    nu = counts[:top - 3] / M
    assert np.all(np.diff(nu) <= 0)
    assert nu[0] == pytest.approx(critical_state_nu(p[0], 0.5, lam, xi), abs=1 / M)
    assert 0.57 <= nu[0] <= 0.59 and nu[-1] <= 0.52
    # The mechanism's cap array is that of the same law at the held field.
    vm = sim.mechanisms["void_migration"]
    f = sim.shared("stress")
    assert np.array_equal(vm.cell_caps[sim.decomp.owned_slices()][0, :, 0],
                          vm.law.of_pressure(mean_pressure(f["sigma_yy"], f["sigma_xx"]))[0, :, 0])
    # With the constant law the same bed stays at nu_cs: it has nowhere to go.
    _, constant = column("constant")
    assert np.array_equal(constant[constant > 0], np.full(48, 50))


SCENE_2D = {"domain": {"shape": [16, 20], "M": 24, "cell_size": DY},
            "physics": {"nu_cs": 0.55, "alpha": 3.0, "repose_angle": 30.0},
            "grains": {"distribution": "bidisperse", "sizes": [0.02, 0.04]},
            "initial": {"kind": "column", "x": [0.0, 0.6], "y": [0.0, 0.9], "nu": 0.75},
            "outlet": {"x": [0.7, 0.85], "y": [0.0, 0.05]},
            "stress": {"model": "propagation", "closure": "passive", "every": 3},
            "run": {"seed": 21}}


def run_2d(stability, **physics):
    scene = {k: dict(v) for k, v in SCENE_2D.items()}
    scene["physics"].update(stability=stability, **physics)
    sim = Simulation(scene, comm=MPI.COMM_SELF)
    sim.step(200)
    return sim, sim.owned_cells().copy()


@pytest.mark.parametrize("stability", ["surface", "gradient"])
def test_lambda_zero_gives_the_bits_of_the_constant_law(stability):
    # Every cell's cap is the constant one, but the kernels read them from
    # the per-cell array: vertical, gated sideways and free bulk pairs.
    _, constant = run_2d(stability)
    sim, law = run_2d(stability, nu_cs_law="critical_state", nu_cs_lambda=0.0)
    assert np.all(sim.mechanisms["void_migration"].cell_caps == sim.mechanisms["void_migration"].cap)
    assert np.array_equal(law, constant)
    # ... and a law with lambda > 0 changes them: the deep cells fill beyond nu_cs.
    sim, rising = run_2d(stability, nu_cs_law="critical_state", nu_cs_lambda=1.0)
    vm = sim.mechanisms["void_migration"]
    assert not np.array_equal(rising, constant)
    caps = vm.cell_caps[sim.decomp.owned_slices()][0]
    assert caps.max() > vm.cap
    counts = np.count_nonzero(rising, axis=-1)[0]
    assert counts.max() > vm.cap                      # some cell holds more than the constant cap allows


def test_a_run_with_the_law_restarts_exactly(tmp_path):
    # The caps come from the stress field, which a restart computes afresh:
    # at a step where the field is computed anyway ([stress] every = 3), the
    # restarted run is the continued one, bit for bit.
    sim, _ = run_2d("surface", nu_cs_law="critical_state", nu_cs_lambda=1.0)     # 200 steps
    sim.step(1)
    path = write_checkpoint(tmp_path / "ck", sim)
    sim.step(40)
    again = Simulation(sim.scene, comm=MPI.COMM_SELF)
    read_checkpoint(path, again)
    again.step(40)
    assert np.array_equal(sim.gather(), again.gather()) and sim.diagnostics() == again.diagnostics()


def test_the_law_without_a_stress_section_is_one_error_naming_the_keys():
    with pytest.raises(SceneError) as info:
        load_scene({"domain": {"shape": [10, 20]}, "physics": {"nu_cs_law": "critical_state"}})
    text = str(info.value)
    assert "[physics] nu_cs_law = \"critical_state\"" in text and "[stress]" in text


@pytest.mark.parametrize("key, value, words", [
    ("nu_cs_lambda", -0.1, "[0, 10]"),
    ("nu_cs_lambda", 11.0, "[0, 10]"),
    ("nu_cs_xi", 0.0, "(0, 1]"),
    ("nu_cs_xi", 1.5, "(0, 1]"),
    ("nu_cs_law", "log", "\"constant\", \"critical_state\""),
])
def test_bad_law_parameters_name_the_key_and_its_range(key, value, words):
    with pytest.raises(SceneError) as info:
        load_scene({"domain": {"shape": [10, 20]}, "stress": {},
                    "physics": {"nu_cs_law": "critical_state", key: value}})
    text = str(info.value)
    assert f"[physics] {key} = " in text and words in text, text
