"""Leakage past the piston: empirical laws (paper eq. 4, 5) and a laminar annular-gap law."""

from __future__ import annotations

import math

import casadi as ca

from fcopt.components.smooth import smooth_abs, smooth_sign, smooth_signed_sqrt


def leak_volume_flow_sqrt_law(dp_pa, a_m3_per_s_sqrt_pa, b_m3_per_s, dp_width_pa: float):
    """Empirical leakage against the differential pressure, paper eq. (4).

    V = a sqrt(dp) + b for dp > 0, continued antisymmetrically to dp < 0. The law is a fit
    for |dp| of some Pa and up; at dp = 0 it would jump by 2b and have an infinite slope,
    which traps an integrator in a sliding mode. ``dp_width_pa`` sets the width over which
    both are smoothed (a model setting; width 0 gives the exact law).
    """
    return a_m3_per_s_sqrt_pa * smooth_signed_sqrt(dp_pa, dp_width_pa) + b_m3_per_s * smooth_sign(dp_pa, dp_width_pa)


def leak_volume_flow_from_sensor(sensor_velocity_m_per_s, c_m3_s_per_m2, d_m2):
    """Leakage against the flow-sensor velocity in the piston, paper eq. (5): c v**2 + d v."""
    return c_m3_s_per_m2 * sensor_velocity_m_per_s ** 2 + d_m2 * sensor_velocity_m_per_s


def sensor_velocity_from_leak(leak_m3_per_s, c_m3_s_per_m2, d_m2, dp_width_pa_equiv: float = 0.0):
    """Inverse of eq. (5) for the sensor velocity, antisymmetric in the leak (numeric use)."""
    q = leak_m3_per_s
    q_abs = smooth_abs(q, dp_width_pa_equiv)
    if isinstance(c_m3_s_per_m2, (int, float)) and c_m3_s_per_m2 == 0:
        return q / d_m2
    v_abs = (-d_m2 + ca.sqrt(d_m2 * d_m2 + 4.0 * c_m3_s_per_m2 * q_abs)) / (2.0 * c_m3_s_per_m2)
    return ca.sign(q) * v_abs


def annular_gap_resistances(mu_pa_s, rho, diameter_m, gap_m, gap_length_m, eccentricity, entry_zeta):
    """Linear and quadratic resistances of the piston gap (dp = R_lin Q + R_quad Q|Q|).

    Laminar flow in an eccentric annulus: Q = pi d h**3 dp / (12 mu L) (1 + 1.5 e**2);
    entry and exit losses add zeta rho/2 (Q/A_gap)**2.
    """
    r_lin = 12.0 * mu_pa_s * gap_length_m / (math.pi * diameter_m * gap_m ** 3 * (1.0 + 1.5 * eccentricity ** 2))
    area = math.pi * diameter_m * gap_m
    r_quad = entry_zeta * rho / (2.0 * area ** 2)
    return r_lin, r_quad


def leak_volume_flow_annular_gap(dp_pa, v_piston_m_per_s, mu_pa_s, rho, diameter_m, gap_m,
                                 gap_length_m, eccentricity, entry_zeta, dp_width_pa: float):
    """Leakage through the piston gap relative to the piston (volume 1 -> volume 2).

    Pressure-driven part from dp = R_lin Q + R_quad Q|Q| solved for Q (smooth through 0,
    slope 1/R_lin there), minus the Couette flow dragged backwards by the cylinder wall as it
    moves at -v relative to the piston: pi d h v / 2.
    """
    r_lin, r_quad = annular_gap_resistances(mu_pa_s, rho, diameter_m, gap_m, gap_length_m,
                                            eccentricity, entry_zeta)
    q_pressure = 2.0 * dp_pa / (r_lin + ca.sqrt(r_lin ** 2 + 4.0 * r_quad * smooth_abs(dp_pa, dp_width_pa)))
    q_couette = math.pi * diameter_m * gap_m * v_piston_m_per_s / 2.0
    return q_pressure - q_couette
