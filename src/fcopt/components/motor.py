"""Linear induction motor fed by a frequency inverter (paper eq. 16) and the inverter ramp."""

from __future__ import annotations

import math

from fcopt.components.smooth import logistic_step, smooth_max, smooth_min

#: 10-90 % rise of a logistic step equals 2 ln 9 times its scale.
_RISE_PER_SCALE = 2.0 * math.log(9.0)


def inverter_ramp(t_s, ramp_start_s, ramp_rise_time_s):
    """Fraction of the inverter's output reached at time ``t_s`` after release.

    The frequency inverter ramps its output up after release (the paper: the motor inactive
    for the first ~0.5 s, Fig. 9; a shorter rise gives a faster acceleration, Fig. 7).
    Modelled as a logistic step that
    reaches 10 % at ``ramp_start_s`` and 90 % one ``ramp_rise_time_s`` later (smooth, so the
    optimiser can use it as is).
    """
    scale = ramp_rise_time_s / _RISE_PER_SCALE
    centre = ramp_start_s + 0.5 * ramp_rise_time_s
    return logistic_step(t_s - centre, scale)


def motor_current_a(u_v, current_base_a, current_per_volt_a_per_v):
    """Motor current after the inverter's ramp, I = I_0 + c U.

    A V/f inverter keeps the flux constant, so its current grows with the control voltage
    (I_0 = 0); a current-controlled one drives one current at every voltage (c = 0).
    """
    return current_base_a + current_per_volt_a_per_v * u_v


def motor_force_n(v_m_per_s, u_v, alpha, current_a, magnetizing_current_a,
                  sync_velocity_m_per_s_v, friction_force_n):
    """Steady-state thrust of the linear motor, paper eq. (16).

    F = alpha (I - I_S) (v_S - v/U) + F_F. The paper prints the factor as (v/U - v_S) with
    a negative fitted alpha; fcopt keeps alpha > 0 so that the force is positive below the
    synchronous velocity v_S * U and falls steeply with velocity.

    Parameters
    ----------
    v_m_per_s : piston velocity.
    u_v : inverter control voltage (must stay away from 0: the law scales with 1/U).
    alpha : N s V / (m A).
    current_a, magnetizing_current_a : motor current I and magnetising current I_S (A).
    sync_velocity_m_per_s_v : normalised synchronous velocity v_S (m/s per V).
    friction_force_n : F_F (N).
    """
    return alpha * (current_a - magnetizing_current_a) * (sync_velocity_m_per_s_v - v_m_per_s / u_v) \
        + friction_force_n


def driven_thrust_n(law_force_n, ramp_fraction, max_force_n, width_n: float):
    """Thrust the inverter delivers: the law's, limited to +-max_force_n, scaled by its ramp.

    F = r(t) clamp(F_16, -F_max, F_max). The inverter's current limit caps the thrust at high
    slip, where eq. 16 (fitted near synchronism) would ask for more current than it gives; while
    the limit binds the thrust is the same at every control voltage, so is the start-up
    acceleration (paper Fig. 6), and a faster ramp accelerates harder (Fig. 7). The clamp is
    smoothed over ``width_n`` (0: exact).
    """
    upper = smooth_min(law_force_n, max_force_n, width_n)
    return ramp_fraction * smooth_max(upper, -max_force_n, width_n)


def motor_slip(v_m_per_s, u_v, sync_velocity_m_per_s_v):
    """Slip of the linear induction motor, 1 - v / (v_S U): 1 at standstill, 0 at synchronism.

    Eq. (16) is linear in the slip (F = alpha (I - I_S) v_S slip + F_F); the law holds over the
    slip range it was fitted over, and a negative slip means the motor brakes as a generator.
    """
    return 1.0 - v_m_per_s / (sync_velocity_m_per_s_v * u_v)
