"""Verification of the plant model: tolerance, grids, the paper's Figs. 6-8, initial states, solver.

The studies' own checks carry the limits of the issue (0.5 % for the tolerance, 3 % for the grid,
margins for the paper's inequalities; each is justified in ``VerificationPlan``); the tests assert
that the checks hold and, separately, the figures they are made of, so that a check that passes
vacuously would show here.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from fcopt.errors import InputError
from fcopt.studies import (VerificationPlan, event_segments, flow_study, grid_study, initial_state_study,
                           pipe_grid_study, rise_time_study, run_verification, series_difference, settings_study,
                           solver_study, tolerance_study, voltage_study)
from fcopt.studies.verification import PERTURBATIONS, planned_runs


class _Series:
    """A minimal trajectory-like for the comparison helper."""

    def __init__(self, t, **cols):
        self.t_s = np.asarray(t, dtype=float)
        self.cols = {k: np.asarray(v, dtype=float) for k, v in cols.items()}

    def __getitem__(self, name):
        return self.cols[name]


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
    """The baseline starts with the valve open and closes it once (DESIGN.md §6: held-piston dp
    318 Pa > close_dp 60 Pa): two segments that tile the run."""
    segs = event_segments(baseline_116.trajectory)
    assert [g for _, _, g in segs] == [1.0, 0.0]
    assert segs[0][0] == 0.0 and segs[-1][1] == baseline_116.trajectory.stop_time_s
    assert segs[0][1] == segs[1][0]


# ---- 1. tolerance --------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def tolerance(problem_116, plant_116):
    return tolerance_study(problem_116, VerificationPlan(rtols=(1e-5, 1e-6, 1e-9)), plant=plant_116)


def test_tolerance_fixes_the_measuring_time(tolerance):
    """rtol 1e-6 vs 1e-9 (atol = 100 rtol) changes the measuring time by < 0.5 % (issue)."""
    assert tolerance.passed, [c.statement for c in tolerance.checks]
    t6 = tolerance.run("rtol 1e-06").measuring_time_s
    t9 = tolerance.run("rtol 1e-09").measuring_time_s
    assert abs(t6 - t9) / t9 < 0.005
    assert 2.3 < t9 < 2.7            # the baseline's band (DESIGN.md §6), so not a vacuous 0 = 0


def test_tolerance_series_converge(tolerance):
    """Tighter tolerance, closer dp and v series to the reference: the sequence converges."""
    r5, r6 = tolerance.run("rtol 1e-05"), tolerance.run("rtol 1e-06")
    assert r6.rms_ddp_pa < r5.rms_ddp_pa
    assert r6.max_dv_m_per_s < r5.max_dv_m_per_s
    assert r6.n_steps > r5.n_steps


# ---- 2. grids ------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def grid(problem_116):
    # the default plan: 4, 8, 16, 32 cells at rtol 1e-8 (~2 s in all: the 32-cell run is 0.5 s)
    return grid_study(problem_116)


def test_grid_8_cells_within_3_percent_of_32(grid):
    """The issue's criterion on the measuring time; 32 cells is the reference."""
    assert grid.reference == "32 cells"
    assert grid.passed, [c.statement for c in grid.checks if not c.passed]
    assert abs(grid.run("8 cells").measuring_time_change) < 0.03


def test_grid_dp_and_v_series_converge(grid):
    """The rms differences of dp and v to 32 cells fall with each refinement 4 -> 8 -> 16."""
    for attr in ("rms_ddp_pa", "rms_dv_m_per_s"):
        errs = [getattr(grid.run(f"{n} cells"), attr) for n in (4, 8, 16)]
        assert errs[0] > errs[1] > errs[2] > 0, (attr, errs)


def test_pipe_grid_converges(problem_116):
    """Pipe cells 2/4/8 against 16: 4 cells within 3 %, series converging."""
    study = pipe_grid_study(problem_116)
    assert study.passed, [c.statement for c in study.checks if not c.passed]
    errs = [study.run(f"{n} cells").rms_ddp_pa for n in (2, 4, 8)]
    assert errs[0] > errs[1] > errs[2] > 0


def test_output_steps_agree_on_16_cells(problem_116):
    """The problem's tolerance on 16 cells: output steps 0.5 .. 10 ms agree within 0.5 %."""
    study = settings_study(problem_116, VerificationPlan(settings_cells=(16,), settings_high_order_cells=()))
    assert study.passed, [c.statement for c in study.checks]
    assert len(study.runs) == 4 and not any(r.error for r in study.runs)


@pytest.mark.slow
def test_high_bdf_order_rings_on_the_acoustic_modes(problem_116):
    """Why max_order = 2: BDF order 5 (CVODES' default) on 8 cells leaves dp ringing by more than
    the 50 Pa band, so the measuring time collapses; order 2 agrees with scipy's Radau."""
    study = settings_study(problem_116, VerificationPlan(settings_cells=(8,), settings_output_steps_s=(),
                                                         settings_high_order_cells=(8,)))
    high = study.run("8 cells, BDF order 5")
    assert high.max_ddp_pa > 50.0
    assert high.measuring_time_s < 0.5 * study.run("8 cells, problem's settings").measuring_time_s


# ---- 3. the paper's parameter studies -------------------------------------------------------------

@pytest.fixture(scope="module")
def voltage(problem_116, plant_116):
    return voltage_study(problem_116, plant=plant_116)


def test_higher_voltage_higher_peak_and_end_velocity(voltage):
    """Fig. 6 over 1.5 .. 2.5 V: each step raises peak and end velocity by > 5 mm/s (the margin is
    15x the largest velocity difference between rtol 1e-6 and 1e-10, 0.34 mm/s)."""
    assert [r.value for r in voltage.runs] == [1.5, 1.75, 1.95, 2.25, 2.5]
    assert voltage.passed, [c.statement for c in voltage.checks]
    for a, b in zip(voltage.runs[:-1], voltage.runs[1:]):
        assert b.peak_velocity_m_per_s > a.peak_velocity_m_per_s + 0.005
        assert b.end_velocity_m_per_s > a.end_velocity_m_per_s + 0.005
        assert a.stop_reason == "end of stroke"


def test_shorter_rise_time_higher_acceleration_same_end_velocity(problem_116, plant_116):
    """Fig. 7: 0.1 .. 1.0 s rise time; max acceleration up by > 2 % per shorter step (7x its
    numerical spread), end velocities within 1 mm/s (at the end of the stroke, the same position
    for all). On the prototype at 1.95 V the smallest gain is 24 %."""
    study = rise_time_study(problem_116, plant=plant_116)
    assert study.passed, [c.statement for c in study.checks]
    acc = [r.max_acceleration_m_per_s2 for r in study.runs]
    assert all(a > 1.02 * b for a, b in zip(acc[:-1], acc[1:])), acc
    ends = [r.end_velocity_m_per_s for r in study.runs]
    assert max(ends) - min(ends) < 1e-3


@pytest.fixture(scope="module")
def flow(problem_116, plant_116):
    return flow_study(problem_116, plant=plant_116)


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


def test_flow_without_steady_state_fails_its_check(problem_116, plant_116):
    """At 40 m3/h the held piston has no steady state (the valve would chatter): the run is
    recorded with the reason and the study's check fails, it does not pass vacuously."""
    study = flow_study(problem_116, VerificationPlan(flows_m3_per_h=(40.0, 65.0, 140.0)), plant=plant_116)
    assert "steady state" in study.run("40 m3/h").error
    assert not study.passed


# ---- 4. initial states ---------------------------------------------------------------------------

def test_perturbed_starts_converge(problem_116, plant_116):
    """Seed 000 §2.1: five perturbed starts are within 2 mm/s of the steady start after 1.5 s
    and give its measuring time within 0.5 %."""
    study = initial_state_study(problem_116, plant=plant_116)
    assert study.passed, [c.statement for c in study.checks]
    assert [r.label for r in study.runs[1:]] == list(PERTURBATIONS)
    for r in study.runs[1:]:
        assert r.max_dv_m_per_s < 2e-3
        assert r.settling_time_s < 1.5
    # the perturbations were real: the initial-velocity start is 50 mm/s away at t = 0
    ref, kicked = study.results[0], study.results[PERTURBATIONS.index("initial velocity +0.05 m/s") + 1]
    assert series_difference(ref.trajectory, kicked.trajectory, "v_m_per_s").max_abs == pytest.approx(0.05, rel=1e-6)


# ---- 5. another integrator -----------------------------------------------------------------------

def test_scipy_radau_gives_the_same_run(problem_116, plant_116):
    """Radau IIA on the same right-hand side: measuring time within 0.5 %, dp within 2 Pa, v within
    1 mm/s over the run (both at rtol 1e-6; the tolerance study sees 0.7 Pa and 0.3 mm/s between
    rtol 1e-6 and 1e-9)."""
    study = solver_study(problem_116, plant=plant_116)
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
    md = report.markdown()
    assert "## Control voltage (paper Fig. 6)" in md and "| 1.95 V |" in md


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
