"""Numerical extremes stay finite and valid: M = 1 and M = 10 000, a size
ratio of 100, a layer of one size, zero shear, probabilities at the P_stab
bound.  After every step: no NaN, no negative or impossible size, every
probability the grain rules use within [0, P_stab]; a time step that would
need P > 1 is an error, not a clip."""
import numpy as np
import pytest

from hgd_mpi import SceneError, Simulation, load_scene, sizes_from_codes
from hgd_mpi.mechanisms import grain_pairs

ALL = {
    "kinematics": {"profile": "bagnold", "shear_rate": 20.0},
    "segregation": {"S": 0.002},
    "mixing": {"model": "shear_inertial", "c": 0.5},
    "crushing": {"stress": "lithostatic", "sigma_ref": 300.0, "strain_hazard": 0.1},
}


def scene(shape, M, grains, physics=None, **sections):
    s = {"domain": {"shape": shape, "M": M}, "grains": grains,
         "physics": dict({"nu_cs": 0.8, "P_stab": 1.0}, **(physics or {})),
         "initial": {"kind": "layers", "layers": [{"y": [0.0, 0.5], "nu": 0.95}, {"y": [0.5, 1.0], "nu": 0.6}]}}
    s.update(sections)
    return s


BI100 = {"distribution": "bidisperse", "sizes": [1e-4, 1e-2]}
CASES = {
    "M = 1": scene([12, 9], 1, BI100, **ALL),
    # Crushing makes grains below s_min here too: at P_stab = 1 a fine that
    # faces a void would need P > 1 (an error, test_fines_that_need_...), so
    # half the bound, as for "one size".
    "M = 10000": scene([5], 10000, {"distribution": "uniform", "s_min": 1e-3, "s_max": 3e-3},
                       physics={"P_stab": 0.5}, **ALL),
    "size ratio 100": scene([10, 12], 40, BI100, **ALL),
    # Crushing makes fines from a single size, whose rise rate (s_h/s)^e
    # exceeds the bound dt was chosen for: half the bound leaves room.
    "one size": scene([8, 10], 30, {"size": 1e-3}, physics={"P_stab": 0.5}, **ALL),
    "zero shear": scene([20], 40, BI100, kinematics={"profile": "constant", "shear_rate": 0.0},
                        segregation={}, mixing={"model": "shear"}),
}


def grain_pair_max_probability(sim):
    """Largest P_seg + P_mix over the grain pairs of the current state."""
    if not (sim.scene.runs("segregation") or sim.scene.runs("mixing")):
        return 0.0
    seg, mix, power = grain_pairs.coefficients(sim)
    s = sizes_from_codes(sim.gather())[0]           # (ny, nx, M)
    best = 0.0
    for j in range(s.shape[0] - 1):
        a, b = s[j], s[j + 1]
        both = (a > 0) & (b > 0)
        if not both.any():
            continue
        for x in range(s.shape[1]):
            grains = np.concatenate([a[x][a[x] > 0], b[x][b[x] > 0]])
            mean = grains.mean()
            pair = both[x]
            p = mix[j] * mean ** power + seg[j] * np.clip(a[x][pair] - b[x][pair], 0, None) / mean
            if p.size:
                best = max(best, float(p.max()))
    return best


@pytest.mark.parametrize("name", list(CASES))
def test_extremes_stay_finite_and_valid(name):
    sim = Simulation(CASES[name])
    sc = sim.scene
    solid = sim.total_grains()
    lo, hi = sc.s_min, sc.s_max
    for _ in range(25):
        p = grain_pair_max_probability(sim)
        assert 0.0 <= p <= sc.data["physics"]["P_stab"] * (1 + 1e-9)
        assert sc.data["physics"]["P_stab"] <= 1.0
        sim.step(2)
        lattice = sim.gather()
        s = sizes_from_codes(lattice)
        assert np.all(np.isfinite(s)) and np.all(s >= 0)
        grains = s[s > 0]
        # Motion and mixing keep sizes; crushing only shrinks them.
        assert grains.max() <= hi * (1 + 1e-9)
        assert grains.min() >= sc.data["crushing"]["min_size"] * (1 - 1e-3) if sc.runs("crushing") else grains.min() >= lo * (1 - 1e-9)
        assert sim.total_grains() == solid
        f = sim.fields()
        assert np.all(np.isfinite(f["nu"])) and np.all((f["nu"] >= 0) & (f["nu"] <= 1))
        occupied = f["nu"] > 0
        assert np.all(np.isfinite(f["mean_size"][occupied]))
    if sc.runs("crushing"):
        assert sim.broken() >= 0


def test_fines_that_need_P_above_1_stop_the_run():
    """The same single-size scene at the bound: crushing's fines would need
    P > 1, which is an error naming the cure, never a clip."""
    from hgd_mpi.simulation import ProbabilityError
    sim = Simulation(scene([8, 10], 30, {"size": 1e-3}, **ALL))
    with pytest.raises(ProbabilityError, match=r"probability .* > 1.*P_stab"):
        sim.step(50)


@pytest.mark.parametrize("name", list(CASES))
def test_the_binding_bound_is_exactly_P_stab(name):
    sc = load_scene(CASES[name])
    void = sc.max_p_up + 2 * sc.max_p_lat
    grain = sc.max_p_seg + sc.max_p_mix
    assert max(void, grain) == pytest.approx(sc.data["physics"]["P_stab"], rel=1e-12)
    assert void <= 1.0 + 1e-12 and grain <= 1.0 + 1e-12


@pytest.mark.parametrize("mechanisms", [
    {"segregation": {"S": 0.01}}, {"mixing": {"model": "constant", "D": 1.0}}])
def test_grain_rules_needing_p_above_one_are_an_error(mechanisms):
    data = {"domain": {"shape": [10], "M": 10}, "physics": {"void_migration": False, "dt": 1.0},
            "grains": BI100, "kinematics": {"profile": "constant", "shear_rate": 10.0}}
    data.update(mechanisms)
    with pytest.raises(SceneError, match=r"P_seg \+ P_mix.*> 1|> 1.*P_seg \+ P_mix"):
        load_scene(data)


def test_segregation_without_shear_is_an_error():
    with pytest.raises(SceneError, match="needs a shear rate"):
        load_scene({"domain": {"shape": [10]}, "segregation": {}})
