"""Wall friction of pipe and cylinder flow (Darcy factor from Churchill's correlation)."""

from __future__ import annotations

import casadi as ca

from fcopt.components.smooth import smooth_abs


def darcy_friction_factor(reynolds, relative_roughness: float):
    """Darcy friction factor, smooth over laminar, transition and turbulent flow.

    Churchill (1977), *Chem. Eng.* 84(24): 91-92. Tends to 64/Re for Re -> 0 and to the
    Colebrook fully rough value for Re -> inf, with one differentiable formula in between.

    Parameters
    ----------
    reynolds : casadi expression or float
        Reynolds number, must be > 0 (callers pass a smoothed |Re|).
    relative_roughness : float
        Wall roughness over hydraulic diameter.
    """
    re = reynolds
    a = (2.457 * ca.log(1.0 / ((7.0 / re) ** 0.9 + 0.27 * relative_roughness))) ** 16
    b = (37530.0 / re) ** 16
    return 8.0 * ((8.0 / re) ** 12 + (a + b) ** -1.5) ** (1.0 / 12.0)


def friction_pressure_drop_pa(mass_flow_kg_per_s, rho, mu, diameter_m: float, area_m2: float,
                              length_m, roughness_m: float, velocity_width_m_per_s: float):
    """Pressure drop of wall friction over ``length_m`` of straight duct, signed with the flow.

    dp = lambda(Re) * L/D * rho/2 * v*|v|, with v = mdot / (rho A). For Re -> 0 this tends
    to the Hagen-Poiseuille drop 32 mu L v / D**2, linear in v, so the law stays smooth
    through zero flow; ``velocity_width_m_per_s`` only keeps Re away from 0 in the formula.
    """
    v = mass_flow_kg_per_s / (rho * area_m2)
    v_abs = smooth_abs(v, velocity_width_m_per_s) if velocity_width_m_per_s > 0 else smooth_abs(v, 1e-9)
    re = rho * v_abs * diameter_m / mu
    lam = darcy_friction_factor(re, roughness_m / diameter_m)
    return lam * length_m / diameter_m * 0.5 * rho * v * v_abs


def loss_pressure_drop_pa(zeta, rho, velocity, velocity_width_m_per_s: float):
    """Local loss dp = zeta * rho/2 * v*|v| (filter, turbine meter: paper eq. 17)."""
    return zeta * 0.5 * rho * velocity * smooth_abs(velocity, velocity_width_m_per_s)
