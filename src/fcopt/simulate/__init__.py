"""Forward simulation (SUNDIALS CVODES through CasADi), events, measuring time."""

from fcopt.simulate.metrics import MeasuringWindow, WindowCriteria, measuring_window
from fcopt.simulate.profiles import (ConstantVoltage, VoltageProfile, profile_warnings, read_voltage_profile,
                                     slew_warning, write_voltage_profile)
from fcopt.simulate.run import CSV_COLUMNS, SimulationResult, simulate_problem
from fcopt.simulate.simulator import SimulationOptions, Simulator, Trajectory

__all__ = ["MeasuringWindow", "WindowCriteria", "measuring_window", "ConstantVoltage", "VoltageProfile",
           "read_voltage_profile", "write_voltage_profile", "profile_warnings", "slew_warning", "CSV_COLUMNS",
           "SimulationResult", "simulate_problem", "SimulationOptions", "Simulator", "Trajectory"]
