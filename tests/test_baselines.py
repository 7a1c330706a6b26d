"""The best constant voltage: searched over the whole inverter range, checked against a dense scan."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fcopt.design.baselines import best_constant_voltage, usable_voltage_range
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


def test_best_constant_voltage_is_the_best_of_a_dense_scan(runs_90, best_90):
    """At 90 m3/h the old search (baseline +- 0.3 V) stopped at its lower edge; the whole range
    must be searched, and nothing in a dense scan of the same simulations may beat the result."""
    lo, hi = usable_voltage_range(runs_90.problem)
    best = best_90
    # the inverter's range within the motor law's
    assert best.search_range_v == (lo, hi)
    # dense scan: every 0.05 V over the range, every 5 mV around each voltage that measures at all
    coarse = {float(u): runs_90.measuring_time(ConstantVoltage(float(u)))
              for u in np.arange(lo, hi + 1e-9, 0.05)}
    peak = max(coarse.values())
    assert peak > 0
    scan = dict(coarse)
    for u0 in [u for u, t in coarse.items() if t > 0.1 * peak]:
        for u in np.arange(u0 - 0.05, u0 + 0.05 + 1e-9, 0.005):
            u = float(min(max(u, lo), hi))
            if u not in scan:
                scan[u] = runs_90.measuring_time(ConstantVoltage(u))
    u_scan = max(scan, key=scan.get)
    volts = np.array(sorted(scan))
    times = np.array([scan[u] for u in volts])
    # the search refines to 2 mV: near the scan's best it may lose at most 2 mV times the
    # steepest slope of T(U) next to that best
    k = int(np.argmax(times))
    slopes = np.abs(np.diff(times[max(k - 1, 0):k + 2]) / np.diff(volts[max(k - 1, 0):k + 2]))
    tolerance = 2e-3 * float(np.max(slopes))
    assert best.measuring_time_s >= scan[u_scan] - tolerance, (best, u_scan, scan[u_scan], tolerance)
    assert best.search_edge == ""
    # the reported figure is a simulation on the problem's output grid, not a scan run
    assert best.measuring_time_s == runs_90.measuring_time(ConstantVoltage(best.voltage_v))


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
