"""Start-ups on which the check valve reopens: the phases of the measuring-time problem follow
the simulated start-up's switching (natural gas at 20 bar with the 50-bar rig)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fcopt.design.collocation import CollocationSettings, MeasuringTimeOCP
from fcopt.design.runs import RigSimulations
from fcopt.design.session import choose_start, start_from_result, start_up_reopenings
from fcopt.simulate import ConstantVoltage

PROBLEMS = Path(__file__).resolve().parents[1] / "problems"



def _switches(result):
    tr = result.trajectory
    return tr.t_s[np.nonzero(np.diff(tr["valve_target"]) != 0)[0]]


def test_at_20_bar_the_valve_reopens_after_closing_and_the_three_phases_admit_no_start(ng_20bar, ng_20bar_runs):
    """The valve closes as the piston starts (at a few % of the gas velocity), the gas lagging
    behind the piston drives dp to open_dp and the valve reopens: a start-up of the three phases
    (valve closed from its first closing on, dp <= open_dp - valve margin) does not exist in
    simulation, at a constant voltage or at any candidate shape. The count of reopenings is the
    simulated run's (close, reopen, ..., close before the window)."""
    res = ng_20bar_runs.run(ConstantVoltage(1.537))
    sw = _switches(res)
    w = res.window
    assert w.duration_s > 1.0                                  # a valid window exists after the chatter
    before = sw[sw < w.start_s]
    k = start_up_reopenings(res)
    assert k is not None and k >= 1 and before.size == 2 * k + 1
    tr = res.trajectory
    lag = (tr.t_s > before[0]) & (tr.t_s < w.start_s)
    assert np.max(tr["dp_pa"][lag]) >= ng_20bar.check_valve.open_dp_pa - 1.0     # it reached open_dp
    v_close = float(np.interp(before[0], tr.t_s, tr["v_m_per_s"]))
    assert v_close < 0.1 * float(tr["gas_velocity_m_per_s"][0])
    # the k-phase guess: one duration per phase, summing to the window's start, then the window
    guess, window_s = start_from_result(ng_20bar_runs, res, k)
    assert len(guess.durations) == 3 + 2 * k
    assert sum(guess.durations[:-1]) == pytest.approx(w.start_s, abs=1e-9)
    assert window_s == w.duration_s
    assert start_from_result(ng_20bar_runs, res, k + 1) is None


def test_the_chosen_start_follows_the_reopenings_only_where_every_start_up_reopens(ng_20bar_runs, problem_116):
    from fcopt.design.session import candidate_guesses

    chosen = choose_start(ng_20bar_runs, candidate_guesses(ng_20bar_runs, 1.537))
    assert chosen is not None and chosen[3] >= 1
    # the prototype's start-ups keep the valve closed: the three phases, as always
    runs = RigSimulations(problem_116, cells_per_volume=2, cells_pipe=2)
    plain = choose_start(runs, candidate_guesses(runs, 1.95))
    assert plain is not None and plain[3] == 0 and len(plain[0].durations) == 3


def test_a_problem_with_reopenings_has_the_switching_phases_and_events(ng_20bar):
    mt = MeasuringTimeOCP(ng_20bar, CollocationSettings(), reopenings=2)
    names = [ph.name for ph in mt.ocp.phases]
    assert names == ["release", "closed 1", "reopened 1", "closed 2", "reopened 2", "accelerate", "measure"]
    events = [b.name for b in mt.ocp.boundary]
    assert events[:5] == ["valve closes at close_dp", "valve reopens at open_dp (1)", "valve closes at close_dp (2)",
                          "valve reopens at open_dp (2)", "valve closes at close_dp (3)"]


@pytest.mark.slow
def test_natural_gas_at_20_bar_is_optimised_and_verified(ng_20bar):
    """The three phases admit no start here (above); with the reopenings of the best simulated
    start-up the optimum converges, is verified by simulation on the problem's grid and a finer
    one (1 %), beats the best constant voltage (2.04 s) by half and stays within the kinematic
    bound."""
    from fcopt.design.continuation import FlowChain

    out = FlowChain(ng_20bar).point(ng_20bar)
    assert out.status == "ok", out.message
    assert out.solver["valve_reopenings"] >= 1 and "reopens" in out.start
    assert out.verification.verified
    assert out.measuring_time_s > 1.5 * out.best_constant.measuring_time_s
    assert out.measuring_time_s <= out.bound.bound_s
