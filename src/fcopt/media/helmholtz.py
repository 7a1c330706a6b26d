"""Real gas from a fitted reduced Helmholtz energy (surrogate of CoolProp's HEOS).

a(rho, T) = a0(rho, T) + R T alpha_r(delta, tau),  delta = rho / rho_red, tau = T_red / T,

alpha_r = sum_{i=1..I} sum_{j=0..J} n_ij delta^i tau^j, and a0 the ideal gas with
cp0(T)/R = sum_k c_k (T / T_cp)^k. Every property is a closed-form derivative of this one
function (hand-written, checked against CasADi AD in the tests), so the set is
thermodynamically consistent by construction. Coefficients come from
``tools/make_gas_surrogate.py`` (see docs/media.md); this module never imports CoolProp.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, Callable, Mapping

from fcopt.errors import InputError
from fcopt.media.base import GasProperties, Medium, ValidRange, finish_properties, log, sqrt, state_function

SCHEMA = "fcopt.media.helmholtz_surrogate/1"

# Factor that a derivative brings down on the term delta^d tau^t, for the reduced
# combinations used below (A = delta a_d, B = delta^2 a_dd, C = tau a_t, D = tau^2 a_tt,
# E = delta tau a_dt, with a = alpha_r).
_FACTORS: dict[str, Callable[[int, int], float]] = {
    "a": lambda d, t: 1.0,
    "A": lambda d, t: float(d),
    "B": lambda d, t: float(d * (d - 1)),
    "C": lambda d, t: float(t),
    "D": lambda d, t: float(t * (t - 1)),
    "E": lambda d, t: float(d * t),
}


def _horner(x, coefficients):
    """sum_k coefficients[k] x^k by Horner's scheme (works for floats and CasADi)."""
    out = 0.0
    for c in reversed(coefficients):
        out = out * x + c
    return out


def _double_sum(delta, tau, n_rows, factor: Callable[[int, int], float]):
    """sum_{i>=1} sum_{j>=0} factor(i, j) n_ij delta^i tau^j, nested Horner."""
    out = 0.0
    for i in reversed(range(len(n_rows))):
        row = [factor(i + 1, j) * n for j, n in enumerate(n_rows[i])]
        out = (out + _horner(tau, row)) * delta
    return out


def _matrix(value: Any, key: str) -> tuple[tuple[float, ...], ...]:
    try:
        rows = tuple(tuple(float(x) for x in row) for row in value)
    except (TypeError, ValueError):
        raise InputError(f"gas surrogate: {key} must be a list of lists of numbers") from None
    if not rows or len({len(r) for r in rows}) != 1 or not rows[0]:
        raise InputError(f"gas surrogate: {key} must be a non-empty rectangular matrix")
    if not all(math.isfinite(x) for r in rows for x in r):
        raise InputError(f"gas surrogate: {key} has non-finite entries")
    return rows


def _vector(value: Any, key: str) -> tuple[float, ...]:
    try:
        vec = tuple(float(x) for x in value)
    except (TypeError, ValueError):
        raise InputError(f"gas surrogate: {key} must be a list of numbers") from None
    if not vec or not all(math.isfinite(x) for x in vec):
        raise InputError(f"gas surrogate: {key} must be a non-empty list of finite numbers")
    return vec


@dataclass(frozen=True)
class HelmholtzGas(Medium):
    """Real gas with a polynomial residual Helmholtz energy; see the module docstring.

    Reference state: the ideal-gas part has u0 = 0 at ``T_ref_k`` and s0 = 0 at
    (``T_ref_k``, ``p_ref_pa``); the real-gas u, h, s add the residual parts, so only
    differences are meaningful (as with any EOS). Viscosity: a fitted surrogate
    mu = sum_k g_k (T/T_mu)^k + sum_ij e_ij delta^i tau^j.
    """

    name: str
    molar_mass_kg_per_mol: float
    gas_constant_j_per_kg_k: float
    T_red_k: float
    rho_red_kg_per_m3: float
    residual_n: tuple[tuple[float, ...], ...]
    cp0_T_scale_k: float
    cp0_over_r: tuple[float, ...]
    viscosity_T_scale_k: float
    viscosity_dilute_pa_s: tuple[float, ...]
    viscosity_residual_pa_s: tuple[tuple[float, ...], ...]
    valid_range: ValidRange
    T_ref_k: float = 273.15
    p_ref_pa: float = 101325.0
    description: str = ""
    #: The JSON's provenance and measured errors, for reports (not used in computations).
    metadata: Mapping[str, Any] = field(default_factory=dict, compare=False, repr=False)

    # ---- construction -------------------------------------------------------------------
    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "HelmholtzGas":
        """Build from the JSON structure written by ``tools/make_gas_surrogate.py``."""
        if data.get("schema") != SCHEMA:
            raise InputError(f"gas surrogate: key 'schema' must be {SCHEMA!r}, got {data.get('schema')!r}")
        try:
            res = data["residual_helmholtz"]
            cp0 = data["ideal_gas_cp"]
            visc = data["viscosity"]
            vr = data["valid_range"]
            ref = data["reference_state"]
            return cls(
                name=str(data["name"]),
                molar_mass_kg_per_mol=float(data["molar_mass_kg_per_mol"]),
                gas_constant_j_per_kg_k=float(data["molar_gas_constant_j_per_mol_k"])
                / float(data["molar_mass_kg_per_mol"]),
                T_red_k=float(res["T_red_k"]),
                rho_red_kg_per_m3=float(res["rho_red_kg_per_m3"]),
                residual_n=_matrix(res["n"], "residual_helmholtz.n"),
                cp0_T_scale_k=float(cp0["T_scale_k"]),
                cp0_over_r=_vector(cp0["cp0_over_r"], "ideal_gas_cp.cp0_over_r"),
                viscosity_T_scale_k=float(visc["T_scale_k"]),
                viscosity_dilute_pa_s=_vector(visc["dilute_pa_s"], "viscosity.dilute_pa_s"),
                viscosity_residual_pa_s=_matrix(visc["residual_pa_s"], "viscosity.residual_pa_s"),
                valid_range=ValidRange(
                    T_min_k=float(vr["T_min_k"]),
                    T_max_k=float(vr["T_max_k"]),
                    p_max_pa=float(vr["p_max_pa"]),
                    p_max_at_T_min_pa=float(vr["p_max_at_T_min_pa"]),
                    p_max_slope_pa_per_k=float(vr["p_max_slope_pa_per_k"]),
                ),
                T_ref_k=float(ref["T_k"]),
                p_ref_pa=float(ref["p_pa"]),
                description=str(data.get("description", "")),
                metadata=MappingProxyType({k: data[k] for k in ("reference", "fit", "max_errors") if k in data}),
            )
        except KeyError as exc:
            raise InputError(f"gas surrogate {data.get('name', '?')!r}: missing key {exc.args[0]!r}") from None

    @classmethod
    def from_json(cls, path: str | Path) -> "HelmholtzGas":
        """Load a coefficient file written by ``tools/make_gas_surrogate.py``."""
        path = Path(path)
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            raise InputError(f"gas surrogate file {path}: cannot be read as JSON ({exc})") from None
        return cls.from_dict(data)

    def __post_init__(self) -> None:
        for key in ("molar_mass_kg_per_mol", "gas_constant_j_per_kg_k", "T_red_k", "rho_red_kg_per_m3",
                    "cp0_T_scale_k", "viscosity_T_scale_k", "T_ref_k", "p_ref_pa"):
            value = getattr(self, key)
            if not (math.isfinite(value) and value > 0):
                raise InputError(f"gas surrogate {self.name!r}: {key}={value!r} must be finite and > 0")

    # ---- building blocks ------------------------------------------------------------------
    def _reduced(self, rho, T):
        return rho / self.rho_red_kg_per_m3, self.T_red_k / T

    def _alpha_r(self, delta, tau, kind: str):
        return _double_sum(delta, tau, self.residual_n, _FACTORS[kind])

    def _cp0_over_r(self, T):
        return _horner(T / self.cp0_T_scale_k, self.cp0_over_r)

    def _h0_integral_over_r(self, T):
        """int cp0/R dT (antiderivative without constant) [K]."""
        ts = self.cp0_T_scale_k
        coeffs = [0.0] + [c * ts / (k + 1) for k, c in enumerate(self.cp0_over_r)]
        return _horner(T / ts, coeffs)

    def _s0_integral_over_r(self, T):
        """int cp0/(R T) dT (antiderivative without constant) [-]."""
        theta = T / self.cp0_T_scale_k
        coeffs = [0.0] + [c / k for k, c in enumerate(self.cp0_over_r) if k >= 1]
        return self.cp0_over_r[0] * log(theta) + _horner(theta, coeffs)

    def _u0(self, T):
        r = self.gas_constant_j_per_kg_k
        return r * (self._h0_integral_over_r(T) - self._h0_integral_over_r(self.T_ref_k)) - r * (T - self.T_ref_k)

    def _s0(self, rho, T):
        r = self.gas_constant_j_per_kg_k
        rho_ref = self.p_ref_pa / (r * self.T_ref_k)
        # s0 = int cp0/T dT - R ln(p/p_ref) with p = rho R T
        return r * (
            self._s0_integral_over_r(T)
            - self._s0_integral_over_r(self.T_ref_k)
            - log(rho * T / (rho_ref * self.T_ref_k))
        )

    # ---- expressions ----------------------------------------------------------------------
    @state_function
    def helmholtz_j_per_kg(self, rho, T):
        delta, tau = self._reduced(rho, T)
        return self._u0(T) - T * self._s0(rho, T) + self.gas_constant_j_per_kg_k * T * self._alpha_r(delta, tau, "a")

    @state_function
    def pressure_pa(self, rho, T):
        delta, tau = self._reduced(rho, T)
        return rho * self.gas_constant_j_per_kg_k * T * (1.0 + self._alpha_r(delta, tau, "A"))

    @state_function
    def compressibility_factor(self, rho, T):
        """Z = p / (rho R T) [-]."""
        delta, tau = self._reduced(rho, T)
        return 1.0 + self._alpha_r(delta, tau, "A")

    @state_function
    def internal_energy_j_per_kg(self, rho, T):
        delta, tau = self._reduced(rho, T)
        return self._u0(T) + self.gas_constant_j_per_kg_k * T * self._alpha_r(delta, tau, "C")

    @state_function
    def enthalpy_j_per_kg(self, rho, T):
        delta, tau = self._reduced(rho, T)
        r = self.gas_constant_j_per_kg_k
        return self._u0(T) + r * T * (1.0 + self._alpha_r(delta, tau, "C") + self._alpha_r(delta, tau, "A"))

    @state_function
    def entropy_j_per_kg_k(self, rho, T):
        delta, tau = self._reduced(rho, T)
        residual = self._alpha_r(delta, tau, "C") - self._alpha_r(delta, tau, "a")
        return self._s0(rho, T) + self.gas_constant_j_per_kg_k * residual

    @state_function
    def cv_j_per_kg_k(self, rho, T):
        delta, tau = self._reduced(rho, T)
        r = self.gas_constant_j_per_kg_k
        return r * (self._cp0_over_r(T) - 1.0 - self._alpha_r(delta, tau, "D"))

    @state_function
    def du_drho(self, rho, T):
        delta, tau = self._reduced(rho, T)
        return self.gas_constant_j_per_kg_k * T / rho * self._alpha_r(delta, tau, "E")

    @state_function
    def dp_drho(self, rho, T):
        delta, tau = self._reduced(rho, T)
        a_ = self._alpha_r(delta, tau, "A")
        b_ = self._alpha_r(delta, tau, "B")
        return self.gas_constant_j_per_kg_k * T * (1.0 + 2.0 * a_ + b_)

    @state_function
    def dp_dT(self, rho, T):
        delta, tau = self._reduced(rho, T)
        a_, e_ = self._alpha_r(delta, tau, "A"), self._alpha_r(delta, tau, "E")
        return rho * self.gas_constant_j_per_kg_k * (1.0 + a_ - e_)

    @state_function
    def speed_of_sound_m_per_s(self, rho, T):
        delta, tau = self._reduced(rho, T)
        r = self.gas_constant_j_per_kg_k
        a_, b_, e_ = (self._alpha_r(delta, tau, kind) for kind in "ABE")
        cv = r * (self._cp0_over_r(T) - 1.0 - self._alpha_r(delta, tau, "D"))
        dp_dT = rho * r * (1.0 + a_ - e_)
        # (dp/drho)_s = (dp/drho)_T + T (dp/dT)^2 / (rho^2 cv)
        return sqrt(r * T * (1.0 + 2.0 * a_ + b_) + T * dp_dT * dp_dT / (rho * rho * cv))

    @state_function
    def viscosity_pa_s(self, rho, T):
        delta, tau = self._reduced(rho, T)
        dilute = _horner(T / self.viscosity_T_scale_k, self.viscosity_dilute_pa_s)
        return dilute + _double_sum(delta, tau, self.viscosity_residual_pa_s, _FACTORS["a"])

    def properties(self, rho, T) -> GasProperties:
        delta, tau = self._reduced(rho, T)
        r = self.gas_constant_j_per_kg_k
        ar = {kind: self._alpha_r(delta, tau, kind) for kind in _FACTORS}
        rt = r * T
        p = rho * rt * (1.0 + ar["A"])
        u0 = self._u0(T)
        u = u0 + rt * ar["C"]
        cv = r * (self._cp0_over_r(T) - 1.0 - ar["D"])
        dp_drho = rt * (1.0 + 2.0 * ar["A"] + ar["B"])
        dp_dT = rho * r * (1.0 + ar["A"] - ar["E"])
        # (dp/drho)_s = (dp/drho)_T + T (dp/dT)^2 / (rho^2 cv)
        c2 = dp_drho + T * dp_dT * dp_dT / (rho * rho * cv)
        return finish_properties(GasProperties(
            pressure_pa=p,
            internal_energy_j_per_kg=u,
            enthalpy_j_per_kg=u + rt * (1.0 + ar["A"]),
            entropy_j_per_kg_k=self._s0(rho, T) + r * (ar["C"] - ar["a"]),
            speed_of_sound_m_per_s=sqrt(c2),
            viscosity_pa_s=self.viscosity_pa_s(rho, T),
            cv_j_per_kg_k=cv,
            cp_j_per_kg_k=cv + T * dp_dT * dp_dT / (rho * rho * dp_drho),
            dp_drho_pa_m3_per_kg=dp_drho,
            dp_dT_pa_per_k=dp_dT,
            du_drho_j_m3_per_kg2=rt / rho * ar["E"],
        ), rho, T)
