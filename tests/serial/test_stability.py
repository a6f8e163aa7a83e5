"""Stability models ([physics] stability, docs/model.md "Stability
models"): with "surface" (the default) grains inside the bulk move
sideways freely, so

(b) a steady plume of voids rising above a point source spreads as
    sigma^2 = 2 alpha s y (the continuum limit), within 10 %, for two M at
    nu_cs = 1 and three M at nu_cs = 0.5;
(c) a silo filled at nu_cs drains at a constant rate while it is deep
    (W over the quarters of the deep period within 5 % of their mean) and
    its flowing zone widens upwards.

"gradient" (the gate at every pair) fails both, as the issue describes:
its plume does not spread and its silo drains through a rat-hole.
(a), the angle of repose, is tests/serial/test_physics.py."""
import numpy as np
import pytest

from hgd_mpi import Simulation

# Plume: a full bed at nu = nu_cs = 1 (voids interact only by exclusion)
# with a one-cell outlet at the bottom centre.  B = alpha s / dx = 1 cell:
# at the top of the fit range sigma is about 10 cells, a fifth of the
# distance to the side walls, so walls do not fold the tails back.
PLUME_NX, PLUME_NY, PLUME_DX = 64, 64, 0.004
PLUME_FIT = (8, 45)          # rows fitted: above the source's floor rows, below the voids gathering on top


def plume_variance_slope(M, stability, seeds=(8,), samples=120, every=25, nu_cs=1.0):
    """d sigma^2 / dy (cells) of the time-mean void fraction above the
    source (summed over runs with `seeds`), fitted over PLUME_FIT, and the
    expected 2 alpha s / dx.  The voids gather on top at about 0.1 rows a
    hundred steps: `samples` x `every` steps keep them above the fit range.
    A bed filled at nu_cs < 1: the voids that move are the deficit nu_cs - nu."""
    alpha, s = 4.0, 1e-3
    voids = np.zeros((PLUME_NY, PLUME_NX))
    for seed in seeds:
        sim = Simulation({"domain": {"shape": [PLUME_NX, PLUME_NY], "M": M, "cell_size": PLUME_DX},
                          "physics": {"nu_cs": nu_cs, "repose_angle": 30.0, "alpha": alpha, "stability": stability},
                          "grains": {"size": s}, "initial": {"kind": "filled", "nu": nu_cs},
                          "outlet": {"x": [32 / PLUME_NX, 33 / PLUME_NX], "y": [0.0, 1 / PLUME_NY]},
                          "run": {"seed": seed}})
        r_up = sim.scene.u * sim.scene.dt / PLUME_DX          # the voids' rise, cells per step
        sim.step(int(55 / r_up))                              # the plume's front passes row 55
        for _ in range(samples):
            sim.step(every)
            voids += np.clip(nu_cs - sim.fields()["nu"][0], 0.0, None)
    x = np.arange(PLUME_NX) + 0.5
    rows = np.arange(*PLUME_FIT)
    var = []
    for j in rows:
        w = voids[j] / voids[j].sum()
        var.append((w * (x - (w * x).sum()) ** 2).sum())
    slope = np.polyfit(rows + 0.5, var, 1)[0]
    return slope, 2 * alpha * s / PLUME_DX


@pytest.mark.parametrize("M", [8, 32])
def test_a_plume_of_voids_spreads_as_2_alpha_s_y_whatever_M(M):
    # The same number of k-layers (independent plumes) at both M: four runs
    # at M = 8, one at M = 32.  Measured slope / (2 alpha s): single runs
    # 0.99, 1.08 (M = 8, seeds 8, 9), 1.03, 1.01 (M = 32); the test's
    # figures are in docs/model.md, "Stability models".
    slope, expected = plume_variance_slope(M, "surface", seeds=(8, 9, 10, 11) if M == 8 else (8,))
    assert slope == pytest.approx(expected, rel=0.10), (slope, expected)


@pytest.mark.parametrize("M", [8, 32, 100])
def test_in_a_bed_at_nu_cs_below_1_the_deficit_spreads_as_2_alpha_s_y_whatever_M(M):
    # At nu_cs = 0.5 a cell at the cap holds M/2 voids; only the deficit below
    # the cap moves, each at a lone void's rates (docs/model.md "Stability
    # models", "Mobile voids").  Measured slope / (2 alpha s): 1.009 (M = 8,
    # seeds 8-11), 0.955 and 1.029 (M = 32, seeds 8, 9), 1.016 and 1.013
    # (M = 100, seeds 8, 9); without the mobile-void rule 0.97 at M = 8 and
    # 1.17 at M = 32.  10 %: the spread of single runs is about 4 %.
    slope, expected = plume_variance_slope(M, "surface", seeds=(8, 9, 10, 11) if M == 8 else (8,), nu_cs=0.5)
    assert slope == pytest.approx(expected, rel=0.10), (slope, expected)


def test_with_the_gradient_gate_a_plume_does_not_spread():
    # A void beside a full column differs from it by one grain, far below
    # the threshold cap tan(phi): measured slope 0.023 for 2.
    slope, expected = plume_variance_slope(8, "gradient", samples=40)
    assert slope < 0.1 * expected, slope


# Silo: 30 x 120, M = 30, filled at nu_cs = 0.5, a central outlet of 6 cells.
SILO_NX, SILO_NY, SILO_M = 30, 120, 30


def silo(stability, every=50, seed=3):
    """(W of the four quarters of the deep period, grains per step; the
    lateral sd of the time-mean deficit nu_cs - nu at heights of 1/2, 1
    and 3/2 widths)."""
    sim = Simulation({"domain": {"shape": [SILO_NX, SILO_NY], "M": SILO_M, "cell_size": 0.01},
                      "physics": {"nu_cs": 0.5, "repose_angle": 30.0, "alpha": 4.0, "stability": stability},
                      "grains": {"size": 1e-3}, "initial": {"kind": "filled", "nu": 0.5},
                      "outlet": {"x": [0.4, 0.6], "y": [0.0, 0.005]}, "run": {"seed": seed}})
    cap = sim.mechanisms["void_migration"].cap
    outflow, deficit = [0], np.zeros((SILO_NY, SILO_NX))
    while sim.total_grains() / (SILO_NX * cap) > 2 * SILO_NX:        # the fill height, cells
        sim.step(every)
        outflow.append(sim.outflow())
        deficit += np.clip(0.5 - sim.fields()["nu"][0], 0.0, None)
    q = (len(outflow) - 2) // 4                 # whole intervals per quarter, all in the deep period
    W = [(outflow[(i + 1) * q] - outflow[i * q]) / (q * every) for i in range(4)]
    x = np.arange(SILO_NX) + 0.5
    widths = []
    for frac in (0.5, 1.0, 1.5):
        row = deficit[int(frac * SILO_NX)]
        row = row / row.sum()
        widths.append(float(np.sqrt((row * (x - (row * x).sum()) ** 2).sum())))
    return np.array(W), widths


def test_a_silo_drains_at_a_steady_rate_through_a_widening_flowing_zone():
    W, widths = silo("surface")
    # Measured (seeds 3, 4, 5): largest difference from the mean 1.9 %, 0.6 %, 2.2 %
    # (the gradient gate: 100 %).
    assert np.max(np.abs(W / W.mean() - 1)) <= 0.05, W
    # The flowing zone widens upwards (measured 3.8, 5.2, 6.3 cells at seed 3), and
    # wider than the outlet's own sd (6 cells: 1.7) well above it.
    assert widths[0] < widths[1] < widths[2], widths
    assert widths[2] > 2 * 6 / np.sqrt(12), widths


def test_with_the_gradient_gate_a_silo_drains_through_a_rat_hole():
    W, widths = silo("gradient", every=100)
    # The rat-hole empties, then the rate falls (measured: 100 % off the mean); the
    # zone stays as wide as the outlet (sd 2.0, 2.2, 2.5 cells).
    assert np.max(np.abs(W / W.mean() - 1)) > 0.25, W
    assert widths[2] < 1.5 * 6 / np.sqrt(12) + 0.5, widths
