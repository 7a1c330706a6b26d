"""Error hierarchy of fcopt.

Every error a user can cause carries a one-line message that names the file, the key or
column and what was expected; the CLI maps each class to an exit code:
0 ok, 1 unexpected failure, 2 bad input, 3 infeasible or unverified (130: interrupted).
"""

from __future__ import annotations


class FcoptError(Exception):
    """Base class of all errors fcopt raises on purpose."""

    exit_code: int = 1


class InputError(FcoptError, ValueError):
    """Bad user input: a problem file, a log, a profile CSV or an option (exit code 2)."""

    exit_code = 2


class ProblemFileError(InputError):
    """A problem file (TOML) is malformed, has unknown keys, wrong types or bad values."""


class DataFileError(InputError):
    """A CSV input (voltage profile, rig log) is malformed or physically inconsistent."""


class OptionError(InputError):
    """A command-line or solver option is invalid (e.g. an unsupported linear solver)."""


class SolverError(FcoptError):
    """A numerical solver failed (integrator, root finder, NLP) where it should not."""

    exit_code = 1


class InfeasibleError(FcoptError):
    """The requested problem has no solution within its constraints (exit code 3)."""

    exit_code = 3


class VerificationError(FcoptError):
    """A result failed its verification by independent simulation (exit code 3)."""

    exit_code = 3


class TargetMissedError(FcoptError):
    """A verified result missed its acceptance targets, e.g. a robust profile's Monte Carlo
    targets (exit code 4; the results are written)."""

    exit_code = 4
