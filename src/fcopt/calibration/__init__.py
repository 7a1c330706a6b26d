"""Simulated calibration of the turbine meter against the Flow Comparator (``fcopt calibrate``).

Layers, bottom up: :mod:`~fcopt.calibration.meter` (the meter's curve, rotor and pulses),
:mod:`~fcopt.calibration.record` (the simulated truth and the triggers),
:mod:`~fcopt.calibration.instruments` (what the instruments read in one run),
:mod:`~fcopt.calibration.reduction` (eq. 1-5 of the paper, on numbers or CasADi symbols),
:mod:`~fcopt.calibration.budget` (GUM and Monte Carlo), :mod:`~fcopt.calibration.run` (one
calibration end to end) and :mod:`~fcopt.calibration.profiles` (calibrations of a problem
under named profiles).
"""

from fcopt.calibration.budget import (BudgetComparison, BudgetRow, GumBudget, MonteCarloResult, Quantity,
                                      compare_budgets, gum_budget, monte_carlo)
from fcopt.calibration.instruments import Instruments, Readings, fitted_standard_errors, take_readings
from fcopt.calibration.meter import RotorResponse, TurbineMeter, pulse_times, quantise_times, rotor_response
from fcopt.calibration.profiles import (NAMED_PROFILES, ComparisonRow, Profile, ProfileSource, calibrate_problem,
                                        calibration_options, compare_profiles, comparison_markdown)
from fcopt.calibration.record import CalibrationRecord, Triggers, trapezoid_weights, trigger_points
from fcopt.calibration.reduction import Corrections, ReductionData, ReductionFunction, reduce
from fcopt.calibration.run import CalibrationResult, Evaluation, Repeatability, Truth, calibrate_record, evaluate

__all__ = [
    "BudgetComparison", "BudgetRow", "GumBudget", "MonteCarloResult", "Quantity", "compare_budgets", "gum_budget",
    "monte_carlo", "Instruments", "Readings", "fitted_standard_errors", "take_readings", "RotorResponse",
    "TurbineMeter", "pulse_times", "quantise_times", "rotor_response", "NAMED_PROFILES", "ComparisonRow", "Profile",
    "ProfileSource", "calibrate_problem", "calibration_options", "compare_profiles", "comparison_markdown",
    "CalibrationRecord", "Triggers",
    "trapezoid_weights", "trigger_points", "Corrections", "ReductionData", "ReductionFunction", "reduce",
    "CalibrationResult", "Evaluation", "Repeatability", "Truth", "calibrate_record", "evaluate",
]
