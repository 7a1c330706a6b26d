"""Verification of the plant model: tolerance, grids, the paper's Figs. 6-8, laws, initial states, solver.

The studies' own checks carry their limits (each justified in ``VerificationPlan``); the tests
assert that the checks hold and, separately, the figures they are made of, so that a check that
passes vacuously would show here. Where a check is meant to fail (a statement of the paper that
does not hold), a test makes the physics change and asserts that it does.
"""

from __future__ import annotations

import inspect
import json
import math

import numpy as np
import pytest

from fcopt.errors import InputError
from fcopt.studies import (SimulationRunner, VerificationPlan, event_segments, flow_study, grid_study,
                           initial_state_study, law_study, pipe_grid_study, rise_time_study, run_verification,
                           series_difference, settings_study, solver_study, tolerance_study, voltage_study)
from fcopt.studies.verification import PERTURBATIONS, STUDIES, RunOutcome, planned_runs


class _Series:
    """A minimal trajectory-like for the comparison helper."""

    def __init__(self, t, **cols):
        self.t_s = np.asarray(t, dtype=float)
        self.cols = {k: np.asarray(v, dtype=float) for k, v in cols.items()}

    def __getitem__(self, name):
        return self.cols[name]


@pytest.fixture(scope="module")
def runner(problem_116, plant_116):
    """One runner for the module: the session's plant and every simulator built once."""
    return SimulationRunner(problem_116, plants=(plant_116,))


def test_series_difference_on_analytic_signals():
    """A constant offset of 0.5 on a sine: max = rms = 0.5 (to rounding, 1e-12)."""
    t = np.linspace(0.0, 2.0, 2001)
    ref = _Series(t, y=np.sin(3 * t))
    other = _Series(t, y=np.sin(3 * t) + 0.5)
    d = series_difference(ref, other, "y")
    assert d.max_abs == pytest.approx(0.5, abs=1e-12)
    assert d.rms == pytest.approx(0.5, abs=1e-12)


def test_series_difference_interpolates_and_handles_events():
    """Two ramps with a unit step at t = 1, sampled on different grids, each with t = 1 recorded
    twice (before and after the event): interpolation is exact on a ramp, and at t = 1 both use
    the value after the event, so the difference is 0 (to rounding, 1e-12). Keeping the value
    before the event on one side would give 1."""
    t_ref = np.r_[np.linspace(0, 1, 11), np.linspace(1, 2, 11)]
    y_ref = np.r_[2 * t_ref[:11], 2 * t_ref[11:] + 1.0]
    t_other = np.r_[np.linspace(0, 1, 7), np.linspace(1, 2, 5)]
    y_other = np.r_[2 * t_other[:7], 2 * t_other[7:] + 1.0]
    d = series_difference(_Series(t_ref, y=y_ref), _Series(t_other, y=y_other), "y")
    assert d.max_abs < 1e-12
    shifted = series_difference(_Series(t_ref, y=y_ref), _Series(t_other, y=y_other + 0.25), "y")
    assert shifted.max_abs == pytest.approx(0.25, abs=1e-12)


def test_event_segments_of_the_baseline(baseline_116):
    """The baseline starts with the valve open (the held piston's dp is above the closing
    pressure) and closes it once: two segments that tile the run."""
    segs = event_segments(baseline_116.trajectory)
    assert [g for _, _, g in segs] == [1.0, 0.0]
    assert segs[0][0] == 0.0 and segs[-1][1] == baseline_116.trajectory.stop_time_s
    assert segs[0][1] == segs[1][0]


def test_a_failed_run_is_an_outcome_that_says_why(problem_116, plant_116):
    """A run that cannot be made (at 40 m3/h the held piston has no steady state) is a failed
    outcome with its reason, counted for progress; asking it for a trajectory raises."""
    r = SimulationRunner(problem_116, plants=(plant_116,))
    bad = r.simulate("40 m3/h", problem_116.replace(**{"flow.flow_m3_per_h": 40.0}), voltage_v=1.25)
    ok = r.simulate("baseline", problem_116)
    assert ok.ok and ok.error == "" and ok.window.duration_s > 0
    assert not bad.ok and bad.result is None and "steady state" in bad.error
    assert r.done == 2
    with pytest.raises(Exception, match="failed"):
        _ = bad.trajectory
    failure = RunOutcome.failure("x", ValueError("no"))
    assert not failure.ok and failure.error == "ValueError: no"


def test_every_study_takes_one_signature():
    """study(problem, plan=None, runner=None) -> Study, for every study of the report."""
    for key, fn in STUDIES:
        params = list(inspect.signature(fn).parameters.values())
        assert [p.name for p in params] == ["problem", "plan", "runner"], key
        assert params[1].default is None and params[2].default is None, key


# ---- 1. tolerance --------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def tolerance(problem_116, runner):
    return tolerance_study(problem_116, VerificationPlan(rtols=(1e-5, 1e-6, 1e-9)), runner)


def test_tolerance_fixes_the_measuring_time(tolerance):
    """rtol 1e-6 vs 1e-9 (atol = 100 rtol) changes the measuring time by < 0.5 %."""
    assert tolerance.passed, [c.statement for c in tolerance.checks]
    t6 = tolerance.run("rtol 1e-06").measuring_time_s
    t9 = tolerance.run("rtol 1e-09").measuring_time_s
    assert abs(t6 - t9) / t9 < 0.005
    assert 2.3 < t9 < 2.7            # about the paper's 2.5 s baseline band (Fig. 14): not a vacuous 0 = 0


def test_tolerance_series_converge(tolerance):
    """Tighter tolerance, closer dp and v series to the reference: the sequence converges."""
    r5, r6 = tolerance.run("rtol 1e-05"), tolerance.run("rtol 1e-06")
    assert r6.rms_ddp_pa < r5.rms_ddp_pa
    assert r6.max_dv_m_per_s < r5.max_dv_m_per_s
    assert r6.n_steps > r5.n_steps


# ---- 2. grids ------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def grid(problem_116, runner):
    # the default plan: 4, 8, 16, 32 cells at rtol 1e-8 (~2 s in all: the 32-cell run is 0.5 s)
    return grid_study(problem_116, None, runner)


def test_grid_8_cells_within_3_percent_of_32(grid):
    """The criterion on the measuring time; 32 cells is the reference."""
    assert grid.reference == "32 cells"
    assert grid.passed, [c.statement for c in grid.checks if not c.passed]
    assert abs(grid.run("8 cells").measuring_time_change) < 0.03


def test_grid_dp_and_v_series_converge(grid):
    """The rms differences of dp and v to 32 cells fall with each refinement 4 -> 8 -> 16."""
    for attr in ("rms_ddp_pa", "rms_dv_m_per_s"):
        errs = [getattr(grid.run(f"{n} cells"), attr) for n in (4, 8, 16)]
        assert errs[0] > errs[1] > errs[2] > 0, (attr, errs)


def test_grid_transient_check_tests_the_gas_columns(grid):
    """Over the start-up transient (0.6-1.3 s: the valve closes, the piston is accelerated) dp on
    8 cells is within 2 Pa of 32 cells, and the difference falls with refinement: the check
    measures discretisation error, not noise. The transient is where the columns matter: there the
    largest dp difference of 4 cells exceeds its rms over the whole run."""
    check = next(c for c in grid.checks if c.name == "grid: dp transient on 8 cells")
    assert check.passed and check.value == grid.run("8 cells").max_ddp_transient_pa
    errs = [grid.run(f"{n} cells").max_ddp_transient_pa for n in (4, 8, 16)]
    assert errs[0] > errs[1] > errs[2] > 0, errs
    assert grid.run("4 cells").max_ddp_transient_pa > grid.run("4 cells").rms_ddp_pa


def test_grid_transient_check_can_fail(problem_116, runner):
    """The same check held to a limit below the 8-cell error (a tenth of it) fails and names it."""
    plan = VerificationPlan(cells_per_volume=(4, 8, 16), transient_dp_limit_pa=0.01)
    study = grid_study(problem_116, plan, runner)
    check = next(c for c in study.checks if c.name == "grid: dp transient on 8 cells")
    assert not check.passed and check.value > 0.01


def test_pipe_grid_converges(problem_116, runner):
    """Pipe cells 2/4/8 against 16: 4 cells within 3 %, series converging."""
    study = pipe_grid_study(problem_116, None, runner)
    assert study.passed, [c.statement for c in study.checks if not c.passed]
    errs = [study.run(f"{n} cells").rms_ddp_pa for n in (2, 4, 8)]
    assert errs[0] > errs[1] > errs[2] > 0


def test_output_steps_agree_on_16_cells(problem_116, runner):
    """The problem's tolerance on 16 cells: output steps 0.5 .. 10 ms agree within 0.5 %."""
    study = settings_study(problem_116, VerificationPlan(settings_cells=(16,), settings_high_order_cells=()), runner)
    assert study.passed, [c.statement for c in study.checks]
    assert len(study.runs) == 4 and not any(r.error for r in study.runs)


@pytest.mark.slow
def test_high_bdf_order_rings_on_the_acoustic_modes(problem_116, runner):
    """Why max_order = 2: BDF order 5 (CVODES' default) on 8 cells leaves dp ringing by more than
    the 50 Pa band, so the measuring time collapses; order 2 agrees with scipy's Radau."""
    study = settings_study(problem_116, VerificationPlan(settings_cells=(8,), settings_output_steps_s=(),
                                                         settings_high_order_cells=(8,)), runner)
    high = study.run("8 cells, BDF order 5")
    assert high.max_ddp_pa > 50.0
    assert high.measuring_time_s < 0.5 * study.run("8 cells, problem's settings").measuring_time_s


# ---- 3. the paper's parameter studies -------------------------------------------------------------

@pytest.fixture(scope="module")
def voltage(problem_116, runner):
    return voltage_study(problem_116, None, runner)


def test_fig6_the_same_start_up_at_every_voltage(voltage, problem_116):
    """Fig. 6, 'the acceleration of the piston is the same': the time to half the gas velocity
    agrees within 2 % over 1.5 .. 2.5 V, and it is reached while the inverter's limit binds (the
    thrust there is the limit at every voltage, so the start-up cannot depend on U)."""
    assert [r.value for r in voltage.runs] == [1.5, 1.75, 1.95, 2.25, 2.5]
    check = next(c for c in voltage.checks if c.name == "voltage: the same start-up")
    assert check.passed, check.statement
    starts = [r.start_up_time_s for r in voltage.runs]
    assert (max(starts) - min(starts)) / min(starts) < 0.02
    f_max = problem_116.motor.max_force_n
    for o, t_up in zip(voltage.outcomes, starts, strict=True):
        tr = o.trajectory
        thrust = np.interp(t_up, tr.t_s, tr["motor_force_n"])
        ramp = np.interp(t_up, tr.t_s, tr["ramp_fraction"])
        assert thrust == pytest.approx(ramp * f_max, abs=problem_116.smoothing.force_width_n), o.label
    assert all(r.thrust_limited_at_start_up for r in voltage.runs)


def test_fig6_start_up_check_fails_without_the_thrust_limit(problem_116, runner):
    """Without the inverter's limit the V/f law (I = c U) accelerates harder at a higher voltage,
    so 'the same start-up' no longer holds: the check fails, by far more than its 2 %."""
    study = voltage_study(problem_116.replace(**{"motor.max_force_n": 1e4}), None, runner)
    check = next(c for c in study.checks if c.name == "voltage: the same start-up")
    assert not check.passed and check.value > 0.05
    starts = [r.start_up_time_s for r in study.runs]
    assert starts == sorted(starts, reverse=True)      # higher voltage, earlier start-up


def test_fig6_peak_and_end_velocity_rise_with_voltage(voltage, problem_116):
    """Fig. 6, 'higher control voltages have a greater maximum peak velocity as well as end
    velocity': each step raises the peak velocity by > 5 mm/s; the end velocity rises by > 5 mm/s
    per step wherever eq. 16 sets the end thrust. Where the run ends at the inverter's limit the
    thrust is the same, and so is the end velocity (within 1 mm/s): the check names those
    voltages, and the end velocity never falls."""
    assert voltage.passed, [c.statement for c in voltage.checks if not c.passed]
    runs = voltage.runs
    for a, b in zip(runs[:-1], runs[1:], strict=True):
        assert b.peak_velocity_m_per_s > a.peak_velocity_m_per_s + 0.005
        assert b.end_velocity_m_per_s > a.end_velocity_m_per_s - 0.001
        assert a.stop_reason == "end of stroke"
    law = [r for r in runs if not r.thrust_limited_at_end]
    limited = [r for r in runs if r.thrust_limited_at_end]
    assert len(law) >= 3 and list(runs[:len(law)]) == law       # the limit binds at the top, if anywhere
    for a, b in zip(law[:-1], law[1:], strict=True):
        assert b.end_velocity_m_per_s > a.end_velocity_m_per_s + 0.005
    f_max = problem_116.motor.max_force_n
    for r in limited:
        assert abs(r.end_thrust_n) >= f_max - problem_116.smoothing.force_width_n
        assert abs(r.end_velocity_m_per_s - limited[0].end_velocity_m_per_s) < 0.001
    rises = next(c for c in voltage.checks if c.name == "voltage: end velocity rises with voltage")
    assert all(r.label in rises.statement for r in limited)


def test_fig6_end_velocity_check_needs_voltages_below_the_limit(problem_116, runner):
    """With the limit at a tenth of the motor's thrust every run ends at it: the end velocity does
    not depend on the voltage, 'rises with voltage' has no voltages to hold on and fails."""
    study = voltage_study(problem_116.replace(**{"motor.max_force_n": 4.0}),
                          VerificationPlan(voltages_v=(1.95, 2.25, 2.5)), runner)
    assert all(r.thrust_limited_at_end or r.error for r in study.runs)
    rises = next(c for c in study.checks if c.name == "voltage: end velocity rises with voltage")
    assert not rises.passed and math.isnan(rises.value)


@pytest.fixture(scope="module")
def rise_time(problem_116, runner):
    return rise_time_study(problem_116, None, runner)


def test_fig7_shorter_rise_faster_start_up_same_end_velocity(rise_time, problem_116, runner):
    """Fig. 7, 'a lower rising time results in a higher acceleration ... due to the faster
    increasing current': over 0.1 .. 1.0 s the mean acceleration from release to half the gas
    velocity rises by > 2 % per shorter rise (50x its numerical spread); the end velocities agree
    within 1 mm/s (at the end of the stroke, the same position for all). The max acceleration is
    reached at the thrust limit, so it hardly depends on the rise time (within 5 %), whereas
    without the limit a shorter ramp raises it by more than half."""
    assert rise_time.passed, [c.statement for c in rise_time.checks]
    acc = [r.start_up_acceleration_m_per_s2 for r in rise_time.runs]
    assert all(a > 1.02 * b for a, b in zip(acc[:-1], acc[1:], strict=True)), acc
    ends = [r.end_velocity_m_per_s for r in rise_time.runs]
    assert max(ends) - min(ends) < 1e-3
    peak = [r.max_acceleration_m_per_s2 for r in rise_time.runs]
    assert (max(peak) - min(peak)) / max(peak) < 0.05, peak
    free = rise_time_study(problem_116.replace(**{"motor.max_force_n": 1e4}),
                           VerificationPlan(rise_times_s=(0.1, 1.0)), runner)
    fast, slow = (r.max_acceleration_m_per_s2 for r in free.runs)
    assert fast > 1.5 * slow, (fast, slow)


def test_fig7_start_up_check_fails_for_rise_times_too_close(problem_116, runner):
    """Two rise times 4 ms apart change the start-up by far less than the 2 % margin: the check
    fails rather than count numerical differences as the paper's effect."""
    study = rise_time_study(problem_116, VerificationPlan(rise_times_s=(0.26, 0.264)), runner)
    check = next(c for c in study.checks if c.name == "rise_time: shorter rise, faster start-up")
    assert not check.passed and 0.0 < check.value < 0.02


@pytest.fixture(scope="module")
def flow(problem_116, runner):
    return flow_study(problem_116, None, runner)


def test_flow_sets_the_sign_of_dp(flow):
    """Fig. 8 at 1.25 V: 55 m3/h negative, 65 m3/h near zero (the paper: 'almost zero after the
    acceleration'), 90 .. 140 m3/h positive; mean dp over 2-7 s, near zero = within 25 Pa."""
    assert flow.passed, [c.statement for c in flow.checks]
    mean = {r.value: r.mean_dp_pa for r in flow.runs}
    assert mean[55.0] < -25.0
    assert abs(mean[65.0]) < 25.0
    assert all(mean[q] > 25.0 for q in (90.0, 116.0, 140.0))
    # below the balance flow the valve stays shut; above it the valve caps dp
    assert not flow.run("65 m3/h").valve_opened and flow.run("140 m3/h").valve_opened


def test_flow_without_steady_state_fails_its_check(problem_116, runner):
    """At 40 m3/h the held piston has no steady state (the valve would chatter): the run is
    recorded with the reason and the study's check fails, it does not pass vacuously."""
    study = flow_study(problem_116, VerificationPlan(flows_m3_per_h=(40.0, 65.0, 140.0)), runner)
    assert "steady state" in study.run("40 m3/h").error
    assert not study.outcome("40 m3/h").ok
    assert not study.passed


# ---- 3b. the law sensitivities -------------------------------------------------------------------

@pytest.fixture(scope="module")
def laws(problem_116, runner):
    return law_study(problem_116, None, runner)


def test_law_study_changes_reach_the_model(laws, problem_116):
    """Every changed coefficient reaches the plant: its dp series differs from the nominal run by
    more than 1 Pa (10x the rms difference between rtol 1e-6 and 1e-10), and no run fails."""
    plan = VerificationPlan()
    assert [r.label for r in laws.runs] == ["nominal"] + [label for label, _, _ in plan.law_changes]
    assert laws.run("nominal").measuring_time_change == 0.0
    for r in laws.runs[1:]:
        assert not r.error, r.label
        assert r.max_ddp_pa > 1.0, r.label
        assert math.isfinite(r.measuring_time_change) and r.window_limited_by, r.label


def test_law_study_cable_drag_shortens_the_window(laws):
    """A heavier cable drags harder as the piston advances, so dp drifts up faster and the window
    of the baseline closes earlier; a lighter one, later."""
    nominal = laws.run("nominal")
    assert laws.run("cable mass +10 %").window_end_s < nominal.window_end_s < laws.run("cable mass -10 %").window_end_s


# ---- 4. initial states ---------------------------------------------------------------------------

def test_perturbed_starts_converge(problem_116, runner):
    """Five perturbed starts are within 2 mm/s of the steady start after 1.5 s and give its
    measuring time within 0.5 %."""
    study = initial_state_study(problem_116, None, runner)
    assert study.passed, [c.statement for c in study.checks]
    assert [r.label for r in study.runs[1:]] == list(PERTURBATIONS)
    for r in study.runs[1:]:
        assert r.max_dv_m_per_s < 2e-3
        assert r.settling_time_s < 1.5
    # the perturbations were real: the initial-velocity start is 50 mm/s away at t = 0
    ref, kicked = study.outcomes[0], study.outcome("initial velocity +0.05 m/s")
    assert series_difference(ref.trajectory, kicked.trajectory, "v_m_per_s").max_abs == pytest.approx(0.05, rel=1e-6)


# ---- 5. another integrator -----------------------------------------------------------------------

def test_scipy_radau_gives_the_same_run(problem_116, runner):
    """Radau IIA on the same right-hand side: measuring time within 0.5 %, dp within 2 Pa, v within
    1 mm/s over the run (both at rtol 1e-6; the tolerance study sees about 0.7 Pa and 0.6 mm/s
    between rtol 1e-6 and 1e-9)."""
    study = solver_study(problem_116, None, runner)
    assert study.passed, [c.statement for c in study.checks]
    radau = study.run("scipy Radau IIA")
    assert radau.max_ddp_pa < 2.0
    assert radau.max_dv_m_per_s < 1e-3


# ---- the whole verification ----------------------------------------------------------------------

def test_run_verification_reports_progress_and_writes_json(problem_116):
    """Progress counts every simulation; the summary is strict JSON; the Markdown has the tables."""
    seen = []
    report = run_verification(problem_116, studies=("voltage", "solver"),
                              progress=lambda done, total, label: seen.append((done, total, label)))
    plan = VerificationPlan.for_problem(problem_116)
    total = planned_runs(problem_116, plan, "voltage") + planned_runs(problem_116, plan, "solver")
    assert [d for d, _, _ in seen] == list(range(1, total + 1))
    assert all(t == total for _, t, _ in seen)
    assert report.passed
    data = json.loads(json.dumps(report.summary(), allow_nan=False))
    assert data["passed"] is True and set(data["studies"]) == {"voltage", "solver"}
    assert data["provenance"]["problem_sha256"] == problem_116.sha256
    md = report.markdown({"voltage": ["velocity_voltage.png"]})
    assert "## Control voltage (paper Fig. 6)" in md and "| 1.95 V |" in md
    assert "![Control voltage (paper Fig. 6)](velocity_voltage.png)" in md
    assert report.markdown(heading_level=2).startswith("## Verification")


def test_unknown_study_is_an_input_error(problem_116):
    with pytest.raises(InputError, match="unknown study 'grids'"):
        run_verification(problem_116, studies=("grids",))


def test_quick_plan_drops_the_expensive_runs(problem_116):
    full = VerificationPlan.for_problem(problem_116)
    quick = VerificationPlan.for_problem(problem_116, quick=True)
    assert 32 in full.cells_per_volume and 32 not in quick.cells_per_volume
    assert 1e-10 in full.rtols and min(quick.rtols) == 1e-9
    assert quick.settings_high_order_cells == ()
    assert math.isclose(full.flow_voltage_v, 1.25)


# ---- the optimum's verification: a grid check over its window ------------------------------------

def test_profile_verification_compares_dp_of_both_grids_over_the_window(problem_116):
    """The verification of a profile (here the baseline as a time profile) reports the largest dp
    difference between the problem grid and the finer one over the window: finite, not zero (the
    grids differ), within the 2 Pa the transient grid check allows, and inside the window."""
    from fcopt.design.verification import verify_profile
    from fcopt.simulate import VoltageProfile

    u0 = problem_116.baseline.voltage_v
    profile = VoltageProfile(by="time", knots=(0.0, problem_116.simulation.duration_s), voltages_v=(u0, u0))
    report, nominal, _ = verify_profile(problem_116, profile)
    assert report.verified, report.message
    w = nominal.window
    assert 0.0 < report.grid_dp_difference_window_pa < 2.0
    assert w.start_s <= report.grid_dp_difference_time_s <= w.end_s
