"""Parameter estimation: the generic least-squares core (laws and log readers build on it).

Entry points
------------
curve_fit(law, x, y, p0, ...)
    Weighted nonlinear least squares of a law written with CasADi operations.
least_squares(residual, p0, ...)
    The same solver for a residual vector the caller builds (e.g. from a simulation).

Both return a :class:`FitResult` (:mod:`fcopt.fit.result`; the text report is
:func:`fcopt.fit.report.fit_report`, covariance, leverages and the outlier test are computed
in :mod:`fcopt.fit.statistics`). The NIST StRD reader and models live in :mod:`fcopt.fit.nist`.

On top of the core (docs/fit.md, "Calibrating the rig"):

read_log(path, kind) / read_logs(paths, kind)
    Rig logs (docs/logs.md), checked once (:mod:`fcopt.fit.logs`).
fit_law(law, logs, problem) / fit_laws(kind, logs, problem)
    The built-in steady-state laws of the rig (:mod:`fcopt.fit.laws`).
fit_dynamic(problem, run_logs, parameters)
    Plant coefficients from run logs through the full model (:mod:`fcopt.fit.dynamic`).
write_fit_folder(out_dir, fits, kind=..., problem=...)
    ``fit.json`` and the ``fitted.toml`` fragment (:mod:`fcopt.fit.export`).
"""

from fcopt.fit.core import (
    HIGH_CORRELATION,
    LOSSES,
    TERMINATION_MESSAGES,
    FitResult,
    Identifiability,
    ResidualStatistics,
    curve_fit,
    least_squares,
)
from fcopt.fit.report import fit_report
from fcopt.fit.result import StudentizedResiduals
from fcopt.fit.dynamic import DEFAULT_PARAMETERS, DynamicFit, DynamicOptions, RunFit, fit_dynamic
from fcopt.fit.export import fit_summary, fitted_toml, write_fit_folder
from fcopt.fit.lawfit import LawFit, check_fit, fit_law, fit_laws, fragment_refusals
from fcopt.fit.laws import LAWS, Law
from fcopt.fit.parameters import FittedParameter
from fcopt.fit.logs import LOG_KINDS, Log, read_log, read_logs, write_log

__all__ = [
    "HIGH_CORRELATION",
    "LOSSES",
    "TERMINATION_MESSAGES",
    "FitResult",
    "Identifiability",
    "ResidualStatistics",
    "StudentizedResiduals",
    "curve_fit",
    "fit_report",
    "least_squares",
    "DEFAULT_PARAMETERS",
    "DynamicFit",
    "DynamicOptions",
    "RunFit",
    "fit_dynamic",
    "fit_summary",
    "fitted_toml",
    "write_fit_folder",
    "LAWS",
    "FittedParameter",
    "Law",
    "LawFit",
    "check_fit",
    "fit_law",
    "fit_laws",
    "fragment_refusals",
    "LOG_KINDS",
    "Log",
    "read_log",
    "read_logs",
    "write_log",
]
