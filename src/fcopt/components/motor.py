"""Linear induction motor fed by a frequency inverter (paper eq. 16) and the inverter ramp."""

from __future__ import annotations

import math

from fcopt.components.smooth import logistic_step

#: 10-90 % rise of a logistic step equals 2 ln 9 times its scale.
_RISE_PER_SCALE = 2.0 * math.log(9.0)


def inverter_ramp(t_s, ramp_start_s, ramp_rise_time_s):
    """Fraction of the torque-producing current I - I_S reached at time ``t_s`` after release.

    The frequency inverter ramps its output up after release (the paper: the motor inactive
    for the first ~0.5 s, Fig. 9; a shorter rise gives a faster acceleration, Fig. 7); the
    torque-producing part of the current follows the ramp. Modelled as a logistic step that
    reaches 10 % at ``ramp_start_s`` and 90 % one ``ramp_rise_time_s`` later (smooth, so the
    optimiser can use it as is).
    """
    scale = ramp_rise_time_s / _RISE_PER_SCALE
    centre = ramp_start_s + 0.5 * ramp_rise_time_s
    return logistic_step(t_s - centre, scale)


def motor_force_n(v_m_per_s, u_v, alpha, current_a, magnetizing_current_a,
                  sync_velocity_m_per_s_v, friction_force_n, ramp_fraction=1.0):
    """Thrust of the linear motor, paper eq. (16), with the inverter's current ramp.

    F = alpha (I(t) - I_S) (v_S - v/U) + F_F with I(t) - I_S = r(t) (I - I_S): one motor
    current I once the ramp r(t) is complete. The paper prints the factor as (v/U - v_S) with
    a negative fitted alpha; fcopt keeps alpha > 0 so that the force is positive below the
    synchronous velocity v_S * U and falls steeply with velocity. At standstill the thrust,
    alpha (I - I_S) v_S r(t), does not depend on U: the start-up acceleration is the same at
    every control voltage (paper Fig. 6).

    Parameters
    ----------
    v_m_per_s : piston velocity.
    u_v : inverter control voltage (must stay away from 0: the law scales with 1/U).
    alpha : N s V / (m A).
    current_a, magnetizing_current_a : motor current I and magnetising current I_S (A).
    sync_velocity_m_per_s_v : normalised synchronous velocity v_S (m/s per V).
    friction_force_n : F_F (N).
    ramp_fraction : r(t) of :func:`inverter_ramp` (1 once the ramp is complete).
    """
    return alpha * (current_a - magnetizing_current_a) * ramp_fraction * (
        sync_velocity_m_per_s_v - v_m_per_s / u_v) + friction_force_n


def motor_slip(v_m_per_s, u_v, sync_velocity_m_per_s_v):
    """Slip of the linear induction motor, 1 - v / (v_S U): 1 at standstill, 0 at synchronism.

    Eq. (16) is linear in the slip (F = alpha (I - I_S) v_S slip + F_F); the law holds over the
    slip range it was fitted over, and a negative slip means the motor brakes as a generator.
    """
    return 1.0 - v_m_per_s / (sync_velocity_m_per_s_v * u_v)
