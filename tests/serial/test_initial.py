"""Initial conditions: exact solid counts, regions and size distributions."""
import numpy as np
import pytest

from hgd_mpi import Simulation, sizes_from_codes


def make(initial, grains=None, shape=(20, 10), M=200, seed=3):
    data = {"domain": {"shape": list(shape), "M": M}, "initial": initial, "run": {"seed": seed}}
    if grains:
        data["grains"] = grains
    return Simulation(data)


def test_column_has_exact_solid_fraction_inside_and_nothing_outside():
    sim = make({"kind": "column", "x": [0.0, 0.25], "y": [0.0, 0.5], "nu": 0.45})
    nu = sim.fields()["nu"][0]
    assert np.all(nu[:5, :5] == 0.45)
    assert np.all(nu[5:, :] == 0) and np.all(nu[:, 5:] == 0)


def test_layers_override_in_order():
    sim = make({"kind": "layers", "layers": [{"y": [0.0, 1.0], "nu": 0.2},
                                              {"y": [0.5, 1.0], "nu": 0.7}]})
    nu = sim.fields()["nu"][0]
    assert np.all(nu[:5] == 0.2) and np.all(nu[5:] == 0.7)


def test_bidisperse_fractions():
    # 200 columns x 200 cells x 0.5 = 20000 grains; binomial sd of the small
    # fraction 0.0035, so 0.3 +- 0.02 is > 5 sd.
    sim = make({"kind": "filled", "nu": 0.5},
               {"distribution": "bidisperse", "sizes": [1e-3, 2e-3], "fractions": [0.3, 0.7]})
    s = sizes_from_codes(sim.gather())
    s = s[s > 0]
    assert set(np.round(s * 1e3, 3)) == {1.0, 2.0}  # codes are within 0.034 %
    assert abs(np.mean(s < 1.5e-3) - 0.3) < 0.02


@pytest.mark.parametrize("grains", [
    {"distribution": "uniform", "s_min": 1e-3, "s_max": 3e-3},
    {"distribution": "powerlaw", "s_min": 1e-3, "s_max": 8e-3, "exponent": 2.5},
    {"distribution": "lognormal", "s_min": 0.2e-3, "s_max": 5e-3, "median": 1e-3, "sigma": 0.4},
])
def test_continuous_distributions_stay_in_range_and_match_their_median(grains):
    sim = make({"kind": "filled", "nu": 1.0}, grains)
    s = sizes_from_codes(sim.gather()).ravel()
    lo, hi = grains["s_min"], grains["s_max"]
    tol = 2 ** (1 / 2048)  # half a size code
    assert s.min() >= lo / tol and s.max() <= hi * tol
    med = np.median(s)
    kind = grains["distribution"]
    if kind == "uniform":
        expected = (lo + hi) / 2
    elif kind == "powerlaw":
        a = grains["exponent"]
        b = 1 - a
        expected = (0.5 * (lo ** b + hi ** b)) ** (1 / b)
    else:
        expected = grains["median"]  # truncation is nearly symmetric in ln s here
    # 40000 samples: the median's sampling error is < 1 %; allow 3 %.
    assert med == pytest.approx(expected, rel=0.03)


def test_same_seed_same_lattice_other_seed_differs():
    a = make({"kind": "filled", "nu": 0.5}, seed=1).gather()
    b = make({"kind": "filled", "nu": 0.5}, seed=1).gather()
    c = make({"kind": "filled", "nu": 0.5}, seed=2).gather()
    assert np.array_equal(a, b) and not np.array_equal(a, c)
