"""Problem files: TOML in, a validated, typed, frozen :class:`Problem` out.

One table per component, SI units, the unit in the key where it could be doubted. The schema
below is the single source of truth: the loader validates against it, ``--set KEY=VALUE``
overrides go through it, and ``docs/problem-files.md`` is generated from it
(``python -m fcopt.problem > docs/problem-files.md``; a test keeps the two equal).

Every error names the file, the key and what was expected, in one line
(:class:`fcopt.errors.ProblemFileError`).
"""

from __future__ import annotations

import dataclasses
import difflib
import hashlib
import json
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

from fcopt.errors import ProblemFileError

_REQUIRED = object()


def _key(description: str, unit: str = "-", default: Any = _REQUIRED, *, minimum: float | None = None,
         maximum: float | None = None, exclusive_minimum: bool = False, choices: Sequence[str] | None = None):
    """Declare one problem-file key: unit, meaning, default and allowed range."""
    meta = {"description": description, "unit": unit, "minimum": minimum, "maximum": maximum,
            "exclusive_minimum": exclusive_minimum, "choices": tuple(choices) if choices else None}
    if default is _REQUIRED:
        return field(metadata=meta)
    return field(default=default, metadata=meta)


@dataclass(frozen=True)
class MetaSection:
    """Name and description of the problem."""

    name: str = _key("Problem name, used in result folder names (default: file stem)", default="")
    description: str = _key("Free text describing the rig and the run", default="")


@dataclass(frozen=True)
class GasSection:
    """Gas and supply state (paper eq. 6-7)."""

    medium: str = _key("Gas model", choices=("air", "methane", "natural-gas-typical"))
    inlet_pressure_pa: float = _key("Supply pressure p_in (constant)", "Pa", minimum=1e4, maximum=1.2e7)
    inlet_temperature_k: float = _key("Supply temperature T_in (constant)", "K", minimum=250.0, maximum=330.0)


@dataclass(frozen=True)
class FlowSection:
    """Flow set by the critical nozzle bank (paper eq. 8-9)."""

    flow_m3_per_h: float = _key("Volume flow of the nozzle bank at its inlet state", "m3/h",
                                minimum=0.0, maximum=5000.0, exclusive_minimum=True)
    nozzle_model: str = _key("constant-volume-flow (paper eq. 9) or iso9300 (Cd C* A* p0/sqrt(R T0), "
                             "throat sized to give flow_m3_per_h at the nominal state)",
                             default="constant-volume-flow", choices=("constant-volume-flow", "iso9300"))
    nozzle_cd_a: float = _key("ISO 9300 discharge coefficient Cd = a - b Re^-0.5: a", default=0.9959,
                              minimum=0.5, maximum=1.0)
    nozzle_cd_b: float = _key("ISO 9300 discharge coefficient Cd = a - b Re^-0.5: b", default=2.720,
                              minimum=0.0, maximum=100.0)


@dataclass(frozen=True)
class UpstreamSection:
    """Filter, turbine meter and feed pipe between the supply and the cylinder."""

    filter_zeta: float = _key("Filter loss coefficient, dp = zeta rho/2 v^2 on the pipe velocity", minimum=0.0,
                              maximum=1e4)
    meter_zeta: float = _key("Turbine-meter loss coefficient (paper eq. 17) on the pipe velocity", minimum=0.0,
                             maximum=1e4)
    pipe_diameter_m: float = _key("Feed pipe inner diameter", "m", minimum=0.0, maximum=2.0, exclusive_minimum=True)
    pipe_length_m: float = _key("Feed pipe length", "m", minimum=0.0, maximum=500.0, exclusive_minimum=True)
    pipe_roughness_m: float = _key("Feed pipe wall roughness", "m", minimum=0.0, maximum=0.01)
    inlet_length_m: float = _key("Length of the inlet (filter, meter) whose gas inertia acts on the first face",
                                 "m", minimum=0.0, maximum=100.0)


@dataclass(frozen=True)
class CylinderSection:
    """Measuring cylinder; positions s are measured from the start of the stroke."""

    diameter_m: float = _key("Cylinder bore = piston diameter", "m", minimum=0.0, maximum=3.0, exclusive_minimum=True)
    stroke_m: float = _key("Piston travel L from s = 0 to the mechanical end", "m", minimum=0.0, maximum=50.0,
                           exclusive_minimum=True)
    dead_length_m: float = _key("Gas length beyond each end of the stroke (inlet side and outlet side)", "m",
                                minimum=0.0, maximum=10.0, exclusive_minimum=True)
    start_position_m: float = _key("Start position s0 where the piston is released", "m", minimum=0.0)
    end_of_measurement_m: float = _key("End-of-measurement position s_max", "m", minimum=0.0, exclusive_minimum=True)
    roughness_m: float = _key("Cylinder wall roughness", "m", default=1e-5, minimum=0.0, maximum=0.01)


@dataclass(frozen=True)
class PistonSection:
    """Piston (paper eq. 13-14)."""

    mass_kg: float = _key("Piston mass m_P including the stator", "kg", minimum=0.0, maximum=1e4,
                          exclusive_minimum=True)
    length_m: float = _key("Piston length (length of the leakage gap)", "m", minimum=0.0, maximum=5.0,
                           exclusive_minimum=True)
    rolling_coefficient: float = _key("Rolling resistance coefficient c_R, F = c_R m_P g", minimum=0.0, maximum=1.0)


@dataclass(frozen=True)
class CableSection:
    """Supply cable dragged by the piston (paper eq. 15)."""

    mass_kg: float = _key("Total cable mass m_C", "kg", minimum=0.0, maximum=1e3)
    length_m: float = _key("Total cable length l", "m", minimum=0.0, maximum=100.0, exclusive_minimum=True)


@dataclass(frozen=True)
class MotorSection:
    """Linear motor law (paper eq. 16), the inverter's current limit and ramp, the law's range.

    F = r(t) clamp(alpha (I - I_S)(v_S - v/U) + F_F, -F_max, F_max) with I = I_0 + c U: the
    inverter ramps its output r(t) up after release and its current limit caps the thrust at
    F_max. The law is empirical: the optimiser stays inside the voltage and slip range it was
    fitted over, and simulations report whether a profile leaves them.
    """

    alpha_n_s_v_per_m_a: float = _key("alpha in F = alpha (I - I_S)(v_S - v/U) + F_F (kept positive)",
                                      "N s V/(m A)", minimum=0.0, maximum=1e6, exclusive_minimum=True)
    magnetizing_current_a: float = _key("Magnetising current I_S (below the motor current over the law's "
                                        "voltage range): the part that produces no thrust", "A", minimum=0.0,
                                        maximum=1e4)
    sync_velocity_m_per_s_v: float = _key("Normalised synchronous velocity v_S: the synchronous velocity is v_S U",
                                          "m/(s V)", minimum=0.0, maximum=100.0, exclusive_minimum=True)
    ramp_start_s: float = _key("Time after release at which the inverter's output ramp reaches 10 %", "s",
                               minimum=0.0, maximum=60.0)
    ramp_rise_time_s: float = _key("10-90 % rise time of the inverter's output ramp", "s", minimum=0.0,
                                   maximum=60.0, exclusive_minimum=True)
    current_per_volt_a_per_v: float = _key("Motor current per volt of control voltage c in I = I_0 + c U (a V/f "
                                           "inverter keeps the flux constant: I_0 = 0)", "A/V", default=0.0,
                                           minimum=0.0, maximum=1e4)
    current_base_a: float = _key("Voltage-independent motor current I_0 in I = I_0 + c U (a current-controlled "
                                 "inverter: c = 0)", "A", default=0.0, minimum=0.0, maximum=1e4)
    friction_force_n: float = _key("Force offset F_F of the motor law", "N", default=0.0, minimum=-1e5, maximum=1e5)
    max_force_n: float = _key("Thrust limit of the inverter's current limit: the law's thrust is capped at +-F_max",
                              "N", default=1e4, minimum=0.0, maximum=1e6, exclusive_minimum=True)
    law_min_voltage_v: float = _key("Lowest control voltage of the measurements the law was fitted to", "V",
                                    default=1.0, minimum=0.0, maximum=100.0, exclusive_minimum=True)
    law_max_voltage_v: float = _key("Highest control voltage of the measurements the law was fitted to", "V",
                                    default=3.0, minimum=0.0, maximum=100.0, exclusive_minimum=True)
    law_min_slip: float = _key("Lowest slip 1 - v/(v_S U) the law was fitted over (0: synchronous; below it "
                               "the motor would brake as a generator, a regime eq. 16 was not fitted to)",
                               default=0.0, minimum=-1.0, maximum=1.0)
    law_max_slip: float = _key("Highest slip the law was fitted over (1: standstill)", default=1.0, minimum=0.0,
                               maximum=2.0, exclusive_minimum=True)


@dataclass(frozen=True)
class LeakageSection:
    """Leakage past the piston (paper eq. 4-5, or a laminar annular gap)."""

    model: str = _key("sqrt-law (paper eq. 4: a sqrt(dp) + b) or annular-gap (laminar eccentric gap with "
                      "Couette term and entry loss)", default="sqrt-law", choices=("sqrt-law", "annular-gap"))
    a_m3_per_s_sqrt_pa: float = _key("Coefficient a of eq. 4", "m3/(s Pa^0.5)", default=0.0, minimum=0.0, maximum=1.0)
    b_m3_per_s: float = _key("Coefficient b of eq. 4", "m3/s", default=0.0, minimum=0.0, maximum=1.0)
    gap_m: float = _key("Radial gap h of the annular-gap law", "m", default=3.8e-4, minimum=0.0, maximum=0.01,
                        exclusive_minimum=True)
    gap_eccentricity: float = _key("Relative eccentricity of the piston in the bore (0..1)", default=0.0,
                                   minimum=0.0, maximum=1.0)
    gap_entry_zeta: float = _key("Entry + exit loss coefficient of the gap", default=1.5, minimum=0.0, maximum=100.0)
    sensor_c_m_s: float = _key("Coefficient c of eq. 5, V = c v^2 + d v (flow sensor in the piston)", "m s",
                               default=0.0, minimum=0.0, maximum=1.0)
    sensor_d_m2: float = _key("Coefficient d of eq. 5 (effective sensor channel area)", "m2", default=1e-3,
                              minimum=0.0, maximum=1.0, exclusive_minimum=True)


@dataclass(frozen=True)
class CheckValveSection:
    """Check valve in the piston, volume 1 -> volume 2, with hysteresis."""

    open_dp_pa: float = _key("Differential pressure at which the valve opens", "Pa", minimum=0.0, maximum=1e6,
                             exclusive_minimum=True)
    close_dp_pa: float = _key("Differential pressure below which it closes (< open_dp_pa)", "Pa", minimum=0.0,
                              maximum=1e6)
    area_m2: float = _key("Flow area of the open valve", "m2", minimum=0.0, maximum=1.0, exclusive_minimum=True)
    zeta: float = _key("Loss coefficient of the open valve, dp = zeta rho/2 v^2", minimum=0.0, maximum=1e4,
                       exclusive_minimum=True)
    time_constant_s: float = _key("Time constant of the valve plate between closed and open. An instantly "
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

    a: float = _key("Coefficient a of eq. 18 (bearing friction offset)", default=-0.004, minimum=-1.0, maximum=1.0)
    b: float = _key("Coefficient b of eq. 18 (< 1)", default=0.0, minimum=-1.0, maximum=0.99)
    coeff_a: float = _key("Coefficient A of eq. 18 (driving torque)", "h2/(kg m3)", default=0.02006, minimum=0.0,
                          maximum=100.0)
    coeff_b: float = _key("Coefficient B of eq. 18 (fluid drag on the rotor)", "h2/(kg m3)", default=0.02,
                          minimum=0.0, maximum=100.0, exclusive_minimum=True)
    max_flow_m3_per_h: float = _key("Maximum flow v_max of the meter (v_i,rel = v_i / v_max)", "m3/h",
                                    default=400.0, minimum=0.0, maximum=1e5, exclusive_minimum=True)
    pulses_per_m3: float = _key("K-factor of the meter's high-frequency pulse output (a DN100 rotor turns ~10^3 "
                                "times per m3; sensors over its blades or a toothed disc give 10^3-10^4 pulses/m3)",
                                "1/m3", default=5000.0, minimum=0.0, maximum=1e7, exclusive_minimum=True)
    rotor_time_constant_s: float = _key("Time constant of the rotor at rotor_reference_mass_flow_kg_per_s; it scales "
                                        "as one over the mass flow (docs/calibrate.md)", "s", default=1.0,
                                        minimum=0.0, maximum=1e3, exclusive_minimum=True)
    rotor_reference_mass_flow_kg_per_s: float = _key("Mass flow at which rotor_time_constant_s holds", "kg/s",
                                                     default=0.04, minimum=0.0, maximum=1e4, exclusive_minimum=True)


@dataclass(frozen=True)
class InstrumentsSection:
    """Instruments of a calibration run (fcopt calibrate) and their standard uncertainties.

    Noise is the standard deviation of one reading, independent from reading to reading;
    the other figures are standard uncertainties of a calibration (the same error in every
    reading of a run). The defaults describe the instrumentation of a primary standard; the
    reason for each is given in docs/calibrate.md.
    """

    position_resolution_m: float = _key("Resolution of the piston position measurement", "m", default=1e-6,
                                        minimum=0.0, maximum=0.01)
    position_noise_m: float = _key("Noise of one position reading (standard deviation)", "m", default=2e-6,
                                   minimum=0.0, maximum=0.01)
    position_scale_u_rel: float = _key("Relative standard uncertainty of the position scale", default=2e-6,
                                       minimum=0.0, maximum=0.01)
    bore_diameter_u_m: float = _key("Standard uncertainty of the mean bore diameter", "m", default=5e-6,
                                    minimum=0.0, maximum=0.01)
    counter_resolution_s: float = _key("Resolution of the time-stamping counter (triggers and pulses)", "s",
                                       default=1e-7, minimum=0.0, maximum=0.01)
    trigger_jitter_s: float = _key("Jitter between the trigger instant and its position reading (standard "
                                   "deviation)", "s", default=1e-6, minimum=0.0, maximum=0.01)
    time_base_u_rel: float = _key("Relative standard uncertainty of the counter's time base", default=1e-6,
                                  minimum=0.0, maximum=0.01)
    pulses_per_m3_u_rel: float = _key("Relative standard uncertainty of the K-factor used to convert pulses "
                                      "(0: the meter's nominal K-factor defines its indication)", default=0.0,
                                      minimum=0.0, maximum=0.1)
    pressure_u_rel: float = _key("Relative standard uncertainty of each absolute pressure sensor (meter, cylinder)",
                                 default=1e-4, minimum=0.0, maximum=0.1)
    pressure_noise_rel: float = _key("Noise of one pressure reading relative to the reading", default=1e-5,
                                     minimum=0.0, maximum=0.1)
    temperature_u_k: float = _key("Standard uncertainty of each temperature sensor (meter, cylinder)", "K",
                                  default=0.03, minimum=0.0, maximum=10.0)
    temperature_noise_k: float = _key("Noise of one temperature reading", "K", default=0.005, minimum=0.0,
                                      maximum=10.0)
    dp_u_pa: float = _key("Standard uncertainty of the zero of the differential-pressure sensor", "Pa", default=0.3,
                          minimum=0.0, maximum=1e3)
    dp_noise_pa: float = _key("Noise of one differential-pressure reading", "Pa", default=0.2, minimum=0.0,
                              maximum=1e3)
    flow_sensor_u_m_per_s: float = _key("Standard uncertainty of the zero of the flow sensor in the piston (eq. 5)",
                                        "m/s", default=0.005, minimum=0.0, maximum=10.0)
    flow_sensor_noise_m_per_s: float = _key("Noise of one flow-sensor reading", "m/s", default=0.002, minimum=0.0,
                                            maximum=10.0)
    leakage_u_rel: float = _key("Relative standard uncertainty of the leakage coefficients of eq. 4 and 5 when "
                                "--params gives no standard errors", default=0.1, minimum=0.0, maximum=10.0)
    stored_volume_u_rel: float = _key("Relative standard uncertainty of the gas volume between meter and cylinder "
                                      "(feed pipe and inlet chamber)", default=0.02, minimum=0.0, maximum=1.0)


@dataclass(frozen=True)
class InverterSection:
    """Admissible control voltages of the frequency inverter."""

    min_voltage_v: float = _key("Lowest control voltage (the motor law scales with 1/U)", "V", default=0.8,
                                minimum=0.0, maximum=100.0, exclusive_minimum=True)
    max_voltage_v: float = _key("Highest control voltage", "V", default=4.0, minimum=0.0, maximum=100.0,
                                exclusive_minimum=True)
    slew_rate_v_per_s: float = _key("Largest rate of change of the control voltage", "V/s", default=10.0,
                                    minimum=0.0, maximum=1e4, exclusive_minimum=True)


@dataclass(frozen=True)
class BaselineSection:
    """The nominal constant-voltage run that gains are measured against."""

    voltage_v: float = _key("Nominal constant control voltage", "V", minimum=0.0, maximum=100.0,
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

    dp_max_pa: float = _key("Largest admissible |dp| across the piston while measuring", "Pa", default=50.0,
                            minimum=0.0, maximum=1e5, exclusive_minimum=True)
    max_valve_flow_fraction: float = _key(
        "Largest check-valve flow, as a fraction of the nominal mass flow, for the valve to count as shut. "
        "1e-4: gas bypassing the piston enters the reference volume one to one, and 1e-4 is a tenth of a "
        "transfer meter's typical 0.1 % uncertainty", default=1e-4, minimum=0.0, maximum=1.0)
    meter_flow_tolerance: float = _key(
        "Largest relative deviation of the meter's volume flow from its mean over the window. 0.01: a "
        "turbine meter's error curve changes by well under 0.01 % over +-1 % of flow, so the meter "
        "reads one point of its curve", default=0.01, minimum=0.0, maximum=1.0)
    max_leak_fraction: float = _key(
        "Largest leaked volume over the window (the leakage law integrated) relative to the volume the "
        "piston swept. 0.005: with a leakage coefficient known to 10 %, the correction's uncertainty "
        "stays <= 0.05 %", default=0.005, minimum=0.0, maximum=1.0)
    start_position_m: float = _key(
        "Trigger position the piston must have passed before the window may open (the paper's fixed "
        "start point); 0: no fixed start", "m", default=0.0, minimum=0.0)


#: ``[limits]`` values that reduce the valid window to the paper's bare dp band (|dp| <= dp_max,
#: moving forward, before the end position), to measure the price of validity.
BARE_BAND_LIMITS: dict[str, float] = {"limits.max_valve_flow_fraction": 1.0, "limits.meter_flow_tolerance": 1.0,
                                      "limits.max_leak_fraction": 1.0}


@dataclass(frozen=True)
class GridSection:
    """Finite-volume discretisation (results must converge with it)."""

    cells_per_volume: int = _key("Cells in each cylinder volume (stretching with the piston)", default=8,
                                 minimum=1, maximum=128)
    cells_pipe: int = _key("Cells in the feed pipe (fixed grid)", default=4, minimum=1, maximum=128)


@dataclass(frozen=True)
class SimulationSection:
    """Forward simulation with SUNDIALS CVODES."""

    rtol: float = _key("Relative tolerance of the integrator", default=1e-6, minimum=1e-14, maximum=1e-2)
    atol: float = _key("Absolute tolerance on the scaled states (1 = ~100 Pa, 1 K, nominal mass flow)",
                       default=1e-6, minimum=1e-16, maximum=1e-1)
    duration_s: float = _key("Longest simulated time (the run also stops at the end of the stroke)", "s",
                             default=8.0, minimum=0.0, maximum=600.0, exclusive_minimum=True)
    output_step_s: float = _key("Spacing of the output time grid", "s", default=0.002, minimum=1e-6,
                                maximum=1.0)
    max_order: int = _key("Largest BDF order of CVODES (2 is fastest on the acoustic modes)", default=2,
                          minimum=1, maximum=5)


@dataclass(frozen=True)
class SmoothingSection:
    """Widths of the smooth forms of non-smooth laws (0 = exact law)."""

    dp_width_pa: float = _key("Width for sqrt/sign laws in dp (leakage, valve flow)", "Pa", default=1.0,
                              minimum=0.0, maximum=100.0)
    velocity_width_m_per_s: float = _key("Width for sign(v) and |v| (rolling resistance, cable drag, friction)",
                                         "m/s", default=1e-3, minimum=0.0, maximum=1.0)
    valve_width_pa: float = _key("Width of the smooth valve opening used by the optimiser", "Pa", default=10.0,
                                 minimum=0.0, maximum=1e4, exclusive_minimum=True)
    force_width_n: float = _key("Width of the smooth thrust limit of the motor (clamp at +-max_force_n)", "N",
                                default=0.5, minimum=0.0, maximum=100.0)


@dataclass(frozen=True)
class RobustSection:
    """Robust design and its Monte Carlo check (``fcopt optimize --robust``, docs/robust.md)."""

    required_measuring_time_s: float = _key(
        "Measuring time a calibration point needs; the Monte Carlo report gives the share of drawn rigs "
        "that keep it. 2 s: assumed, a little below the prototype's constant-voltage window (about 2.5 s); "
        "set it to what the calibration procedure needs", "s", default=2.0, minimum=0.0)
    scenario_spread: float = _key(
        "Distance of the off-nominal scenarios from the nominal rig, in standard uncertainties along each "
        "screened direction. 2: a scenario pair at +-2 u brackets about 95 % of a coefficient's spread",
        default=2.0, minimum=0.0, maximum=10.0, exclusive_minimum=True)
    target_p5_gain: float = _key(
        "Acceptance: the robust profile's 5th percentile of the measuring time over the Monte Carlo draws "
        "must reach this multiple of the best constant voltage's", default=1.6, minimum=0.0)
    target_nominal_share: float = _key(
        "Acceptance: the robust profile's nominal measuring time must reach this share of the nominal "
        "optimum's", default=0.85, minimum=0.0, maximum=1.0)


@dataclass(frozen=True)
class FeedbackSection:
    """A dp feedback on top of the feedforward profile, simulated beside the open-loop profiles.

    U = U_ff + PI(measured dp) once the piston has passed the nominal window's start; the
    correction passes a delay (three first-order lags of a third of ``inverter_delay_s`` each)
    and is clamped to +-``max_correction_v``.
    """

    dp_noise_pa: float = _key(
        "Standard deviation of the dp sensor's noise per sample. 0.5 Pa: assumed, a +-100 Pa transmitter "
        "with about 0.25 % of span noise", "Pa", default=0.5, minimum=0.0, maximum=1e3)
    dp_sample_time_s: float = _key(
        "Sampling period of the dp measurement (a new noise value each sample). 0.01 s: the rig's 100 Hz "
        "logging", "s", default=0.01, minimum=1e-4, maximum=1.0)
    inverter_delay_s: float = _key(
        "Delay from the controller's output to the motor's voltage. 0.02 s: assumed, the inverter samples "
        "its analogue set-point every few ms and filters it", "s", default=0.02, minimum=0.0, maximum=1.0,
        exclusive_minimum=True)
    max_correction_v: float = _key(
        "Largest correction the loop may add to the feedforward voltage. 0.3 V: keeps the motor inside its "
        "law's range, and a failed sensor cannot drive the piston far off the profile", "V", default=0.3,
        minimum=0.0, maximum=10.0, exclusive_minimum=True)


_SECTIONS: dict[str, type] = {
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


@dataclass(frozen=True)
class StandardUncertainty:
    """The standard uncertainty of one rig coefficient, absolute or relative to its value.

    Attributes
    ----------
    key : the problem key (``"piston.rolling_coefficient"``).
    standard : absolute standard uncertainty in the key's unit (or None).
    relative : standard uncertainty relative to the key's value (or None); exactly one of
        ``standard`` and ``relative`` is set.
    reason : where the figure comes from.
    """

    key: str
    standard: float | None = None
    relative: float | None = None
    reason: str = ""

    def value(self, problem: "Problem") -> float:
        """The absolute standard uncertainty at ``problem``'s value of the key."""
        if self.standard is not None:
            return self.standard
        return self.relative * abs(float(problem.get(self.key)))

    def to_dict(self) -> dict[str, Any]:
        """TOML-/JSON-safe fields (``None`` omitted)."""
        out = {"standard": self.standard, "relative": self.relative, "reason": self.reason}
        return {k: v for k, v in out.items() if v not in (None, "")}


@dataclass(frozen=True)
class Correlation:
    """The correlation coefficient of two uncertain coefficients."""

    keys: tuple[str, str]
    coefficient: float
    reason: str = ""


@dataclass(frozen=True)
class UncertaintySection:
    """Standard uncertainties and correlations of rig coefficients (``[uncertainty]``).

    Keys are problem keys in quotes, each a float key of a rig section; values are
    ``{standard = U}`` (absolute, the key's unit), ``{relative = R}`` (of the key's value)
    or a bare number (absolute), each with an optional ``reason``. Correlations go into
    ``[[uncertainty.correlation]]`` tables with ``keys = [A, B]`` and ``coefficient``.
    """

    entries: tuple[StandardUncertainty, ...] = ()
    correlations: tuple[Correlation, ...] = ()

    @property
    def keys(self) -> tuple[str, ...]:
        """The uncertain keys, in file order."""
        return tuple(e.key for e in self.entries)

    def get(self, key: str) -> StandardUncertainty:
        """The entry of ``key`` (``KeyError`` if it has none)."""
        for e in self.entries:
            if e.key == key:
                return e
        raise KeyError(key)

    def standard_uncertainties(self, problem: "Problem", keys: Sequence[str] | None = None) -> dict[str, float]:
        """Absolute standard uncertainties at ``problem``'s values."""
        return {k: self.get(k).value(problem) for k in (self.keys if keys is None else keys)}

    def correlation_matrix(self, keys: Sequence[str] | None = None):
        """Correlation matrix (numpy) of ``keys`` (default: all, in file order)."""
        import numpy as np

        keys = list(self.keys if keys is None else keys)
        r = np.eye(len(keys))
        pos = {k: i for i, k in enumerate(keys)}
        for c in self.correlations:
            a, b = c.keys
            if a in pos and b in pos:
                r[pos[a], pos[b]] = r[pos[b], pos[a]] = c.coefficient
        return r

    def merged(self, other: "UncertaintySection") -> "UncertaintySection":
        """``other`` on top of this: its entries replace those of the same keys, and the
        correlations of replaced keys are replaced by ``other``'s."""
        replaced = set(other.keys)
        entries = tuple(e for e in self.entries if e.key not in replaced) + other.entries
        kept = tuple(c for c in self.correlations if not replaced.intersection(c.keys))
        return UncertaintySection(entries=entries, correlations=kept + other.correlations)

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe form for summaries."""
        return {"entries": {e.key: e.to_dict() for e in self.entries},
                "correlations": [{"keys": list(c.keys), "coefficient": c.coefficient, "reason": c.reason}
                                 for c in self.correlations]}


@dataclass(frozen=True)
class ValueChange:
    """One key changed by a ``--params`` fragment or a ``--set`` override.

    ``old`` is the value before the change (the problem file's, an earlier fragment's, or the
    schema default; None for a required key that was missing), ``new`` the value given.
    """

    key: str
    old: Any
    new: Any

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe form."""
        return {"key": self.key, "old": self.old, "new": self.new}


@dataclass(frozen=True)
class MergedSource:
    """A source merged over the problem file: a ``--params`` fragment or the ``--set`` overrides.

    Attributes
    ----------
    kind : "params" or "set".
    path : the fragment's path ("--set" for overrides).
    sha256 : SHA-256 of the fragment file ("" for overrides).
    changes : every key it set, with the value before and after.
    """

    kind: str
    path: str
    sha256: str
    changes: tuple[ValueChange, ...]

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe form (for ``summary.json`` provenance)."""
        out: dict[str, Any] = {"path": self.path}
        if self.sha256:
            out["sha256"] = self.sha256
        out["changes"] = [c.to_dict() for c in self.changes]
        return out


#: A problem name must be a plain file name: it names the result folders.
_PLAIN_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._+-]{0,99}")


def plain_name(text: str) -> str:
    """``text`` made a plain file name: other characters become '-', leading '.'/'-' dropped."""
    cleaned = re.sub(r"[^A-Za-z0-9._+-]+", "-", text).lstrip(".-").rstrip("-")[:100]
    return cleaned or "problem"


def _check_name(sections: Mapping[str, Any], where: str) -> None:
    name = sections["meta"].name
    if name and not _PLAIN_NAME.fullmatch(name):
        raise ProblemFileError(f"{where}: [meta] name: expected a plain file name (letters, digits and . _ + -, "
                               f"starting with a letter or digit, at most 100 characters; it names the result "
                               f"folders), got {name!r}")


@dataclass(frozen=True)
class Problem:
    """A validated problem: one frozen section per component, plus where it came from."""

    meta: MetaSection
    gas: GasSection
    flow: FlowSection
    upstream: UpstreamSection
    cylinder: CylinderSection
    piston: PistonSection
    cable: CableSection
    motor: MotorSection
    leakage: LeakageSection
    check_valve: CheckValveSection
    turbine: TurbineSection
    instruments: InstrumentsSection
    inverter: InverterSection
    baseline: BaselineSection
    limits: LimitsSection
    grid: GridSection
    simulation: SimulationSection
    smoothing: SmoothingSection
    robust: RobustSection
    feedback: FeedbackSection
    uncertainty: UncertaintySection = UncertaintySection()
    source: str = ""
    sha256: str = ""
    overrides: tuple[str, ...] = ()
    merged: tuple["MergedSource", ...] = ()

    @property
    def name(self) -> str:
        """Problem name (``[meta] name``, else the file stem made a plain file name)."""
        return self.meta.name or (plain_name(Path(self.source).stem) if self.source else "problem")

    @property
    def resolved_sha256(self) -> str:
        """SHA-256 of every value after merging fragments and overrides (canonical JSON).

        Two problems with the same resolved hash are the same problem, whichever files and
        overrides they came from; ``sha256`` is the hash of the problem file alone.
        """
        text = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"), allow_nan=False)
        return hashlib.sha256(text.encode("utf-8")).hexdigest()

    @property
    def params_fragments(self) -> tuple["MergedSource", ...]:
        """The ``--params`` fragments merged into the problem, in order."""
        return tuple(m for m in self.merged if m.kind == "params")

    def get(self, dotted_key: str) -> Any:
        """Value of ``section.key``."""
        section, key = _split_key(dotted_key, self.source or "<problem>")
        return getattr(getattr(self, section), key)

    def replace(self, **dotted_values: Any) -> "Problem":
        """Copy with values changed, given as ``{"section.key": value}`` (validated)."""
        return with_values(self, dotted_values, origin="replace()")

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """All values as a TOML-/JSON-safe nested dict."""
        return {name: dataclasses.asdict(getattr(self, name)) for name in _SECTIONS}


def _split_key(dotted_key: str, origin: str) -> tuple[str, str]:
    parts = dotted_key.split(".")
    if len(parts) != 2:
        raise ProblemFileError(f"{origin}: key {dotted_key!r}: expected 'section.key', e.g. 'flow.flow_m3_per_h'")
    section, key = parts
    if section not in _SECTIONS:
        raise ProblemFileError(f"{origin}: unknown section [{section}]{_suggest(section, _SECTIONS)}")
    names = {f.name for f in dataclasses.fields(_SECTIONS[section])}
    if key not in names:
        raise ProblemFileError(f"{origin}: unknown key [{section}] {key}{_suggest(key, names)}")
    return section, key


def _suggest(word: str, options) -> str:
    close = difflib.get_close_matches(word, list(options), n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _describe_range(meta: Mapping[str, Any]) -> str:
    parts = []
    if meta["minimum"] is not None:
        parts.append(("> " if meta["exclusive_minimum"] else ">= ") + f"{meta['minimum']:g}")
    if meta["maximum"] is not None:
        parts.append(f"<= {meta['maximum']:g}")
    return " and ".join(parts)


def _convert(value: Any, f: dataclasses.Field, where: str) -> Any:
    """Check type and range of one value against its declaration."""
    meta = f.metadata
    kind = f.type if isinstance(f.type, type) else {"float": float, "int": int, "str": str}[f.type]
    if kind is str:
        if not isinstance(value, str):
            raise ProblemFileError(f"{where}: expected a string, got {value!r}")
        if meta["choices"] and value not in meta["choices"]:
            raise ProblemFileError(f"{where}: expected one of {', '.join(meta['choices'])}; got {value!r}")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ProblemFileError(f"{where}: expected a number, got {value!r}")
    if kind is int:
        if isinstance(value, float) and not value.is_integer():
            raise ProblemFileError(f"{where}: expected an integer, got {value!r}")
        value = int(value)
    else:
        value = float(value)
        if not math.isfinite(value):
            raise ProblemFileError(f"{where}: expected a finite number, got {value!r}")
    lo, hi = meta["minimum"], meta["maximum"]
    bad = (lo is not None and (value <= lo if meta["exclusive_minimum"] else value < lo)) or (
        hi is not None and value > hi)
    if bad:
        unit = "" if meta["unit"] == "-" else f" {meta['unit']}"
        raise ProblemFileError(f"{where}: expected a value {_describe_range(meta)}{unit}, got {value!r}")
    return value


def _build(raw: Mapping[str, Any], origin: str,
           key_origins: Mapping[tuple[str, str], str] | None = None) -> dict[str, Any]:
    """Validate a raw nested mapping into section objects (no cross-checks yet).

    ``key_origins`` names the source of keys that did not come from ``origin`` (a
    ``--params`` fragment, a ``--set`` override), so an error blames the right one.
    """
    key_origins = key_origins or {}
    for section, table in raw.items():
        if section not in _SECTIONS:
            raise ProblemFileError(f"{origin}: unknown section [{section}]{_suggest(section, _SECTIONS)}")
        if not isinstance(table, dict):
            raise ProblemFileError(f"{origin}: [{section}] must be a table of keys, got {table!r}")
    sections = {}
    for section, cls in _SECTIONS.items():
        table = raw.get(section, {})
        fields = {f.name: f for f in dataclasses.fields(cls)}
        for key in table:
            if key not in fields:
                raise ProblemFileError(f"{origin}: unknown key [{section}] {key}{_suggest(key, fields)}")
        values = {}
        for name, f in fields.items():
            where = f"{key_origins.get((section, name), origin)}: [{section}] {name}"
            if name in table:
                values[name] = _convert(table[name], f, where)
            elif f.default is dataclasses.MISSING:
                raise ProblemFileError(f"{where}: missing required key ({f.metadata['description']})")
        sections[section] = cls(**values)
    return sections


def _cross_check(s: Mapping[str, Any], origin: str) -> None:
    """Relations between keys that single-key ranges cannot express."""
    cyl = s["cylinder"]
    if cyl.start_position_m >= cyl.end_of_measurement_m:
        raise ProblemFileError(f"{origin}: [cylinder] start_position_m: expected a value below "
                               f"end_of_measurement_m = {cyl.end_of_measurement_m:g} m, got {cyl.start_position_m:g}")
    if cyl.end_of_measurement_m > cyl.stroke_m:
        raise ProblemFileError(f"{origin}: [cylinder] end_of_measurement_m: expected a value <= stroke_m = "
                               f"{cyl.stroke_m:g} m, got {cyl.end_of_measurement_m:g}")
    motor = s["motor"]
    current_at_min = motor.current_base_a + motor.current_per_volt_a_per_v * motor.law_min_voltage_v
    if motor.magnetizing_current_a >= current_at_min:
        raise ProblemFileError(f"{origin}: [motor] magnetizing_current_a: expected a value below the motor current "
                               f"at the law's lowest voltage ({current_at_min:g} A = current_base_a + "
                               f"current_per_volt_a_per_v x law_min_voltage_v), got {motor.magnetizing_current_a:g}")
    if motor.law_min_voltage_v >= motor.law_max_voltage_v:
        raise ProblemFileError(f"{origin}: [motor] law_min_voltage_v: expected a value below law_max_voltage_v = "
                               f"{motor.law_max_voltage_v:g} V, got {motor.law_min_voltage_v:g}")
    if motor.law_min_slip >= motor.law_max_slip:
        raise ProblemFileError(f"{origin}: [motor] law_min_slip: expected a value below law_max_slip = "
                               f"{motor.law_max_slip:g}, got {motor.law_min_slip:g}")
    if s["limits"].start_position_m >= cyl.end_of_measurement_m:
        raise ProblemFileError(f"{origin}: [limits] start_position_m: expected a value below [cylinder] "
                               f"end_of_measurement_m = {cyl.end_of_measurement_m:g} m, got "
                               f"{s['limits'].start_position_m:g}")
    valve = s["check_valve"]
    if valve.close_dp_pa >= valve.open_dp_pa:
        raise ProblemFileError(f"{origin}: [check_valve] close_dp_pa: expected a value below open_dp_pa = "
                               f"{valve.open_dp_pa:g} Pa, got {valve.close_dp_pa:g}")
    inv = s["inverter"]
    if inv.min_voltage_v >= inv.max_voltage_v:
        raise ProblemFileError(f"{origin}: [inverter] min_voltage_v: expected a value below max_voltage_v = "
                               f"{inv.max_voltage_v:g} V, got {inv.min_voltage_v:g}")
    u0 = s["baseline"].voltage_v
    if not inv.min_voltage_v <= u0 <= inv.max_voltage_v:
        raise ProblemFileError(f"{origin}: [baseline] voltage_v: expected a value within the inverter range "
                               f"[{inv.min_voltage_v:g}, {inv.max_voltage_v:g}] V, got {u0:g}")


def check_uncertain_key(key: Any, where: str) -> str:
    """Check that ``key`` names a float key of a rig section."""
    if not isinstance(key, str) or "." not in key:
        raise ProblemFileError(f"{where} {key!r}: expected a quoted problem key 'section.key', "
                               f"e.g. \"piston.rolling_coefficient\"")
    section, name = _split_key(key, where)
    f = next(f for f in dataclasses.fields(_SECTIONS[section]) if f.name == name)
    kind = f.type if isinstance(f.type, str) else f.type.__name__
    if section not in UNCERTAIN_SECTIONS or kind != "float":
        raise ProblemFileError(f"{where} {key!r}: expected a numeric rig coefficient (a float key of "
                               f"[{'], ['.join(UNCERTAIN_SECTIONS)}]), got a{'n' if kind == 'int' else ''} "
                               f"{kind} key of [{section}]")
    return key


def _positive(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise ProblemFileError(f"{where}: expected a finite number > 0, got {value!r}")
    return float(value)


def _build_uncertainty(raw: Any, sections: Mapping[str, Any], origin: str) -> UncertaintySection:
    """Validate an ``[uncertainty]`` table against the built sections."""
    where = f"{origin}: [uncertainty]"
    if raw is None:
        return UncertaintySection()
    if not isinstance(raw, dict):
        raise ProblemFileError(f"{where} must be a table of keys, got {raw!r}")
    entries: list[StandardUncertainty] = []
    for key, spec in raw.items():
        if key == "correlation":
            continue
        key = check_uncertain_key(key, where)
        here = f"{where} {key!r}"
        if isinstance(spec, (int, float)) and not isinstance(spec, bool):
            spec = {"standard": spec}
        if not isinstance(spec, dict):
            raise ProblemFileError(f"{here}: expected a number or a table {{standard = U}} or {{relative = R}}, "
                                   f"got {spec!r}")
        unknown = set(spec) - {"standard", "relative", "reason"}
        if unknown:
            word = sorted(unknown)[0]
            raise ProblemFileError(f"{here}: unknown field {word!r}{_suggest(word, ('standard', 'relative', 'reason'))}"
                                   f"; expected standard, relative and an optional reason")
        if ("standard" in spec) == ("relative" in spec):
            raise ProblemFileError(f"{here}: expected exactly one of 'standard' (absolute, in the key's unit) and "
                                   f"'relative' (of the key's value)")
        reason = spec.get("reason", "")
        if not isinstance(reason, str):
            raise ProblemFileError(f"{here}: reason: expected a string, got {reason!r}")
        section, name = key.split(".")
        value = getattr(sections[section], name)
        if "relative" in spec:
            relative = _positive(spec["relative"], f"{here}: relative")
            if value == 0:
                raise ProblemFileError(f"{here}: relative: the key's value is 0, so a relative uncertainty is 0; "
                                       f"give an absolute 'standard' instead")
            entries.append(StandardUncertainty(key, relative=relative, reason=reason))
        else:
            entries.append(StandardUncertainty(key, standard=_positive(spec["standard"], f"{here}: standard"),
                                               reason=reason))
    known = {e.key for e in entries}
    raw_corr = raw.get("correlation", [])
    if not isinstance(raw_corr, list):
        raise ProblemFileError(f"{where} correlation: expected [[uncertainty.correlation]] tables with keys = "
                               f"[A, B] and coefficient = r")
    correlations: list[Correlation] = []
    seen: set[frozenset] = set()
    for i, c in enumerate(raw_corr, start=1):
        here = f"{where} correlation {i}"
        if not isinstance(c, dict) or set(c) - {"keys", "coefficient", "reason"} or not {"keys", "coefficient"} <= set(c):
            raise ProblemFileError(f"{here}: expected a table with keys = [A, B], coefficient = r and an optional "
                                   f"reason, got {c!r}")
        keys = c["keys"]
        if not isinstance(keys, list) or len(keys) != 2 or keys[0] == keys[1]:
            raise ProblemFileError(f"{here}: keys: expected two different problem keys, got {keys!r}")
        for key in keys:
            if key not in known:
                raise ProblemFileError(f"{here}: keys: {key!r} has no standard uncertainty in [uncertainty]")
        r = c["coefficient"]
        if isinstance(r, bool) or not isinstance(r, (int, float)) or not -1.0 <= r <= 1.0:
            raise ProblemFileError(f"{here}: coefficient: expected a number in [-1, 1], got {r!r}")
        pair = frozenset(keys)
        if pair in seen:
            raise ProblemFileError(f"{here}: keys: the pair {keys[0]}, {keys[1]} is correlated twice")
        seen.add(pair)
        reason = c.get("reason", "")
        if not isinstance(reason, str):
            raise ProblemFileError(f"{here}: reason: expected a string, got {reason!r}")
        correlations.append(Correlation((keys[0], keys[1]), float(r), reason))
    section = UncertaintySection(entries=tuple(entries), correlations=tuple(correlations))
    _check_correlations(section, where)
    return section


def _check_correlations(section: UncertaintySection, where: str) -> None:
    """The correlation matrix must be positive semi-definite (a covariance can be drawn from it)."""
    if not section.correlations:
        return
    import numpy as np

    keys = sorted({k for c in section.correlations for k in c.keys})
    eig = np.linalg.eigvalsh(section.correlation_matrix(keys))
    if eig[0] < -1e-10:   # rounding of coefficients given to a few digits stays far above this
        raise ProblemFileError(f"{where} correlation: the coefficients of {', '.join(keys)} do not form a valid "
                               f"correlation matrix (smallest eigenvalue {eig[0]:.3g} < 0)")


def _parse_toml(path: Path) -> dict[str, Any]:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ProblemFileError(f"{path}: problem file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ProblemFileError(f"{path}: cannot read problem file ({exc})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ProblemFileError(f"{path}: malformed TOML: {exc}") from None


def parse_override(text: str) -> tuple[str, Any]:
    """Parse ``section.key=value`` (value as a TOML literal, else a bare string)."""
    from fcopt.keyvalue import parse_key_value

    return parse_key_value(text, option="--set", expected="KEY=VALUE, e.g. flow.flow_m3_per_h=90",
                           error=ProblemFileError)


def _merge(raw: dict[str, Any], dotted: Mapping[str, Any], origin: str) -> dict[str, Any]:
    merged = {k: dict(v) if isinstance(v, dict) else v for k, v in raw.items()}
    for dotted_key, value in dotted.items():
        section, key = _split_key(dotted_key, origin)
        merged.setdefault(section, {})[key] = value
    return merged


def load_problem(path: str | Path, overrides: Sequence[str] = (),
                 params_files: Sequence[str | Path] = ()) -> Problem:
    """Read, merge and validate a problem file.

    Parameters
    ----------
    path : the TOML problem file.
    overrides : ``section.key=value`` strings (CLI ``--set``), applied last.
    params_files : TOML fragments (e.g. ``fitted.toml`` from ``fcopt fit``) merged in order
        before the overrides; each is validated against the same schema.

    Every merged source is recorded in ``Problem.merged`` (path, hash, keys changed with the
    values before and after), and an invalid value is blamed on the source that gave it.
    """
    path = Path(path)
    raw = _parse_toml(path)
    uncertainty_tables = [(raw.pop("uncertainty", None), str(path))]
    key_origins: dict[tuple[str, str], str] = {}
    merged: list[MergedSource] = []
    for frag in params_files:
        frag_path = Path(frag)
        frag_raw = _parse_toml(frag_path)
        if "uncertainty" in frag_raw:
            uncertainty_tables.append((frag_raw.pop("uncertainty"), str(frag_path)))
        flat = {}
        for section, table in frag_raw.items():
            if not isinstance(table, dict):
                raise ProblemFileError(f"{frag_path}: [{section}] must be a table of keys")
            for key, value in table.items():
                flat[f"{section}.{key}"] = value
        changes = _changes(raw, flat, str(frag_path))
        raw = _merge(raw, flat, str(frag_path))
        for c in changes:
            key_origins[tuple(c.key.split("."))] = str(frag_path)
        merged.append(MergedSource("params", str(frag_path), hashlib.sha256(frag_path.read_bytes()).hexdigest(),
                                   changes))
    parsed = {}
    for text in overrides:
        key, value = parse_override(text)
        _split_key(key, f"--set {text.strip()}")
        parsed[key] = value
        key_origins[tuple(key.split("."))] = f"--set {text.strip()}"
    if parsed:
        merged.append(MergedSource("set", "--set", "", _changes(raw, parsed, "--set")))
    raw = _merge(raw, parsed, "--set")
    origin = str(path)
    sections = _build(raw, origin, key_origins)
    try:
        _cross_check(sections, origin)
    except ProblemFileError as exc:
        raise ProblemFileError(_blame(str(exc), key_origins)) from None
    _check_name(sections, key_origins.get(("meta", "name"), origin))
    uncertainty = UncertaintySection()
    for table, where in uncertainty_tables:
        uncertainty = uncertainty.merged(_build_uncertainty(table, sections, where))
    _check_correlations(uncertainty, f"{origin}: [uncertainty]")
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    return Problem(**sections, uncertainty=uncertainty, source=str(path), sha256=digest, overrides=tuple(overrides),
                   merged=tuple(merged))


def _changes(raw: Mapping[str, Any], dotted: Mapping[str, Any], origin: str) -> tuple[ValueChange, ...]:
    """The keys ``dotted`` sets over ``raw``, with the values before (raw or schema default)."""
    out = []
    for dotted_key, value in dotted.items():
        section, key = _split_key(dotted_key, origin)
        table = raw.get(section, {})
        if isinstance(table, dict) and key in table:
            old = table[key]
        else:
            f = {f.name: f for f in dataclasses.fields(_SECTIONS[section])}[key]
            old = None if f.default is dataclasses.MISSING else f.default
        out.append(ValueChange(dotted_key, old, value))
    return tuple(out)


def _blame(message: str, key_origins: Mapping[tuple[str, str], str]) -> str:
    """Add to a cross-check error which of the keys it names came from a fragment or --set."""
    blamed = [f"{key} from {src}" for (section, key), src in key_origins.items()
              if f"[{section}] {key}" in message or ("_" in key and re.search(rf"\b{re.escape(key)}\b", message))]
    return f"{message} ({'; '.join(blamed)})" if blamed else message


def with_values(problem: Problem, dotted_values: Mapping[str, Any], origin: str = "override") -> Problem:
    """Copy of ``problem`` with ``section.key`` values replaced and validated."""
    raw = _merge(problem.to_dict(), dotted_values, origin)
    sections = _build(raw, origin)
    _cross_check(sections, origin)
    _check_name(sections, origin)
    extra = tuple(f"{k}={v!r}" for k, v in dotted_values.items())
    return Problem(**sections, uncertainty=problem.uncertainty, source=problem.source, sha256=problem.sha256,
                   overrides=problem.overrides + extra, merged=problem.merged)


def schema_markdown() -> str:
    """The reference of every problem-file key, as Markdown (docs/problem-files.md)."""
    lines = [
        "# Problem files",
        "",
        "A problem file is TOML with one table per component. Units are SI; where a unit could be",
        "doubted it is part of the key. Unknown keys, wrong types and values outside the ranges",
        "below are errors that name the file and the key (exit code 2). Any key can be overridden",
        "from the command line with `--set section.key=value`, and fitted coefficients are merged",
        "with `--params fitted.toml`.",
        "",
        "This page is generated from the schema in `src/fcopt/problem.py`",
        "(`python -m fcopt.problem > docs/problem-files.md`).",
        "",
    ]
    for section, cls in _SECTIONS.items():
        lines += [f"## [{section}]", "", (cls.__doc__ or "").strip(), "",
                  "| key | unit | default | allowed | meaning |", "| --- | --- | --- | --- | --- |"]
        for f in dataclasses.fields(cls):
            meta = f.metadata
            default = "required" if f.default is dataclasses.MISSING else (
                f"`{f.default!r}`" if not isinstance(f.default, str) else f'`"{f.default}"`')
            allowed = ", ".join(f"`{c}`" for c in meta["choices"]) if meta["choices"] else _describe_range(meta)
            ftype = f.type if isinstance(f.type, str) else f.type.__name__
            lines.append(f"| `{f.name}` | {meta['unit']} | {default} | {ftype} {allowed} | {meta['description']} |")
        lines.append("")
    lines += ["## [uncertainty]", "",
              "Standard uncertainties and correlations of rig coefficients. Keys are problem keys in quotes; "
              "values are `{standard = U}` (absolute, in the key's unit), `{relative = R}` (of the key's value) "
              "or a bare number (absolute), each with an optional `reason`. Correlations are "
              "`[[uncertainty.correlation]]` tables with `keys = [A, B]`, `coefficient` and an optional `reason`.",
              "",
              "```toml",
              "[uncertainty]",
              '"motor.sync_velocity_m_per_s_v" = { relative = 0.005, reason = "inverter V/f scaling" }',
              '"piston.rolling_coefficient" = { standard = 0.005 }',
              '"leakage.a_m3_per_s_sqrt_pa" = { relative = 0.2 }',
              '"leakage.b_m3_per_s" = { relative = 0.3 }',
              "",
              "[[uncertainty.correlation]]",
              'keys = ["leakage.a_m3_per_s_sqrt_pa", "leakage.b_m3_per_s"]',
              "coefficient = -0.8",
              'reason = "one fit of a sqrt(dp) + b"',
              "```", "",
              "A key may be any float key of " + ", ".join(f"[{s}]" for s in UNCERTAIN_SECTIONS) + "; every "
              "correlated key needs a standard uncertainty, the coefficients must form a positive "
              "semi-definite matrix, and a relative uncertainty needs a non-zero value. An `[uncertainty]` table "
              "in a `--params` fragment replaces the entries (and correlations) of the keys it names. The section "
              "is used by `fcopt sensitivity` and the studies; it does not change a simulation.", ""]
    lines += ["Cross-checks: `start_position_m < end_of_measurement_m <= stroke_m`, "
              "`magnetizing_current_a` below the motor current at `law_min_voltage_v`, `law_min_voltage_v < law_max_voltage_v`, "
              "`law_min_slip < law_max_slip`, `[limits] start_position_m < end_of_measurement_m`, "
              "`close_dp_pa < open_dp_pa`, "
              "`min_voltage_v < max_voltage_v`, and the baseline voltage inside the inverter range.", ""]
    return "\n".join(lines)


if __name__ == "__main__":  # pragma: no cover - documentation generator
    print(schema_markdown(), end="")
