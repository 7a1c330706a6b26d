"""The robust design where the start-ups reopen the check valve (natural gas at 20 bar with the
50-bar rig): a clear outcome where the scenario set cannot be made, and the multi-scenario
problem with one phase per valve event against the nominal problem with reopenings."""

from __future__ import annotations

from pathlib import Path

import pytest

from fcopt.design.collocation import CollocationSettings
from fcopt.design.robust import choose_scenarios
from fcopt.design.runs import RigSimulations
from fcopt.errors import InfeasibleError
from fcopt.problem import load_problem, with_values
from fcopt.simulate import ConstantVoltage, SimulationOptions

PROBLEMS = Path(__file__).resolve().parents[1] / "problems"
#: The best constant voltage of this point on the optimisation grid: every start-up reopens the
#: valve (tests/test_design_session.py).
U_START_V = 1.537


@pytest.fixture(scope="module")
def ng_20bar():
    """The natural-gas rig at 20 bar and 80 m3/h: its rest dp (65 Pa) is 5 Pa above close_dp."""
    prob = load_problem(PROBLEMS / "natural-gas-50bar.toml")
    return with_values(prob, {"gas.inlet_pressure_pa": 2.0e6, "flow.flow_m3_per_h": 80.0,
                              "simulation.duration_s": 11.0}, origin="test")


@pytest.fixture(scope="module")
def runs(ng_20bar):
    s = CollocationSettings()
    return RigSimulations(ng_20bar, cells_per_volume=s.cells_per_volume, cells_pipe=s.cells_pipe,
                          options=SimulationOptions.from_problem(ng_20bar))


def test_a_scenario_without_a_steady_start_is_named_by_the_screening(ng_20bar):
    """close_dp at +2u (60 + 2 x 10 Pa) lies above the held piston's dp (65 Pa): that rig has
    no steady start (the valve would chatter at rest). The screening says which rig and what
    to lower, as one InfeasibleError (exit code 3), instead of the initial state's bare message
    about a close_dp the problem file does not have."""
    key = "check_valve.close_dp_pa"
    with pytest.raises(InfeasibleError, match=r"screening: the rig at \+2u check_valve.close_dp_pa "
                                              r"\(check_valve.close_dp_pa = 80\).*lower --spread") as err:
        choose_scenarios(ng_20bar, 2, ConstantVoltage(U_START_V), spread=2.0, keys=[key])
    assert "\n" not in str(err.value)
    # at 0.4u (64 Pa) the rig starts: the screening ranks it
    ok = choose_scenarios(ng_20bar, 2, ConstantVoltage(U_START_V), spread=0.4, keys=[key])
    assert [r["key"] for r in ok.screening] == [key]
