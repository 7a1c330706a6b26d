"""The assembled Flow Comparator: states, dynamics f(x, u, p), outputs.

Flow path::

    supply (p_in, T_in) -> filter + turbine meter -> feed pipe (fixed cells)
      -> cylinder volume 1 (cells stretch with s) | piston | volume 2 (cells shrink) -> nozzle bank

The model is written once, as CasADi SX expressions, and exposed as CasADi Functions in
*scaled* states (pressures resolved in units of ~100 Pa, see :class:`StateInfo`), so that
the simulator, the optimiser and the fitter all integrate the same equations with the same
scaling. Rig coefficients are symbolic parameters ``p`` (named by their problem-file keys),
so one built model serves every parameter value and can be differentiated with respect to
them.

The check valve's open fraction is a state that follows its *target* (open or closed) with
the valve's time constant. Two forms exist, from one code path: ``f(x, u, p, valve_target)``
takes the target as an input (the simulator switches it with the exact hysteresis by events),
and ``f_smooth(x, u, p)`` uses the smooth closing branch of the hysteresis (the optimiser).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import casadi as ca
import numpy as np

from fcopt.components import check_valve, friction, leakage, motor, nozzle, piston
from fcopt.components.gas_column import cell_rates, check_cells, medium_functions
from fcopt.errors import InputError, SolverError
from fcopt.media import get_medium
from fcopt.media.base import MOLAR_GAS_CONSTANT_J_PER_MOL_K
from fcopt.problem import Problem

#: Pressure resolution of the scaled states: one scaled unit of density is about this many Pa,
#: and constraints written in dp are scaled by it (the optimiser's, the simulator's event
#: indicators), so that dp of a few Pa is resolved at 1 bar and at 90 bar alike.
DP_SCALE_PA = 100.0

#: Problem-file keys that enter the dynamics as symbolic parameters, in vector order.
PARAMETER_KEYS: tuple[str, ...] = (
    "gas.inlet_pressure_pa",
    "gas.inlet_temperature_k",
    "flow.flow_m3_per_h",
    "upstream.filter_zeta",
    "upstream.meter_zeta",
    "upstream.pipe_diameter_m",
    "upstream.pipe_length_m",
    "upstream.pipe_roughness_m",
    "upstream.inlet_length_m",
    "cylinder.diameter_m",
    "cylinder.stroke_m",
    "cylinder.dead_length_m",
    "cylinder.roughness_m",
    "piston.mass_kg",
    "piston.length_m",
    "piston.rolling_coefficient",
    "cable.mass_kg",
    "cable.length_m",
    "motor.alpha_n_s_v_per_m_a",
    "motor.current_base_a",
    "motor.current_per_volt_a_per_v",
    "motor.magnetizing_current_a",
    "motor.sync_velocity_m_per_s_v",
    "motor.friction_force_n",
    "motor.ramp_start_s",
    "motor.ramp_rise_time_s",
    "motor.max_force_n",
    "leakage.a_m3_per_s_sqrt_pa",
    "leakage.b_m3_per_s",
    "leakage.gap_m",
    "leakage.gap_eccentricity",
    "leakage.gap_entry_zeta",
    "check_valve.open_dp_pa",
    "check_valve.close_dp_pa",
    "check_valve.area_m2",
    "check_valve.zeta",
    "check_valve.time_constant_s",
)


@dataclass(frozen=True)
class StateInfo:
    """Declaration of one state: name, unit, meaning and scaling.

    The model's state vector holds ``scaled = (x - ref0) / (ref - ref0)`` (dymos convention).
    """

    name: str
    unit: str
    description: str
    ref0: float = 0.0
    ref: float = 1.0

    @property
    def scale(self) -> float:
        """Physical units per scaled unit."""
        return self.ref - self.ref0


@dataclass(frozen=True)
class PlantConfig:
    """Structural choices of a plant build (what a problem file cannot change at run time).

    Tests build configurations that a rig does not have (closed ends, no motor, a piston
    moving at a prescribed constant velocity) from the same assembly code.
    """

    cells_per_volume: int = 8
    cells_pipe: int = 4
    medium: str = "air"
    leakage_model: str = "sqrt-law"
    nozzle_model: str = "constant-volume-flow"
    inlet: str = "supply"          # "supply" or "closed" (no feed pipe: volume 1 ends at a wall)
    outlet: str = "nozzle"         # "nozzle" or "closed"
    leakage_enabled: bool = True
    valve_enabled: bool = True
    motor_enabled: bool = True
    piston_mode: str = "dynamic"   # "dynamic" or "prescribed" (constant velocity = initial v)
    dp_width_pa: float = 1.0
    velocity_width_m_per_s: float = 1e-3
    valve_width_pa: float = 10.0
    force_width_n: float = 0.5

    @classmethod
    def from_problem(cls, problem: Problem, **changes) -> "PlantConfig":
        """Configuration of the rig described by a problem file."""
        cfg = cls(cells_per_volume=problem.grid.cells_per_volume, cells_pipe=problem.grid.cells_pipe,
                  medium=problem.gas.medium, leakage_model=problem.leakage.model,
                  nozzle_model=problem.flow.nozzle_model, dp_width_pa=problem.smoothing.dp_width_pa,
                  velocity_width_m_per_s=problem.smoothing.velocity_width_m_per_s,
                  valve_width_pa=problem.smoothing.valve_width_pa,
                  force_width_n=problem.smoothing.force_width_n)
        return replace(cfg, **changes)


#: Outputs of the plant, in order: (name, unit, description). CSV columns use the names.
OUTPUTS: tuple[tuple[str, str, str], ...] = (
    ("s_m", "m", "piston position"),
    ("v_m_per_s", "m/s", "piston velocity"),
    ("dp_pa", "Pa", "differential pressure p1 - p2 across the piston, at its faces (where the sensor reads)"),
    ("u_v", "V", "inverter control voltage"),
    ("p1_pa", "Pa", "pressure in volume 1 at the piston face (reconstructed from the two nearest cells)"),
    ("p2_pa", "Pa", "pressure in volume 2 at the piston face (reconstructed from the two nearest cells)"),
    ("T1_k", "K", "temperature in volume 1 at the piston"),
    ("T2_k", "K", "temperature in volume 2 at the piston"),
    ("leak_kg_per_s", "kg/s", "leakage past the piston, volume 1 -> 2"),
    ("leak_m3_per_s", "m3/s", "leakage volume flow past the piston by the leakage law, volume 1 -> 2"),
    ("valve_kg_per_s", "kg/s", "check-valve flow, volume 1 -> 2"),
    ("motor_force_n", "N", "linear-motor force"),
    ("gas_velocity_m_per_s", "m/s", "nozzle volume flow over the bore area (the velocity to match)"),
    ("inflow_velocity_m_per_s", "m/s", "gas velocity entering the cylinder"),
    ("meter_flow_m3_per_h", "m3/h", "volume flow through the turbine meter at the meter's state"),
    ("nozzle_kg_per_s", "kg/s", "mass flow through the nozzle bank"),
    ("inflow_kg_per_s", "kg/s", "mass flow from the supply"),
    ("gas_mass_kg", "kg", "gas mass in pipe and cylinder"),
    ("ramp_fraction", "-", "the inverter's output ramp after release (0 .. 1)"),
    ("cable_drag_n", "N", "cable drag"),
    ("rolling_resistance_n", "N", "rolling resistance"),
    ("sensor_v_m_per_s", "m/s", "flow-sensor velocity in the piston (inverse of eq. 5)"),
    ("valve_open", "-", "check valve open fraction"),
    ("meter_pressure_pa", "Pa", "static pressure at the turbine meter (supply minus the filter loss)"),
    ("meter_temperature_k", "K", "gas temperature at the turbine meter (the supply temperature)"),
    ("meter_density_kg_per_m3", "kg/m3", "gas density at the turbine meter"),
    ("upstream_gas_mass_kg", "kg", "gas mass between the meter and the piston (feed pipe and volume 1)"),
    ("volume1_pressure_pa", "Pa", "mean pressure of volume 1 (cells of equal length)"),
    ("volume1_temperature_k", "K", "mean temperature of volume 1"),
    ("volume1_density_kg_per_m3", "kg/m3", "mean density of volume 1"),
    ("motor_slip", "-", "slip of the linear motor, 1 - v/(v_S U)"),
)
OUTPUT_NAMES: tuple[str, ...] = tuple(o[0] for o in OUTPUTS)


@dataclass(frozen=True)
class Plant:
    """A built Flow Comparator model.

    Attributes
    ----------
    config : the structural choices.
    states : declaration of every state (order of the state vector).
    parameter_names : problem-file keys of the parameter vector ``p``.
    p_nominal : parameter values of the problem the model was built from.
    f : ``(x, u, p, valve_target) -> xdot`` in scaled states.
    f_smooth : ``(x, u, p) -> xdot`` with the smooth valve.
    outputs : ``(x, u, p, valve_target) -> y`` (see :data:`OUTPUT_NAMES`).
    dp : ``(x, p) -> dp_pa`` across the piston.
    leak_volume_flow : ``(dp_pa, v_m_per_s, p) -> m3/s`` by the configured leakage law at the
        nominal supply density and viscosity.
    """

    config: PlantConfig
    states: tuple[StateInfo, ...]
    parameter_names: tuple[str, ...]
    p_nominal: np.ndarray
    f: ca.Function
    f_smooth: ca.Function
    outputs: ca.Function
    outputs_smooth: ca.Function
    dp: ca.Function
    leak_volume_flow: ca.Function
    index: dict = field(repr=False)
    nominal_mass_flow_kg_per_s: float = 0.0

    @property
    def nx(self) -> int:
        """Number of states."""
        return len(self.states)

    @property
    def state_names(self) -> tuple[str, ...]:
        """Names of the states, in vector order."""
        return tuple(s.name for s in self.states)

    def scale(self, x_physical) -> np.ndarray:
        """Physical state vector -> scaled state vector."""
        x = np.asarray(x_physical, dtype=float)
        ref0 = np.array([s.ref0 for s in self.states])
        sc = np.array([s.scale for s in self.states])
        return ((x.T - ref0) / sc).T

    def unscale(self, x_scaled) -> np.ndarray:
        """Scaled state vector (or matrix, states in rows) -> physical values."""
        x = np.asarray(x_scaled, dtype=float)
        ref0 = np.array([s.ref0 for s in self.states])
        sc = np.array([s.scale for s in self.states])
        return (x.T * sc + ref0).T

    def parameters(self, problem: Problem | None = None, **overrides: float) -> np.ndarray:
        """Parameter vector from a problem (default: the nominal one) with overrides.

        Overrides use problem-file keys with the dot replaced by a double underscore, or a
        dict passed as ``**{"motor.current_per_volt_a_per_v": 5.0}``.
        """
        if problem is None:
            p = self.p_nominal.copy()
        else:
            p = np.array([float(problem.get(k)) for k in self.parameter_names])
        for key, value in overrides.items():
            key = key.replace("__", ".")
            if key not in self.parameter_names:
                raise InputError(f"parameter {key!r}: not a model parameter; known: {', '.join(self.parameter_names)}")
            p[self.parameter_names.index(key)] = float(value)
        return p

    def output_index(self, name: str) -> int:
        """Row of an output in the ``outputs`` vector."""
        return OUTPUT_NAMES.index(name)


def _state_block(infos: list, base: str, n: int, unit: str, desc: str, ref0: float, scale: float) -> list[StateInfo]:
    block = [StateInfo(f"{base}[{i}]", unit, f"{desc} {i}", ref0, ref0 + scale) for i in range(n)]
    infos.extend(block)
    return block


def build_plant(problem: Problem, config: PlantConfig | None = None) -> Plant:
    """Build the CasADi model of the rig in ``problem``.

    Parameters
    ----------
    problem : the validated problem (its values become ``p_nominal`` and set the scaling).
    config : structural choices; default from the problem file.
    """
    cfg = config or PlantConfig.from_problem(problem)
    for name, allowed in (("inlet", ("supply", "closed")), ("outlet", ("nozzle", "closed")),
                          ("piston_mode", ("dynamic", "prescribed")),
                          ("leakage_model", ("sqrt-law", "annular-gap")),
                          ("nozzle_model", ("constant-volume-flow", "iso9300"))):
        if getattr(cfg, name) not in allowed:
            raise InputError(f"plant config {name}: expected one of {', '.join(allowed)}, got {getattr(cfg, name)!r}")
    check_cells(cfg.cells_per_volume, "[grid] cells_per_volume")
    if cfg.inlet == "supply":
        check_cells(cfg.cells_pipe, "[grid] cells_pipe")
    medium = get_medium(cfg.medium)
    props = medium_functions(medium)

    N = cfg.cells_per_volume
    Np = cfg.cells_pipe if cfg.inlet == "supply" else 0
    vw = cfg.velocity_width_m_per_s
    dpw = cfg.dp_width_pa

    # ---- scaling from the nominal supply state --------------------------------------------
    p_ref = problem.gas.inlet_pressure_pa
    T_ref = problem.gas.inlet_temperature_k
    rho_ref = medium.density_kg_per_m3(p_ref, T_ref)
    dp_drho = float(ca.Function("dpdr", [s := ca.SX.sym("r"), t := ca.SX.sym("t")],
                                [ca.jacobian(medium.pressure_pa(s, t), s)])(rho_ref, T_ref))
    rho_scale = DP_SCALE_PA / dp_drho      # one scaled unit of density ~ 100 Pa
    T_scale = 1.0                          # K
    volume_flow_nominal = problem.flow.flow_m3_per_h / 3600.0
    mdot_ref = rho_ref * volume_flow_nominal

    infos: list[StateInfo] = []
    infos.append(StateInfo("t", "s", "time since release"))
    infos.append(StateInfo("s", "m", "piston position"))
    infos.append(StateInfo("v", "m/s", "piston velocity"))
    infos.append(StateInfo("valve", "-", "check-valve open fraction"))
    idx: dict[str, object] = {"t": 0, "s": 1, "v": 2, "valve": 3}
    start = len(infos)
    _state_block(infos, "rho_pipe", Np, "kg/m3", "density, pipe cell", rho_ref, rho_scale)
    _state_block(infos, "T_pipe", Np, "K", "temperature, pipe cell", T_ref, T_scale)
    n_pipe_faces = Np + 1 if Np else 0
    _state_block(infos, "mdot_pipe", n_pipe_faces, "kg/s", "mass flow, pipe face (last: into cylinder)", 0.0, mdot_ref)
    idx["rho_pipe"] = slice(start, start + Np)
    idx["T_pipe"] = slice(start + Np, start + 2 * Np)
    idx["mdot_pipe"] = slice(start + 2 * Np, start + 2 * Np + n_pipe_faces)
    start = len(infos)
    _state_block(infos, "rho_1", N, "kg/m3", "density, volume 1 cell", rho_ref, rho_scale)
    _state_block(infos, "T_1", N, "K", "temperature, volume 1 cell", T_ref, T_scale)
    _state_block(infos, "mdot_1", N - 1, "kg/s", "mass flow, volume 1 inner face", 0.0, mdot_ref)
    idx["rho_1"] = slice(start, start + N)
    idx["T_1"] = slice(start + N, start + 2 * N)
    idx["mdot_1"] = slice(start + 2 * N, start + 3 * N - 1)
    start = len(infos)
    _state_block(infos, "rho_2", N, "kg/m3", "density, volume 2 cell", rho_ref, rho_scale)
    _state_block(infos, "T_2", N, "K", "temperature, volume 2 cell", T_ref, T_scale)
    _state_block(infos, "mdot_2", N - 1, "kg/s", "mass flow, volume 2 inner face", 0.0, mdot_ref)
    idx["rho_2"] = slice(start, start + N)
    idx["T_2"] = slice(start + N, start + 2 * N)
    idx["mdot_2"] = slice(start + 2 * N, start + 3 * N - 1)
    nx = len(infos)
    ref0 = ca.DM([si.ref0 for si in infos])
    sc = ca.DM([si.scale for si in infos])

    # ---- symbols -----------------------------------------------------------------------------
    xs = ca.SX.sym("x", nx)        # scaled state
    u = ca.SX.sym("u")             # control voltage (V)
    p = ca.SX.sym("p", len(PARAMETER_KEYS))
    valve_in = ca.SX.sym("valve_target")
    P = {k: p[i] for i, k in enumerate(PARAMETER_KEYS)}
    x = ref0 + sc * xs             # physical state

    t, s, v = x[0], x[1], x[2]
    A_c = math.pi / 4.0 * P["cylinder.diameter_m"] ** 2
    D_c = P["cylinder.diameter_m"]
    dead = P["cylinder.dead_length_m"]
    L = P["cylinder.stroke_m"]
    # cell lengths; the floor at a quarter of the dead length is active only beyond the ends
    # of the stroke (after a terminal event), where it keeps an overshooting integrator step
    # from meeting a vanishing volume
    len1 = ca.fmax(dead + s, 0.25 * dead) / N          # cell length, volume 1
    len2 = ca.fmax(dead + L - s, 0.25 * dead) / N      # cell length, volume 2
    mu_ref = float(props(rho_ref, T_ref)[6])
    dlen1 = ca.if_else(dead + s > 0.25 * dead, v / N, 0.0)
    dlen2 = ca.if_else(dead + L - s > 0.25 * dead, -v / N, 0.0)

    def cells(rho_slice, T_slice):
        rho = x[rho_slice]
        T = x[T_slice]
        n = rho.numel()
        out = [props(rho[i], T[i]) for i in range(n)]
        return rho, T, [o[0] for o in out], [o[1] for o in out], [o[2] for o in out], \
            [o[3] for o in out], [o[4] for o in out], [o[6] for o in out]

    rho1, T1, p1, u1, h1, ur1, uT1, mu1 = cells(idx["rho_1"], idx["T_1"])
    rho2, T2, p2, u2, h2, ur2, uT2, mu2 = cells(idx["rho_2"], idx["T_2"])
    m1 = x[idx["mdot_1"]]
    m2 = x[idx["mdot_2"]]

    # ---- feed pipe ---------------------------------------------------------------------------
    p_in = P["gas.inlet_pressure_pa"]
    T_in = P["gas.inlet_temperature_k"]
    rho_in = _density_symbolic(medium, props, p_in, T_in, rho_ref)
    h_in = props(rho_in, T_in)[2]
    rates = {}
    if Np:
        rhop, Tp, pp, up, hp, urp, uTp, mup = cells(idx["rho_pipe"], idx["T_pipe"])
        mp = x[idx["mdot_pipe"]]
        A_p = math.pi / 4.0 * P["upstream.pipe_diameter_m"] ** 2
        D_p = P["upstream.pipe_diameter_m"]
        lenp = P["upstream.pipe_length_m"] / Np
        rough_p = P["upstream.pipe_roughness_m"]
        mdot_into_cyl = mp[Np]
        # cell-centre velocities (absolute) for the dynamic-pressure terms
        vp_c = [0.5 * (mp[k] + mp[k + 1]) / (rhop[k] * A_p) for k in range(Np)]
        dm_pipe = []
        # supply face: stagnation p_in -> static pressure of cell 0, with filter and meter losses
        rho_f0 = 0.5 * (rho_in + rhop[0])
        v_f0 = mp[0] / (rho_f0 * A_p)
        zeta_in = P["upstream.filter_zeta"] + P["upstream.meter_zeta"]
        dp_loss0 = friction.loss_pressure_drop_pa(zeta_in, rho_f0, v_f0, vw) + friction.friction_pressure_drop_pa(
            mp[0], rho_f0, mup[0], D_p, A_p, 0.5 * lenp, rough_p, vw)
        # the meter sits behind the filter: its static pressure is the supply's minus the
        # filter's loss; throttling keeps the temperature (ideal gas; the real-gas Joule-Thomson
        # change over tens of Pa is below 1e-4 K)
        p_meter = p_in - friction.loss_pressure_drop_pa(P["upstream.filter_zeta"], rho_in, mp[0] / (rho_in * A_p), vw)
        inert0 = (P["upstream.inlet_length_m"] + 0.5 * lenp) / A_p
        dm_pipe.append((p_in - pp[0] - 0.5 * rhop[0] * vp_c[0] ** 2 - dp_loss0) / inert0)
        for k in range(1, Np):
            rho_f = 0.5 * (rhop[k - 1] + rhop[k])
            mu_f = 0.5 * (mup[k - 1] + mup[k])
            dp_f = friction.friction_pressure_drop_pa(mp[k], rho_f, mu_f, D_p, A_p, lenp, rough_p, vw)
            mom = rhop[k - 1] * A_p * vp_c[k - 1] ** 2 - rhop[k] * A_p * vp_c[k] ** 2
            dm_pipe.append((A_p * (pp[k - 1] - pp[k]) + mom - A_p * dp_f) / lenp)
        # junction face: pipe -> cylinder (area change, Borda-Carnot loss), inertance form
        rho_fj = 0.5 * (rhop[Np - 1] + rho1[0])
        mu_fj = 0.5 * (mup[Np - 1] + mu1[0])
        v_pj = mdot_into_cyl / (rho_fj * A_p)
        zeta_bc = (1.0 - A_p / A_c) ** 2
        m1_right = m1[0] if N > 1 else rho1[0] * A_c * v
        v_c1 = 0.5 * (mdot_into_cyl + m1_right) / (rho1[0] * A_c)
        dp_j = friction.loss_pressure_drop_pa(zeta_bc, rho_fj, v_pj, vw) + friction.friction_pressure_drop_pa(
            mdot_into_cyl, rho_fj, mu_fj, D_p, A_p, 0.5 * lenp, rough_p, vw)
        inert_j = 0.5 * lenp / A_p + 0.5 * len1 / A_c
        dinert_j = 0.5 * dlen1 / A_c
        dm_pipe.append((pp[Np - 1] + 0.5 * rhop[Np - 1] * vp_c[Np - 1] ** 2 - p1[0] - 0.5 * rho1[0] * v_c1 ** 2
                        - dp_j - mdot_into_cyl * dinert_j) / inert_j)
        # pipe cells: enthalpy upwind at the supply face (inflow carries h_in), central inside
        h_face0 = _smooth_upwind(mp[0], h_in, hp[0], 1e-3 * mdot_ref)
        for k in range(Np):
            h_left = h_face0 if k == 0 else 0.5 * (hp[k - 1] + hp[k])
            h_right = 0.5 * (hp[k] + hp[k + 1]) if k < Np - 1 else 0.5 * (hp[k] + h1[0])
            drho, dT = cell_rates(rhop[k], Tp[k], up[k], urp[k], uTp[k], pp[k], A_p, lenp, 0.0,
                                  mp[k], mp[k + 1], mp[k] * h_left, mp[k + 1] * h_right)
            rates[("rho_pipe", k)] = drho
            rates[("T_pipe", k)] = dT
        rates["mdot_pipe"] = dm_pipe
        h_into_cyl = 0.5 * (hp[Np - 1] + h1[0])
        inflow = mp[0]
    else:
        mdot_into_cyl = 0.0 * v
        h_into_cyl = h1[0]
        inflow = 0.0 * v
        mp = ca.SX(0, 1)
        p_meter = p_in + 0.0 * v

    # ---- piston coupling: leakage and check valve ----------------------------------------------
    # pressures at the piston faces, half a cell from the cell centres: linear extrapolation
    # from the two cells next to the piston (second order on the stretching grid, whose cells
    # are of equal length within a volume); one cell per volume reads its centre
    p1_face = 1.5 * p1[N - 1] - 0.5 * p1[N - 2] if N > 1 else p1[N - 1]
    p2_face = 1.5 * p2[0] - 0.5 * p2[1] if N > 1 else p2[0]
    dp_piston = p1_face - p2_face
    rho_gap = 0.5 * (rho1[N - 1] + rho2[0])
    h_gap = 0.5 * (h1[N - 1] + h2[0])
    mu_gap = 0.5 * (mu1[N - 1] + mu2[0])
    def leak_volume(dp, vel, rho, mu):
        """Leakage volume flow past the piston by the configured law."""
        if not cfg.leakage_enabled:
            return 0.0 * vel
        if cfg.leakage_model == "sqrt-law":
            return leakage.leak_volume_flow_sqrt_law(dp, P["leakage.a_m3_per_s_sqrt_pa"], P["leakage.b_m3_per_s"], dpw)
        return leakage.leak_volume_flow_annular_gap(dp, vel, mu, rho, D_c, P["leakage.gap_m"], P["piston.length_m"],
                                                    P["leakage.gap_eccentricity"], P["leakage.gap_entry_zeta"], dpw)

    leak_vol = leak_volume(dp_piston, v, rho_gap, mu_gap)
    dp_sym, v_sym = ca.SX.sym("dp"), ca.SX.sym("v")
    leak_fun = ca.Function("leak_volume_flow", [dp_sym, v_sym, p], [leak_volume(dp_sym, v_sym, rho_ref, mu_ref)],
                           ["dp_pa", "v_m_per_s", "p"], ["leak_m3_per_s"])
    leak_mass = rho_gap * leak_vol

    def valve_mass(open_fraction):
        if not cfg.valve_enabled:
            return 0.0 * v
        return check_valve.check_valve_mass_flow(dp_piston, rho_gap, open_fraction, P["check_valve.area_m2"],
                                                 P["check_valve.zeta"], dpw)

    open_smooth = check_valve.smooth_open_fraction(dp_piston, P["check_valve.close_dp_pa"], cfg.valve_width_pa)

    # ---- nozzle ---------------------------------------------------------------------------------
    V_N = P["flow.flow_m3_per_h"] / 3600.0
    if cfg.outlet == "closed":
        mdot_out = 0.0 * v
    elif cfg.nozzle_model == "constant-volume-flow":
        mdot_out = nozzle.nozzle_mass_flow_constant_volume(rho2[N - 1], V_N)
    else:
        cstar = medium.critical_flow_factor(p_ref, T_ref)
        r_spec = MOLAR_GAS_CONSTANT_J_PER_MOL_K / medium.molar_mass_kg_per_mol
        mdot_nom = volume_flow_nominal * rho_ref
        area_throat = _iso9300_throat_area(mdot_nom, p_ref, T_ref, cstar, r_spec, mu_ref,
                                           problem.flow.nozzle_cd_a, problem.flow.nozzle_cd_b)
        # the throat is sized at the nominal state; V_N (a parameter) rescales it so that
        # [flow] flow_m3_per_h keeps its meaning when it is changed at run time
        mdot_out = (V_N / volume_flow_nominal) * nozzle.nozzle_mass_flow_iso9300(
            p2[N - 1], T2[N - 1], area_throat, cstar, r_spec, mu_ref,
            problem.flow.nozzle_cd_a, problem.flow.nozzle_cd_b)

    # ---- cylinder volumes ----------------------------------------------------------------------
    # volume 1: face 0 fixed (inlet), face N = piston (gas moves with it: relative flow 0)
    faces1 = [mdot_into_cyl] + [m1[j] for j in range(N - 1)] + [rho1[N - 1] * A_c * v]
    w1 = [j / N * v for j in range(N + 1)]
    rel1 = [mdot_into_cyl] + [faces1[j] - 0.5 * (rho1[j - 1] + rho1[j]) * A_c * w1[j] for j in range(1, N)] + [0.0]
    hf1 = [h_into_cyl] + [0.5 * (h1[j - 1] + h1[j]) for j in range(1, N)] + [h1[N - 1]]
    # volume 2: face 0 = piston, face N fixed (nozzle)
    faces2 = [rho2[0] * A_c * v] + [m2[j] for j in range(N - 1)] + [mdot_out]
    w2 = [(1.0 - j / N) * v for j in range(N + 1)]
    rel2 = [0.0] + [faces2[j] - 0.5 * (rho2[j - 1] + rho2[j]) * A_c * w2[j] for j in range(1, N)] + [mdot_out]
    hf2 = [h2[0]] + [0.5 * (h2[j - 1] + h2[j]) for j in range(1, N)] + [h2[N - 1]]

    valve_fraction = x[3]

    def build_rates():
        valve_m = valve_mass(valve_fraction)
        through = leak_mass + valve_m
        out = {}
        for i in range(N):
            sink = through if i == N - 1 else 0.0
            drho, dT = cell_rates(rho1[i], T1[i], u1[i], ur1[i], uT1[i], p1[i], A_c, len1, dlen1,
                                  rel1[i], rel1[i + 1] + sink, rel1[i] * hf1[i], rel1[i + 1] * hf1[i + 1] + sink * h_gap)
            out[("rho_1", i)] = drho
            out[("T_1", i)] = dT
            src = through if i == 0 else 0.0
            drho, dT = cell_rates(rho2[i], T2[i], u2[i], ur2[i], uT2[i], p2[i], A_c, len2, dlen2,
                                  rel2[i] + src, rel2[i + 1], rel2[i] * hf2[i] + src * h_gap, rel2[i + 1] * hf2[i + 1])
            out[("rho_2", i)] = drho
            out[("T_2", i)] = dT
        # inner-face momentum, ALE form on the face control volume (centre to centre)
        for rho, pr, mu, faces, w, length, dlength, mname in (
                (rho1, p1, mu1, faces1, w1, len1, dlen1, "mdot_1"),
                (rho2, p2, mu2, faces2, w2, len2, dlen2, "mdot_2")):
            flux = []
            for i in range(N):
                m_c = 0.5 * (faces[i] + faces[i + 1])
                v_c = m_c / (rho[i] * A_c)
                w_c = 0.5 * (w[i] + w[i + 1])
                flux.append(m_c * (v_c - w_c))
            dm = []
            for j in range(1, N):
                rho_f = 0.5 * (rho[j - 1] + rho[j])
                mu_f = 0.5 * (mu[j - 1] + mu[j])
                v_rel_wall = faces[j]
                dp_f = friction.friction_pressure_drop_pa(v_rel_wall, rho_f, mu_f, D_c, A_c, length,
                                                          P["cylinder.roughness_m"], vw)
                dm.append((A_c * (pr[j - 1] - pr[j]) + flux[j - 1] - flux[j] - A_c * dp_f
                           - faces[j] * dlength) / length)
            out[mname] = dm
        # piston
        ramp = motor.inverter_ramp(t, P["motor.ramp_start_s"], P["motor.ramp_rise_time_s"])
        if cfg.motor_enabled:
            current = motor.motor_current_a(u, P["motor.current_base_a"], P["motor.current_per_volt_a_per_v"])
            f_law = motor.motor_force_n(v, u, P["motor.alpha_n_s_v_per_m_a"], current,
                                        P["motor.magnetizing_current_a"], P["motor.sync_velocity_m_per_s_v"],
                                        P["motor.friction_force_n"])
            f_motor = motor.driven_thrust_n(f_law, ramp, P["motor.max_force_n"], cfg.force_width_n)
        else:
            f_motor = 0.0 * v
        f_roll = piston.rolling_resistance_n(v, P["piston.mass_kg"], P["piston.rolling_coefficient"], vw)
        f_cable = piston.cable_drag_n(s, v, P["cable.mass_kg"], P["cable.length_m"], vw)
        if cfg.piston_mode == "dynamic":
            dv = (dp_piston * A_c - f_roll - f_cable + f_motor) / P["piston.mass_kg"]
        else:
            dv = 0.0 * v
        out["piston"] = (dv, f_motor, f_roll, f_cable, ramp, valve_m)
        return out

    def assemble(valve_target):
        out = build_rates()
        dv = out["piston"][0]
        dvalve = (valve_target - valve_fraction) / P["check_valve.time_constant_s"]
        if not cfg.valve_enabled:
            dvalve = 0.0 * v
        phys = [1.0 + 0.0 * t, v, dv, dvalve]
        phys += [rates[("rho_pipe", k)] for k in range(Np)]
        phys += [rates[("T_pipe", k)] for k in range(Np)]
        phys += list(rates.get("mdot_pipe", []))
        phys += [out[("rho_1", i)] for i in range(N)] + [out[("T_1", i)] for i in range(N)] + list(out["mdot_1"])
        phys += [out[("rho_2", i)] for i in range(N)] + [out[("T_2", i)] for i in range(N)] + list(out["mdot_2"])
        xdot_phys = ca.vertcat(*phys)
        xdot_scaled = xdot_phys / sc
        _, f_motor, f_roll, f_cable, ramp, valve_m = out["piston"]
        gas_mass = sum(rho1[i] for i in range(N)) * A_c * len1 + sum(rho2[i] for i in range(N)) * A_c * len2
        if Np:
            gas_mass = gas_mass + sum(x[idx["rho_pipe"]][k] for k in range(Np)) * A_p * lenp
        sensor_v = leakage.sensor_velocity_from_leak(leak_vol, problem.leakage.sensor_c_m_s, problem.leakage.sensor_d_m2)
        inflow_v = mdot_into_cyl / (rho1[0] * A_c)
        rho_meter = _density_symbolic(medium, props, p_meter, T_in, rho_ref)
        upstream_mass = sum(rho1[i] for i in range(N)) * A_c * len1
        if Np:
            upstream_mass = upstream_mass + sum(x[idx["rho_pipe"]][k] for k in range(Np)) * A_p * lenp
        values = {
            "s_m": s, "v_m_per_s": v, "dp_pa": dp_piston, "u_v": u, "p1_pa": p1_face, "p2_pa": p2_face,
            "T1_k": T1[N - 1], "T2_k": T2[0], "leak_kg_per_s": leak_mass, "leak_m3_per_s": leak_vol,
            "valve_kg_per_s": valve_m,
            "motor_force_n": f_motor, "gas_velocity_m_per_s": V_N / A_c + 0.0 * v,
            "inflow_velocity_m_per_s": inflow_v, "meter_flow_m3_per_h": inflow / rho_meter * 3600.0,
            "nozzle_kg_per_s": mdot_out, "inflow_kg_per_s": inflow, "gas_mass_kg": gas_mass,
            "ramp_fraction": ramp, "cable_drag_n": f_cable, "rolling_resistance_n": f_roll,
            "sensor_v_m_per_s": sensor_v, "valve_open": valve_fraction,
            "meter_pressure_pa": p_meter, "meter_temperature_k": T_in + 0.0 * v,
            "meter_density_kg_per_m3": rho_meter, "upstream_gas_mass_kg": upstream_mass,
            "volume1_pressure_pa": sum(p1) / N, "volume1_temperature_k": sum(T1[i] for i in range(N)) / N,
            "volume1_density_kg_per_m3": sum(rho1[i] for i in range(N)) / N,
            "motor_slip": motor.motor_slip(v, u, P["motor.sync_velocity_m_per_s_v"]),
        }
        # keyed by name and assembled in the order of OUTPUTS, so the two cannot drift apart
        y = ca.vertcat(*(values[name] for name in OUTPUT_NAMES))
        return xdot_scaled, y

    xdot_sw, y_sw = assemble(valve_in)
    xdot_sm, y_sm = assemble(open_smooth)
    f = ca.Function("plant_f", [xs, u, p, valve_in], [xdot_sw], ["x", "u", "p", "valve_target"], ["xdot"])
    f_smooth = ca.Function("plant_f_smooth", [xs, u, p], [xdot_sm], ["x", "u", "p"], ["xdot"])
    outputs = ca.Function("plant_outputs", [xs, u, p, valve_in], [y_sw], ["x", "u", "p", "valve_target"], ["y"])
    outputs_smooth = ca.Function("plant_outputs_smooth", [xs, u, p], [y_sm], ["x", "u", "p"], ["y"])
    dp_fun = ca.Function("plant_dp", [xs, p], [dp_piston], ["x", "p"], ["dp_pa"])
    p_nominal = np.array([float(problem.get(k)) for k in PARAMETER_KEYS])
    return Plant(config=cfg, states=tuple(infos), parameter_names=PARAMETER_KEYS, p_nominal=p_nominal,
                 f=f, f_smooth=f_smooth, outputs=outputs, outputs_smooth=outputs_smooth, dp=dp_fun,
                 leak_volume_flow=leak_fun,
                 index=idx, nominal_mass_flow_kg_per_s=mdot_ref)


def _smooth_upwind(mass_flow, value_if_positive, value_if_negative, width):
    """Upwind selection of a face value, smooth through zero flow."""
    w = 0.5 * (1.0 + ca.tanh(mass_flow / width))
    return w * value_if_positive + (1.0 - w) * value_if_negative


def _density_symbolic(medium, props, p_pa, T_k, rho_guess: float, newton_steps: int = 3):
    """Density at (p, T) as an expression of symbolic p, T: Newton steps from the nominal value.

    The supply state is a parameter; three Newton steps on p(rho, T) = p_in from the nominal
    density converge to machine precision for the small changes a run makes (quadratic
    convergence from a relative error ~1e-3 after a 0.1 % change of p_in).
    """
    rho = rho_guess + 0.0 * p_pa
    rs = ca.SX.sym("rs")
    ts = ca.SX.sym("ts")
    pfun = ca.Function("p_rho", [rs, ts], [medium.pressure_pa(rs, ts), ca.jacobian(medium.pressure_pa(rs, ts), rs)])
    for _ in range(newton_steps):
        pr, dpdr = pfun(rho, T_k)
        rho = rho - (pr - p_pa) / dpdr
    return rho


def _iso9300_throat_area(mdot_kg_per_s, p0, T0, cstar, r_spec, mu0, cd_a, cd_b) -> float:
    """Throat area that passes ``mdot`` at the nominal state (fixed-point on Cd(Re)).

    Cd depends on the throat's Reynolds number only through b Re^-1/2, so the iteration
    contracts by about b Re^-1/2 / 2 per step (~1e-3): a few steps reach 1e-14.
    """
    area = mdot_kg_per_s * math.sqrt(r_spec * T0) / (cstar * p0)
    for _ in range(_THROAT_MAX_STEPS):
        got = float(nozzle.nozzle_mass_flow_iso9300(p0, T0, area, cstar, r_spec, mu0, cd_a, cd_b))
        area *= mdot_kg_per_s / got
        if abs(got / mdot_kg_per_s - 1.0) < 1e-14:
            return area
    raise SolverError(f"ISO 9300 nozzle: the throat area did not converge in {_THROAT_MAX_STEPS} steps "
                      f"(flow off by {got / mdot_kg_per_s - 1.0:.1e})")


_THROAT_MAX_STEPS = 50
