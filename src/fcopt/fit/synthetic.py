"""Synthetic rig logs from the model, for demos and twin experiments.

The steady-state logs evaluate the same component laws the fits use (:mod:`fcopt.components`);
run logs are simulated by :mod:`fcopt.simulate` (events, exact valve hysteresis). The truth is
the problem given (change it with ``problem.replace`` or ``--set``); noise is Gaussian with
the standard deviations of :data:`DEFAULT_NOISE` (scaled or replaced per column).

Run logs are simulated with tolerances far tighter than the problem's (``RUN_LOG_RTOL``,
``RUN_LOG_ATOL``): at the problem's 1e-6/1e-4 the simulator itself is off by 0.23 mm in s and
0.53 Pa in dp (measured against 1e-8/1e-7 on prototype-116), which is as large as the noise
of a laser distance meter and would pass for a model error in a twin experiment.
"""

from __future__ import annotations

import types
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from fcopt.components import leakage, motor, turbine
from fcopt.errors import InputError
from fcopt.fit.logs import write_log
from fcopt.problem import Problem

#: Standard deviations of the synthetic noise, per log column (units of the column).
DEFAULT_NOISE: Mapping[str, float] = types.MappingProxyType({
    "force_n": 2.0,                  # scatter of the force points of Fig. 5
    "i_a": 0.02,                     # current clamp, 0.2 % of ~10 A
    "leak_m3_per_h": 0.01,           # ~0.5 % of the leak at 50 Pa
    "flow_indicated_m3_per_h": 0.05, # turbine reading over one calibration point
    "meter_dp_pa": 0.5,              # differential-pressure transmitter
    "s_m": 1e-4,                     # laser distance meter, 0.1 mm
    "dp_pa": 1.0,                    # dp sensor in the piston
    "v_m_per_s": 2e-3,               # velocity from the distance meter
})

DEFAULT_MOTOR_VOLTAGES_V: tuple[float, ...] = (1.2, 1.6, 2.0, 2.4, 2.8)
RUN_LOG_RTOL = 1e-8
RUN_LOG_ATOL = 1e-7

#: Operating conditions a run log records as ``# set:`` lines.
RUN_CONDITIONS: tuple[str, ...] = ("flow.flow_m3_per_h", "cylinder.start_position_m")


@dataclass(frozen=True)
class SyntheticLog:
    """A synthesised log: its columns, the truth behind it and the noise added.

    Attributes
    ----------
    kind : log kind (``motor``, ``leakage``, ``turbine``, ``run``).
    name : file stem (``motor`` -> ``motor.csv``).
    columns : column name -> values.
    overrides : ``section.key=value`` operating conditions (written as ``# set:`` lines).
    noise : standard deviation added to each column.
    truth : the coefficients the log was made with (problem keys and others).
    comments : header comments.
    """

    kind: str
    name: str
    columns: Mapping[str, np.ndarray]
    overrides: tuple[str, ...]
    noise: Mapping[str, float]
    truth: Mapping[str, float]
    comments: tuple[str, ...] = field(default=())

    def write(self, folder: str | Path) -> Path:
        """Write ``<folder>/<name>.csv`` and return its path."""
        return write_log(Path(folder) / f"{self.name}.csv", self.columns, overrides=self.overrides,
                         comments=self.comments)

    def describe(self) -> dict:
        """JSON-safe description (for ``make-log.json``)."""
        return {"kind": self.kind, "file": f"{self.name}.csv", "rows": int(len(next(iter(self.columns.values())))),
                "columns": list(self.columns), "noise": dict(self.noise), "truth": dict(self.truth),
                "overrides": list(self.overrides)}


def noise_levels(noise: float | Mapping[str, float] | None, columns: Sequence[str]) -> dict[str, float]:
    """Noise per column: None = defaults, a number scales the defaults, a mapping replaces
    them column by column (a ``"scale"`` entry scales the defaults of the others)."""
    levels = {c: DEFAULT_NOISE.get(c, 0.0) for c in columns}
    if noise is None:
        return levels
    if isinstance(noise, (int, float)):
        noise = {"scale": noise}
    noise = dict(noise)
    scale = noise.pop("scale", 1.0)
    if not (isinstance(scale, (int, float)) and scale >= 0):
        raise InputError(f"noise: the scale must be a number >= 0, got {scale!r}")
    levels = {c: float(scale) * v for c, v in levels.items()}
    for c, v in noise.items():
        if c not in levels:
            raise InputError(f"noise: column {c!r} is not written by this log; columns: {', '.join(columns)}")
        if not v >= 0:
            raise InputError(f"noise: {c}={v!r}: expected a standard deviation >= 0")
        levels[c] = float(v)
    return levels


def _rng(rng) -> np.random.Generator:
    return rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)


def _noisy(columns: dict, levels: Mapping[str, float], rng: np.random.Generator) -> dict:
    out = {}
    for name, values in columns.items():
        sd = levels.get(name, 0.0)
        out[name] = values + rng.normal(0.0, sd, values.shape) if sd > 0 else np.array(values, dtype=float)
    return out


def _comment(problem: Problem, what: str) -> tuple[str, ...]:
    return (f"synthetic {what} log made by fcopt from {problem.name} ({problem.source or 'in memory'})",)


def motor_log(problem: Problem, *, voltages_v: Sequence[float] = DEFAULT_MOTOR_VOLTAGES_V,
              points_per_voltage: int = 8, with_current: bool = False, noise=None, rng=None) -> SyntheticLog:
    """Steady force-velocity points of the linear motor at several voltages (paper Fig. 5).

    At each voltage U the velocities span 15-85 % of the synchronous velocity v_S U; the force
    is eq. (16) with the current I = I_0 + c U, as a bench measures the law itself (the
    inverter's thrust limit lifted: in the rig it caps the thrust above ``max_force_n``).
    """
    if points_per_voltage < 1 or not voltages_v:
        raise InputError("motor_log: needs at least one voltage and one point per voltage")
    m = problem.motor
    u = np.repeat(np.asarray(voltages_v, dtype=float), points_per_voltage)
    frac = np.tile(np.linspace(0.15, 0.85, points_per_voltage), len(voltages_v))
    v = frac * m.sync_velocity_m_per_s_v * u
    current = np.asarray(motor.motor_current_a(u, m.current_base_a, m.current_per_volt_a_per_v), dtype=float)
    force = motor.motor_force_n(v, u, m.alpha_n_s_v_per_m_a, current, m.magnetizing_current_a,
                                m.sync_velocity_m_per_s_v, m.friction_force_n)
    columns = {"u_v": u, "v_m_per_s": v, "force_n": np.asarray(force, dtype=float)}
    if with_current:
        columns["i_a"] = np.asarray(current, dtype=float)
    levels = noise_levels(noise, list(columns))
    levels["u_v"] = 0.0
    levels["v_m_per_s"] = 0.0
    truth = {k: problem.get(k) for k in ("motor.alpha_n_s_v_per_m_a", "motor.current_per_volt_a_per_v",
                                         "motor.magnetizing_current_a", "motor.sync_velocity_m_per_s_v",
                                         "motor.friction_force_n")}
    return SyntheticLog("motor", "motor", _noisy(columns, levels, _rng(rng)), (), levels, truth,
                        _comment(problem, "motor"))


def leakage_log(problem: Problem, *, dp_pa: Sequence[float] | None = None, noise=None, rng=None) -> SyntheticLog:
    """Leakage against dp with the problem's ``[leakage] model`` (eq. 4 or the annular gap)."""
    dp = np.linspace(2.0, 200.0, 25) if dp_pa is None else np.asarray(dp_pa, dtype=float)
    lk = problem.leakage
    if lk.model == "sqrt-law":
        q = leakage.leak_volume_flow_sqrt_law(dp, lk.a_m3_per_s_sqrt_pa, lk.b_m3_per_s, 0.0)
        truth = {"leakage.a_m3_per_s_sqrt_pa": lk.a_m3_per_s_sqrt_pa, "leakage.b_m3_per_s": lk.b_m3_per_s}
    else:
        from fcopt.media import get_medium

        medium = get_medium(problem.gas.medium)
        rho = medium.density_kg_per_m3(problem.gas.inlet_pressure_pa, problem.gas.inlet_temperature_k)
        mu = float(medium.viscosity_pa_s(rho, problem.gas.inlet_temperature_k))
        q = np.array([float(leakage.leak_volume_flow_annular_gap(
            d, 0.0, mu, rho, problem.cylinder.diameter_m, lk.gap_m, problem.piston.length_m, lk.gap_eccentricity,
            lk.gap_entry_zeta, 0.0)) for d in dp])
        truth = {"leakage.gap_m": lk.gap_m, "leakage.gap_eccentricity": lk.gap_eccentricity,
                 "leakage.gap_entry_zeta": lk.gap_entry_zeta}
    columns = {"dp_pa": dp, "leak_m3_per_h": 3600.0 * np.asarray(q, dtype=float).ravel()}
    levels = noise_levels(noise, list(columns))
    levels["dp_pa"] = 0.0
    return SyntheticLog("leakage", "leakage-dp", _noisy(columns, levels, _rng(rng)), (), levels, truth,
                        _comment(problem, f"leakage ({lk.model})"))


def sensor_log(problem: Problem, *, sensor_v_m_per_s: Sequence[float] | None = None, noise=None,
               rng=None) -> SyntheticLog:
    """Leakage against the flow-sensor velocity in the piston (eq. 5)."""
    sv = np.linspace(0.05, 1.5, 20) if sensor_v_m_per_s is None else np.asarray(sensor_v_m_per_s, dtype=float)
    lk = problem.leakage
    q = leakage.leak_volume_flow_from_sensor(sv, lk.sensor_c_m_s, lk.sensor_d_m2)
    columns = {"sensor_v_m_per_s": sv, "leak_m3_per_h": 3600.0 * np.asarray(q, dtype=float)}
    levels = noise_levels(noise, list(columns))
    levels["sensor_v_m_per_s"] = 0.0
    truth = {"leakage.sensor_c_m_s": lk.sensor_c_m_s, "leakage.sensor_d_m2": lk.sensor_d_m2}
    return SyntheticLog("leakage", "leakage-sensor", _noisy(columns, levels, _rng(rng)), (), levels, truth,
                        _comment(problem, "flow-sensor leakage"))


def turbine_log(problem: Problem, *, flows_m3_per_h: Sequence[float] | None = None,
                densities_kg_per_m3: Sequence[float] = (1.2, 6.0, 12.0),
                coefficients: Mapping[str, float] | None = None,
                max_flow_m3_per_h: float | None = None, noise=None, rng=None) -> SyntheticLog:
    """Turbine-meter calibration points: indication (eq. 18) and pressure loss (eq. 17).

    The pressure loss uses the problem's ``meter_zeta`` on the feed-pipe velocity; the
    indication the problem's ``[turbine]`` coefficients (or ``coefficients``).
    """
    flows = np.linspace(20.0, 400.0, 12) if flows_m3_per_h is None else np.asarray(flows_m3_per_h, dtype=float)
    rho = np.repeat(np.asarray(densities_kg_per_m3, dtype=float), flows.size)
    q = np.tile(flows, len(densities_kg_per_m3))
    tb = problem.turbine
    c = {"turbine.a": tb.a, "turbine.b": tb.b, "turbine.coeff_a": tb.coeff_a, "turbine.coeff_b": tb.coeff_b,
         **(coefficients or {})}
    if max_flow_m3_per_h is None:
        max_flow_m3_per_h = tb.max_flow_m3_per_h
    indicated = turbine.turbine_indicated_flow_m3_per_h(q, rho, c["turbine.a"], c["turbine.b"], c["turbine.coeff_a"],
                                                        c["turbine.coeff_b"], max_flow_m3_per_h)
    dp = turbine.turbine_pressure_loss_pa(problem.upstream.meter_zeta, rho, q, problem.upstream.pipe_diameter_m)
    columns = {"flow_true_m3_per_h": q, "density_kg_per_m3": rho,
               "flow_indicated_m3_per_h": np.asarray(indicated, dtype=float),
               "meter_dp_pa": np.asarray(dp, dtype=float).ravel()}
    levels = noise_levels(noise, list(columns))
    levels["flow_true_m3_per_h"] = levels["density_kg_per_m3"] = 0.0
    truth = {**c, "upstream.meter_zeta": problem.upstream.meter_zeta, "max_flow_m3_per_h": max_flow_m3_per_h}
    return SyntheticLog("turbine", "turbine", _noisy(columns, levels, _rng(rng)), (), levels, truth,
                        _comment(problem, "turbine-meter"))


def run_log(problem: Problem, schedule=None, *, output_step_s: float = 0.01, include_velocity: bool = True,
            noise=None, rng=None, plant=None, name: str = "run") -> SyntheticLog:
    """A measuring run simulated from release to the end of measurement, with sensor noise.

    The run is simulated at ``RUN_LOG_RTOL``/``RUN_LOG_ATOL`` and stopped by the simulator's
    terminal event where the piston reaches ``end_of_measurement_m`` (where the rig stops
    it). The log's times are the simulator's output times; at a valve event the simulator
    restarts its grid, so a few intervals are shorter.
    """
    from fcopt.plant import build_plant
    from fcopt.simulate import ConstantVoltage, SimulationOptions, simulate_problem

    if not output_step_s > 0:
        raise InputError(f"output_step_s: expected > 0, got {output_step_s!r}")
    schedule = schedule or ConstantVoltage(problem.baseline.voltage_v)
    plant = plant or build_plant(problem)
    options = SimulationOptions.from_problem(problem, rtol=RUN_LOG_RTOL, atol=RUN_LOG_ATOL,
                                             output_step_s=output_step_s, max_num_steps=200000,
                                             stop_position_m=problem.cylinder.end_of_measurement_m)
    traj = simulate_problem(problem, schedule, plant=plant, options=options).trajectory
    keep = np.r_[True, np.diff(traj.t_s) > 0.0]        # an event repeats its time: keep one row
    columns = {"t_s": traj.t_s[keep], "u_v": traj["u_v"][keep], "s_m": traj["s_m"][keep],
               "dp_pa": traj["dp_pa"][keep]}
    if include_velocity:
        columns["v_m_per_s"] = traj["v_m_per_s"][keep]
    levels = noise_levels(noise, list(columns))
    levels["t_s"] = levels["u_v"] = 0.0
    keys = ("motor.alpha_n_s_v_per_m_a", "motor.current_per_volt_a_per_v", "motor.magnetizing_current_a",
            "motor.sync_velocity_m_per_s_v", "motor.friction_force_n", "piston.rolling_coefficient",
            "cable.mass_kg", "leakage.a_m3_per_s_sqrt_pa", "leakage.b_m3_per_s")
    truth = {k: problem.get(k) for k in keys}
    overrides = tuple(f"{k}={problem.get(k)!r}" for k in RUN_CONDITIONS)
    comments = _comment(problem, f"run ({schedule.describe()})")
    return SyntheticLog("run", name, _noisy(columns, levels, _rng(rng)), overrides, levels, truth, comments)
