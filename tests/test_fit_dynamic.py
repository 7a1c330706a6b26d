"""Tests of dynamic estimation (fcopt.fit.dynamic): run logs through the plant model.

Twin experiments: run logs simulated by fcopt.simulate (events, exact valve hysteresis, tight
tolerances) with the problem's coefficients plus noise are fitted back from perturbed start
values. The default tests use the plant with 2 cells per volume for both the logs and the
fit (the structure is a problem setting; measured: 2 cells within 0.01 s of 8 on
the baseline band), which keeps a two-run fit near 15-25 s; the 8-cell figures are in
docs/fit.md.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import scipy.stats

from fcopt.errors import DataFileError, InputError
from fcopt.fit import synthetic
from fcopt.fit.dynamic import (DEFAULT_PARAMETERS, DynamicOptions, _model_switches, _voltage_schedule,
                               fit_dynamic)
from fcopt.fit.lawfit import check_fit
from fcopt.fit.logs import read_log
from fcopt.plant import build_plant, steady_initial_state
from fcopt.problem import load_problem
from fcopt.simulate import ConstantVoltage, SimulationOptions, simulate_problem

ROOT = Path(__file__).resolve().parents[1]
PROBLEM = ROOT / "problems" / "prototype-116.toml"
NOISE = {"s_m": 1e-4, "dp_pa": 1.0, "v_m_per_s": 2e-3}

# start values 3-20 % off the truth (the problem file's values are the truth)
_TRUTH = load_problem(PROBLEM)
START = {"motor.current_per_volt_a_per_v": _TRUTH.motor.current_per_volt_a_per_v * 1.03,
         "motor.magnetizing_current_a": _TRUTH.motor.magnetizing_current_a * 1.05,
         "motor.sync_velocity_m_per_s_v": _TRUTH.motor.sync_velocity_m_per_s_v * 1.03,
         "piston.rolling_coefficient": _TRUTH.piston.rolling_coefficient * 1.2,
         "cable.mass_kg": _TRUTH.cable.mass_kg * 0.88}


@pytest.fixture(scope="module")
def coarse():
    """The prototype on 2 cells per volume, its plant, and two noisy runs at 1.95 and 2.4 V."""
    problem = load_problem(PROBLEM, overrides=["grid.cells_per_volume=2"])
    plant = build_plant(problem)
    return problem, plant


@pytest.fixture(scope="module")
def two_runs(coarse, tmp_path_factory):
    problem, plant = coarse
    folder = tmp_path_factory.mktemp("runs")
    logs = []
    for k, u in enumerate((1.95, 2.4)):
        synth = synthetic.run_log(problem, ConstantVoltage(u), output_step_s=0.02, rng=500 + k, plant=plant,
                                  name=f"run-{k + 1}")
        logs.append(read_log(synth.write(folder), "run"))
    return logs


def test_voltage_schedule_keeps_only_corners():
    t = np.linspace(0.0, 4.0, 401)
    u = np.interp(t, [0.0, 1.0, 2.5, 4.0], [2.8, 1.9, 1.9, 2.1])
    sched = _voltage_schedule(t, u)
    assert sched.knots[0] == 0.0 and sched.knots[-1] == 4.0
    assert len(sched.knots) <= 6              # the corners (and their neighbours), not 401 samples
    np.testing.assert_allclose(sched.voltage_at(t, t), u, atol=1e-12)
    assert _voltage_schedule(t, np.full(t.size, 1.95)).kind == "constant"


def test_valve_switchings_come_from_the_exact_simulation(coarse):
    problem, plant = coarse
    p = plant.parameters(problem)
    init = steady_initial_state(plant, p, s0_m=problem.cylinder.start_position_m)
    switches = _model_switches(plant, problem, ConstantVoltage(1.95), p, init, 5.0)
    assert [s.opens for s in switches] == [False]               # open at rest, closes once after release
    options = SimulationOptions.from_problem(problem, duration_s=5.0, output_step_s=0.01)
    res = simulate_problem(problem, plant=plant, options=options)
    t_event = res.trajectory.t_s[np.flatnonzero(np.diff(res.trajectory.t_s) == 0.0)[0]]
    # the same simulation as `fcopt simulate` on the same output grid: the same event
    assert switches[0].time_s == pytest.approx(t_event, abs=1e-12)
    # after the motor ramp (centred at 0.6 s, 10-90 % over 0.47-0.73 s) has brought the thrust
    # up: the valve closes once the piston runs close enough to the gas velocity
    assert problem.motor.ramp_start_s < t_event < 1.0


def test_twin_experiment_two_runs_recovers_the_truth(coarse, two_runs):
    problem, plant = coarse
    fit = fit_dynamic(problem, two_runs, DEFAULT_PARAMETERS, start=START, plant=plant)
    check_fit(fit)
    assert fit.result.success
    assert {p.name for p in fit.parameters} == set(DEFAULT_PARAMETERS)
    for p in fit.parameters:
        truth = problem.get(p.name)
        # the truth inside 3 standard errors (seeded noise), and within 1 % (a loose
        # engineering bound; measured below 0.1 %)
        assert abs(p.value - truth) <= 3.0 * p.stderr, (p.name, p.value, truth, p.stderr)
        assert abs(p.value - truth) <= 0.01 * abs(truth), p.name
        assert p.relative_stderr < 0.01, p.name
    # the noise levels are estimated from the residuals: about 290 samples per run and channel
    # give each RMS to ~3 %; 15 % is five of those
    for ch, sd in NOISE.items():
        assert fit.sigma[ch] == pytest.approx(sd, rel=0.15), ch
    assert fit.sigma_estimated and fit.timings["passes"] == 2
    # one valve closing per run, fitted near the simulated one
    for run in fit.runs:
        assert len(run.switches) == 1 and not run.switches[0].opens
        assert abs(run.switches[0].time_s - run.switches_start[0].time_s) < 0.02
        for ch in ("s_m", "dp_pa", "v_m_per_s"):
            assert run.rms[ch] == pytest.approx(NOISE[ch], rel=0.15)
            # the start values are visibly off the data, the fitted ones are not
            assert np.sqrt(np.mean((run.start[ch] - run.data[ch]) ** 2)) > 2.0 * run.rms[ch]
    summary = fit.summary()
    assert set(summary["parameters"]) == set(DEFAULT_PARAMETERS)
    assert summary["runs"][0]["valve_switches"][0]["opens"] is False


def test_alpha_and_current_per_volt_are_reported_inseparable(coarse, two_runs):
    problem, plant = coarse
    # both enter as alpha*c (and alpha*I_S): a null direction of the Jacobian. Three
    # evaluations are enough: identifiability is computed wherever the fit stops.
    fit = fit_dynamic(problem, two_runs[:1], ["motor.alpha_n_s_v_per_m_a", "motor.current_per_volt_a_per_v"],
                      options=DynamicOptions(sigma=NOISE, max_nfev=3), plant=plant)
    pair = {"motor.alpha_n_s_v_per_m_a", "motor.current_per_volt_a_per_v"}
    flagged = fit.result.unidentifiable is not None or any(
        {a, b} == pair for a, b, _ in fit.result.identifiability.correlated_pairs)
    assert flagged, fit.result.identifiability.explanation
    assert any("cannot be separated" in n for n in fit.notes)
    with pytest.raises(InputError, match="motor.alpha_n_s_v_per_m_a") as info:
        check_fit(fit)
    assert "motor.current_per_volt_a_per_v" in str(info.value)


def test_one_voltage_cannot_separate_current_per_volt_and_magnetising_current(coarse, two_runs):
    problem, plant = coarse
    # at one constant voltage only alpha (c U - I_S) matters
    fit = fit_dynamic(problem, two_runs[:1], ["motor.current_per_volt_a_per_v", "motor.magnetizing_current_a"],
                      options=DynamicOptions(sigma=NOISE, max_nfev=3), plant=plant)
    with pytest.raises(InputError, match="cannot separate") as info:
        check_fit(fit)
    assert "motor.magnetizing_current_a" in str(info.value)


def test_bad_parameter_names(coarse, two_runs):
    problem, plant = coarse
    with pytest.raises(InputError, match="did you mean 'cable.mass_kg'"):
        fit_dynamic(problem, two_runs, ["cable.mass"], plant=plant)
    with pytest.raises(InputError, match="valve thresholds"):
        fit_dynamic(problem, two_runs, ["check_valve.close_dp_pa"], plant=plant)
    with pytest.raises(InputError, match="fixed when the plant is built"):
        fit_dynamic(problem, two_runs, ["cylinder.roughness_m"], plant=plant)
    with pytest.raises(InputError, match="given twice"):
        fit_dynamic(problem, two_runs, ["cable.mass_kg", "cable.mass_kg"], plant=plant)
    with pytest.raises(InputError, match="sigma: 'dp' is not a fittable output"):
        DynamicOptions(sigma={"dp": 1.0})


def test_run_log_conditions_and_kind(coarse, two_runs, tmp_path):
    problem, plant = coarse
    text = two_runs[0].path.read_text().replace("# set: flow.flow_m3_per_h = 116.0",
                                                "# set: cable.mass_kg = 2.5")
    path = tmp_path / "conflict.csv"
    path.write_text(text)
    with pytest.raises(DataFileError, match=r"conflict\.csv: '# set: cable.mass_kg' fixes a parameter"):
        fit_dynamic(problem, [read_log(path, "run")], ["cable.mass_kg"], plant=plant)
    motor = tmp_path / "m.csv"
    motor.write_text("u_v,v_m_per_s,force_n\n1.5,0.2,100\n")
    with pytest.raises(DataFileError, match="expected a run log"):
        fit_dynamic(problem, [read_log(motor, "motor")], ["cable.mass_kg"], plant=plant)


def test_too_few_samples(coarse, tmp_path):
    problem, plant = coarse
    path = tmp_path / "short.csv"
    path.write_text("t_s,u_v,s_m,dp_pa\n-0.02,1.95,0.1,300\n0.0,1.95,0.1,300\n")
    with pytest.raises(DataFileError, match="fewer than two samples at t >= 0"):
        fit_dynamic(problem, [read_log(path, "run")], ["cable.mass_kg"], plant=plant)


# --------------------------------------------------------------------------------------
# Coverage over repeated noise draws (slow: ~5 s per fit)
# --------------------------------------------------------------------------------------

N_DRAWS = 40
# Binomial(40, 0.95): at least COVER_LO (33) covering intervals with probability > 0.999 per
# parameter. The spread of (fitted - truth)/stderr must be 1: its sample SD over 40 draws
# lies in [0.6, 1.4] with probability > 0.9998 (chi-square, 39 degrees of freedom).
COVER_LO = int(scipy.stats.binom.ppf(0.001, N_DRAWS, 0.95))
Z_SD_RANGE = (0.6, 1.4)


@pytest.mark.slow
def test_dynamic_intervals_cover_the_truth(coarse, tmp_path):
    problem, plant = coarse
    names = ["motor.sync_velocity_m_per_s_v", "piston.rolling_coefficient", "cable.mass_kg"]
    clean = synthetic.run_log(problem, ConstantVoltage(1.95), output_step_s=0.02, noise=0.0, plant=plant)
    rng = np.random.default_rng(99)
    hits = {n: 0 for n in names}
    z = {n: [] for n in names}
    start = {n: 1.02 * problem.get(n) for n in names}      # not at the truth: no start bias
    for i in range(N_DRAWS):
        cols = {k: v + (rng.normal(0.0, NOISE[k], v.shape) if k in NOISE else 0.0) for k, v in clean.columns.items()}
        synth = synthetic.SyntheticLog("run", f"draw-{i}", cols, clean.overrides, NOISE, clean.truth)
        fit = fit_dynamic(problem, [read_log(synth.write(tmp_path), "run")], names, start=start,
                          options=DynamicOptions(sigma=NOISE), plant=plant)
        for p in fit.parameters:
            lo, hi = p.ci95
            hits[p.name] += lo <= problem.get(p.name) <= hi
            z[p.name].append((p.value - problem.get(p.name)) / p.stderr)
    for name, n in hits.items():
        assert n >= COVER_LO, (name, n, COVER_LO)
        sd = float(np.std(z[name], ddof=1))
        assert Z_SD_RANGE[0] <= sd <= Z_SD_RANGE[1], (name, sd)
        assert math.isfinite(sd)
