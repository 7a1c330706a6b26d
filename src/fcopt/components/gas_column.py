"""Finite-volume balances of a 1-D gas column on a staggered, possibly moving grid.

Scalars (density, temperature) sit at cell centres, mass flows on faces (paper Fig. 4). The
faces of a cylinder volume move with the piston, so every flux is taken *relative to its
moving face*, and each cell does the p dV work of its own change of length (arbitrary
Lagrangian-Eulerian form of paper eq. 10-12).

Kinetic energy is left out of the energy balance: at a gas velocity of ~1 m/s it is ~1e-6 of
the internal energy (a temperature effect of ~0.3 mK), while carrying it would need face
velocities in every cell balance.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from fcopt.errors import InputError


@dataclass(frozen=True)
class MediumFunctions:
    """Properties of a medium as CasADi Functions of (rho, T), derivatives included."""

    props: ca.Function  # (rho, T) -> (p, u, h, du_drho, du_dT, c, mu)

    def __call__(self, rho, T):
        """Return (p, u, h, du_drho, du_dT, c, mu) for symbolic or numeric (rho, T)."""
        return self.props(rho, T)


def medium_functions(medium) -> MediumFunctions:
    """Trace the medium's expressions once and take the derivatives by AD."""
    rho = ca.SX.sym("rho")
    T = ca.SX.sym("T")
    p = medium.pressure_pa(rho, T)
    u = medium.internal_energy_j_per_kg(rho, T)
    h = u + p / rho
    c = medium.speed_of_sound_m_per_s(rho, T)
    mu = medium.viscosity_pa_s(rho, T)
    props = ca.Function("medium_props", [rho, T],
                        [p, u, h, ca.jacobian(u, rho), ca.jacobian(u, T), c, mu],
                        ["rho", "T"], ["p", "u", "h", "du_drho", "du_dT", "c", "mu"])
    return MediumFunctions(props)


def cell_rates(rho, T, u, du_drho, du_dT, p, area_m2, length_m, dlength_dt,
               mass_in_rel, mass_out_rel, energy_in_w, energy_out_w):
    """Time derivatives of density and temperature of one finite-volume cell.

    Parameters
    ----------
    rho, T, u, du_drho, du_dT, p : cell state and its EOS values.
    area_m2, length_m, dlength_dt : cell cross-section, length and rate of change of length.
    mass_in_rel, mass_out_rel : net mass flows entering / leaving through the faces, taken
        relative to the moving faces, plus any sources and sinks (kg/s).
    energy_in_w, energy_out_w : enthalpy flows carried by those mass flows (W).

    Returns
    -------
    (drho_dt, dT_dt)
    """
    volume = area_m2 * length_m
    dm_dt = mass_in_rel - mass_out_rel
    dvolume_dt = area_m2 * dlength_dt
    # d(rho V)/dt = dm/dt
    drho_dt = (dm_dt - rho * dvolume_dt) / volume
    # d(m u)/dt = sum(mdot h) - p dV/dt  =>  m du/dt = dU/dt - u dm/dt
    dU_dt = energy_in_w - energy_out_w - p * dvolume_dt
    du_dt = (dU_dt - u * dm_dt) / (rho * volume)
    dT_dt = (du_dt - du_drho * drho_dt) / du_dT
    return drho_dt, dT_dt


def check_cells(n: int, what: str) -> None:
    """Refuse grids that cannot be built."""
    if n < 1:
        raise InputError(f"{what}: expected at least 1 cell, got {n}")
