"""The problem file's schema: one frozen dataclass per table, each key with its unit, range,
default and meaning (:func:`schema_key`). The loader (:mod:`fcopt.problem`) validates against it
and ``docs/problem-files.md`` is generated from it."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Sequence

REQUIRED = object()


def schema_key(description: str, unit: str = "-", default: Any = REQUIRED, *, minimum: float | None = None,
         maximum: float | None = None, exclusive_minimum: bool = False, choices: Sequence[str] | None = None):
    """Declare one problem-file key: unit, meaning, default and allowed range."""
    meta = {"description": description, "unit": unit, "minimum": minimum, "maximum": maximum,
            "exclusive_minimum": exclusive_minimum, "choices": tuple(choices) if choices else None}
    if default is REQUIRED:
        return field(metadata=meta)
    return field(default=default, metadata=meta)


@dataclass(frozen=True)
class MetaSection:
    """Name and description of the problem."""

    name: str = schema_key("Problem name, used in result folder names (default: file stem)", default="")
    description: str = schema_key("Free text describing the rig and the run", default="")


@dataclass(frozen=True)
class GasSection:
    """Gas and supply state (paper eq. 6-7)."""

    medium: str = schema_key("Gas model", choices=("air", "methane", "natural-gas-typical"))
    inlet_pressure_pa: float = schema_key("Supply pressure p_in (constant)", "Pa", minimum=1e4, maximum=1.2e7)
    inlet_temperature_k: float = schema_key("Supply temperature T_in (constant)", "K", minimum=250.0, maximum=330.0)


@dataclass(frozen=True)
class FlowSection:
    """Flow set by the critical nozzle bank (paper eq. 8-9)."""

    flow_m3_per_h: float = schema_key("Volume flow of the nozzle bank at its inlet state", "m3/h",
                                minimum=0.0, maximum=5000.0, exclusive_minimum=True)
    nozzle_model: str = schema_key("constant-volume-flow (paper eq. 9) or iso9300 (Cd C* A* p0/sqrt(R T0), "
                             "throat sized to give flow_m3_per_h at the nominal state)",
                             default="constant-volume-flow", choices=("constant-volume-flow", "iso9300"))
    nozzle_cd_a: float = schema_key("ISO 9300 discharge coefficient Cd = a - b Re^-0.5: a", default=0.9959,
                              minimum=0.5, maximum=1.0)
    nozzle_cd_b: float = schema_key("ISO 9300 discharge coefficient Cd = a - b Re^-0.5: b", default=2.720,
                              minimum=0.0, maximum=100.0)


@dataclass(frozen=True)
class UpstreamSection:
    """Filter, turbine meter and feed pipe between the supply and the cylinder."""

    filter_zeta: float = schema_key("Filter loss coefficient, dp = zeta rho/2 v^2 on the pipe velocity", minimum=0.0,
                              maximum=1e4)
    meter_zeta: float = schema_key("Turbine-meter loss coefficient (paper eq. 17) on the pipe velocity", minimum=0.0,
                             maximum=1e4)
    pipe_diameter_m: float = schema_key("Feed pipe inner diameter", "m", minimum=0.0, maximum=2.0, exclusive_minimum=True)
    pipe_length_m: float = schema_key("Feed pipe length", "m", minimum=0.0, maximum=500.0, exclusive_minimum=True)
    pipe_roughness_m: float = schema_key("Feed pipe wall roughness", "m", minimum=0.0, maximum=0.01)
    inlet_length_m: float = schema_key("Length of the inlet (filter, meter) whose gas inertia acts on the first face",
                                 "m", minimum=0.0, maximum=100.0)


@dataclass(frozen=True)
class CylinderSection:
    """Measuring cylinder; positions s are measured from the start of the stroke."""

    diameter_m: float = schema_key("Cylinder bore = piston diameter", "m", minimum=0.0, maximum=3.0, exclusive_minimum=True)
    stroke_m: float = schema_key("Piston travel L from s = 0 to the mechanical end", "m", minimum=0.0, maximum=50.0,
                           exclusive_minimum=True)
    dead_length_m: float = schema_key("Gas length beyond each end of the stroke (inlet side and outlet side)", "m",
                                minimum=0.0, maximum=10.0, exclusive_minimum=True)
    start_position_m: float = schema_key("Start position s0 where the piston is released", "m", minimum=0.0)
    end_of_measurement_m: float = schema_key("End-of-measurement position s_max", "m", minimum=0.0, exclusive_minimum=True)
    roughness_m: float = schema_key("Cylinder wall roughness", "m", default=1e-5, minimum=0.0, maximum=0.01)


@dataclass(frozen=True)
class PistonSection:
    """Piston (paper eq. 13-14)."""

    mass_kg: float = schema_key("Piston mass m_P including the stator", "kg", minimum=0.0, maximum=1e4,
                          exclusive_minimum=True)
    length_m: float = schema_key("Piston length (length of the leakage gap)", "m", minimum=0.0, maximum=5.0,
                           exclusive_minimum=True)
    rolling_coefficient: float = schema_key("Rolling resistance coefficient c_R, F = c_R m_P g", minimum=0.0, maximum=1.0)


@dataclass(frozen=True)
class CableSection:
    """Supply cable dragged by the piston (paper eq. 15)."""

    mass_kg: float = schema_key("Total cable mass m_C", "kg", minimum=0.0, maximum=1e3)
    length_m: float = schema_key("Total cable length l", "m", minimum=0.0, maximum=100.0, exclusive_minimum=True)


@dataclass(frozen=True)
class MotorSection:
    """Linear motor law (paper eq. 16), the inverter's current limit and ramp, the law's range.

    F = r(t) clamp(alpha (I - I_S)(v_S - v/U) + F_F, -F_max, F_max) with I = I_0 + c U: the
    inverter ramps its output r(t) up after release and its current limit caps the thrust at
    F_max. The law is empirical: the optimiser stays inside the voltage and slip range it was
    fitted over, and simulations report whether a profile leaves them.
    """

    alpha_n_s_v_per_m_a: float = schema_key("alpha in F = alpha (I - I_S)(v_S - v/U) + F_F (kept positive)",
                                      "N s V/(m A)", minimum=0.0, maximum=1e6, exclusive_minimum=True)
    magnetizing_current_a: float = schema_key("Magnetising current I_S (below the motor current over the law's "
                                        "voltage range): the part that produces no thrust", "A", minimum=0.0,
                                        maximum=1e4)
    sync_velocity_m_per_s_v: float = schema_key("Normalised synchronous velocity v_S: the synchronous velocity is v_S U",
                                          "m/(s V)", minimum=0.0, maximum=100.0, exclusive_minimum=True)
    ramp_start_s: float = schema_key("Time after release at which the inverter's output ramp reaches 10 %", "s",
                               minimum=0.0, maximum=60.0)
    ramp_rise_time_s: float = schema_key("10-90 % rise time of the inverter's output ramp", "s", minimum=0.0,
                                   maximum=60.0, exclusive_minimum=True)
    current_per_volt_a_per_v: float = schema_key("Motor current per volt of control voltage c in I = I_0 + c U (a V/f "
                                           "inverter keeps the flux constant: I_0 = 0)", "A/V", default=0.0,
                                           minimum=0.0, maximum=1e4)
    current_base_a: float = schema_key("Voltage-independent motor current I_0 in I = I_0 + c U (a current-controlled "
                                 "inverter: c = 0)", "A", default=0.0, minimum=0.0, maximum=1e4)
    friction_force_n: float = schema_key("Force offset F_F of the motor law", "N", default=0.0, minimum=-1e5, maximum=1e5)
    max_force_n: float = schema_key("Thrust limit of the inverter's current limit: the law's thrust is capped at +-F_max",
                              "N", default=1e4, minimum=0.0, maximum=1e6, exclusive_minimum=True)
    law_min_voltage_v: float = schema_key("Lowest control voltage of the measurements the law was fitted to", "V",
                                    default=1.0, minimum=0.0, maximum=100.0, exclusive_minimum=True)
    law_max_voltage_v: float = schema_key("Highest control voltage of the measurements the law was fitted to", "V",
                                    default=3.0, minimum=0.0, maximum=100.0, exclusive_minimum=True)
    law_min_slip: float = schema_key("Lowest slip 1 - v/(v_S U) the law was fitted over (0: synchronous; below it "
                               "the motor would brake as a generator, a regime eq. 16 was not fitted to)",
                               default=0.0, minimum=-1.0, maximum=1.0)
    law_max_slip: float = schema_key("Highest slip the law was fitted over (1: standstill)", default=1.0, minimum=0.0,
                               maximum=2.0, exclusive_minimum=True)


@dataclass(frozen=True)
class LeakageSection:
    """Leakage past the piston (paper eq. 4-5, or a laminar annular gap)."""

    model: str = schema_key("sqrt-law (paper eq. 4: a sqrt(dp) + b) or annular-gap (laminar eccentric gap with "
                      "Couette term and entry loss)", default="sqrt-law", choices=("sqrt-law", "annular-gap"))
    a_m3_per_s_sqrt_pa: float = schema_key("Coefficient a of eq. 4", "m3/(s Pa^0.5)", default=0.0, minimum=0.0, maximum=1.0)
    b_m3_per_s: float = schema_key("Coefficient b of eq. 4", "m3/s", default=0.0, minimum=0.0, maximum=1.0)
    gap_m: float = schema_key("Radial gap h of the annular-gap law", "m", default=3.8e-4, minimum=0.0, maximum=0.01,
                        exclusive_minimum=True)
    gap_eccentricity: float = schema_key("Relative eccentricity of the piston in the bore (0..1)", default=0.0,
                                   minimum=0.0, maximum=1.0)
    gap_entry_zeta: float = schema_key("Entry + exit loss coefficient of the gap", default=1.5, minimum=0.0, maximum=100.0)
    sensor_c_m_s: float = schema_key("Coefficient c of eq. 5, V = c v^2 + d v (flow sensor in the piston)", "m s",
                               default=0.0, minimum=0.0, maximum=1.0)
    sensor_d_m2: float = schema_key("Coefficient d of eq. 5 (effective sensor channel area)", "m2", default=1e-3,
                              minimum=0.0, maximum=1.0, exclusive_minimum=True)


@dataclass(frozen=True)
class CheckValveSection:
    """Check valve in the piston, volume 1 -> volume 2, with hysteresis."""

    open_dp_pa: float = schema_key("Differential pressure at which the valve opens", "Pa", minimum=0.0, maximum=1e6,
                             exclusive_minimum=True)
    close_dp_pa: float = schema_key("Differential pressure below which it closes (< open_dp_pa)", "Pa", minimum=0.0,
                              maximum=1e6)
    area_m2: float = schema_key("Flow area of the open valve", "m2", minimum=0.0, maximum=1.0, exclusive_minimum=True)
    zeta: float = schema_key("Loss coefficient of the open valve, dp = zeta rho/2 v^2", minimum=0.0, maximum=1e4,
                       exclusive_minimum=True)
    time_constant_s: float = schema_key("Time constant of the valve plate between closed and open. An instantly "
                                  "closing valve stops the gas in one acoustic transit and the surge reopens it",
                                  "s", default=0.02, minimum=0.0, maximum=10.0, exclusive_minimum=True)


@dataclass(frozen=True)
class TurbineSection:
    """Turbine meter: indicated against true flow, paper eq. 18, with v in m3/h.

    v_i,rel - (a + b v_i,rel) = A rho v^2 - B rho v v_i. The relation is unchanged when a, A,
    B and 1 - b are scaled by one factor, so fits hold B (docs/fit.md). Defaults: a plausible
    DN100 meter (v_max 400 m3/h) that under-registers ~1 % at 10 m3/h in air and reads +0.2 %
    near Qmax.
    """

    a: float = schema_key("Coefficient a of eq. 18 (bearing friction offset)", default=-0.004, minimum=-1.0, maximum=1.0)
    b: float = schema_key("Coefficient b of eq. 18 (< 1)", default=0.0, minimum=-1.0, maximum=0.99)
    coeff_a: float = schema_key("Coefficient A of eq. 18 (driving torque)", "h2/(kg m3)", default=0.02006, minimum=0.0,
                          maximum=100.0)
    coeff_b: float = schema_key("Coefficient B of eq. 18 (fluid drag on the rotor)", "h2/(kg m3)", default=0.02,
                          minimum=0.0, maximum=100.0, exclusive_minimum=True)
    max_flow_m3_per_h: float = schema_key("Maximum flow v_max of the meter (v_i,rel = v_i / v_max)", "m3/h",
                                    default=400.0, minimum=0.0, maximum=1e5, exclusive_minimum=True)
    pulses_per_m3: float = schema_key("K-factor of the meter's high-frequency pulse output (a DN100 rotor turns ~10^3 "
                                "times per m3; sensors over its blades or a toothed disc give 10^3-10^4 pulses/m3)",
                                "1/m3", default=5000.0, minimum=0.0, maximum=1e7, exclusive_minimum=True)
    rotor_time_constant_s: float = schema_key("Time constant of the rotor at rotor_reference_mass_flow_kg_per_s; it scales "
                                        "as one over the mass flow (docs/calibrate.md)", "s", default=1.0,
                                        minimum=0.0, maximum=1e3, exclusive_minimum=True)
    rotor_reference_mass_flow_kg_per_s: float = schema_key("Mass flow at which rotor_time_constant_s holds", "kg/s",
                                                     default=0.04, minimum=0.0, maximum=1e4, exclusive_minimum=True)


@dataclass(frozen=True)
class InstrumentsSection:
    """Instruments of a calibration run (fcopt calibrate) and their standard uncertainties.

    Noise is the standard deviation of one reading, independent from reading to reading;
    the other figures are standard uncertainties of a calibration (the same error in every
    reading of a run). The defaults describe the instrumentation of a primary standard; the
    reason for each is given in docs/calibrate.md.
    """

    position_resolution_m: float = schema_key("Resolution of the piston position measurement", "m", default=1e-6,
                                        minimum=0.0, maximum=0.01)
    position_noise_m: float = schema_key("Noise of one position reading (standard deviation)", "m", default=2e-6,
                                   minimum=0.0, maximum=0.01)
    position_scale_u_rel: float = schema_key("Relative standard uncertainty of the position scale", default=2e-6,
                                       minimum=0.0, maximum=0.01)
    bore_diameter_u_m: float = schema_key("Standard uncertainty of the mean bore diameter", "m", default=5e-6,
                                    minimum=0.0, maximum=0.01)
    counter_resolution_s: float = schema_key("Resolution of the time-stamping counter (triggers and pulses)", "s",
                                       default=1e-7, minimum=0.0, maximum=0.01)
    trigger_jitter_s: float = schema_key("Jitter between the trigger instant and its position reading (standard "
                                   "deviation)", "s", default=1e-6, minimum=0.0, maximum=0.01)
    time_base_u_rel: float = schema_key("Relative standard uncertainty of the counter's time base", default=1e-6,
                                  minimum=0.0, maximum=0.01)
    pulses_per_m3_u_rel: float = schema_key("Relative standard uncertainty of the K-factor used to convert pulses "
                                      "(0: the meter's nominal K-factor defines its indication)", default=0.0,
                                      minimum=0.0, maximum=0.1)
    pressure_u_rel: float = schema_key("Relative standard uncertainty of each absolute pressure sensor (meter, cylinder)",
                                 default=1e-4, minimum=0.0, maximum=0.1)
    pressure_noise_rel: float = schema_key("Noise of one pressure reading relative to the reading", default=1e-5,
                                     minimum=0.0, maximum=0.1)
    temperature_u_k: float = schema_key("Standard uncertainty of each temperature sensor (meter, cylinder)", "K",
                                  default=0.03, minimum=0.0, maximum=10.0)
    temperature_noise_k: float = schema_key("Noise of one temperature reading", "K", default=0.005, minimum=0.0,
                                      maximum=10.0)
    dp_u_pa: float = schema_key("Standard uncertainty of the zero of the differential-pressure sensor", "Pa", default=0.3,
                          minimum=0.0, maximum=1e3)
    dp_noise_pa: float = schema_key("Noise of one differential-pressure reading", "Pa", default=0.2, minimum=0.0,
                              maximum=1e3)
    flow_sensor_u_m_per_s: float = schema_key("Standard uncertainty of the zero of the flow sensor in the piston (eq. 5)",
                                        "m/s", default=0.005, minimum=0.0, maximum=10.0)
    flow_sensor_noise_m_per_s: float = schema_key("Noise of one flow-sensor reading", "m/s", default=0.002, minimum=0.0,
                                            maximum=10.0)
    leakage_u_rel: float = schema_key("Relative standard uncertainty of the leakage coefficients of eq. 4 and 5 when "
                                "--params gives no standard errors", default=0.1, minimum=0.0, maximum=10.0)
    stored_volume_u_rel: float = schema_key("Relative standard uncertainty of the gas volume between meter and cylinder "
                                      "(feed pipe and inlet chamber)", default=0.02, minimum=0.0, maximum=1.0)


@dataclass(frozen=True)
class InverterSection:
    """Admissible control voltages of the frequency inverter."""

    min_voltage_v: float = schema_key("Lowest control voltage (the motor law scales with 1/U)", "V", default=0.8,
                                minimum=0.0, maximum=100.0, exclusive_minimum=True)
    max_voltage_v: float = schema_key("Highest control voltage", "V", default=4.0, minimum=0.0, maximum=100.0,
                                exclusive_minimum=True)
    slew_rate_v_per_s: float = schema_key("Largest rate of change of the control voltage", "V/s", default=10.0,
                                    minimum=0.0, maximum=1e4, exclusive_minimum=True)


@dataclass(frozen=True)
class BaselineSection:
    """The nominal constant-voltage run that gains are measured against."""

    voltage_v: float = schema_key("Nominal constant control voltage", "V", minimum=0.0, maximum=100.0,
                            exclusive_minimum=True)


@dataclass(frozen=True)
class LimitsSection:
    """Validity of a calibration: when a sample belongs to the measuring window.

    A sample is valid while |dp| <= dp_max_pa, the check valve is shut, the meter sees a
    steady flow, the piston moves forward past ``start_position_m`` and before
    ``[cylinder] end_of_measurement_m``; over the window, the leak past the piston stays a small
    correction. The window is the longest run of valid samples that meets all of this. Setting
    ``max_valve_flow_fraction``, ``meter_flow_tolerance`` and ``max_leak_fraction`` to 1 gives the
    bare dp-band definition.
    """

    dp_max_pa: float = schema_key("Largest admissible |dp| across the piston while measuring", "Pa", default=50.0,
                            minimum=0.0, maximum=1e5, exclusive_minimum=True)
    max_valve_flow_fraction: float = schema_key(
        "Largest check-valve flow, as a fraction of the nominal mass flow, for the valve to count as shut. "
        "1e-4: gas bypassing the piston enters the reference volume one to one, and 1e-4 is a tenth of a "
        "transfer meter's typical 0.1 % uncertainty", default=1e-4, minimum=0.0, maximum=1.0)
    meter_flow_tolerance: float = schema_key(
        "Largest relative deviation of the meter's volume flow from its mean over the window. 0.01: a "
        "turbine meter's error curve changes by well under 0.01 % over +-1 % of flow, so the meter "
        "reads one point of its curve", default=0.01, minimum=0.0, maximum=1.0)
    max_leak_fraction: float = schema_key(
        "Largest leaked volume over the window (the leakage law integrated) relative to the volume the "
        "piston swept. 0.005: with a leakage coefficient known to 10 %, the correction's uncertainty "
        "stays <= 0.05 %", default=0.005, minimum=0.0, maximum=1.0)
    start_position_m: float = schema_key(
        "Trigger position the piston must have passed before the window may open (the paper's fixed "
        "start point); 0: no fixed start", "m", default=0.0, minimum=0.0)


#: ``[limits]`` values that reduce the valid window to the paper's bare dp band (|dp| <= dp_max,
#: moving forward, before the end position), to measure the price of validity.
BARE_BAND_LIMITS: dict[str, float] = {"limits.max_valve_flow_fraction": 1.0, "limits.meter_flow_tolerance": 1.0,
                                      "limits.max_leak_fraction": 1.0}


@dataclass(frozen=True)
class GridSection:
    """Finite-volume discretisation (results must converge with it)."""

    cells_per_volume: int = schema_key("Cells in each cylinder volume (stretching with the piston)", default=8,
                                 minimum=1, maximum=128)
    cells_pipe: int = schema_key("Cells in the feed pipe (fixed grid)", default=4, minimum=1, maximum=128)


@dataclass(frozen=True)
class SimulationSection:
    """Forward simulation with SUNDIALS CVODES."""

    rtol: float = schema_key("Relative tolerance of the integrator", default=1e-6, minimum=1e-14, maximum=1e-2)
    atol: float = schema_key("Absolute tolerance on the scaled states (1 = ~100 Pa, 1 K, nominal mass flow)",
                       default=1e-6, minimum=1e-16, maximum=1e-1)
    duration_s: float = schema_key("Longest simulated time (the run also stops at the end of the stroke)", "s",
                             default=8.0, minimum=0.0, maximum=600.0, exclusive_minimum=True)
    output_step_s: float = schema_key("Spacing of the output time grid", "s", default=0.002, minimum=1e-6,
                                maximum=1.0)
    max_order: int = schema_key("Largest BDF order of CVODES (2 is fastest on the acoustic modes)", default=2,
                          minimum=1, maximum=5)


@dataclass(frozen=True)
class SmoothingSection:
    """Widths of the smooth forms of non-smooth laws (0 = exact law)."""

    dp_width_pa: float = schema_key("Width for sqrt/sign laws in dp (leakage, valve flow)", "Pa", default=1.0,
                              minimum=0.0, maximum=100.0)
    velocity_width_m_per_s: float = schema_key("Width for sign(v) and |v| (rolling resistance, cable drag, friction)",
                                         "m/s", default=1e-3, minimum=0.0, maximum=1.0)
    valve_width_pa: float = schema_key("Width of the smooth valve opening used by the optimiser", "Pa", default=10.0,
                                 minimum=0.0, maximum=1e4, exclusive_minimum=True)
    force_width_n: float = schema_key("Width of the smooth thrust limit of the motor (clamp at +-max_force_n)", "N",
                                default=0.5, minimum=0.0, maximum=100.0)


@dataclass(frozen=True)
class RobustSection:
    """Robust design and its Monte Carlo check (``fcopt optimize --robust``, docs/robust.md)."""

    required_measuring_time_s: float = schema_key(
        "Measuring time a calibration point needs; the Monte Carlo report gives the share of drawn rigs "
        "that keep it, and fcopt envelope takes it as T_req unless --required-time-s is given. 2 s: assumed, "
        "a little below the prototype's constant-voltage window (about 2.5 s); set it to what the calibration "
        "procedure needs", "s", default=2.0, minimum=0.0)
    scenario_spread: float = schema_key(
        "Distance of the off-nominal scenarios from the nominal rig, in standard uncertainties along each "
        "screened direction. 1: the largest spread at which prototype-116's 8-scenario problem converges "
        "(at 2 u it did not, from the starting guesses or from the 1 u optimum); --frontier goes further",
        default=1.0, minimum=0.0, maximum=10.0, exclusive_minimum=True)
    target_p5_gain: float = schema_key(
        "Acceptance: the robust profile's 5th percentile of the measuring time over the Monte Carlo draws "
        "must reach this multiple of the best constant voltage's", default=1.6, minimum=0.0)
    target_nominal_share: float = schema_key(
        "Acceptance: the robust profile's nominal measuring time must reach this share of the nominal "
        "optimum's", default=0.85, minimum=0.0, maximum=1.0)


@dataclass(frozen=True)
class FeedbackSection:
    """A dp feedback on top of the feedforward profile, simulated beside the open-loop profiles.

    U = U_ff + PI(measured dp) once the piston has passed the nominal window's start; the
    correction passes a delay (three first-order lags of a third of ``inverter_delay_s`` each)
    and is clamped to +-``max_correction_v``.
    """

    dp_noise_pa: float = schema_key(
        "Standard deviation of the dp sensor's noise per sample. 0.5 Pa: assumed, a +-100 Pa transmitter "
        "with about 0.25 % of span noise", "Pa", default=0.5, minimum=0.0, maximum=1e3)
    dp_sample_time_s: float = schema_key(
        "Sampling period of the dp measurement (a new noise value each sample). 0.01 s: the rig's 100 Hz "
        "logging", "s", default=0.01, minimum=1e-4, maximum=1.0)
    inverter_delay_s: float = schema_key(
        "Delay from the controller's output to the motor's voltage. 0.02 s: assumed, the inverter samples "
        "its analogue set-point every few ms and filters it", "s", default=0.02, minimum=0.0, maximum=1.0,
        exclusive_minimum=True)
    max_correction_v: float = schema_key(
        "Largest correction the loop may add to the feedforward voltage. 0.3 V: keeps the motor inside its "
        "law's range, and a failed sensor cannot drive the piston far off the profile", "V", default=0.3,
        minimum=0.0, maximum=10.0, exclusive_minimum=True)


SECTIONS: dict[str, type] = {
    "meta": MetaSection,
    "gas": GasSection,
    "flow": FlowSection,
    "upstream": UpstreamSection,
    "cylinder": CylinderSection,
    "piston": PistonSection,
    "cable": CableSection,
    "motor": MotorSection,
    "leakage": LeakageSection,
    "check_valve": CheckValveSection,
    "turbine": TurbineSection,
    "instruments": InstrumentsSection,
    "inverter": InverterSection,
    "baseline": BaselineSection,
    "limits": LimitsSection,
    "grid": GridSection,
    "simulation": SimulationSection,
    "smoothing": SmoothingSection,
    "robust": RobustSection,
    "feedback": FeedbackSection,
}


#: Sections whose float keys are rig coefficients that may carry a standard uncertainty; the
#: others are design choices or numerical settings (the baseline, the limits, the grid).
UNCERTAIN_SECTIONS: tuple[str, ...] = ("gas", "flow", "upstream", "cylinder", "piston", "cable", "motor",
                                       "leakage", "check_valve", "turbine", "inverter")
