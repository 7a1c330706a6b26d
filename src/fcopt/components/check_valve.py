"""Check valve in the piston, from volume 1 to volume 2, with hysteresis."""

from __future__ import annotations

import casadi as ca

from fcopt.components.smooth import logistic_step, smooth_one_sided_sqrt, smooth_relu

_OPEN_FRACTION_FLOOR = 1e-12


def check_valve_mass_flow(dp_pa, rho, open_fraction, area_m2, zeta, dp_width_pa: float):
    """Mass flow through the (partly) open check valve, volume 1 -> 2 only.

    m = f A sqrt(2 rho max(dp, 0) / zeta): a check valve passes no gas backwards, whatever
    its plate's position. ``open_fraction`` f is 1 when open and 0 when closed; the simulator
    switches its target by events with the exact hysteresis (opens at ``open_dp``, closes at
    ``close_dp``). The square root is smoothed over ``dp_width_pa`` (see
    :func:`~fcopt.components.smooth.smooth_one_sided_sqrt`), which keeps it >= 0 everywhere.
    """
    # the plate's open fraction decays towards 0 when it closes; an integrator can step a hair
    # below 0 (~1e-19), which must not turn into a backward flow. A smooth positive part of width
    # 1e-12 keeps the law smooth for the optimiser and equal to f for any f above ~1e-11.
    return smooth_relu(open_fraction, _OPEN_FRACTION_FLOOR) * area_m2 * ca.sqrt(2.0 * rho / zeta) \
        * smooth_one_sided_sqrt(dp_pa, dp_width_pa)


def smooth_open_fraction(dp_pa, close_dp_pa, valve_width_pa: float):
    """Smooth open fraction for the optimiser: the closing branch of the hysteresis.

    The valve starts open (the piston is held and the flow passes it) and, in a measuring
    run, closes once dp falls below ``close_dp_pa`` and does not reach ``open_dp`` again.
    On that branch the exact law is the step ``dp > close_dp``, approximated with a logistic
    of width ``valve_width_pa``. Whether the run really stays on that branch is checked by
    re-simulation with the exact hysteresis.
    """
    return logistic_step(dp_pa - close_dp_pa, valve_width_pa)
