"""The dp loop (simulate/feedback.py): open loop without gains, reproducible noise, a loop that works."""

from __future__ import annotations

import numpy as np
import pytest

from fcopt.design.runs import RigSimulations
from fcopt.simulate import ConstantVoltage
from fcopt.simulate.feedback import FeedbackGains, noise_seed, simulate_feedback

#: Coarse grid: the loop's behaviour, not the grid, is under test (and it runs in ~0.5 s).
GRID = {"cells_per_volume": 2, "cells_pipe": 2}
U = ConstantVoltage(1.936)
GAINS = FeedbackGains(2.5e-3, 5e-3)


def test_without_gains_it_is_the_open_loop(problem_116):
    """kp = ki = 0: the plant sees the feedforward voltage. The measuring time agrees to 2e-3 s:
    the window's ends fall on output samples (2 ms apart); the extra states and the noise input
    change the integrator's steps only, far below a sample."""
    open_loop = RigSimulations(problem_116, **GRID).run(U)
    closed = simulate_feedback(problem_116, U, FeedbackGains(0.0, 0.0), start_position_m=0.3, **GRID)
    assert closed.measuring_time_s == pytest.approx(open_loop.measuring_time_s, abs=2e-3)
    np.testing.assert_allclose(closed.trajectory["u_v"], U.voltage_v, atol=1e-12)


def test_noise_is_reproducible_per_seed_and_rig(problem_116):
    a = simulate_feedback(problem_116, U, GAINS, start_position_m=0.3, seed=1, **GRID)
    b = simulate_feedback(problem_116, U, GAINS, start_position_m=0.3, seed=1, **GRID)
    c = simulate_feedback(problem_116, U, GAINS, start_position_m=0.3, seed=2, **GRID)
    np.testing.assert_array_equal(a.trajectory["u_v"], b.trajectory["u_v"])
    n = min(a.trajectory.t_s.size, c.trajectory.t_s.size)
    assert np.max(np.abs(a.trajectory["u_v"][:n] - c.trajectory["u_v"][:n])) > 1e-4
    other_rig = problem_116.replace(**{"piston.mass_kg": 30.1})
    assert noise_seed(problem_116, 1) != noise_seed(other_rig, 1) != noise_seed(problem_116, 2)


def test_the_loop_corrects_and_stays_within_its_clamp(problem_116):
    """At constant voltage the window ends as the cable drag grows (dp creeps up); the loop
    holds dp near 0, so the window runs on by more than a second. The correction never
    exceeds [feedback] max_correction_v and is 0 before the start position."""
    open_loop = RigSimulations(problem_116, **GRID).run(U)
    closed = simulate_feedback(problem_116, U, GAINS, start_position_m=0.3, **GRID)
    assert closed.measuring_time_s > open_loop.measuring_time_s + 1.0
    tr = closed.trajectory
    corr = tr["u_v"] - U.voltage_v
    assert np.max(np.abs(corr)) <= problem_116.feedback.max_correction_v + 1e-9
    assert np.max(np.abs(corr[tr["s_m"] < 0.3])) < 1e-9
