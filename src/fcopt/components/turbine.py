"""Turbine meter: pressure loss (paper eq. 17) and indicated against true flow (eq. 18)."""

from __future__ import annotations


def turbine_indicated_relative_flow(v_rel, rho, a, b, coeff_a, coeff_b, v_max_m3_per_h):
    """Solve eq. (18) for the relative indicated flow v_i,rel given the true flow.

    Eq. (18): v_i,rel - (a + b v_i,rel) = A rho v**2 - B rho v v_i with v the true volume
    flow and v_i the indicated one (v_i = v_i,rel v_max). The relation is linear in v_i,rel:
    v_i,rel (1 - b + B rho v v_max) = a + A rho v**2.

    Parameters
    ----------
    v_rel : true volume flow relative to the meter's maximum flow (-).
    rho : gas density (kg/m3).
    a, b, coeff_a, coeff_b : the coefficients a, b, A, B of eq. (18), with v in m3/h.
    v_max_m3_per_h : maximum flow of the meter.
    """
    v = v_rel * v_max_m3_per_h
    return (a + coeff_a * rho * v ** 2) / (1.0 - b + coeff_b * rho * v * v_max_m3_per_h)


def turbine_error(v_true_m3_per_h, rho, a, b, coeff_a, coeff_b, v_max_m3_per_h):
    """Relative error of the meter, (v_i - v) / v, from eq. (18)."""
    v_rel = v_true_m3_per_h / v_max_m3_per_h
    vi_rel = turbine_indicated_relative_flow(v_rel, rho, a, b, coeff_a, coeff_b, v_max_m3_per_h)
    return vi_rel / v_rel - 1.0

