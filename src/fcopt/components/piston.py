"""Resistance forces on the piston (paper eq. 13-15)."""

from __future__ import annotations

from fcopt.components.smooth import smooth_sign

STANDARD_GRAVITY_M_PER_S2 = 9.80665


def rolling_resistance_n(v_m_per_s, piston_mass_kg, rolling_coefficient, velocity_width_m_per_s: float):
    """F_R,P = c_R F_N sign(v) with F_N = m_P g (horizontal cylinder), paper eq. (14)."""
    return rolling_coefficient * piston_mass_kg * STANDARD_GRAVITY_M_PER_S2 * smooth_sign(
        v_m_per_s, velocity_width_m_per_s)


def cable_drag_n(s_m, v_m_per_s, cable_mass_kg, cable_length_m, velocity_width_m_per_s: float):
    """F_R,C = g m_C s / l, opposing the motion, paper eq. (15)."""
    return STANDARD_GRAVITY_M_PER_S2 * cable_mass_kg * s_m / cable_length_m * smooth_sign(
        v_m_per_s, velocity_width_m_per_s)
