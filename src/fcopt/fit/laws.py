"""Built-in laws of the rig, for steady-state logs (fitted by :mod:`fcopt.fit.lawfit`).

Every law calls the component functions of :mod:`fcopt.components` (the physics is written
once) and names its parameters by problem-file keys, so a fitted value goes straight into a
``fitted.toml`` fragment. The laws (paper equations in brackets):

========================  ===========================================  =====================
law                       log columns                                   fitted keys
========================  ===========================================  =====================
``motor-force`` (16)      u_v, v_m_per_s, i_a -> force_n               alpha, I_S, v_S, F_F
``motor-current``         u_v -> i_a (V/f characteristic I = c U)       c
``motor-force-products``  u_v, v_m_per_s -> force_n (no current)        alpha c, alpha I_S, v_S, F_F
``leakage-sqrt`` (4)      dp_pa -> leak_m3_per_h                        a, b
``leakage-sensor`` (5)    sensor_v_m_per_s -> leak_m3_per_h             c, d
``leakage-gap``           dp_pa (, v_m_per_s) -> leak_m3_per_h          gap (eccentricity, entry loss)
``turbine-indication``    flow_true, density -> flow_indicated (18)     turbine.a, b, coeff_a (coeff_b held)
``turbine-loss`` (17)     flow_true, density -> meter_dp_pa             meter zeta
========================  ===========================================  =====================

Without a current log only products are identifiable: with I = c U, eq. (16) reads
``F = alpha c (U v_S - v) - alpha I_S (v_S - v/U) + F_F``, so force, velocity and voltage
determine ``alpha c``, ``alpha I_S``, ``v_S`` and ``F_F`` but not alpha apart from c. The
``motor-force-products`` law fits those four and maps them to problem keys by holding alpha
(or, on request, c) at its problem value, and says so.
"""

from __future__ import annotations

import types
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field


from fcopt.components import leakage, motor, turbine
from fcopt.errors import DataFileError, InputError
from fcopt.fit.logs import Log
from fcopt.problem import Problem

from fcopt.fit.parameters import INF, schema_bounds, schema_unit


@dataclass(frozen=True)
class LawParameter:
    """One parameter of a law.

    Attributes
    ----------
    name : problem-file key where the value belongs, or a dotted name without one.
    unit, description : for reports.
    start : start value when no problem file gives one (the bundled problems' values).
    in_problem : whether ``name`` is a problem-file key.
    """

    name: str
    unit: str
    description: str
    start: float
    in_problem: bool = True

    @property
    def bounds(self) -> tuple[float, float]:
        """The schema's range for a problem key, else unbounded."""
        return schema_bounds(self.name) if self.in_problem else (-INF, INF)


@dataclass(frozen=True)
class Law:
    """A steady-state law of the rig, fitted with :func:`fit_law`.

    Attributes
    ----------
    name : identifier (``motor-force``).
    title : readable name with the paper's equation.
    kind : log kind it is fitted to.
    inputs : log columns the law is a function of.
    optional_inputs : log columns used if present, with their default value otherwise.
    output : log column it predicts.
    output_unit : unit of the output.
    parameters : the law's parameters.
    default_fixed : parameters held unless freed.
    constants : names of per-row constants the law takes from the problem (gas state,
        geometry) or from options (meter maximum flow).
    """

    name: str
    title: str
    kind: str
    inputs: tuple[str, ...]
    output: str
    output_unit: str
    parameters: tuple[LawParameter, ...]
    model: Callable = field(repr=False)
    optional_inputs: Mapping[str, float] = field(default_factory=dict)
    default_fixed: tuple[str, ...] = ()
    constants: tuple[str, ...] = ()

    @property
    def parameter_names(self) -> tuple[str, ...]:
        """Names of the parameters, in order."""
        return tuple(p.name for p in self.parameters)

    def parameter(self, name: str) -> LawParameter:
        """The declaration of one parameter."""
        return {p.name: p for p in self.parameters}[name]


def _motor_force(c, p, k):
    return motor.motor_force_n(c["v_m_per_s"], c["u_v"], p["motor.alpha_n_s_v_per_m_a"], c["i_a"],
                               p["motor.magnetizing_current_a"], p["motor.sync_velocity_m_per_s_v"],
                               p["motor.friction_force_n"])


def _motor_current(c, p, k):
    # the V/f characteristic I = c U (I_0 = 0): the law the fit determines
    return motor.motor_current_a(c["u_v"], 0.0, p["motor.current_per_volt_a_per_v"])


def _motor_force_products(c, p, k):
    # eq. 16 with alpha normalised to 1: the current c U then carries alpha c and I_S
    # carries alpha I_S, the two combinations that force data determine
    current = motor.motor_current_a(c["u_v"], 0.0, p["motor.alpha_times_current_per_volt"])
    return motor.motor_force_n(c["v_m_per_s"], c["u_v"], 1.0, current, p["motor.alpha_times_magnetizing_current"],
                               p["motor.sync_velocity_m_per_s_v"], p["motor.friction_force_n"])


def _leak_sqrt(c, p, k):
    # exact law (width 0): the smoothing width is a setting of the dynamic model only
    return 3600.0 * leakage.leak_volume_flow_sqrt_law(c["dp_pa"], p["leakage.a_m3_per_s_sqrt_pa"],
                                                      p["leakage.b_m3_per_s"], 0.0)


def _leak_sensor(c, p, k):
    return 3600.0 * leakage.leak_volume_flow_from_sensor(c["sensor_v_m_per_s"], p["leakage.sensor_c_m_s"],
                                                         p["leakage.sensor_d_m2"])


def _leak_gap(c, p, k):
    return 3600.0 * leakage.leak_volume_flow_annular_gap(
        c["dp_pa"], c["v_m_per_s"], k["viscosity_pa_s"], k["density_kg_per_m3"], k["diameter_m"],
        p["leakage.gap_m"], k["gap_length_m"], p["leakage.gap_eccentricity"], p["leakage.gap_entry_zeta"], 0.0)


def _turbine_indication(c, p, k):
    return turbine.turbine_indicated_flow_m3_per_h(c["flow_true_m3_per_h"], c["density_kg_per_m3"], p["turbine.a"],
                                                   p["turbine.b"], p["turbine.coeff_a"], p["turbine.coeff_b"],
                                                   k["max_flow_m3_per_h"])


def _turbine_loss(c, p, k):
    return turbine.turbine_pressure_loss_pa(p["upstream.meter_zeta"], c["density_kg_per_m3"],
                                            c["flow_true_m3_per_h"], k["meter_diameter_m"])


ALPHA_KEY = "motor.alpha_n_s_v_per_m_a"
CURRENT_PER_VOLT_KEY = "motor.current_per_volt_a_per_v"
MAGNETIZING_CURRENT_KEY = "motor.magnetizing_current_a"
SYNC_VELOCITY_KEY = "motor.sync_velocity_m_per_s_v"
FRICTION_FORCE_KEY = "motor.friction_force_n"


def _p(key: str, start: float, description: str) -> LawParameter:
    return LawParameter(key, schema_unit(key), description, start)


LAWS: Mapping[str, Law] = types.MappingProxyType({law.name: law for law in (
    Law("motor-force", "linear-motor force law (paper eq. 16) with the logged current", "motor",
        ("u_v", "v_m_per_s", "i_a"), "force_n", "N",
        (_p(ALPHA_KEY, 89.0, "motor constant alpha"), _p(MAGNETIZING_CURRENT_KEY, 3.88, "magnetising current I_S"),
         _p(SYNC_VELOCITY_KEY, 0.3725, "normalised synchronous velocity v_S"), _p(FRICTION_FORCE_KEY, 0.0, "force offset F_F")),
        _motor_force),
    Law("motor-current", "inverter V/f characteristic I = c U", "motor", ("u_v",), "i_a", "A",
        (_p(CURRENT_PER_VOLT_KEY, 4.835, "motor current per volt c"),), _motor_current),
    Law("motor-force-products", "linear-motor force law (paper eq. 16) without a current log", "motor",
        ("u_v", "v_m_per_s"), "force_n", "N",
        (LawParameter("motor.alpha_times_current_per_volt", "N s/m", "alpha c (slope of force over v)",
                      89.0 * 4.835, in_problem=False),
         LawParameter("motor.alpha_times_magnetizing_current", "N s V/m", "alpha I_S", 89.0 * 3.88, in_problem=False),
         _p(SYNC_VELOCITY_KEY, 0.3725, "normalised synchronous velocity v_S"), _p(FRICTION_FORCE_KEY, 0.0, "force offset F_F")),
        _motor_force_products),
    Law("leakage-sqrt", "leakage against dp (paper eq. 4)", "leakage", ("dp_pa",), "leak_m3_per_h", "m3/h",
        (_p("leakage.a_m3_per_s_sqrt_pa", 7e-5, "coefficient a"), _p("leakage.b_m3_per_s", 2e-5, "coefficient b")),
        _leak_sqrt),
    Law("leakage-sensor", "leakage against the flow-sensor velocity (paper eq. 5)", "leakage",
        ("sensor_v_m_per_s",), "leak_m3_per_h", "m3/h",
        (_p("leakage.sensor_c_m_s", 0.0, "coefficient c"), _p("leakage.sensor_d_m2", 1e-3, "coefficient d")),
        _leak_sensor),
    Law("leakage-gap", "leakage through the laminar annular gap", "leakage", ("dp_pa",), "leak_m3_per_h", "m3/h",
        (_p("leakage.gap_m", 3.8e-4, "radial gap h"), _p("leakage.gap_eccentricity", 0.0, "relative eccentricity"),
         _p("leakage.gap_entry_zeta", 1.5, "entry + exit loss coefficient")),
        _leak_gap, optional_inputs={"v_m_per_s": 0.0},
        default_fixed=("leakage.gap_eccentricity", "leakage.gap_entry_zeta"),
        constants=("viscosity_pa_s", "density_kg_per_m3", "diameter_m", "gap_length_m")),
    Law("turbine-indication", "turbine meter indicated against true flow (paper eq. 18)", "turbine",
        ("flow_true_m3_per_h", "density_kg_per_m3"), "flow_indicated_m3_per_h", "m3/h",
        (LawParameter("turbine.a", "-", "coefficient a of eq. 18", 0.0),
         LawParameter("turbine.b", "-", "coefficient b of eq. 18", 0.0),
         LawParameter("turbine.coeff_a", "h2/(kg m3)", "coefficient A of eq. 18", 0.02),
         LawParameter("turbine.coeff_b", "h2/(kg m3)", "coefficient B of eq. 18 (held: it normalises the "
                      "other three, see the turbine module)", 0.02)),
        _turbine_indication, default_fixed=("turbine.coeff_b",), constants=("max_flow_m3_per_h",)),
    Law("turbine-loss", "turbine-meter pressure loss (paper eq. 17)", "turbine",
        ("flow_true_m3_per_h", "density_kg_per_m3"), "meter_dp_pa", "Pa",
        (_p("upstream.meter_zeta", 12.0, "loss coefficient on the pipe velocity"),),
        _turbine_loss, constants=("meter_diameter_m",)),
)})

#: Default maximum flow of the turbine meter: a G250 DN100 meter (400 m3/h), the size for the
#: prototype's DN100 feed pipe. Only a convention: v_max rescales b in eq. 18.
DEFAULT_METER_MAX_FLOW_M3_PER_H = 400.0


def get_law(name: str | Law) -> Law:
    """A built-in law by name (or the law itself)."""
    if isinstance(name, Law):
        return name
    if name not in LAWS:
        raise InputError(f"law {name!r}: expected one of {', '.join(LAWS)}")
    return LAWS[name]


def laws_for(kind: str, logs: Sequence[Log], problem: Problem | None = None,
             leakage_law: str | None = None) -> tuple[Law, ...]:
    """The laws a log kind calls for, chosen by the columns the logs have.

    motor: ``motor-force`` + ``motor-current`` if every log has ``i_a``, else
    ``motor-force-products``. leakage: ``leakage-sensor`` for logs with a sensor column,
    and ``leakage-sqrt`` or ``leakage-gap`` (``leakage_law``, default the problem's
    ``[leakage] model``) for logs with ``dp_pa``. turbine: ``turbine-indication`` and/or
    ``turbine-loss`` by the columns present.
    """
    def all_have(col):
        return all(log.has(col) for log in logs)

    def any_have(col):
        return any(log.has(col) for log in logs)

    if kind == "motor":
        if any_have("i_a") and not all_have("i_a"):
            missing = next(log.path for log in logs if not log.has("i_a"))
            raise DataFileError(f"{missing}: missing column 'i_a' that the other motor logs have; fit logs with and "
                                f"without currents separately")
        return (LAWS["motor-force"], LAWS["motor-current"]) if all_have("i_a") else (LAWS["motor-force-products"],)
    if kind == "leakage":
        out = []
        if any_have("dp_pa"):
            choice = leakage_law or (problem.leakage.model if problem is not None else "sqrt-law")
            names = {"sqrt-law": "leakage-sqrt", "annular-gap": "leakage-gap"}
            if choice not in names:
                raise InputError(f"--law {choice!r}: expected sqrt-law or annular-gap")
            out.append(LAWS[names[choice]])
        if any_have("sensor_v_m_per_s"):
            out.append(LAWS["leakage-sensor"])
        return tuple(out)
    if kind == "turbine":
        out = []
        if any_have("flow_indicated_m3_per_h"):
            out.append(LAWS["turbine-indication"])
        if any_have("meter_dp_pa"):
            out.append(LAWS["turbine-loss"])
        return tuple(out)
    raise InputError(f"log kind {kind!r}: no steady-state laws (run logs are fitted with `fcopt fit dynamic`)")
