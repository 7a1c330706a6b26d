"""Regenerate the real-gas surrogate coefficients in src/fcopt/data/ from CoolProp (HEOS).

    python tools/make_gas_surrogate.py                     # all built-in real gases
    python tools/make_gas_surrogate.py --fluid methane     # one of them
    python tools/make_gas_surrogate.py --out-dir /tmp/x    # write elsewhere

For each gas it fits, by linear least squares,
  * the residual reduced Helmholtz energy alpha_r = sum n_ij delta^i tau^j (i = 1..5,
    j = 0..4) to CoolProp's alpha_r and its derivative combinations (Z - 1, rho^2 d2/drho2,
    residual u, cv and dp/dT parts), which are all linear in n_ij;
  * cp0(T)/R as a polynomial in T/300 K (degree 4) to CoolProp's ideal-gas cp;
  * a viscosity surrogate mu = sum g_k (T/300 K)^k + sum e_ij delta^i tau^j (relative LSQ),
then checks the runtime model (fcopt.media.HelmholtzGas, built from the new coefficients)
against CoolProp on grids that do not coincide with the fit points, and writes the JSON with
the fit region, the CoolProp version and the measured maximum errors. It exits with code 1
(and writes nothing) if density is off by more than 0.1 % or speed of sound by more than
0.5 % anywhere in the fit region.

CoolProp is needed here and in the tests only; the fcopt runtime never imports it.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import CoolProp
import numpy as np

from fcopt.media import HelmholtzGas, ValidRange
from fcopt.media.helmholtz import SCHEMA

DATA_DIR = Path(__file__).resolve().parents[1] / "src" / "fcopt" / "data"


@dataclass(frozen=True)
class FluidSpec:
    """A gas to fit: its fcopt name and how CoolProp names it."""

    name: str
    description: str
    components: tuple[str, ...]
    mole_fractions: tuple[float, ...]

    @property
    def coolprop_fluid(self) -> str:
        return "&".join(self.components)


FLUIDS = {
    "methane": FluidSpec(
        name="methane",
        description="Pure methane; CoolProp HEOS (Setzmann & Wagner 1991 EOS).",
        components=("Methane",),
        mole_fractions=(1.0,),
    ),
    "natural-gas-typical": FluidSpec(
        name="natural-gas-typical",
        description=(
            "Typical natural gas 90 % CH4, 5 % C2H6, 1 % C3H8, 3 % N2, 1 % CO2 (mole fractions); "
            "CoolProp HEOS mixture (reference pure-fluid EOS with GERG-2008 mixing parameters)."
        ),
        components=("Methane", "Ethane", "Propane", "Nitrogen", "CarbonDioxide"),
        mole_fractions=(0.90, 0.05, 0.01, 0.03, 0.01),
    ),
}

# Fit region: the working box (1-90 bar, 0-40 degC) with margin, plus the cold states that an
# isentropic expansion to a sonic nozzle throat reaches from it (down to ~230 K at ~48 bar,
# measured with CoolProp). The diagonal edge keeps the region away from the dense
# near-critical states at low T and high p, which a short polynomial cannot follow.
FIT_REGION = ValidRange(
    T_min_k=225.0,
    T_max_k=333.15,
    p_max_pa=100e5,
    p_max_at_T_min_pa=45e5,
    p_max_slope_pa_per_k=1.275e5,
)
P_MIN_FIT_PA = 0.3e5
WORKING_BOX = {"T_min_k": 273.15, "T_max_k": 313.15, "p_min_pa": 1e5, "p_max_pa": 90e5}

RESIDUAL_SHAPE = (5, 5)  # delta^1..5 x tau^0..4
# Target scales of the residual fit: the error in each quantity that would be "one unit";
# Z - 1 to 1e-5 sets density to ~1e-5, the others set c, cv and u to ~1e-4 relative.
RESIDUAL_SIGMA = {"a": 1e-4, "A": 1e-5, "B": 1e-4, "C": 1e-4, "D": 3e-4, "E": 1e-4}
OUTSIDE_BOX_WEIGHT = 0.5  # points outside the working box count half

CP0_T_RANGE_K = (200.0, 350.0)
CP0_T_SCALE_K = 300.0
CP0_DEGREE = 4
VISCOSITY_T_SCALE_K = 300.0
VISCOSITY_DILUTE_TERMS = 3  # 1, T, T^2
VISCOSITY_RESIDUAL_SHAPE = (4, 2)  # delta^1..4 x tau^0..1

REFERENCE_STATE = {"T_k": 273.15, "p_pa": 101325.0}
C_STAR_T0_K = (273.15, 288.15, 313.15)
C_STAR_P0_PA = (1e5, 10e5, 30e5, 50e5, 70e5, 90e5)

MAX_DENSITY_REL = 1e-3
MAX_SPEED_OF_SOUND_REL = 5e-3


def coolprop_state(spec: FluidSpec) -> CoolProp.AbstractState:
    """HEOS state with the phase imposed as gas.

    Imposing the phase skips CoolProp's (slow, for mixtures) phase-stability analysis; the
    whole fit region is single-phase gas (the mixture's cricondentherm is ~211 K), which
    :func:`check_phase_imposition` confirms on a sample.
    """
    state = CoolProp.AbstractState("HEOS", spec.coolprop_fluid)
    if len(spec.components) > 1:
        state.set_mole_fractions(list(spec.mole_fractions))
    state.specify_phase(CoolProp.iphase_gas)
    return state


def check_phase_imposition(spec: FluidSpec) -> None:
    free = CoolProp.AbstractState("HEOS", spec.coolprop_fluid)
    if len(spec.components) > 1:
        free.set_mole_fractions(list(spec.mole_fractions))
    imposed = coolprop_state(spec)
    for T in (225.0, 250.0, 273.15, 333.15):
        for p in (0.3e5, 0.5 * FIT_REGION.p_limit_pa(T), FIT_REGION.p_limit_pa(T)):
            free.update(CoolProp.PT_INPUTS, p, T)
            imposed.update(CoolProp.PT_INPUTS, p, T)
            if free.phase() == CoolProp.iphase_twophase or abs(free.rhomass() / imposed.rhomass() - 1) > 1e-12:
                raise RuntimeError(f"{spec.name}: gas phase imposition changes the state at p={p}, T={T}")


def pressure_grid(T: float, n_log: int, n_lin: int) -> np.ndarray:
    p_top = FIT_REGION.p_limit_pa(T)
    log_part = np.geomspace(P_MIN_FIT_PA, p_top, n_log)
    return np.unique(np.concatenate([log_part, np.linspace(p_top / n_lin, p_top, n_lin)]))


def sample(state, points) -> dict[str, np.ndarray]:
    """CoolProp properties at (p, T) points, including the reduced residual derivatives."""
    rows = []
    for p, T in points:
        state.update(CoolProp.PT_INPUTS, p, T)
        d, t = state.delta(), state.tau()
        rows.append(
            {
                "p": p,
                "T": T,
                "rho": state.rhomass(),
                "w": state.speed_sound(),
                "h": state.hmass(),
                "cp": state.cpmass(),
                "cv": state.cvmass(),
                "mu": state.viscosity(),
                # reduced combinations are independent of the reducing parameters
                "a": state.alphar(),
                "A": d * state.dalphar_dDelta(),
                "B": d * d * state.d2alphar_dDelta2(),
                "C": t * state.dalphar_dTau(),
                "D": t * t * state.d2alphar_dTau2(),
                "E": d * t * state.d2alphar_dDelta_dTau(),
            }
        )
    return {k: np.array([r[k] for r in rows]) for k in rows[0]}


def in_working_box(p, T) -> np.ndarray:
    b = WORKING_BOX
    return (T >= b["T_min_k"]) & (T <= b["T_max_k"]) & (p >= b["p_min_pa"]) & (p <= b["p_max_pa"])


def fit_residual(data, T_red: float, rho_red: float) -> np.ndarray:
    n_d, n_t = RESIDUAL_SHAPE
    exps = [(i, j) for i in range(1, n_d + 1) for j in range(n_t)]
    delta, tau = data["rho"] / rho_red, T_red / data["T"]
    basis = np.stack([delta**i * tau**j for i, j in exps], axis=1)
    d = np.array([i for i, _ in exps], float)
    t = np.array([j for _, j in exps], float)
    factors = {"a": np.ones_like(d), "A": d, "B": d * (d - 1), "C": t, "D": t * (t - 1), "E": d * t}
    weight = np.where(in_working_box(data["p"], data["T"]), 1.0, OUTSIDE_BOX_WEIGHT)
    rows = [basis * factors[k] * (weight / s)[:, None] for k, s in RESIDUAL_SIGMA.items()]
    rhs = [data[k] * weight / s for k, s in RESIDUAL_SIGMA.items()]
    design, target = np.vstack(rows), np.concatenate(rhs)
    scale = np.linalg.norm(design, axis=0)  # column scaling for a well-conditioned solve
    coef, *_ = np.linalg.lstsq(design / scale, target, rcond=None)
    return (coef / scale).reshape(n_d, n_t)


def fit_cp0(state) -> tuple[np.ndarray, float]:
    T = np.linspace(*CP0_T_RANGE_K, 151)
    cp0 = []
    for Ti in T:
        state.update(CoolProp.DmolarT_INPUTS, 1e-6, Ti)  # cp0 does not depend on density
        cp0.append(state.cp0molar() / state.gas_constant())
    cp0 = np.array(cp0)
    coef = np.polynomial.polynomial.polyfit(T / CP0_T_SCALE_K, cp0, CP0_DEGREE)
    err = np.polynomial.polynomial.polyval(T / CP0_T_SCALE_K, coef) / cp0 - 1
    return coef, float(np.abs(err).max())


def fit_viscosity(data, T_red: float, rho_red: float) -> tuple[np.ndarray, np.ndarray]:
    n_d, n_t = VISCOSITY_RESIDUAL_SHAPE
    theta = data["T"] / VISCOSITY_T_SCALE_K
    delta, tau = data["rho"] / rho_red, T_red / data["T"]
    cols = [theta**k for k in range(VISCOSITY_DILUTE_TERMS)]
    cols += [delta**i * tau**j for i in range(1, n_d + 1) for j in range(n_t)]
    design = np.stack(cols, axis=1) / data["mu"][:, None]  # relative errors
    scale = np.linalg.norm(design, axis=0)
    coef, *_ = np.linalg.lstsq(design / scale, np.ones(len(design)), rcond=None)
    coef = coef / scale
    return coef[:VISCOSITY_DILUTE_TERMS], coef[VISCOSITY_DILUTE_TERMS:].reshape(n_d, n_t)


def coolprop_critical_flow_factor(state, p0: float, T0: float) -> float:
    """C* on HEOS: along s = s0 (parametrised by density) solve h0 - h = c^2/2.

    States are set by (rho, T), which needs no flash: CoolProp's (p, s) flash misclassifies
    the phase of the mixture at some of these states.
    """
    from scipy.optimize import brentq

    state.update(CoolProp.PT_INPUTS, p0, T0)
    h0, s0, rho0 = state.hmass(), state.smass(), state.rhomass()
    r = state.gas_constant() / state.molar_mass()
    guess = [T0]

    def on_isentrope(rho):
        T = guess[0]
        for _ in range(50):
            state.update(CoolProp.DmassT_INPUTS, rho, T)
            step = (state.smass() - s0) * T / state.cvmass()  # (ds/dT)_rho = cv/T
            T -= step
            if abs(step) < 1e-12 * T:
                break
        state.update(CoolProp.DmassT_INPUTS, rho, T)
        guess[0] = T

    def residual(rho):
        on_isentrope(rho)
        return h0 - state.hmass() - 0.5 * state.speed_sound() ** 2

    rho_t = brentq(residual, 0.45 * rho0, 0.9 * rho0, xtol=1e-14 * rho0, rtol=1e-14)
    on_isentrope(rho_t)
    return state.rhomass() * state.speed_sound() * np.sqrt(r * T0) / p0


def validate(medium: HelmholtzGas, state, spec: FluidSpec) -> dict:
    """Max errors of the runtime model against CoolProp on off-fit grids."""
    state.update(CoolProp.PT_INPUTS, REFERENCE_STATE["p_pa"], REFERENCE_STATE["T_k"])
    h_ref_cp = state.hmass()
    rho_ref = medium.density_kg_per_m3(REFERENCE_STATE["p_pa"], REFERENCE_STATE["T_k"])
    h_ref = medium.enthalpy_j_per_kg(rho_ref, REFERENCE_STATE["T_k"])

    def errors(points):
        data = sample(state, points)
        out = {k: [] for k in ("density_rel", "speed_of_sound_rel", "cp_rel", "cv_rel", "gamma_rel",
                               "enthalpy_difference_j_per_kg", "viscosity_rel")}
        for k in range(len(data["p"])):
            p, T = data["p"][k], data["T"][k]
            rho = medium.density_kg_per_m3(p, T)
            props = medium.properties(rho, T)
            out["density_rel"].append(rho / data["rho"][k] - 1)
            out["speed_of_sound_rel"].append(props.speed_of_sound_m_per_s / data["w"][k] - 1)
            out["cp_rel"].append(props.cp_j_per_kg_k / data["cp"][k] - 1)
            out["cv_rel"].append(props.cv_j_per_kg_k / data["cv"][k] - 1)
            out["gamma_rel"].append(
                (props.cp_j_per_kg_k / props.cv_j_per_kg_k) / (data["cp"][k] / data["cv"][k]) - 1
            )
            out["enthalpy_difference_j_per_kg"].append((props.enthalpy_j_per_kg - h_ref) - (data["h"][k] - h_ref_cp))
            out["viscosity_rel"].append(props.viscosity_pa_s / data["mu"][k] - 1)
        return {k: float(np.abs(v).max()) for k, v in out.items()}

    b = WORKING_BOX
    box_points = [(p, T) for T in np.linspace(b["T_min_k"], b["T_max_k"], 17)
                  for p in np.linspace(b["p_min_pa"], b["p_max_pa"], 23)]
    region_points = [(p, T) for T in np.linspace(226.3, 332.1, 29) for p in pressure_grid(T, 9, 17)[1:] * 0.987]
    result = {"working_box": errors(box_points), "fit_region": errors(region_points)}

    c_star_err = []
    for T0 in C_STAR_T0_K:
        for p0 in C_STAR_P0_PA:
            ref = coolprop_critical_flow_factor(state, p0, T0)
            c_star_err.append(medium.critical_flow_factor(p0, T0) / ref - 1)
    result["working_box"]["critical_flow_factor_rel"] = float(np.abs(c_star_err).max())
    return result


def build(spec: FluidSpec) -> dict:
    check_phase_imposition(spec)
    state = coolprop_state(spec)
    state.update(CoolProp.PT_INPUTS, 1e5, 300.0)
    r_molar, molar_mass = state.gas_constant(), state.molar_mass()
    T_red, rho_red = state.T_reducing(), state.rhomass_reducing()

    fit_points = [(p, T) for T in np.linspace(FIT_REGION.T_min_k, FIT_REGION.T_max_k, 45)
                  for p in pressure_grid(T, 14, 30)]
    data = sample(state, fit_points)
    n = fit_residual(data, T_red, rho_red)
    cp0, cp0_err = fit_cp0(state)
    visc_dilute, visc_res = fit_viscosity(data, T_red, rho_red)

    out = {
        "schema": SCHEMA,
        "name": spec.name,
        "description": spec.description,
        "reference": {
            "library": "CoolProp",
            "version": CoolProp.__version__,
            "gitrevision": getattr(CoolProp, "__gitrevision__", "unknown"),
            "backend": "HEOS",
            "fluid": spec.coolprop_fluid,
            "mole_fractions": dict(zip(spec.components, spec.mole_fractions, strict=True)),
            "generator": "tools/make_gas_surrogate.py",
        },
        "molar_gas_constant_j_per_mol_k": r_molar,
        "molar_mass_kg_per_mol": molar_mass,
        "reference_state": REFERENCE_STATE,
        "residual_helmholtz": {
            "form": "alpha_r = sum_{i=1..I} sum_{j=0..J} n[i-1][j] delta^i tau^j",
            "T_red_k": T_red,
            "rho_red_kg_per_m3": rho_red,
            "n": n.tolist(),
        },
        "ideal_gas_cp": {
            "form": "cp0/R = sum_k cp0_over_r[k] (T/T_scale_k)^k",
            "T_scale_k": CP0_T_SCALE_K,
            "cp0_over_r": cp0.tolist(),
            "fit_range_k": list(CP0_T_RANGE_K),
            "max_rel_error": cp0_err,
        },
        "viscosity": {
            "form": "mu = sum_k dilute_pa_s[k] (T/T_scale_k)^k + sum_{i>=1,j>=0} residual_pa_s[i-1][j] delta^i tau^j",
            "T_scale_k": VISCOSITY_T_SCALE_K,
            "dilute_pa_s": visc_dilute.tolist(),
            "residual_pa_s": visc_res.tolist(),
        },
        "valid_range": {
            "T_min_k": FIT_REGION.T_min_k,
            "T_max_k": FIT_REGION.T_max_k,
            "p_max_pa": FIT_REGION.p_max_pa,
            "p_max_at_T_min_pa": FIT_REGION.p_max_at_T_min_pa,
            "p_max_slope_pa_per_k": FIT_REGION.p_max_slope_pa_per_k,
            "p_min_fitted_pa": P_MIN_FIT_PA,
        },
        "fit": {
            "points": len(fit_points),
            "residual_sigma": RESIDUAL_SIGMA,
            "outside_working_box_weight": OUTSIDE_BOX_WEIGHT,
            "working_box": WORKING_BOX,
        },
    }
    medium = HelmholtzGas.from_dict(out)
    out["max_errors"] = validate(medium, state, spec)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--fluid", choices=sorted(FLUIDS), action="append", help="gas to fit (default: all)")
    parser.add_argument("--out-dir", type=Path, default=DATA_DIR)
    args = parser.parse_args(argv)
    status = 0
    for name in args.fluid or list(FLUIDS):
        result = build(FLUIDS[name])
        errs = result["max_errors"]
        print(f"{name}: max errors vs CoolProp {CoolProp.__version__}")
        for where, table in errs.items():
            print(f"  {where}: " + ", ".join(f"{k}={v:.2e}" for k, v in table.items()))
        worst_rho = max(t["density_rel"] for t in errs.values())
        worst_c = max(t["speed_of_sound_rel"] for t in errs.values())
        if worst_rho > MAX_DENSITY_REL or worst_c > MAX_SPEED_OF_SOUND_REL:
            print(f"  REJECTED: density {worst_rho:.2e} / speed of sound {worst_c:.2e} over the limits",
                  file=sys.stderr)
            status = 1
            continue
        args.out_dir.mkdir(parents=True, exist_ok=True)
        path = args.out_dir / f"{name}.json"
        path.write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
        print(f"  wrote {path}")
    return status


if __name__ == "__main__":
    sys.exit(main())
