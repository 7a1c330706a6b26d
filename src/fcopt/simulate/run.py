"""Simulate a problem: build the plant, find the initial state, integrate, measure."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fcopt.plant import InitialState, Plant, build_plant, steady_initial_state
from fcopt.problem import Problem
from fcopt.results import csv_header, provenance, write_csv, write_json
from fcopt.simulate.metrics import MeasuringWindow, WindowCriteria, measuring_window
from fcopt.simulate.profiles import ConstantVoltage
from fcopt.simulate.simulator import SimulationOptions, Simulator, Trajectory

#: Columns of simulation.csv (and trajectory.csv), in order, with units in the names
#: (docs/outputs.md). ``valve_target`` is the simulator's valve state (1 open, 0 closed): at a
#: valve event the time repeats, first with the old target, then with the new one.
CSV_COLUMNS: tuple[str, ...] = (
    "t_s", "s_m", "v_m_per_s", "dp_pa", "u_v", "p1_pa", "p2_pa", "T1_k", "T2_k", "leak_kg_per_s", "leak_m3_per_s",
    "valve_kg_per_s", "motor_force_n", "gas_velocity_m_per_s", "inflow_velocity_m_per_s",
    "meter_flow_m3_per_h", "nozzle_kg_per_s", "valve_open", "valve_target", "ramp_fraction", "cable_drag_n",
    "rolling_resistance_n", "sensor_v_m_per_s", "inflow_kg_per_s", "meter_pressure_pa", "meter_temperature_k",
    "meter_density_kg_per_m3", "upstream_gas_mass_kg", "volume1_pressure_pa", "volume1_temperature_k",
    "volume1_density_kg_per_m3", "motor_slip",
)


@dataclass(frozen=True)
class SimulationResult:
    """One simulated run of a problem.

    Attributes
    ----------
    problem : the problem simulated.
    schedule : the voltage schedule.
    trajectory : the time series.
    window : the measuring window (|dp| <= dp_max, moving forward, before s_max).
    initial : the steady initial state.
    peak_velocity_m_per_s, end_velocity_m_per_s : largest and last piston velocity.
    wall_time_s : build + initial state + integration.
    options : integrator settings.
    """

    problem: Problem
    schedule: object
    trajectory: Trajectory
    window: MeasuringWindow
    initial: InitialState
    peak_velocity_m_per_s: float
    end_velocity_m_per_s: float
    wall_time_s: float
    options: SimulationOptions
    cells_per_volume: int
    cells_pipe: int

    @property
    def measuring_time_s(self) -> float:
        """Duration of the measuring window."""
        return self.window.duration_s

    def summary(self) -> dict:
        """JSON-safe summary with provenance (``summary.json``)."""
        tr = self.trajectory
        return {
            "command": "simulate",
            "problem": self.problem.name,
            "schedule": self.schedule.describe(),
            "measuring_time_s": self.window.duration_s,
            "window": self.window.to_dict(),
            **self.window.validity(),
            "dp_max_pa": self.problem.limits.dp_max_pa,
            "end_of_measurement_m": self.problem.cylinder.end_of_measurement_m,
            "peak_velocity_m_per_s": self.peak_velocity_m_per_s,
            "end_velocity_m_per_s": self.end_velocity_m_per_s,
            "gas_velocity_m_per_s": float(tr["gas_velocity_m_per_s"][0]),
            "initial_dp_pa": self.initial.dp_pa,
            "initial_valve_open": self.initial.valve_open,
            "stop_reason": tr.stop_reason,
            "stop_time_s": tr.stop_time_s,
            "integrator": tr.stats,
            "provenance": provenance(
                self.problem,
                solver={"integrator": "cvodes (SUNDIALS, BDF, through CasADi)", "rtol": self.options.rtol,
                        "atol_scaled": self.options.atol, "max_order": self.options.max_order,
                        "output_step_s": self.options.output_step_s},
                discretisation={"cells_per_volume": self.cells_per_volume, "cells_pipe": self.cells_pipe},
                wall_time_s=self.wall_time_s),
        }

    def columns(self) -> dict:
        """Time series for ``simulation.csv``."""
        return {name: self.trajectory.outputs[name] for name in CSV_COLUMNS}

    def write(self, out_dir: Path, run: str = "") -> None:
        """Write ``simulation.csv`` (with ``#`` header lines) and ``summary.json`` into ``out_dir``.

        ``run`` names the run (its result folder) in the CSV header.
        """
        header = csv_header(self.problem, "simulate", run=run, lines=[
            f"schedule: {self.schedule.describe()}",
            f"measuring time: {self.window.duration_s:.4f} s (|dp| <= {self.problem.limits.dp_max_pa:g} Pa)",
            "at a valve event the time repeats: the state just before the switch (old valve_target), then just "
            "after it (new valve_target)"])
        write_csv(Path(out_dir) / "simulation.csv", self.columns(), comments=header)
        write_json(Path(out_dir) / "summary.json", self.summary())


def simulate_problem(problem: Problem, schedule=None, *, plant: Plant | None = None,
                     options: SimulationOptions | None = None, simulator: Simulator | None = None,
                     initial: InitialState | None = None, p: np.ndarray | None = None) -> SimulationResult:
    """Simulate ``problem`` with a voltage schedule (default: the baseline constant voltage).

    Parameters
    ----------
    problem : validated problem.
    schedule : :class:`ConstantVoltage` or :class:`VoltageProfile`; default baseline voltage.
    plant, options, simulator, initial, p : reuse built objects (studies run many simulations).
    """
    t0 = time.perf_counter()
    schedule = schedule or ConstantVoltage(problem.baseline.voltage_v)
    plant = plant or (simulator.plant if simulator else build_plant(problem))
    p = plant.parameters(problem) if p is None else p
    options = options or (simulator.options if simulator else SimulationOptions.from_problem(problem))
    initial = initial or steady_initial_state(plant, p, s0_m=problem.cylinder.start_position_m)
    simulator = simulator or Simulator(plant, schedule, options)
    traj = simulator.run(p, initial.x, initial.valve_open, schedule.values())
    window = measuring_window(traj.outputs, WindowCriteria.from_problem(problem, plant.nominal_mass_flow_kg_per_s))
    v = traj["v_m_per_s"]
    return SimulationResult(problem=problem, schedule=schedule, trajectory=traj, window=window, initial=initial,
                            peak_velocity_m_per_s=float(np.max(v)), end_velocity_m_per_s=float(v[-1]),
                            wall_time_s=time.perf_counter() - t0, options=options,
                            cells_per_volume=plant.config.cells_per_volume, cells_pipe=plant.config.cells_pipe)
