"""Component laws: smooth forms converge to the exact laws, correlations hit their limits."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from fcopt.components import friction, leakage, motor, smooth


@pytest.mark.parametrize("x", [-3.0, -0.2, 0.05, 1.0, 7.0])
def test_smooth_forms_converge_to_exact_laws(x):
    """Error falls with the width and vanishes at width 0 (the exact law)."""
    exact = {"sign": math.copysign(1.0, x), "abs": abs(x), "ssqrt": math.copysign(math.sqrt(abs(x)), x),
             "step": 1.0 if x > 0 else 0.0, "relu": max(x, 0.0), "osqrt": math.sqrt(max(x, 0.0))}
    funcs = {"sign": smooth.smooth_sign, "abs": smooth.smooth_abs, "ssqrt": smooth.smooth_signed_sqrt,
             "step": smooth.logistic_step, "relu": smooth.smooth_relu, "osqrt": smooth.smooth_one_sided_sqrt}
    for name, fn in funcs.items():
        errors = [abs(float(fn(x, w)) - exact[name]) for w in (1e-1, 1e-2, 1e-3)]
        assert errors[2] < errors[0] or errors[0] < 1e-12, (name, errors)
        assert errors[2] < 1e-2 * max(1.0, abs(exact[name])), (name, errors)
        assert float(fn(x, 0.0)) == pytest.approx(exact[name], abs=1e-15)


def test_smooth_abs_error_bound():
    """|smooth_abs(x, w) - |x|| <= w everywhere (its documented bound)."""
    xs = np.linspace(-2, 2, 401)
    for w in (0.5, 0.1):
        err = np.abs(np.array([float(smooth.smooth_abs(x, w)) for x in xs]) - np.abs(xs))
        assert err.max() <= w + 1e-15


def test_churchill_laminar_and_turbulent_limits():
    """64/Re for laminar flow (0.1 %), Colebrook-White for turbulent flow (3 %).

    Churchill's single formula is a fit to both; its documented deviation from Colebrook is a
    few percent, which sets the turbulent tolerance.
    """
    for re in (10.0, 100.0, 1000.0):
        assert float(friction.darcy_friction_factor(re, 1e-4)) == pytest.approx(64.0 / re, rel=1e-3)
    for re, rough in ((1e4, 0.0), (1e5, 5e-4), (1e6, 1e-3)):
        colebrook = brentq(lambda f, re=re, rough=rough: 1 / math.sqrt(f)
                           + 2 * math.log10(rough / 3.7 + 2.51 / (re * math.sqrt(f))), 1e-4, 1.0)
        assert float(friction.darcy_friction_factor(re, rough)) == pytest.approx(colebrook, rel=0.03)


def test_friction_drop_is_smooth_through_zero_flow():
    """Hagen-Poiseuille slope at zero flow: dp/dv = 32 mu L / D^2 (2 %)."""
    rho, mu, d, length = 1.2, 1.81e-5, 0.1, 1.0
    area = math.pi / 4 * d ** 2
    dv = 1e-5
    mdot = rho * area * dv
    slope = float(friction.friction_pressure_drop_pa(mdot, rho, mu, d, area, length, 0.0, 1e-6)) / dv
    assert slope == pytest.approx(32 * mu * length / d ** 2, rel=0.02)


def test_sqrt_leak_law_is_eq_4_away_from_zero():
    """For |dp| >> width the smooth eq. (4) equals a sqrt(dp) + b (1e-4 relative at 100 widths)."""
    a, b = 7e-5, 2e-5
    for dp in (50.0, 200.0):
        got = float(leakage.leak_volume_flow_sqrt_law(dp, a, b, 0.5))
        assert got == pytest.approx(a * math.sqrt(dp) + b, rel=1e-4)
        assert float(leakage.leak_volume_flow_sqrt_law(-dp, a, b, 0.5)) == pytest.approx(-got)


def test_sensor_law_round_trip():
    """Eq. (5) and its inverse agree (1e-12)."""
    c, d = 2e-3, 1e-3
    for v in (0.0, 0.1, 0.7):
        q = float(leakage.leak_volume_flow_from_sensor(v, c, d))
        assert float(leakage.sensor_velocity_from_leak(q, c, d)) == pytest.approx(v, abs=1e-12)


def test_annular_gap_laminar_limit_and_couette():
    """Small dp: Q = pi d h^3 dp / (12 mu L); a moving piston drags pi d h v / 2 backwards."""
    mu, rho, d, h, length = 1.81e-5, 1.2, 0.25, 3.8e-4, 0.2
    q = float(leakage.leak_volume_flow_annular_gap(0.01, 0.0, mu, rho, d, h, length, 0.0, 1.5, 0.0))
    assert q == pytest.approx(math.pi * d * h ** 3 * 0.01 / (12 * mu * length), rel=1e-4)
    q_moving = float(leakage.leak_volume_flow_annular_gap(0.0, 0.5, mu, rho, d, h, length, 0.0, 1.5, 0.0))
    assert q_moving == pytest.approx(-math.pi * d * h * 0.5 / 2, rel=1e-12)


def test_motor_law_and_ramp():
    """Eq. (16): zero force at v = v_S U (no offset), slope -alpha (I - I_S)/U; ramp 10 % / 90 %."""
    alpha, c, i_s, vs = 89.0, 4.84, 3.88, 0.3715
    u = 1.95
    current = float(motor.motor_current_a(u, 0.0, c))
    assert current == pytest.approx(c * u, rel=1e-15)
    assert float(motor.motor_current_a(u, 4.3, 0.0)) == 4.3          # a current-controlled inverter
    assert float(motor.motor_force_n(vs * u, u, alpha, current, i_s, vs, 0.0)) == pytest.approx(0.0, abs=1e-12)
    slope = float(motor.motor_force_n(0.1, u, alpha, current, i_s, vs, 0.0)) - float(
        motor.motor_force_n(0.0, u, alpha, current, i_s, vs, 0.0))
    assert slope / 0.1 == pytest.approx(-alpha * (current - i_s) / u, rel=1e-12)
    assert float(motor.inverter_ramp(0.468, 0.468, 0.264)) == pytest.approx(0.1, rel=1e-9)
    assert float(motor.inverter_ramp(0.468 + 0.264, 0.468, 0.264)) == pytest.approx(0.9, rel=1e-9)
    # slip: 1 at standstill, 0 at the synchronous velocity v_S U
    assert float(motor.motor_slip(0.0, u, vs)) == 1.0
    assert float(motor.motor_slip(vs * u, u, vs)) == pytest.approx(0.0, abs=1e-15)


def test_thrust_limit_makes_the_start_up_the_same_at_every_voltage():
    """r(t) clamp(F_16, +-F_max): above the limit the thrust is F_max r(t) whatever U (Fig. 6);
    below it the law; the exact clamp at width 0 and the smooth one within width/2 of it."""
    alpha, c, i_s, vs, fmax = 89.0, 4.84, 3.88, 0.3715, 40.0
    for ramp in (0.1, 0.5, 1.0):
        at_rest = [float(motor.driven_thrust_n(motor.motor_force_n(0.0, u, alpha, c * u, i_s, vs, 0.0), ramp, fmax,
                                               0.0)) for u in (1.5, 1.95, 2.5)]
        assert at_rest == pytest.approx([fmax * ramp] * 3, rel=1e-15)
    law = float(motor.motor_force_n(0.7, 1.95, alpha, c * 1.95, i_s, vs, 0.0))
    assert 0 < law < fmax
    assert float(motor.driven_thrust_n(law, 1.0, fmax, 0.0)) == law
    for f in (-100.0, -fmax, -5.0, 0.0, 5.0, fmax, 100.0):
        exact = float(np.clip(f, -fmax, fmax))
        assert abs(float(motor.driven_thrust_n(f, 1.0, fmax, 0.5)) - exact) <= 0.25 + 1e-12


@pytest.mark.parametrize("width", [0.0, 1.0, 10.0])
def test_check_valve_passes_no_gas_backwards(width):
    """One-sided orifice: m = f A sqrt(2 rho max(dp, 0) / zeta) >= 0 for every dp and opening."""
    from fcopt.components import check_valve

    dps = np.r_[-np.logspace(3, -3, 40), 0.0, np.logspace(-3, 3, 40)]
    for f in (0.0, 0.3, 1.0):
        flows = np.array([float(check_valve.check_valve_mass_flow(dp, 1.2, f, 3e-3, 5.0, width)) for dp in dps])
        assert np.all(flows >= 0.0)
        if width == 0.0:
            # the open fraction enters through a positive part of width 1e-12 (a plate closed
            # to rounding passes nothing backwards): exact to 1e-12 of the open valve's flow
            exact = f * 3e-3 * np.sqrt(2 * 1.2 * np.maximum(dps, 0.0) / 5.0)
            open_flow = 3e-3 * np.sqrt(2 * 1.2 * np.abs(dps) / 5.0)
            assert np.all(np.abs(flows - exact) <= 1e-12 * open_flow + 1e-300)
    # far above the smoothing width the exact orifice law holds to (width/dp)^2 relative
    big = float(check_valve.check_valve_mass_flow(400.0, 1.2, 1.0, 3e-3, 5.0, 1.0))
    assert big == pytest.approx(3e-3 * math.sqrt(2 * 1.2 * 400.0 / 5.0), rel=1e-5)
