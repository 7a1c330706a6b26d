"""Tests of fcopt.media: closed forms, thermodynamic consistency, input types, CoolProp."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import casadi as ca
import numpy as np
import pytest

from fcopt.errors import InputError
from fcopt.media import MEDIUM_NAMES, GasProperties, HelmholtzGas, IdealGas, Medium, get_medium, surrogate_path

REAL_GASES = ("methane", "natural-gas-typical")
COOLPROP_FLUIDS = {
    "methane": ("Methane", None),
    "natural-gas-typical": ("Methane&Ethane&Propane&Nitrogen&CarbonDioxide", [0.90, 0.05, 0.01, 0.03, 0.01]),
}

# Working box of the Flow Comparator: 1-90 bar, 0-40 degC.
BOX_T_K = np.linspace(273.15, 313.15, 6)
BOX_P_PA = np.linspace(1e5, 90e5, 10)


def ideal_critical_flow_factor(gamma: float) -> float:
    return math.sqrt(gamma * (2.0 / (gamma + 1.0)) ** ((gamma + 1.0) / (gamma - 1.0)))


def box_states(medium: Medium) -> list[tuple[float, float]]:
    """(rho, T) on the working box, plus cold expanded states inside a real gas's fit region."""
    points = [(p, T) for T in BOX_T_K for p in BOX_P_PA]
    if medium.valid_range is not None:
        points += [(p, T) for T in (226.0, 240.0, 255.0) for p in (0.5e5, 20e5, medium.valid_range.p_limit_pa(T))]
    return [(medium.density_kg_per_m3(p, T), T) for p, T in points]


# ---- names and errors ---------------------------------------------------------------------


def test_get_medium_returns_each_named_medium():
    for name in MEDIUM_NAMES:
        medium = get_medium(name)
        assert isinstance(medium, Medium)
        assert medium.name == name
        # molar masses: air 28.96 g/mol, methane 16.04, the mixture 17.66 (hand sum of x_i M_i)
        assert 0.015 < medium.molar_mass_kg_per_mol < 0.030
    assert isinstance(get_medium("air"), IdealGas)
    assert all(isinstance(get_medium(n), HelmholtzGas) for n in REAL_GASES)


@pytest.mark.parametrize("bad", ["helium", "Air", "", None, 3])
def test_unknown_medium_name_lists_valid_names(bad):
    with pytest.raises(InputError) as info:
        get_medium(bad)
    message = str(info.value)
    assert "\n" not in message
    for name in MEDIUM_NAMES:
        assert name in message


@pytest.mark.parametrize("name", MEDIUM_NAMES)
def test_numeric_helpers_reject_bad_input(name):
    medium = get_medium(name)
    with pytest.raises(InputError, match="p_pa"):
        medium.density_kg_per_m3(-1.0, 300.0)
    with pytest.raises(InputError, match="T_k"):
        medium.density_kg_per_m3(1e5, 0.0)
    with pytest.raises(InputError, match="T_k"):
        medium.density_kg_per_m3(1e5, float("nan"))
    with pytest.raises(InputError, match="p0_pa"):
        medium.critical_flow_factor("high", 300.0)


@pytest.mark.parametrize("name", REAL_GASES)
def test_real_gas_refuses_states_outside_its_fit_region(name):
    medium = get_medium(name)
    with pytest.raises(InputError, match="outside the validated range"):
        medium.density_kg_per_m3(150e5, 300.0)
    with pytest.raises(InputError, match="outside the validated range"):
        medium.density_kg_per_m3(10e5, 200.0)
    # a stagnation state inside the region whose throat is too cold: 80 bar at 256 K
    # expands to ~215 K, below T_min = 225 K
    assert medium.valid_range.contains(80e5, 256.0)
    with pytest.raises(InputError, match="throat state"):
        medium.critical_flow_factor(80e5, 256.0)


def test_runtime_does_not_import_coolprop():
    code = (
        "import sys; from fcopt.media import get_medium; "
        "[get_medium(n).density_kg_per_m3(50e5, 288.15) for n in ('methane', 'natural-gas-typical')]; "
        "print('CoolProp' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


@pytest.mark.parametrize("name", REAL_GASES)
def test_coefficient_file_records_provenance_and_errors(name):
    data = json.loads(surrogate_path(name).read_text(encoding="utf-8"))
    assert data["reference"]["library"] == "CoolProp"
    assert data["reference"]["backend"] == "HEOS"
    assert data["reference"]["version"]
    assert data["valid_range"]["T_min_k"] <= 273.15 and data["valid_range"]["T_max_k"] >= 313.15
    assert data["valid_range"]["p_max_pa"] >= 90e5
    # the generator refuses to write files over the spec (0.1 % density, 0.5 % sound speed)
    for table in data["max_errors"].values():
        assert table["density_rel"] <= 1e-3
        assert table["speed_of_sound_rel"] <= 5e-3


# ---- air: ideal-gas closed forms --------------------------------------------------------------


def test_air_closed_forms():
    air = get_medium("air")
    r, gamma = 287.05, 1.4
    for rho, T in [(1.2, 293.15), (0.9, 313.15), (1.29, 273.15)]:
        # exact closed forms; 1e-14 relative is a few ulps of floating-point rounding
        assert air.pressure_pa(rho, T) == pytest.approx(rho * r * T, rel=1e-14)
        assert air.speed_of_sound_m_per_s(rho, T) == pytest.approx(math.sqrt(gamma * r * T), rel=1e-14)
        assert air.cp_j_per_kg_k(rho, T) == pytest.approx(gamma * r / (gamma - 1), rel=1e-14)
        assert air.cv_j_per_kg_k(rho, T) == pytest.approx(r / (gamma - 1), rel=1e-14)
        assert air.heat_capacity_ratio(rho, T) == pytest.approx(gamma, rel=1e-14)
        assert air.internal_energy_j_per_kg(rho, T) == pytest.approx(r / (gamma - 1) * (T - 273.15), rel=1e-12)
        mu = 1.716e-5 * (T / 273.15) ** 1.5 * (273.15 + 110.4) / (T + 110.4)
        assert air.viscosity_pa_s(rho, T) == pytest.approx(mu, rel=1e-14)
    assert air.internal_energy_j_per_kg(1.0, 273.15) == 0.0  # documented reference state
    # the brief's check value: ~1.81e-5 Pa s at 20 degC (1.8133e-5 to 5 digits)
    assert air.viscosity_pa_s(1.2, 293.15) == pytest.approx(1.8133e-5, rel=1e-4)
    assert air.density_kg_per_m3(101325.0, 293.15) == pytest.approx(101325.0 / (r * 293.15), rel=1e-13)


@pytest.mark.parametrize("p0_pa, T0_k", [(101325.0, 293.15), (0.9e5, 273.15), (3e5, 313.15)])
def test_air_critical_flow_factor_matches_closed_form(p0_pa, T0_k):
    # The generic isentropic-expansion root finder must reproduce the exact ideal-gas value;
    # 1e-6 relative is the brief's requirement (the solver tolerances are ~1e-13).
    state = get_medium("air").critical_flow_state(p0_pa, T0_k)
    assert state.critical_flow_factor == pytest.approx(ideal_critical_flow_factor(1.4), rel=1e-6)
    assert state.T_throat_k == pytest.approx(T0_k * 2 / 2.4, rel=1e-6)
    assert state.p_throat_pa == pytest.approx(p0_pa * (2 / 2.4) ** 3.5, rel=1e-6)


# ---- thermodynamic consistency (no fit can tune these) -------------------------------------------


def _ad_functions(medium: Medium) -> ca.Function:
    rho, T = ca.SX.sym("rho"), ca.SX.sym("T")
    a = medium.helmholtz_j_per_kg(rho, T)
    p = medium.pressure_pa(rho, T)
    u = medium.internal_energy_j_per_kg(rho, T)
    h = medium.enthalpy_j_per_kg(rho, T)
    s = medium.entropy_j_per_kg_k(rho, T)
    p_rho, p_T = ca.jacobian(p, rho), ca.jacobian(p, T)
    s_rho, s_T = ca.jacobian(s, rho), ca.jacobian(s, T)
    h_rho, h_T = ca.jacobian(h, rho), ca.jacobian(h, T)
    outputs = {
        "p_helmholtz": rho**2 * ca.jacobian(a, rho),
        "s_helmholtz": -ca.jacobian(a, T),
        "u_helmholtz": a + T * s,
        "h_direct": u + p / rho,
        "cv_ad": ca.jacobian(u, T),
        "du_drho_ad": ca.jacobian(u, rho),
        "dp_drho_ad": p_rho,
        "dp_dT_ad": p_T,
        # (dp/drho)_s and (dh/dT)_p from the model's own p, s, h by AD
        "c2_isentropic": p_rho - p_T * s_rho / s_T,
        "cp_isobaric": h_T - h_rho * p_T / p_rho,
        # Gibbs relation: T (ds/dT)_rho = (du/dT)_rho
        "cv_from_s": T * s_T,
    }
    return ca.Function("consistency", [rho, T], list(outputs.values()), ["rho", "T"], list(outputs))


@pytest.mark.parametrize("name", MEDIUM_NAMES)
def test_expressions_are_derivatives_of_one_helmholtz_energy(name):
    medium = get_medium(name)
    check = _ad_functions(medium)
    # 1e-10 relative: the expressions are algebraically identical; only rounding differs,
    # amplified at most by the cancellation in u = a + T s (|T s| / |u| <~ 1e3 here)
    rtol = 1e-10
    for rho, T in box_states(medium):
        got = {k: float(v) for k, v in check(rho=rho, T=T).items()}
        c = medium.speed_of_sound_m_per_s(rho, T)
        u = medium.internal_energy_j_per_kg(rho, T)
        s = medium.entropy_j_per_kg_k(rho, T)
        cv = medium.cv_j_per_kg_k(rho, T)
        assert got["p_helmholtz"] == pytest.approx(medium.pressure_pa(rho, T), rel=rtol)
        assert got["s_helmholtz"] == pytest.approx(s, rel=rtol, abs=rtol * abs(s) + 1e-9 * cv)
        assert got["u_helmholtz"] == pytest.approx(u, abs=rtol * T * abs(s) + rtol * abs(u) + 1e-9 * cv * T)
        assert got["h_direct"] == pytest.approx(medium.enthalpy_j_per_kg(rho, T), abs=1e-9 * cv * T)
        assert got["cv_ad"] == pytest.approx(cv, rel=rtol)
        assert got["cv_from_s"] == pytest.approx(cv, rel=rtol)
        # du/drho is 0 for the ideal gas; compare on the scale of p/rho^2
        du_scale = medium.pressure_pa(rho, T) / rho**2
        assert got["du_drho_ad"] == pytest.approx(medium.du_drho(rho, T), abs=rtol * du_scale)
        assert got["dp_drho_ad"] == pytest.approx(medium.dp_drho(rho, T), rel=rtol)
        assert got["dp_dT_ad"] == pytest.approx(medium.dp_dT(rho, T), rel=rtol)
        assert got["c2_isentropic"] == pytest.approx(c * c, rel=rtol)
        assert got["cp_isobaric"] == pytest.approx(medium.cp_j_per_kg_k(rho, T), rel=rtol)


@pytest.mark.parametrize("name", MEDIUM_NAMES)
def test_properties_bundle_equals_single_methods(name):
    medium = get_medium(name)
    single = {
        "pressure_pa": medium.pressure_pa,
        "internal_energy_j_per_kg": medium.internal_energy_j_per_kg,
        "enthalpy_j_per_kg": medium.enthalpy_j_per_kg,
        "entropy_j_per_kg_k": medium.entropy_j_per_kg_k,
        "speed_of_sound_m_per_s": medium.speed_of_sound_m_per_s,
        "viscosity_pa_s": medium.viscosity_pa_s,
        "cv_j_per_kg_k": medium.cv_j_per_kg_k,
        "cp_j_per_kg_k": medium.cp_j_per_kg_k,
        "dp_drho_pa_m3_per_kg": medium.dp_drho,
        "dp_dT_pa_per_k": medium.dp_dT,
        "du_drho_j_m3_per_kg2": medium.du_drho,
    }
    assert set(single) == set(vars(GasProperties(*[0.0] * len(single))))
    # u, h, s cross zero near the reference state and du/drho is zero for the ideal gas:
    # they get an absolute floor far below any physical resolution
    zero_crossing = {"internal_energy_j_per_kg": 1e-6, "enthalpy_j_per_kg": 1e-6,
                     "entropy_j_per_kg_k": 1e-9, "du_drho_j_m3_per_kg2": 1e-9}
    for rho, T in box_states(medium)[::7]:
        bundle = vars(medium.properties(rho, T))
        for key, method in single.items():
            # same formula, possibly different evaluation order: a few ulps
            assert bundle[key] == pytest.approx(method(rho, T), rel=1e-12, abs=zero_crossing.get(key, 0.0)), key


@pytest.mark.parametrize("name", REAL_GASES)
def test_real_gas_is_stable_and_ideal_at_low_density(name):
    medium = get_medium(name)
    for rho, T in box_states(medium):
        assert medium.dp_drho(rho, T) > 0.0
        assert medium.cv_j_per_kg_k(rho, T) > 0.0
        assert medium.dp_dT(rho, T) > 0.0
    # Z - 1 ~ B rho: at 1 Pa the residual part is ~1e-8 of p
    rho = medium.density_kg_per_m3(1.0, 300.0)
    assert medium.compressibility_factor(rho, 300.0) == pytest.approx(1.0, abs=1e-7)


# ---- input types ------------------------------------------------------------------------------


EXPRESSION_METHODS = (
    "helmholtz_j_per_kg",
    "pressure_pa",
    "internal_energy_j_per_kg",
    "enthalpy_j_per_kg",
    "entropy_j_per_kg_k",
    "speed_of_sound_m_per_s",
    "viscosity_pa_s",
    "cv_j_per_kg_k",
    "cp_j_per_kg_k",
    "du_dT",
    "du_drho",
    "dp_drho",
    "dp_dT",
    "heat_capacity_ratio",
)


@pytest.mark.parametrize("name", MEDIUM_NAMES)
def test_methods_accept_sx_mx_dm_float_and_arrays(name):
    medium = get_medium(name)
    rho_v = np.array([1.2, 40.0, 70.0]) if name != "air" else np.array([0.9, 1.2, 1.3])
    T_v = np.array([273.15, 293.15, 313.15])
    for method_name in EXPRESSION_METHODS:
        method = getattr(medium, method_name)
        floats = [method(float(r), float(t)) for r, t in zip(rho_v, T_v, strict=True)]
        assert all(type(x) is float for x in floats), method_name
        assert type(method(np.float64(rho_v[0]), T_v[0])) is float
        # numpy arrays evaluate elementwise
        np.testing.assert_allclose(method(rho_v, T_v) + 0.0 * rho_v, floats, rtol=1e-14)
        for sym in (ca.SX, ca.MX):
            rho, T = sym.sym("rho"), sym.sym("T")
            expr = method(rho, T)
            assert isinstance(expr, sym), (method_name, sym)
            f = ca.Function("f", [rho, T], [expr])
            # CasADi evaluates the same arithmetic in its own order: a few ulps
            np.testing.assert_allclose([float(f(r, t)) for r, t in zip(rho_v, T_v, strict=True)], floats, rtol=1e-13)
            # the lead differentiates these: the gradient must exist and be finite
            g = ca.Function("g", [rho, T], [ca.gradient(expr, ca.vertcat(rho, T))])
            assert np.all(np.isfinite(np.array(g(rho_v[1], T_v[1])))), (method_name, sym)
        dm = method(ca.DM(rho_v[1]), ca.DM(T_v[1]))
        assert isinstance(dm, ca.DM)
        assert float(dm) == pytest.approx(floats[1], rel=1e-13)
        # mixed input: one symbolic, one float
        rho = ca.SX.sym("rho")
        mixed = ca.Function("m", [rho], [method(rho, float(T_v[2]))])
        assert float(mixed(rho_v[2])) == pytest.approx(floats[2], rel=1e-13)


@pytest.mark.parametrize("name", MEDIUM_NAMES)
def test_density_inverts_the_pressure(name):
    medium = get_medium(name)
    for p, T in [(1e5, 273.15), (50e5, 288.15), (90e5, 273.15), (101325.0, 313.15)]:
        if name == "air" and p > 2e5:
            continue
        rho = medium.density_kg_per_m3(p, T)
        assert isinstance(rho, float)
        # Newton stops at |step| <= 1e-13 rho; 1e-12 leaves margin for rounding in p
        assert medium.pressure_pa(rho, T) == pytest.approx(p, rel=1e-12)


# ---- against CoolProp ---------------------------------------------------------------------------


def _coolprop_state(name):
    cp = pytest.importorskip("CoolProp")
    fluid, fractions = COOLPROP_FLUIDS[name]
    state = cp.AbstractState("HEOS", fluid)
    if fractions:
        state.set_mole_fractions(fractions)
    # The whole checked region is single-phase gas (mixture cricondentherm ~211 K); imposing
    # the phase skips CoolProp's slow stability analysis for mixtures.
    state.specify_phase(cp.iphase_gas)
    return cp, state


def _reference_grid(medium: Medium) -> list[tuple[float, float]]:
    points = [(p, T) for T in BOX_T_K for p in BOX_P_PA]
    vr = medium.valid_range
    points += [(p, T) for T in (226.0, 235.0, 250.0, 263.15, 333.15) for p in np.linspace(0.3e5, vr.p_limit_pa(T), 6)]
    return points


@pytest.mark.parametrize("name", REAL_GASES)
def test_real_gas_matches_coolprop(name):
    cp, state = _coolprop_state(name)
    medium = get_medium(name)
    p_ref, T_ref = 101325.0, 273.15
    state.update(cp.PT_INPUTS, p_ref, T_ref)
    h_ref_cp = state.hmass()
    h_ref = medium.enthalpy_j_per_kg(medium.density_kg_per_m3(p_ref, T_ref), T_ref)
    worst = dict.fromkeys(("rho", "c", "cp", "cv", "gamma", "dh", "mu"), 0.0)
    for p, T in _reference_grid(medium):
        state.update(cp.PT_INPUTS, p, T)
        rho = medium.density_kg_per_m3(p, T)
        props = medium.properties(rho, T)
        err = {
            "rho": rho / state.rhomass() - 1,
            "c": props.speed_of_sound_m_per_s / state.speed_sound() - 1,
            "cp": props.cp_j_per_kg_k / state.cpmass() - 1,
            "cv": props.cv_j_per_kg_k / state.cvmass() - 1,
            "gamma": props.cp_j_per_kg_k / props.cv_j_per_kg_k / (state.cpmass() / state.cvmass()) - 1,
            "dh": (props.enthalpy_j_per_kg - h_ref) - (state.hmass() - h_ref_cp),
            "mu": props.viscosity_pa_s / state.viscosity() - 1,
        }
        worst = {k: max(worst[k], abs(err[k])) for k in worst}
    # Spec of the brief: density 0.1 %, speed of sound 0.5 % (measured: ~5e-6 and ~6e-5).
    assert worst["rho"] <= 1e-3, worst
    assert worst["c"] <= 5e-3, worst
    # cp, cv, gamma to 0.1 %: the energy balance then matches the density's accuracy
    # (measured <= 2e-4).
    assert max(worst["cp"], worst["cv"], worst["gamma"]) <= 1e-3, worst
    # Enthalpy differences to 50 J/kg, i.e. 0.02 K of temperature at cp ~ 2.2 kJ/(kg K)
    # (measured <= 3 J/kg).
    assert worst["dh"] <= 50.0, worst
    # Viscosity to 3 %, the reference's own uncertainty: the methane viscosity correlations
    # behind CoolProp are stated to 2-3 % in the dense gas, and two releases inside the declared
    # range disagree by 2 % here (7.2, friction theory of Quinones-Cisneros and Deiters 2006:
    # surrogate within 0.07 %; 8.1, the REFPROP 10.1 correlation: surrogate within 2.0 %). mu
    # only enters the Reynolds number of the friction laws, where 3 % changes a pressure loss by
    # under 1 % in the turbulent range.
    assert worst["mu"] <= 3e-2, worst


def _coolprop_critical_flow_factor_by_pressure(cp, state, p0, T0):
    """C* on HEOS along the isentrope parametrised by pressure (CoolProp's p-s flash)."""
    from scipy.optimize import brentq

    state.update(cp.PT_INPUTS, p0, T0)
    h0, s0 = state.hmass(), state.smass()

    def residual(p):
        state.update(cp.PSmass_INPUTS, p, s0)
        return h0 - state.hmass() - 0.5 * state.speed_sound() ** 2

    p_t = brentq(residual, 0.35 * p0, 0.9 * p0, xtol=1e-12 * p0, rtol=1e-14)
    state.update(cp.PSmass_INPUTS, p_t, s0)
    r = state.gas_constant() / state.molar_mass()
    return state.rhomass() * state.speed_sound() * math.sqrt(r * T0) / p0


def test_methane_critical_flow_factor_matches_coolprop_and_design_claim():
    cp, state = _coolprop_state("methane")
    state.unspecify_phase()  # the p-s flash of pure methane is reliable on its own
    methane = get_medium("methane")
    T0 = 288.15
    gamma0 = methane.heat_capacity_ratio(1e-6, T0)  # ideal-gas limit of the model
    ratios = {}
    for p0 in (1e5, 10e5, 30e5, 50e5, 70e5, 90e5):
        ours = methane.critical_flow_factor(p0, T0)
        ref = _coolprop_critical_flow_factor_by_pressure(cp, state, p0, T0)
        # 1e-4 relative: ISO 9300 tabulates C* to 4-5 digits (measured agreement ~4e-6)
        assert ours == pytest.approx(ref, rel=1e-4), p0
        ratios[p0] = ours / ideal_critical_flow_factor(gamma0) - 1
    # Expected size: real-gas C* of methane at 15 degC is 6 % above ideal at 50 bar, 12 % at 90 bar.
    # Measured: +6.05 % and +11.93 %; the claim is to the nearest percent, hence +-0.5 %.
    assert ratios[50e5] == pytest.approx(0.06, abs=0.005)
    assert ratios[90e5] == pytest.approx(0.12, abs=0.005)
    assert abs(ratios[1e5]) < 0.005  # near-ideal at 1 bar


def test_natural_gas_critical_flow_factor_matches_coolprop():
    cp, state = _coolprop_state("natural-gas-typical")
    gas = get_medium("natural-gas-typical")
    for p0, T0 in [(1e5, 273.15), (50e5, 288.15), (90e5, 273.15), (90e5, 313.15)]:
        # CoolProp's p-s flash misclassifies the mixture's phase, so walk the isentrope by
        # (rho, T) with Newton on T, which needs no flash.
        state.update(cp.PT_INPUTS, p0, T0)
        h0, s0, rho0 = state.hmass(), state.smass(), state.rhomass()
        T_guess = [T0]

        def residual(rho, h0=h0, s0=s0, T_guess=T_guess):
            T = T_guess[0]
            for _ in range(50):
                state.update(cp.DmassT_INPUTS, rho, T)
                step = (state.smass() - s0) * T / state.cvmass()
                T -= step
                if abs(step) < 1e-12 * T:
                    break
            T_guess[0] = T
            state.update(cp.DmassT_INPUTS, rho, T)
            return h0 - state.hmass() - 0.5 * state.speed_sound() ** 2

        from scipy.optimize import brentq

        rho_t = brentq(residual, 0.45 * rho0, 0.9 * rho0, xtol=1e-14 * rho0, rtol=1e-14)
        residual(rho_t)
        r = state.gas_constant() / state.molar_mass()
        ref = state.rhomass() * state.speed_sound() * math.sqrt(r * T0) / p0
        # same 1e-4 as for methane (measured ~1e-5)
        assert gas.critical_flow_factor(p0, T0) == pytest.approx(ref, rel=1e-4), (p0, T0)


def test_air_near_coolprop_air_at_one_bar():
    cp = pytest.importorskip("CoolProp")
    state = cp.AbstractState("HEOS", "Air")
    air = get_medium("air")
    state.update(cp.PT_INPUTS, 1e5, 273.15)
    h1_cp = state.hmass()
    h1 = air.enthalpy_j_per_kg(air.density_kg_per_m3(1e5, 273.15), 273.15)
    for T in np.linspace(278.15, 313.15, 8):
        state.update(cp.PT_INPUTS, 1e5, T)
        rho = air.density_kg_per_m3(1e5, T)
        # Loose by design: the ideal gas ignores Z - 1 ~ -6e-4 (second virial coefficient at
        # 1 bar), cp0 rising ~0.2 % above 3.5 R, and Sutherland's law is ~0.5 % off the
        # Lemmon-Jacobsen viscosity. Measured: 6e-4, 4e-4, 2.2e-3, 1.9e-3, 4.7e-3, 1.5e-3.
        assert rho == pytest.approx(state.rhomass(), rel=1e-3)
        assert air.speed_of_sound_m_per_s(rho, T) == pytest.approx(state.speed_sound(), rel=1e-3)
        assert air.cp_j_per_kg_k(rho, T) == pytest.approx(state.cpmass(), rel=5e-3)
        assert air.heat_capacity_ratio(rho, T) == pytest.approx(state.cpmass() / state.cvmass(), rel=5e-3)
        assert air.viscosity_pa_s(rho, T) == pytest.approx(state.viscosity(), rel=1e-2)
        dh = air.enthalpy_j_per_kg(rho, T) - h1
        assert dh == pytest.approx(state.hmass() - h1_cp, rel=5e-3)


def test_air_real_critical_flow_factor_at_one_bar_is_near_ideal():
    # Expected size: for air at 1 bar the ideal C* is within 0.1 % of the real-gas value
    # (measured +0.06 % with CoolProp's Air at 20 degC).
    cp = pytest.importorskip("CoolProp")
    state = cp.AbstractState("HEOS", "Air")
    real = _coolprop_critical_flow_factor_by_pressure(cp, state, 101325.0, 293.15)
    assert get_medium("air").critical_flow_factor(101325.0, 293.15) == pytest.approx(real, rel=1e-3)
