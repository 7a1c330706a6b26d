"""Turbine meter: pressure loss (paper eq. 17) and indicated against true flow (eq. 18).

Eq. (18) of the paper, ``v_i,rel - (a + b v_i,rel) = A rho v**2 - B rho v v_i``, is implicit in
the indication. With ``v_i = v_i,rel v_max`` it is *linear* in ``v_i,rel``::

    v_i,rel (1 - b + B rho v v_max) = a + A rho v**2,

which :func:`turbine_indicated_relative_flow` solves (checked against the residual
:func:`turbine_relation_residual` in the tests). Two consequences for calibration:

* The relation is a ratio of two polynomials in v, so it is unchanged when
  ``(a, A, B, 1 - b)`` are all multiplied by the same factor: steady indicated-vs-true data
  determine three combinations of the four coefficients, and one of them (b, by default)
  must be held when fitting.
* An ideal meter (v_i = v) is the member a = 0, b = 1, A = B; the coefficients of a good
  meter therefore sit near b = 1, where ``1 - b`` is small. The relation read as the steady
  state of ``tau dv_i,rel/dt = a + A rho v**2 - v_i,rel (1 - b + B rho v v_max)`` has the time
  constant ``tau / (1 - b + B rho v v_max)``, proportional to 1/(rho v) as expected of a
  turbine rotor when the B term dominates.

With v, v_i in m3/h and rho in kg/m3, a and b are dimensionless and A, B are in h2/(kg m3).
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from fcopt.components.friction import loss_pressure_drop_pa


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


def turbine_relation_residual(vi_rel, v_rel, rho, a, b, coeff_a, coeff_b, v_max_m3_per_h):
    """Left minus right side of eq. (18) as printed in the paper (zero on the meter's curve)."""
    v = v_rel * v_max_m3_per_h
    vi = vi_rel * v_max_m3_per_h
    return vi_rel - (a + b * vi_rel) - (coeff_a * rho * v ** 2 - coeff_b * rho * v * vi)


def turbine_indicated_flow_m3_per_h(v_true_m3_per_h, rho, a, b, coeff_a, coeff_b, v_max_m3_per_h):
    """Indicated volume flow (m3/h) of eq. (18) for a true flow in m3/h."""
    v_rel = v_true_m3_per_h / v_max_m3_per_h
    return v_max_m3_per_h * turbine_indicated_relative_flow(v_rel, rho, a, b, coeff_a, coeff_b, v_max_m3_per_h)


def turbine_true_flow_from_indicated(vi_m3_per_h, rho, a, b, coeff_a, coeff_b, v_max_m3_per_h):
    """Inverse of eq. (18): the true flow (m3/h) behind an indication (m3/h).

    Eq. (18) is quadratic in the true flow v: A rho v**2 - B rho v_max v_i,rel v
    + (a - (1 - b) v_i,rel) = 0. The larger root is the meter's branch (for the ideal meter
    a = 0, b = 1, A = B it gives v = v_i).
    """
    vi_rel = vi_m3_per_h / v_max_m3_per_h
    lin = coeff_b * rho * v_max_m3_per_h * vi_rel
    const = a - (1.0 - b) * vi_rel
    disc = lin * lin - 4.0 * coeff_a * rho * const
    root = ca.sqrt(disc) if isinstance(disc, (ca.SX, ca.MX, ca.DM)) else np.sqrt(disc)
    return (lin + root) / (2.0 * coeff_a * rho)


def turbine_error(v_true_m3_per_h, rho, a, b, coeff_a, coeff_b, v_max_m3_per_h):
    """Relative error of the meter, (v_i - v) / v, from eq. (18)."""
    v_rel = v_true_m3_per_h / v_max_m3_per_h
    vi_rel = turbine_indicated_relative_flow(v_rel, rho, a, b, coeff_a, coeff_b, v_max_m3_per_h)
    return vi_rel / v_rel - 1.0


def meter_velocity_m_per_s(flow_m3_per_h, diameter_m):
    """Mean velocity v_A in the meter's cross-section A = pi d**2 / 4 (eq. 17)."""
    return flow_m3_per_h / 3600.0 / (math.pi / 4.0 * diameter_m ** 2)


def turbine_pressure_loss_pa(zeta, rho, flow_m3_per_h, diameter_m, velocity_width_m_per_s: float = 0.0):
    """Pressure loss of the meter, paper eq. (17): dp = zeta rho/2 v_A**2 (signed with the flow).

    The plant applies ``[upstream] meter_zeta`` on the feed-pipe velocity, so ``diameter_m`` is
    the pipe diameter when a fitted zeta is to go into the problem file.
    """
    return loss_pressure_drop_pa(zeta, rho, meter_velocity_m_per_s(flow_m3_per_h, diameter_m),
                                 velocity_width_m_per_s)


# ---- rotor dynamics ------------------------------------------------------------------------
#
# Eq. (18) is the steady state of a torque balance on the rotor. Written as
#
#     kappa dv_i,rel/dt = a + A rho v**2 - v_i,rel (1 - b + B rho v v_max),
#
# the right-hand side is the net torque in units of eq. (18): the driving term grows with
# rho v**2 and the fluid's restoring term with rho v v_i (Euler's turbine equation: the gas
# leaves the blades with the rotor's angular momentum), so the time constant
# kappa / (1 - b + B rho v v_max) falls as 1/(rho v), i.e. as one over the mass flow, and stays
# finite at zero flow (a spinning-down rotor held back by its bearings). For the ideal meter
# the law is dv_i/dt ~ rho v (v - v_i): the rotor speeds up faster at high flow than it slows
# down at low flow, so it over-registers a swinging flow, as real gas turbine meters do.
# ``kappa`` scales with (a, A, B, 1 - b) together, so the invariance of eq. (18) under a
# common factor carries over to the dynamics when kappa is set from a time constant.


def turbine_rotor_rate(vi_rel, v_rel, rho, a, b, coeff_a, coeff_b, v_max_m3_per_h, kappa_s):
    """Rate of change of the relative indication, d v_i,rel / dt (1/s), of the rotor law.

    Parameters
    ----------
    vi_rel : relative indicated flow (rotor speed in flow units over v_max).
    v_rel : true volume flow through the meter over v_max.
    rho : gas density at the meter (kg/m3).
    a, b, coeff_a, coeff_b, v_max_m3_per_h : eq. (18) as in :func:`turbine_indicated_relative_flow`.
    kappa_s : rotor inertia constant (s), see :func:`turbine_rotor_inertia_constant_s`.
    """
    v = v_rel * v_max_m3_per_h
    return (a + coeff_a * rho * v ** 2 - vi_rel * (1.0 - b + coeff_b * rho * v * v_max_m3_per_h)) / kappa_s


def turbine_rotor_time_constant_s(v_m3_per_h, rho, b, coeff_b, v_max_m3_per_h, kappa_s):
    """Time constant (s) of the rotor law at a true flow (m3/h) and density."""
    return kappa_s / (1.0 - b + coeff_b * rho * v_m3_per_h * v_max_m3_per_h)


def turbine_rotor_inertia_constant_s(time_constant_s, reference_mass_flow_kg_per_s, b, coeff_b, v_max_m3_per_h):
    """Inertia constant kappa (s) that gives ``time_constant_s`` at a reference mass flow.

    With rho v = 3600 mdot (v in m3/h, mdot in kg/s) the time constant depends on the mass
    flow only: tau(mdot) = kappa / (1 - b + 3600 B v_max mdot), close to tau_ref mdot_ref / mdot.
    """
    return time_constant_s * (1.0 - b + coeff_b * 3600.0 * reference_mass_flow_kg_per_s * v_max_m3_per_h)
