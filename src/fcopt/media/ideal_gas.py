"""Calorically perfect ideal gas with Sutherland viscosity (ambient air)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from fcopt.errors import InputError
from fcopt.media.base import (
    MOLAR_GAS_CONSTANT_J_PER_MOL_K,
    GasProperties,
    Medium,
    finish_properties,
    log,
    sqrt,
    state_function,
)


@dataclass(frozen=True)
class IdealGas(Medium):
    """Ideal gas with constant heat capacities: p = rho R T, u = cv (T - T_ref).

    Reference state: u = 0 at ``T_ref_k`` and s = 0 at (``T_ref_k``, ``p_ref_pa``).
    Viscosity (Sutherland): mu = mu_ref (T/T_mu)^1.5 (T_mu + S) / (T + S).
    """

    name: str
    gas_constant_j_per_kg_k: float
    gamma: float
    sutherland_mu_ref_pa_s: float
    sutherland_T_ref_k: float
    sutherland_constant_k: float
    T_ref_k: float = 273.15
    p_ref_pa: float = 101325.0

    def __post_init__(self) -> None:
        checks = {
            "gas_constant_j_per_kg_k": self.gas_constant_j_per_kg_k > 0,
            "gamma": 1.0 < self.gamma <= 5.0 / 3.0,
            "sutherland_mu_ref_pa_s": self.sutherland_mu_ref_pa_s > 0,
            "sutherland_T_ref_k": self.sutherland_T_ref_k > 0,
            "sutherland_constant_k": self.sutherland_constant_k >= 0,
            "T_ref_k": self.T_ref_k > 0,
            "p_ref_pa": self.p_ref_pa > 0,
        }
        for key, ok in checks.items():
            value = getattr(self, key)
            if not (ok and math.isfinite(value)):
                raise InputError(f"IdealGas {self.name!r}: {key}={value!r} is not physical")

    @property
    def molar_mass_kg_per_mol(self) -> float:
        """M = R_u / R [kg/mol]."""
        return MOLAR_GAS_CONSTANT_J_PER_MOL_K / self.gas_constant_j_per_kg_k

    @property
    def cv_constant_j_per_kg_k(self) -> float:
        """cv = R / (gamma - 1) [J/(kg K)]."""
        return self.gas_constant_j_per_kg_k / (self.gamma - 1.0)

    @property
    def cp_constant_j_per_kg_k(self) -> float:
        """cp = gamma R / (gamma - 1) [J/(kg K)]."""
        return self.gamma * self.cv_constant_j_per_kg_k

    @property
    def rho_ref_kg_per_m3(self) -> float:
        """Density of the entropy reference state p_ref / (R T_ref) [kg/m3]."""
        return self.p_ref_pa / (self.gas_constant_j_per_kg_k * self.T_ref_k)

    @state_function
    def helmholtz_j_per_kg(self, rho, T):
        return self.internal_energy_j_per_kg(rho, T) - T * self.entropy_j_per_kg_k(rho, T)

    @state_function
    def pressure_pa(self, rho, T):
        return rho * self.gas_constant_j_per_kg_k * T

    @state_function
    def internal_energy_j_per_kg(self, rho, T):
        # 0 * rho keeps the result's type when only rho is symbolic
        return self.cv_constant_j_per_kg_k * (T - self.T_ref_k) + 0.0 * rho

    @state_function
    def enthalpy_j_per_kg(self, rho, T):
        return self.cp_constant_j_per_kg_k * T - self.cv_constant_j_per_kg_k * self.T_ref_k + 0.0 * rho

    @state_function
    def entropy_j_per_kg_k(self, rho, T):
        return self.cv_constant_j_per_kg_k * log(T / self.T_ref_k) - self.gas_constant_j_per_kg_k * log(
            rho / self.rho_ref_kg_per_m3
        )

    @state_function
    def speed_of_sound_m_per_s(self, rho, T):
        return sqrt(self.gamma * self.gas_constant_j_per_kg_k * T) + 0.0 * rho

    @state_function
    def viscosity_pa_s(self, rho, T):
        s = self.sutherland_constant_k
        t_mu = self.sutherland_T_ref_k
        return self.sutherland_mu_ref_pa_s * (T / t_mu) ** 1.5 * (t_mu + s) / (T + s) + 0.0 * rho

    @state_function
    def cv_j_per_kg_k(self, rho, T):
        return self.cv_constant_j_per_kg_k + 0.0 * (rho + T)

    @state_function
    def cp_j_per_kg_k(self, rho, T):
        return self.cp_constant_j_per_kg_k + 0.0 * (rho + T)

    @state_function
    def du_drho(self, rho, T):
        return 0.0 * (rho + T)

    @state_function
    def dp_drho(self, rho, T):
        return self.gas_constant_j_per_kg_k * T + 0.0 * rho

    @state_function
    def dp_dT(self, rho, T):
        return self.gas_constant_j_per_kg_k * rho + 0.0 * T

    def properties(self, rho, T) -> GasProperties:
        return finish_properties(GasProperties(
            pressure_pa=self.pressure_pa(rho, T),
            internal_energy_j_per_kg=self.internal_energy_j_per_kg(rho, T),
            enthalpy_j_per_kg=self.enthalpy_j_per_kg(rho, T),
            entropy_j_per_kg_k=self.entropy_j_per_kg_k(rho, T),
            speed_of_sound_m_per_s=self.speed_of_sound_m_per_s(rho, T),
            viscosity_pa_s=self.viscosity_pa_s(rho, T),
            cv_j_per_kg_k=self.cv_j_per_kg_k(rho, T),
            cp_j_per_kg_k=self.cp_j_per_kg_k(rho, T),
            dp_drho_pa_m3_per_kg=self.dp_drho(rho, T),
            dp_dT_pa_per_k=self.dp_dT(rho, T),
            du_drho_j_m3_per_kg2=self.du_drho(rho, T),
        ), rho, T)


def ideal_air() -> IdealGas:
    """Dry air as an ideal gas: R = 287.05 J/(kg K), gamma = 1.4, Sutherland viscosity.

    Sutherland constants (White, Viscous Fluid Flow): mu_ref = 1.716e-5 Pa s at 273.15 K,
    S = 110.4 K, giving 1.813e-5 Pa s at 293.15 K.
    """
    return IdealGas(
        name="air",
        gas_constant_j_per_kg_k=287.05,
        gamma=1.4,
        sutherland_mu_ref_pa_s=1.716e-5,
        sutherland_T_ref_k=273.15,
        sutherland_constant_k=110.4,
    )
