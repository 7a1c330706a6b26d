"""Linear induction motor fed by a frequency inverter (paper eq. 16) and the inverter ramp."""

from __future__ import annotations

import math

from fcopt.components.smooth import logistic_step

#: 10-90 % rise of a logistic step equals 2 ln 9 times its scale.
_RISE_PER_SCALE = 2.0 * math.log(9.0)


def inverter_ramp(t_s, ramp_start_s, ramp_rise_time_s):
    """Fraction of the full motor current reached at time ``t_s`` after release.

    The inverter ramps the current up after release; the paper reports the motor inactive
    for the first ~0.5 s. Modelled as a logistic step that reaches 10 % at ``ramp_start_s``
    and 90 % one ``ramp_rise_time_s`` later (smooth, so the optimiser can use it as is).
    """
    scale = ramp_rise_time_s / _RISE_PER_SCALE
    centre = ramp_start_s + 0.5 * ramp_rise_time_s
    return logistic_step(t_s - centre, scale)


def motor_current_a(u_v, current_per_volt_a_per_v):
    """Motor current of the inverter's voltage-proportional (V/f) characteristic, I = c U."""
    return current_per_volt_a_per_v * u_v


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
