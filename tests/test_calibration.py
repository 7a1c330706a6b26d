"""Tests of the calibration layer against answers no parameter can tune.

Synthetic records with exactly known truth (steady flow, a constant leak, a uniform density
ramp) must give f = the meter's error to round-off; the rotor law must reproduce the
analytic small-pulsation over-registration; the pulse-timing correction must behave as eq.
(3) promises; the GUM sensitivities must equal finite differences; Monte Carlo must equal
the GUM on a linear reduction; and the repeated runs' spread must match the budget.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicHermiteSpline

from fcopt.calibration import (CalibrationRecord, Corrections, Instruments, TurbineMeter, calibrate_record,
                               compare_budgets, evaluate, fitted_standard_errors, gum_budget, monte_carlo,
                               pulse_times, rotor_response, take_readings, trapezoid_weights)
from fcopt.calibration.record import SERIES
from fcopt.calibration.reduction import density
from fcopt.calibration.run import monte_carlo_function
from fcopt.components.leakage import leak_volume_flow_sqrt_law
from fcopt.media import get_medium

AIR = get_medium("air")
BORE_M = 0.25
AREA_M2 = math.pi / 4 * BORE_M ** 2
DEAD_M = 0.2
PIPE_M3 = math.pi / 4 * 0.1 ** 2 * 6.0


def synthetic_record(*, flow_m3_per_h=116.0, duration_s=6.0, step_s=0.002, window=(1.5, 4.5), p_pa=101300.0,
                     T_k=293.15, dp_pa=0.0, leak=(7e-5, 2e-5), density_rate_per_s=0.0, dp_width_pa=1.0):
    """A record with exactly known truth.

    The meter sees a constant state (p, T). The piston moves at the constant velocity that,
    with the leak of eq. (4) at a constant ``dp_pa``, passes the nozzle's volume flow. The gas
    in volume 1 has the meter's state, or densifies as rho0 (1 + r t) at constant temperature
    (``density_rate_per_s`` = r), with the feed pipe's density the mean of its two ends. The
    meter flow is the exact mass balance of the gas between meter and piston.
    """
    t = np.arange(0.0, duration_s + 0.5 * step_s, step_s)
    rho0 = AIR.density_kg_per_m3(p_pa, T_k)
    rho = rho0 * (1.0 + density_rate_per_s * t)
    drho = rho0 * density_rate_per_s
    p = np.array([float(AIR.pressure_pa(r, T_k)) for r in rho])
    leak_m3_per_s = float(leak_volume_flow_sqrt_law(dp_pa, leak[0], leak[1], dp_width_pa))
    v = (flow_m3_per_h / 3600.0 - leak_m3_per_s) / AREA_M2
    s = 0.1 + v * t
    volume1 = AREA_M2 * (DEAD_M + s)
    upstream_mass = PIPE_M3 * 0.5 * (rho0 + rho) + rho * volume1
    inflow = 0.5 * PIPE_M3 * drho + drho * volume1 + rho * (AREA_M2 * v + leak_m3_per_s)
    const = np.ones_like(t)
    series = {
        "s_m": s, "v_m_per_s": v * const, "dp_pa": dp_pa * const, "sensor_v_m_per_s": leak_m3_per_s / 1e-3 * const,
        "meter_flow_m3_per_h": inflow / rho0 * 3600.0, "meter_pressure_pa": p_pa * const,
        "meter_temperature_k": T_k * const, "meter_density_kg_per_m3": rho0 * const, "inflow_kg_per_s": inflow,
        "upstream_gas_mass_kg": upstream_mass, "volume1_pressure_pa": p, "volume1_temperature_k": T_k * const,
        "volume1_density_kg_per_m3": rho, "leak_kg_per_s": rho * leak_m3_per_s, "valve_kg_per_s": 0.0 * const,
    }
    assert set(series) == set(SERIES)
    w0, w1 = window
    return CalibrationRecord(t_s=t, series=series, window_start_s=w0, window_end_s=w1,
                             window_start_position_m=float(np.interp(w0, t, s)),
                             window_end_position_m=float(np.interp(w1, t, s)), bore_diameter_m=BORE_M,
                             dead_length_m=DEAD_M, pipe_volume_m3=PIPE_M3, medium="air",
                             leakage={"a": leak[0], "b": leak[1], "c": 0.0, "d": 1e-3, "dp_width_pa": dp_width_pa},
                             description="synthetic")


def _f(record, meter, instruments=None, corrections=None, seed=0, phase=0.37):
    instruments = instruments or Instruments.exact()
    readings = take_readings(record, meter, instruments, np.random.default_rng(seed), phase=phase)
    return evaluate(readings, record, meter, instruments, corrections or Corrections())


# ---- meter: rotor and pulses ----------------------------------------------------------------

def test_rotor_on_steady_flow_sits_on_the_curve():
    meter = TurbineMeter(a=-0.004, b=0.0, coeff_a=0.02006, coeff_b=0.02, max_flow_m3_per_h=400.0, kappa_s=900.0,
                         pulses_per_m3=5000.0)
    t = np.linspace(0.0, 5.0, 1001)
    q, rho = np.full_like(t, 116.0), np.full_like(t, 1.2)
    resp = rotor_response(meter, t, q, rho)
    steady = float(meter.steady_indication_m3_per_h(116.0, 1.2))
    np.testing.assert_allclose(resp.indicated_flow_m3_per_h, steady, rtol=1e-13)
    np.testing.assert_allclose(resp.indicated_volume_m3, steady / 3600.0 * t, rtol=1e-12, atol=1e-16)


def test_rotor_matches_an_independent_integrator_with_second_order_convergence():
    meter = TurbineMeter.with_constant_error(0.01, time_constant_s=0.3)
    def flow(t):
        return 100.0 * (1.0 + 0.2 * np.sin(2.0 * np.pi * 1.5 * t) + 0.1 * t)

    def rhs(t, y):
        return [float(meter.rate(y[0], flow(t), 1.2)), y[0] * meter.max_flow_m3_per_h / 3600.0]

    y0 = float(meter.steady_indication_m3_per_h(flow(0.0), 1.2)) / meter.max_flow_m3_per_h
    ref = solve_ivp(rhs, (0.0, 2.0), [y0, 0.0], method="DOP853", rtol=1e-12, atol=1e-14, dense_output=True)
    errors = []
    for h in (0.004, 0.002, 0.001):
        t = np.arange(0.0, 2.0 + 0.5 * h, h)
        resp = rotor_response(meter, t, flow(t), np.full_like(t, 1.2))
        exact = ref.sol(t)
        errors.append(np.max(np.abs(resp.indicated_volume_m3 - exact[1])) / exact[1][-1])
    # second order: halving the step divides the error by ~4 (3 to 5 allows the
    # higher-order terms at these steps)
    assert 3.0 < errors[0] / errors[1] < 5.0 and 3.0 < errors[1] / errors[2] < 5.0
    # this flow swings +-20 % at 1.5 Hz, several times what a simulated run does; even so the
    # 2 ms output grid of the problems integrates the indicated volume to ~1e-6
    assert errors[1] < 2e-6


@pytest.mark.parametrize("omega_tau", [0.5, 1.0, 3.0])
def test_rotor_over_registers_a_swinging_flow_as_the_small_pulsation_theory_says(omega_tau):
    # ideal meter, v = V (1 + eps sin wt): to second order in eps the mean indication exceeds
    # the mean flow by (eps^2 / 2) (w tau)^2 / (1 + (w tau)^2), tau the time constant at V
    eps, V, rho = 0.05, 116.0, 1.2
    meter = TurbineMeter.with_constant_error(0.0, time_constant_s=1.0, reference_mass_flow_kg_per_s=V * rho / 3600)
    tau = float(meter.time_constant_s(V, rho))
    omega = omega_tau / tau
    period = 2 * np.pi / omega
    t = np.linspace(0.0, 40 * period, 400001)
    resp = rotor_response(meter, t, V * (1 + eps * np.sin(omega * t)), np.full_like(t, rho))
    tail = t >= 20 * period                       # transients decayed (exp(-20 period / tau))
    mean_indicated = np.trapezoid(resp.indicated_flow_m3_per_h[tail], t[tail]) / (t[tail][-1] - t[tail][0])
    theory = eps ** 2 / 2 * omega_tau ** 2 / (1 + omega_tau ** 2)
    # the next term of the expansion is of relative order eps^2 = 0.25 %
    assert mean_indicated / V - 1.0 == pytest.approx(theory, rel=0.01)


def test_pulse_times_on_steady_flow_are_equally_spaced():
    meter = TurbineMeter.with_constant_error(0.0)
    t = np.linspace(0.0, 3.0, 1501)
    resp = rotor_response(meter, t, np.full_like(t, 116.0), np.full_like(t, 1.2))
    pulses = pulse_times(resp, 5000.0, 0.25)
    period = 3600.0 / (116.0 * 5000.0)
    np.testing.assert_allclose(pulses, (np.arange(1, pulses.size + 1) - 0.25) * period, rtol=0, atol=1e-12)
    assert pulses.size == math.floor(3.0 / period + 0.25)


def test_pulse_times_are_the_crossings_of_the_interpolated_count():
    meter = TurbineMeter.with_constant_error(0.0, time_constant_s=0.2)
    t = np.linspace(0.0, 2.0, 1001)
    resp = rotor_response(meter, t, 116.0 * (1 + 0.3 * np.sin(7 * t)), np.full_like(t, 1.2))
    k, phase = 5000.0, 0.4
    pulses = pulse_times(resp, k, phase)
    # scipy's roots of the same cubic Hermite interpolant of the count
    count = CubicHermiteSpline(t, k * resp.indicated_volume_m3 + phase, k * resp.indicated_flow_m3_per_h / 3600.0)
    levels = np.arange(1, pulses.size + 1)
    reference = np.array([count.solve(level, extrapolate=False)[0] for level in levels[::7]])
    np.testing.assert_allclose(pulses[::7], reference, rtol=0, atol=1e-12)
    assert count(2.0) < pulses.size + 1


# ---- exact records ------------------------------------------------------------------------

def test_steady_exact_ideal_gives_f_zero():
    rec = synthetic_record()
    meter = TurbineMeter.with_constant_error(0.0)
    ev = _f(rec, meter)
    assert abs(ev.f) < 1e-9
    # every correction is zero on this record, so each configuration gives f = 0
    for corr in (Corrections(pulse_timing=True, leakage="none", density=False),
                 Corrections(stored_mass=False), Corrections(leakage="sensor")):
        assert abs(_f(rec, meter, corrections=corr).f) < 1e-9


def test_constant_offset_is_recovered_exactly_and_within_the_budget_with_noise():
    rec = synthetic_record()
    meter = TurbineMeter.with_constant_error(2.5e-3)
    assert _f(rec, meter).f == pytest.approx(2.5e-3, abs=1e-9)
    # with the default instruments: only the run-to-run noise is drawn, so every run must lie
    # within the budget's random part (3 u: < 0.3 % chance per run for a Gaussian)
    instruments = Instruments.from_problem(_problem())
    for seed in range(3):
        res = calibrate_record(rec, meter, instruments, seed=seed, mc_max_draws=10000)
        assert abs(res.f - 2.5e-3) <= 3.0 * res.gum.u_random, seed
        assert abs(res.f - 2.5e-3) <= res.U_f_95
        assert res.f_true == pytest.approx(2.5e-3, abs=1e-12)


def test_leakage_correction_recovers_a_known_leak():
    # dp = 20 Pa leaks ~ 0.3 % of the flow past the piston
    rec = synthetic_record(dp_pa=20.0)
    meter = TurbineMeter.with_constant_error(0.0)
    leak_fraction = float(leak_volume_flow_sqrt_law(20.0, 7e-5, 2e-5, 1.0)) / (116.0 / 3600)
    assert abs(_f(rec, meter).f) < 1e-9
    # eq. 5 from the flow sensor (c = 0, d = 1e-3 m2: the synthetic sensor reads leak / d)
    assert abs(_f(rec, meter, corrections=Corrections(leakage="sensor")).f) < 1e-9
    # without the correction the prover misses the leak: f = leak / swept
    f_none = _f(rec, meter, corrections=Corrections(leakage="none")).f
    assert f_none == pytest.approx(leak_fraction / (1 - leak_fraction), rel=1e-6)


def test_stored_mass_correction_on_a_density_ramp():
    # the gas between meter and piston densifies by 0.1 %/s: the meter passes more mass than
    # the piston sweeps
    rec = synthetic_record(density_rate_per_s=1e-3)
    # a fast rotor and a fine pulse output keep the dynamic errors small: the rotor lag
    # (tau dQ/dt / Q ~ 1e-3/s x 1e-7 s) and eq. 3's spans, which differ from the prover's by up
    # to a pulse period (31 us) at each end while the flow changes by 1.5e-3/s: < 1e-7
    meter = TurbineMeter.with_constant_error(0.0, time_constant_s=1e-7, pulses_per_m3=1e6)
    assert abs(_f(rec, meter).f) < 1e-7
    # without the stored gas the prover counts the swept volume at the mean cylinder density
    ts, te = rec.window_start_s, rec.window_end_s
    rho_s, rho_e = rec.at("volume1_density_kg_per_m3", ts), rec.at("volume1_density_kg_per_m3", te)
    swept = AREA_M2 * (rec.at("s_m", te) - rec.at("s_m", ts))
    mass = rec.at("upstream_gas_mass_kg", te) - rec.at("upstream_gas_mass_kg", ts)
    f_without = _f(rec, meter, corrections=Corrections(stored_mass=False)).f
    assert f_without == pytest.approx(mass / (0.5 * (rho_s + rho_e) * swept) - 1.0, abs=1e-7)
    assert f_without > 1e-3          # the correction matters: ~V_upstream dρ / (ρ V_swept)


def test_trapezoid_weights_integrate_the_linear_interpolant_exactly():
    t = np.sort(np.random.default_rng(1).uniform(0, 10, 60))
    y = np.random.default_rng(2).normal(size=60)
    w = trapezoid_weights(t, 2.345, 7.89)
    # the interpolant's integral segment by segment, between the window's ends and the knots
    pts = np.concatenate([[2.345], t[(t > 2.345) & (t < 7.89)], [7.89]])
    exact = np.sum(0.5 * (np.interp(pts[1:], t, y) + np.interp(pts[:-1], t, y)) * np.diff(pts))
    assert w @ y == pytest.approx(exact, rel=1e-12)


def test_density_helper_matches_the_medium_for_natural_gas():
    gas = get_medium("natural-gas-typical")
    rho = gas.density_kg_per_m3(5.0e6, 288.15)
    assert density("natural-gas-typical", 5.0e6 + 500.0, 288.2, rho) == pytest.approx(
        gas.density_kg_per_m3(5.0e6 + 500.0, 288.2), rel=1e-13)


# ---- pulse timing (eq. 3) ----------------------------------------------------------------

def _quantisation_error(periods: float, phases, *, eq3: bool, resolution_s: float = 0.0):
    """|f| for each rotor phase: steady ideal meter, a window of ``periods`` pulse periods."""
    k = 5000.0
    window = periods * 3600.0 / (116.0 * k)
    rec = synthetic_record(window=(1.0, 1.0 + window), duration_s=1.5 + window)
    meter = TurbineMeter.with_constant_error(0.0, pulses_per_m3=k)
    ins = Instruments.exact()
    ins = Instruments(section=type(ins.section)(**{**ins.section.__dict__, "counter_resolution_s": resolution_s}),
                      leakage_u=ins.leakage_u, leakage_u_source=ins.leakage_u_source)
    corr = Corrections(pulse_timing=eq3)
    return np.array([abs(_f(rec, meter, ins, corr, phase=ph).f) for ph in phases])


def test_pulse_quantisation_falls_as_one_over_n_without_eq3():
    # a window of n + 0.3 pulse periods holds n pulses for 70 % of the phases and n + 1 for
    # the rest: the counted flow is off by 0.3 / (n + 0.3) or 0.7 / (n + 0.3)
    phases = np.linspace(0.0, 0.95, 20)
    for n in (50, 100, 200, 400):
        err = _quantisation_error(n + 0.3, phases, eq3=False) * (n + 0.3)
        assert np.max(err) == pytest.approx(0.7, abs=1e-6), n
        assert np.min(err) == pytest.approx(0.3, abs=1e-6), n


def test_eq3_removes_the_quantisation_down_to_the_time_resolution():
    phases = np.linspace(0.0, 0.95, 20)
    for n in (50, 400):
        assert np.max(_quantisation_error(n + 0.3, phases, eq3=True)) < 1e-11
        # a 1 us counter: each of the four time stamps is off by less than the resolution
        res = 1e-6
        span = n * 3600.0 / (116.0 * 5000.0)
        err = _quantisation_error(n + 0.3, phases, eq3=True, resolution_s=res)
        assert np.max(err) <= 2 * res / span
        assert np.max(err) > 0.1 * res / span          # and the resolution does show


# ---- the budget ---------------------------------------------------------------------------

def _problem(*overrides):
    from fcopt.problem import load_problem

    from pathlib import Path

    return load_problem(Path(__file__).resolve().parents[1] / "problems" / "prototype-116.toml",
                        overrides=["grid.cells_per_volume=2", "grid.cells_pipe=2", *overrides])


@pytest.fixture(scope="module")
def simulated():
    """A calibration record of the coarse 116 m3/h baseline."""
    from fcopt.calibration import ProfileSource
    from fcopt.calibration.profiles import simulate_for_calibration

    prob = _problem()
    sim = simulate_for_calibration(prob, ProfileSource(prob).resolve("baseline").schedule)
    return prob, CalibrationRecord.from_simulation(sim)


def test_simulated_record_closes_its_mass_balance(simulated):
    prob, rec = simulated
    res = calibrate_record(rec, TurbineMeter.from_problem(prob), Instruments.from_problem(prob), mc_max_draws=10000)
    # the calibration's integrator settings (rtol 1e-8, atol 1e-7) close the balance of the gas
    # between meter and piston far below the budget (~3e-4)
    assert abs(res.truth.mass_balance_residual) < 1e-6
    assert abs(res.truth.valve_mass_kg) < 1e-12 * res.truth.meter_mass_kg


def test_gum_sensitivities_equal_finite_differences(simulated):
    prob, rec = simulated
    meter = TurbineMeter.from_problem(prob)
    ins = Instruments.from_problem(prob)
    for corr in (Corrections(), Corrections(pulse_timing=False, leakage="sensor")):
        ev = _f(rec, meter, ins, corr, seed=3)
        x0 = ev.x0
        c = ev.function.sensitivities(x0)
        gum = gum_budget(ev.function, ev.quantities)
        for i, q in enumerate(ev.quantities):
            if q.u == 0:
                continue
            h = 1e-2 * q.u
            xp, xm = x0.copy(), x0.copy()
            xp[i] += h
            xm[i] -= h
            fd = (ev.function.f(xp) - ev.function.f(xm)) / (2 * h)
            # central differences: truncation (h^2/6 f''') and round-off (1e-16 / h) are both far
            # below 1e-3 of a contribution that matters (>= 1e-3 u(f))
            assert abs(fd - c[i]) * q.u <= 1e-3 * max(abs(c[i]) * q.u, 1e-3 * gum.u_f), q.name


def test_monte_carlo_equals_gum_on_a_linear_reduction():
    # no density correction and no leakage: f is a ratio of lengths and times, linear over
    # relative uncertainties of 1e-5
    rec = synthetic_record()
    meter = TurbineMeter.with_constant_error(1e-3)
    ins = Instruments.from_problem(_problem("instruments.counter_resolution_s=1e-5", "instruments.trigger_jitter_s=0"))
    corr = Corrections(leakage="none", density=False)
    ev = _f(rec, meter, ins, corr, seed=1)
    gum = gum_budget(ev.function, ev.quantities)
    mc = monte_carlo(ev.function, ev.quantities, seed=5, max_draws=100000)
    # 1e5 draws estimate u to 1/sqrt(2e5) = 0.2 %: 2 % is ten times that
    assert mc.u_f == pytest.approx(gum.u_f, rel=0.02)
    assert mc.mean == pytest.approx(gum.f, abs=0.05 * gum.u_f)
    assert compare_budgets(gum, mc, ev.function, ev.quantities).agree


def test_budget_comparison_explains_a_nonlinear_case(simulated):
    prob, rec = simulated
    # a Δp sensor whose zero is known to only 10 Pa: eq. 4 (a sqrt|dp| + b sign dp) is steep
    # near dp = 0 and flat far from it, so f is not linear over +-10 Pa of offset and the
    # linearised GUM overstates its effect
    results = {}
    for u_dp in (0.3, 10.0):
        prob_u = _problem(f"instruments.dp_u_pa={u_dp}")
        ev = _f(rec, TurbineMeter.from_problem(prob_u), Instruments.from_problem(prob_u), Corrections(), seed=0)
        gum = gum_budget(ev.function, ev.quantities)
        mc = monte_carlo(monte_carlo_function(ev, Corrections()), ev.quantities, seed=2, max_draws=30000)
        results[u_dp] = gum, mc, compare_budgets(gum, mc, ev.function, ev.quantities)
    assert results[0.3][2].agree and results[0.3][2].use == "GUM"
    gum, mc, cmp = results[10.0]
    assert not cmp.agree and cmp.use == "Monte Carlo"
    assert cmp.nonlinear[0][0] == "dp_offset" and "dp_offset" in cmp.reason
    assert mc.u_f < 0.9 * gum.u_f


def test_tabulated_leak_equals_the_direct_sum(simulated):
    prob, rec = simulated
    ev = _f(rec, TurbineMeter.from_problem(prob), Instruments.from_problem(prob), seed=4)
    fast = monte_carlo_function(ev, Corrections())
    x = ev.x0
    X = np.tile(x, (5, 1))
    i = ev.function.names.index("dp_offset")
    X[:, i] += np.array([-0.9, -0.3, 0.0, 0.4, 1.1])
    # cubic B-spline on 801 nodes over +-3.6 Pa: interpolation error far below the f resolution
    np.testing.assert_allclose(fast.f_many(X), ev.function.f_many(X), rtol=0, atol=1e-11)


def test_repeated_runs_spread_as_the_budget_predicts():
    rec = synthetic_record(dp_pa=5.0)
    meter = TurbineMeter.with_constant_error(0.0)
    ins = Instruments.from_problem(_problem())
    res = calibrate_record(rec, meter, ins, seed=11, repeat=150, mc_max_draws=10000)
    rep = res.repeatability
    assert rep.consistent, (rep.ratio, rep.ratio_interval_95)
    assert abs(rep.mean_bias) < 4 * rep.mean_bias_u


def test_fitted_standard_errors_are_read_from_fitted_toml(tmp_path):
    frag = tmp_path / "fitted.toml"
    frag.write_text("# fcopt fit leakage\n\n[leakage]\na_m3_per_s_sqrt_pa = 6.9e-05  # +- 1.5e-06 m3/(s Pa^0.5) "
                    "(leakage-sqrt)\nb_m3_per_s = 2.1e-05  # +- n/a m3/s (leakage-sqrt)\n\n[motor]\n"
                    "friction_force_n = 1.0  # +- 0.5 N (motor)\n", encoding="utf-8")
    got = fitted_standard_errors([frag])
    assert got == {"leakage.a_m3_per_s_sqrt_pa": 1.5e-06, "motor.friction_force_n": 0.5}
    ins = Instruments.from_problem(_problem(), got)
    assert ins.leakage_u["a"] == 1.5e-06 and ins.leakage_u_source["a"] == "fitted.toml"
    assert ins.leakage_u["b"] == pytest.approx(0.1 * 2e-5) and ins.leakage_u_source["b"].startswith("[instruments]")


def test_reduction_on_numbers_equals_the_traced_function(simulated):
    from fcopt.calibration.reduction import reduce_numeric

    prob, rec = simulated
    ev = _f(rec, TurbineMeter.from_problem(prob), Instruments.from_problem(prob), seed=6)
    numbers = reduce_numeric({q.name: q.value for q in ev.quantities}, ev.data, Corrections())
    for name, value in ev.outputs.items():
        assert numbers[name] == pytest.approx(value, rel=1e-12, abs=1e-300), name


def test_differentiable_gum_form_equals_the_budget(simulated):
    import casadi as ca

    from fcopt.calibration.budget import gum_variance_expression

    prob, rec = simulated
    ev = _f(rec, TurbineMeter.from_problem(prob), Instruments.from_problem(prob), seed=8)
    x = ca.SX.sym("x", len(ev.quantities))
    q = {qq.name: x[i] for i, qq in enumerate(ev.quantities)}
    f, var = gum_variance_expression(q, {qq.name: qq.u for qq in ev.quantities}, ev.data, Corrections())
    fun = ca.Function("gum", [x], [f, var, ca.gradient(var, x)])
    f0, var0, dvar = fun(ev.x0)
    gum = gum_budget(ev.function, ev.quantities)
    assert float(f0) == pytest.approx(gum.f, rel=1e-12)
    assert math.sqrt(float(var0)) == pytest.approx(gum.u_f, rel=1e-10)
    assert np.all(np.isfinite(np.asarray(dvar)))       # u(f) has derivatives an optimiser can use
