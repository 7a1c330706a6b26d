"""Parameter estimation: the generic least-squares core (laws and log readers build on it).

Entry points
------------
curve_fit(law, x, y, p0, ...)
    Weighted nonlinear least squares of a law written with CasADi operations.
least_squares(residual, p0, ...)
    The same solver for a residual vector the caller builds (e.g. from a simulation).

Both return a :class:`FitResult`. The NIST StRD reader and models live in
:mod:`fcopt.fit.nist`.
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

__all__ = [
    "HIGH_CORRELATION",
    "LOSSES",
    "TERMINATION_MESSAGES",
    "FitResult",
    "Identifiability",
    "ResidualStatistics",
    "curve_fit",
    "least_squares",
]
