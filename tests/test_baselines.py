"""The best constant voltage: searched over the whole inverter range, checked against a dense scan."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fcopt.design.baselines import best_constant_voltage, reported_on, usable_voltage_range
from fcopt.design.runs import RigSimulations
from fcopt.problem import load_problem
from fcopt.simulate import ConstantVoltage

ROOT = Path(__file__).resolve().parents[1]
P116 = ROOT / "problems" / "prototype-116.toml"


@pytest.fixture(scope="module")
def runs_90():
    """The rig at 90 m3/h on the optimiser's grid (the one optimize searches on)."""
    prob = load_problem(P116, overrides=["flow.flow_m3_per_h=90"])
    return RigSimulations(prob, cells_per_volume=2, cells_pipe=2)


@pytest.fixture(scope="module")
def best_90(runs_90):
    return best_constant_voltage(runs_90)


#: How far a dense scan may beat the search. The search refines each maximum of T(U) to 2 mV,
#: the scans below sample every 2.5 mV: on flanks of up to ~20 s/V either can land the closer
#: to a kink-shaped maximum. Measured at 90 and 130 m3/h: the search 3e-4 and 1e-3 s above the
#: scan. A search that follows the lower of two maxima falls 0.017-0.036 s short (the search
#: before its fine grid was halved near the top and every maximum refined).
SCAN_ALLOWANCE_S = 2e-3


def _scan(runs, volts):
    return {float(u): runs.measuring_time(ConstantVoltage(float(u))) for u in volts}


def test_best_constant_voltage_is_the_best_of_a_dense_scan(runs_90, best_90):
    """At 90 m3/h the old search (baseline +- 0.3 V) stopped at its lower edge; the whole range
    must be searched, and nothing in a dense scan of the same simulations may beat the result.
    T(U) has two maxima there, 0.085 V apart, the higher one ~10 mV wide (narrower than the
    fine grid's step)."""
    lo, hi = usable_voltage_range(runs_90.problem)
    best = best_90
    # the inverter's range within the motor law's
    assert best.search_range_v == (lo, hi)
    # dense scan: every 0.05 V over the range, every 2.5 mV around each voltage above half the best
    coarse = _scan(runs_90, np.arange(lo, hi + 1e-9, 0.05))
    peak = max(coarse.values())
    assert peak > 0
    scan = dict(coarse)
    for u0 in [u for u, t in coarse.items() if t > 0.5 * peak]:
        volts = [float(min(max(u, lo), hi)) for u in np.arange(u0 - 0.05, u0 + 0.05 + 1e-9, 0.0025)]
        scan.update(_scan(runs_90, [u for u in volts if u not in scan]))
    u_scan = max(scan, key=scan.get)
    assert best.measuring_time_s >= scan[u_scan] - SCAN_ALLOWANCE_S, (best.voltage_v, u_scan, scan[u_scan])
    assert best.search_edge == ""
    # both maxima were refined, and the best is the higher
    assert len(best.candidates) >= 2
    assert max(c.voltage_v for c in best.candidates) - min(c.voltage_v for c in best.candidates) > 0.05
    assert best.measuring_time_s == max(c.measuring_time_s for c in best.candidates)
    # the reported figure is a simulation on the problem's output grid, not a scan run
    assert best.measuring_time_s == runs_90.measuring_time(ConstantVoltage(best.voltage_v))


def test_a_narrow_maximum_between_rising_fine_points_is_found():
    """At 130 m3/h the fine grid (20 mV) rises monotonically past the higher maximum (2.147 V)
    to the lower one (2.194 V): found only by halving the step near the top."""
    prob = load_problem(P116, overrides=["flow.flow_m3_per_h=130"])
    runs = RigSimulations(prob, cells_per_volume=2, cells_pipe=2)
    best = best_constant_voltage(runs)
    first = np.floor((best.voltage_v - 0.07) / 0.0025) * 0.0025     # a grid of its own, not the search's
    scan = _scan(runs, np.arange(first, best.voltage_v + 0.07, 0.0025))
    u_scan = max(scan, key=scan.get)
    assert best.measuring_time_s >= scan[u_scan] - SCAN_ALLOWANCE_S, (best.voltage_v, u_scan, scan[u_scan])


def test_the_reported_best_is_ranked_on_the_problem_grid(runs_90, best_90):
    """`reported_on` simulates every refined maximum on the problem's grid and keeps the best."""
    fine = RigSimulations(runs_90.problem)
    reported = reported_on(best_90, fine)
    on_fine = [fine.measuring_time(ConstantVoltage(c.voltage_v)) for c in best_90.candidates]
    assert reported.measuring_time_s == max(on_fine)
    assert reported.voltage_v == best_90.candidates[int(np.argmax(on_fine))].voltage_v


def test_a_best_value_on_the_edge_of_the_search_is_flagged(runs_90, best_90):
    """Restricted to the old window around the baseline, the search ends on its edge and says so."""
    full = best_90
    u0 = runs_90.problem.baseline.voltage_v
    lo, hi = u0 - 0.3, u0 + 0.3
    restricted = best_constant_voltage(runs_90, lower_v=lo, upper_v=hi)
    assert restricted.search_range_v == (lo, hi)
    if not lo <= full.voltage_v <= hi:
        assert restricted.search_edge == ("lower end" if full.voltage_v < lo else "upper end")
        assert restricted.measuring_time_s < full.measuring_time_s
    else:
        assert restricted.measuring_time_s == pytest.approx(full.measuring_time_s, abs=1e-3)


def test_a_maximum_by_a_jump_is_refined_on_the_problem_grid():
    """prototype-065 at 65 m3/h: T(U) rises to 1.226 V and then drops by ~0.36 s within 0.1 mV
    (the condition that ends the window changes), and the jump lies ~1 mV apart on the search's
    grid and the problem's. Ranking the search's maxima on the problem's grid alone reported
    the other maximum (1.344 V, 3.772 s); the reported best must be the problem grid's own
    maximum by the jump."""
    prob = load_problem(ROOT / "problems" / "prototype-065.toml")
    coarse = RigSimulations(prob, cells_per_volume=2, cells_pipe=2)
    fine = RigSimulations(prob)
    reported = reported_on(best_constant_voltage(coarse), fine)
    scan = _scan(fine, np.arange(1.215, 1.2351, 0.001))
    u_scan = max(scan, key=scan.get)
    assert reported.measuring_time_s >= scan[u_scan] - SCAN_ALLOWANCE_S, (reported.voltage_v, u_scan, scan[u_scan])
    assert reported.measuring_time_s == fine.measuring_time(ConstantVoltage(reported.voltage_v))
