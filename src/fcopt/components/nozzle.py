"""Critical nozzle bank at the cylinder outlet (paper eq. 8-9; ISO 9300 as an option)."""

from __future__ import annotations

import math


def nozzle_mass_flow_constant_volume(rho_inlet, volume_flow_m3_per_s):
    """Critical flow as a constant volume flow at the nozzle inlet state: mdot = V_N rho."""
    return volume_flow_m3_per_s * rho_inlet


def iso9300_discharge_coefficient(reynolds, cd_a: float = 0.9959, cd_b: float = 2.720):
    """Discharge coefficient of a toroidal-throat venturi nozzle, Cd = a - b Re**-0.5."""
    return cd_a - cd_b * reynolds ** -0.5


def nozzle_mass_flow_iso9300(p0_pa, t0_k, throat_area_m2: float, critical_flow_factor: float,
                             specific_gas_constant: float, mu0_pa_s: float,
                             cd_a: float = 0.9959, cd_b: float = 2.720):
    """ISO 9300 critical flow: mdot = Cd C* A* p0 / sqrt(R T0).

    Cd(Re) is evaluated with the ideal mass flow (Cd = 1) in the throat Reynolds number
    4 mdot / (pi d mu0), an approximation whose effect on Cd is of order (1 - Cd) * 0.5 %.
    ``critical_flow_factor`` is the real-gas C* of the medium at the nominal state.
    """
    ideal = critical_flow_factor * throat_area_m2 * p0_pa / (specific_gas_constant * t0_k) ** 0.5
    throat_d = math.sqrt(4.0 * throat_area_m2 / math.pi)
    reynolds = 4.0 * ideal / (math.pi * throat_d * mu0_pa_s)
    return iso9300_discharge_coefficient(reynolds, cd_a, cd_b) * ideal
