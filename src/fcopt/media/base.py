"""Common interface of all gas models and the numeric helpers built on it.

Every property method takes the plant's per-cell states (density ``rho`` [kg/m3],
temperature ``T`` [K]) and returns a plain differentiable expression. Accepted inputs:
CasADi ``SX``/``MX``/``DM`` (the result has the same CasADi type), Python or numpy scalars
(the result is a Python ``float``) and numpy arrays (elementwise, an ``ndarray``).

The numeric helpers (:meth:`Medium.density_kg_per_m3`, :meth:`Medium.critical_flow_state`)
work on floats only and are written once here, on top of a subclass's expressions, so that
the ideal and the real gas share one root-finding procedure.
"""

from __future__ import annotations

import abc
import functools
import math
import numbers
from dataclasses import dataclass
from typing import Any, Callable

import casadi as ca
import numpy as np
from scipy.optimize import brentq

from fcopt.errors import InputError, SolverError

#: Molar gas constant, CODATA 2018 [J/(mol K)].
MOLAR_GAS_CONSTANT_J_PER_MOL_K = 8.314462618

_CASADI_TYPES = (ca.SX, ca.MX, ca.DM)

# Newton on p(rho, T) = p converges quadratically from the ideal-gas guess; 50 steps only
# guard against a model evaluated where it is not single-phase gas.
_MAX_NEWTON_STEPS = 50
_NEWTON_RTOL = 1e-13


def log(x):
    """Natural logarithm that keeps CasADi types and never sends them to numpy."""
    return ca.log(x) if isinstance(x, _CASADI_TYPES) else np.log(x)


def sqrt(x):
    """Square root that keeps CasADi types and never sends them to numpy."""
    return ca.sqrt(x) if isinstance(x, _CASADI_TYPES) else np.sqrt(x)


def _is_real_scalar(x: Any) -> bool:
    if isinstance(x, bool):
        return False
    if isinstance(x, numbers.Real):
        return True
    return isinstance(x, np.ndarray) and x.ndim == 0


def state_function(method: Callable) -> Callable:
    """Decorate a ``(self, rho, T)`` property so scalar input gives a Python float."""

    @functools.wraps(method)
    def wrapper(self, rho, T):
        out = method(self, rho, T)
        if _is_real_scalar(rho) and _is_real_scalar(T):
            return float(out)
        return out

    return wrapper


def _positive_finite(value: Any, argument: str, caller: str) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{caller}: {argument} must be a number, got {value!r}") from None
    if not math.isfinite(x) or x <= 0.0:
        raise InputError(f"{caller}: {argument} must be finite and > 0, got {value!r}")
    return x


@dataclass(frozen=True)
class GasProperties:
    """All properties of one state (rho, T), built from shared subexpressions.

    Fields have the type of the input (CasADi expression, float or array).
    """

    pressure_pa: Any
    internal_energy_j_per_kg: Any
    enthalpy_j_per_kg: Any
    entropy_j_per_kg_k: Any
    speed_of_sound_m_per_s: Any
    viscosity_pa_s: Any
    cv_j_per_kg_k: Any
    cp_j_per_kg_k: Any
    dp_drho_pa_m3_per_kg: Any
    dp_dT_pa_per_k: Any
    du_drho_j_m3_per_kg2: Any


def finish_properties(props: GasProperties, rho, T) -> GasProperties:
    """Turn every field into a Python float when (rho, T) are scalars."""
    if _is_real_scalar(rho) and _is_real_scalar(T):
        return GasProperties(**{k: float(v) for k, v in vars(props).items()})
    return props


@dataclass(frozen=True)
class CriticalFlowState:
    """Sonic throat state of an isentropic expansion from rest (ISO 9300).

    ``critical_flow_factor`` is C* = rho* c* sqrt(R T0) / p0 with R the medium's specific
    gas constant, so that the ideal mass flow is C* A* p0 / sqrt(R T0).
    """

    critical_flow_factor: float
    p0_pa: float
    T0_k: float
    rho0_kg_per_m3: float
    p_throat_pa: float
    T_throat_k: float
    rho_throat_kg_per_m3: float
    speed_of_sound_throat_m_per_s: float


@dataclass(frozen=True)
class ValidRange:
    """Region in (p, T) where a fitted model was checked against its reference.

    p_max(T) = min(p_max_pa, p_max_at_T_min_pa + p_max_slope_pa_per_k (T - T_min_k)); the low
    temperature edge is cut diagonally because only expanded (cold) states from a nozzle
    reach it. There is no lower pressure bound: the residual Helmholtz energy vanishes
    like rho, so the model tends to the (fitted) ideal gas.
    """

    T_min_k: float
    T_max_k: float
    p_max_pa: float
    p_max_at_T_min_pa: float
    p_max_slope_pa_per_k: float

    def p_limit_pa(self, T_k: float) -> float:
        """Largest pressure covered at temperature ``T_k``."""
        return min(self.p_max_pa, self.p_max_at_T_min_pa + self.p_max_slope_pa_per_k * (T_k - self.T_min_k))

    def contains(self, p_pa: float, T_k: float) -> bool:
        """True if (p, T) lies in the region (boundaries included, 1e-9 relative slack)."""
        slack = 1e-9
        if not self.T_min_k * (1 - slack) <= T_k <= self.T_max_k * (1 + slack):
            return False
        return p_pa <= self.p_limit_pa(T_k) * (1 + slack)

    def describe(self) -> str:
        """One-line human-readable description."""
        return (
            f"T = {self.T_min_k:g}..{self.T_max_k:g} K, p <= {self.p_max_pa / 1e5:g} bar "
            f"(<= {self.p_max_at_T_min_pa / 1e5:g} bar + {self.p_max_slope_pa_per_k / 1e5:g} bar/K "
            f"above {self.T_min_k:g} K)"
        )


class Medium(abc.ABC):
    """A single-phase gas described by a Helmholtz energy a(rho, T).

    Concrete media are frozen dataclasses that provide ``name``,
    ``molar_mass_kg_per_mol`` and ``gas_constant_j_per_kg_k`` (specific, R_u / M).
    """

    name: str
    molar_mass_kg_per_mol: float
    gas_constant_j_per_kg_k: float

    #: Region where the model is trusted; ``None`` means any positive p and T.
    valid_range: ValidRange | None = None

    # ---- expressions (subclasses) -------------------------------------------------------
    @abc.abstractmethod
    def helmholtz_j_per_kg(self, rho, T):
        """Specific Helmholtz energy a = u - T s [J/kg]."""

    @abc.abstractmethod
    def pressure_pa(self, rho, T):
        """Pressure p = rho^2 (da/drho)_T [Pa]."""

    @abc.abstractmethod
    def internal_energy_j_per_kg(self, rho, T):
        """Specific internal energy u [J/kg] (reference state: see the concrete class)."""

    @abc.abstractmethod
    def entropy_j_per_kg_k(self, rho, T):
        """Specific entropy s = -(da/dT)_rho [J/(kg K)]."""

    @abc.abstractmethod
    def speed_of_sound_m_per_s(self, rho, T):
        """Speed of sound c = sqrt((dp/drho)_s) [m/s]."""

    @abc.abstractmethod
    def viscosity_pa_s(self, rho, T):
        """Dynamic viscosity mu [Pa s]."""

    @abc.abstractmethod
    def cv_j_per_kg_k(self, rho, T):
        """Isochoric heat capacity cv = (du/dT)_rho [J/(kg K)]."""

    @abc.abstractmethod
    def du_drho(self, rho, T):
        """(du/drho)_T [J m3/kg2]; zero for an ideal gas."""

    @abc.abstractmethod
    def dp_drho(self, rho, T):
        """(dp/drho)_T [Pa m3/kg]."""

    @abc.abstractmethod
    def dp_dT(self, rho, T):
        """(dp/dT)_rho [Pa/K]."""

    @abc.abstractmethod
    def properties(self, rho, T) -> GasProperties:
        """All properties at once, sharing subexpressions (cheaper SX graphs)."""

    # ---- expressions derived here --------------------------------------------------------
    @state_function
    def enthalpy_j_per_kg(self, rho, T):
        """Specific enthalpy h = u + p / rho [J/kg]."""
        return self.internal_energy_j_per_kg(rho, T) + self.pressure_pa(rho, T) / rho

    def du_dT(self, rho, T):
        """(du/dT)_rho = cv [J/(kg K)]; alias of :meth:`cv_j_per_kg_k`."""
        return self.cv_j_per_kg_k(rho, T)

    @state_function
    def cp_j_per_kg_k(self, rho, T):
        """Isobaric heat capacity cp = cv + T (dp/dT)^2 / (rho^2 (dp/drho)) [J/(kg K)]."""
        dp_dT = self.dp_dT(rho, T)
        return self.cv_j_per_kg_k(rho, T) + T * dp_dT * dp_dT / (rho * rho * self.dp_drho(rho, T))

    @state_function
    def heat_capacity_ratio(self, rho, T):
        """gamma = cp / cv [-]."""
        return self.cp_j_per_kg_k(rho, T) / self.cv_j_per_kg_k(rho, T)

    # ---- numeric helpers (floats) ---------------------------------------------------------
    def check_state(self, p_pa: float, T_k: float, caller: str = "check_state") -> None:
        """Raise InputError if (p, T) is outside :attr:`valid_range`."""
        if self.valid_range is not None and not self.valid_range.contains(p_pa, T_k):
            raise InputError(
                f"{caller}: state p_pa={p_pa:.6g}, T_k={T_k:.6g} is outside the validated range of "
                f"medium {self.name!r} ({self.valid_range.describe()})"
            )

    def density_kg_per_m3(self, p_pa: float, T_k: float) -> float:
        """Density from pressure and temperature by Newton's method on the EOS [kg/m3].

        Raises InputError for non-positive input or a state outside :attr:`valid_range`,
        SolverError if Newton fails (only possible outside the single-phase region).
        """
        caller = "density_kg_per_m3"
        p = _positive_finite(p_pa, "p_pa", caller)
        T = _positive_finite(T_k, "T_k", caller)
        self.check_state(p, T, caller)
        return self._density_newton(p, T, caller)

    def _density_newton(self, p: float, T: float, caller: str) -> float:
        rho = p / (self.gas_constant_j_per_kg_k * T)
        for _ in range(_MAX_NEWTON_STEPS):
            slope = float(self.dp_drho(rho, T))
            if not slope > 0.0:
                raise SolverError(
                    f"{caller}: (dp/drho)_T = {slope:.3g} <= 0 at rho={rho:.6g} kg/m3, T={T:.6g} K "
                    f"for medium {self.name!r}: not a stable gas state"
                )
            rho_new = rho - (float(self.pressure_pa(rho, T)) - p) / slope
            if rho_new <= 0.0:
                rho_new = 0.5 * rho  # keep the iterate physical; Newton resumes from here
            if abs(rho_new - rho) <= _NEWTON_RTOL * rho:
                return rho_new
            rho = rho_new
        raise SolverError(f"{caller}: Newton did not converge for p={p:.6g} Pa, T={T:.6g} K ({self.name!r})")

    def _temperature_on_isentrope(self, rho: float, s_target: float, T_guess: float) -> float:
        """T with s(rho, T) = s_target; Newton using (ds/dT)_rho = cv / T > 0."""
        T = T_guess
        for _ in range(_MAX_NEWTON_STEPS):
            ds = float(self.entropy_j_per_kg_k(rho, T)) - s_target
            T_new = T - ds * T / float(self.cv_j_per_kg_k(rho, T))
            if T_new <= 0.0:
                T_new = 0.5 * T
            if abs(T_new - T) <= _NEWTON_RTOL * T:
                return T_new
            T = T_new
        raise SolverError(f"isentrope: Newton on T did not converge at rho={rho:.6g} kg/m3 ({self.name!r})")

    def critical_flow_state(self, p0_pa: float, T0_k: float) -> CriticalFlowState:
        """Sonic state of the isentropic expansion from stagnation (p0, T0), on this EOS.

        Along the isentrope s = s0 (parametrised by density) the root of
        h0 - h - c^2 / 2 = 0 is the throat, where the mass flux rho c is largest.
        """
        caller = "critical_flow_factor"
        p0 = _positive_finite(p0_pa, "p0_pa", caller)
        T0 = _positive_finite(T0_k, "T0_k", caller)
        self.check_state(p0, T0, caller)
        rho0 = self._density_newton(p0, T0, caller)
        s0 = float(self.entropy_j_per_kg_k(rho0, T0))
        h0 = float(self.enthalpy_j_per_kg(rho0, T0))
        gamma0 = float(self.heat_capacity_ratio(rho0, T0))

        def temperature(rho: float) -> float:
            # ideal-gas isentrope as the first guess: T ~ rho^(gamma-1)
            return self._temperature_on_isentrope(rho, s0, T0 * (rho / rho0) ** (gamma0 - 1.0))

        def sonic_residual(rho: float) -> float:
            T = temperature(rho)
            c = float(self.speed_of_sound_m_per_s(rho, T))
            return h0 - float(self.enthalpy_j_per_kg(rho, T)) - 0.5 * c * c

        # The ideal-gas throat density ratio (2/(gamma+1))^(1/(gamma-1)) is 0.58..0.65 for
        # gamma = 1.1..1.67; [0.45, 0.9] brackets it with margin for real-gas effects.
        lo, hi = 0.45 * rho0, 0.9 * rho0
        f_lo, f_hi = sonic_residual(lo), sonic_residual(hi)
        if not (f_lo > 0.0 > f_hi):
            raise SolverError(
                f"{caller}: no sonic state bracketed for p0={p0:.6g} Pa, T0={T0:.6g} K ({self.name!r})"
            )
        rho_t = brentq(sonic_residual, lo, hi, xtol=1e-14 * rho0, rtol=1e-14, maxiter=200)
        T_t = temperature(rho_t)
        c_t = float(self.speed_of_sound_m_per_s(rho_t, T_t))
        p_t = float(self.pressure_pa(rho_t, T_t))
        if self.valid_range is not None and not self.valid_range.contains(p_t, T_t):
            raise InputError(
                f"{caller}: expansion from p0_pa={p0:.6g}, T0_k={T0:.6g} reaches the throat state "
                f"p={p_t:.6g} Pa, T={T_t:.6g} K outside the validated range of {self.name!r} "
                f"({self.valid_range.describe()})"
            )
        c_star = rho_t * c_t * math.sqrt(self.gas_constant_j_per_kg_k * T0) / p0
        return CriticalFlowState(
            critical_flow_factor=c_star,
            p0_pa=p0,
            T0_k=T0,
            rho0_kg_per_m3=rho0,
            p_throat_pa=p_t,
            T_throat_k=T_t,
            rho_throat_kg_per_m3=rho_t,
            speed_of_sound_throat_m_per_s=c_t,
        )

    def critical_flow_factor(self, p0_pa: float, T0_k: float) -> float:
        """Real-gas critical flow factor C*(p0, T0) of ISO 9300 [-]."""
        return self.critical_flow_state(p0_pa, T0_k).critical_flow_factor
