"""Continuation along the flow: a retargeted NLP is the NLP built for the new flow (parameters
and the flow-dependent bound), and a continued point reaches the optimum of a cold start."""

from __future__ import annotations

import numpy as np
import pytest

from fcopt.design.collocation import CollocationSettings, MeasuringTimeOCP
from fcopt.design.continuation import FlowChain, WarmStart, at_flow
from fcopt.errors import OptionError
from fcopt.problem import with_values


def _valve_bound(mt: MeasuringTimeOCP) -> np.ndarray:
    nlp = mt.nlp
    g = nlp.grid.phases[mt.ocp.phase_index("measure")]
    j = [s.name for s in mt.ocp.states].index("valve")
    return nlp._ubx[g.offset_x + j + nlp.n_x * np.arange(g.n_nodes)]   # the bounds the solver gets


def test_a_retargeted_nlp_has_the_parameters_and_bounds_of_a_fresh_build(problem_116):
    """Built at 100 m3/h and retargeted to 140 m3/h, against a build at 140 m3/h on the same mesh:
    the rig's parameter vector and the valve-shut bound agree to rounding (the bound scales with
    the flow at the same inlet state: 1e-12 relative)."""
    settings = CollocationSettings()
    chain = MeasuringTimeOCP(at_flow(problem_116, 100.0), settings)
    before = _valve_bound(chain).copy()
    target = at_flow(problem_116, 140.0)
    chain.retarget(target)
    fresh = MeasuringTimeOCP(target, settings, meshes=chain.meshes)
    np.testing.assert_allclose(chain.p, fresh.p, rtol=1e-12)
    np.testing.assert_allclose(_valve_bound(chain), _valve_bound(fresh), rtol=1e-12)
    assert np.all(_valve_bound(chain) > before)          # a higher flow tolerates a wider-open plate
    with pytest.raises(OptionError, match="more than the flow"):
        chain.retarget(with_values(target, {"piston.mass_kg": 31.0}))


def test_the_scaled_neighbour_profile_is_the_warm_start(problem_116):
    warm = WarmStart(100.0, (0.0, 1.0, 8.0), (1.5, 2.0, 2.0), 1.7)
    sched = warm.schedule(at_flow(problem_116, 120.0))
    np.testing.assert_allclose(sched.voltages_v, [1.8, 2.4, 2.4], rtol=1e-12)
    assert WarmStart.from_series(warm.to_series()) == warm
    # the neighbour's valve reopenings travel with it; a store written before they did reads 0
    chatter = WarmStart(100.0, (0.0, 1.0, 8.0), (1.5, 2.0, 2.0), 1.7, reopenings=3)
    assert WarmStart.from_series(chatter.to_series()) == chatter
    old = {**warm.to_series(), "warm_scalars": np.asarray([100.0, 1.7])}
    assert WarmStart.from_series(old) == warm


def test_continued_and_cold_starts_reach_the_same_optimum(problem_116):
    """A chain built at 108 m3/h: 116 m3/h solved from the 108 m3/h optimum and cold (from the
    simulated start-ups) on the same NLP. Both converge to IPOPT's tol 1e-6 on one problem; the
    measuring times (predicted and verified by simulation) agree within 1e-4 s."""
    chain = FlowChain(at_flow(problem_116, 108.0))
    first = chain.point(at_flow(problem_116, 108.0))
    assert first.status == "ok" and first.start == "cold"
    target = at_flow(problem_116, 116.0)
    continued = chain.point(target, first.warm)
    cold = chain.point(target)
    assert continued.start == "continued" and cold.start == "cold"
    assert continued.status == cold.status == "ok"
    assert abs(continued.predicted_measuring_time_s - cold.predicted_measuring_time_s) < 1e-4
    assert abs(continued.measuring_time_s - cold.measuring_time_s) < 1e-4
    # the optimum beats the best constant voltage and stays within the kinematic bound
    assert cold.best_constant.measuring_time_s < cold.measuring_time_s <= cold.bound.bound_s


def test_an_optimiser_failure_where_a_constant_voltage_holds_a_window_is_not_infeasible(problem_116, monkeypatch):
    """If every start fails and the cold session raises InfeasibleError while the best constant
    voltage holds a window, the point is "failed" (the constant voltage is a feasible profile)."""
    from fcopt.errors import InfeasibleError

    chain = FlowChain(at_flow(problem_116, 116.0))
    monkeypatch.setattr(chain, "_cold_guess", lambda best_u: None)

    def refuse(*args, **kwargs):
        raise InfeasibleError("prototype-116: infeasible: (test)")

    monkeypatch.setattr(chain, "_session", refuse)
    out = chain.point(at_flow(problem_116, 116.0))
    assert out.best_constant.measuring_time_s > 2.0
    assert out.status == "failed" and "not infeasible" in out.message and out.measuring_time_s == 0.0

