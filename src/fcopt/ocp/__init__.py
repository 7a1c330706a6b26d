"""Generic direct collocation for multi-phase optimal control (Radau IIA / Gauss-Legendre).

Knows no particular plant. Declare states, controls and parameters once, describe phases,
build once (:meth:`OCP.build` -> :class:`Transcription`), solve many times with new runtime
parameters and warm starts, refine the mesh with :func:`refine`.
See docs/ocp.md.
"""

from fcopt.ocp.collocation import Collocation, collocation, collocation_points
from fcopt.ocp.guess import Guess
from fcopt.ocp.model import (
    OCP,
    BoundaryConstraint,
    Control,
    Duration,
    Parameter,
    PathConstraint,
    Phase,
    RuntimeParameter,
    State,
    Symbols,
)
from fcopt.ocp.refine import (
    REFINEMENT_STATUSES,
    MeshError,
    RefinementResult,
    RefinementStep,
    mesh_errors,
    refine,
    split_intervals,
    split_worst_intervals,
)
from fcopt.ocp.sensitivity import ParametricSensitivity, SensitivityConditions, parametric_sensitivity
from fcopt.ocp.solution import (
    ConstraintLabel,
    ConstraintRow,
    ConstraintTable,
    PhaseSolution,
    Solution,
)
from fcopt.ocp.solver import (
    DEFAULT_IPOPT_OPTIONS,
    LINEAR_SOLVERS,
    IterationInfo,
    SolverStats,
    check_linear_solver,
)
from fcopt.ocp.transcription import DERIVATIVES, Transcription

__all__ = [
    "OCP",
    "BoundaryConstraint",
    "Collocation",
    "ConstraintLabel",
    "ConstraintRow",
    "ConstraintTable",
    "Control",
    "DEFAULT_IPOPT_OPTIONS",
    "DERIVATIVES",
    "Duration",
    "Guess",
    "IterationInfo",
    "LINEAR_SOLVERS",
    "MeshError",
    "Parameter",
    "ParametricSensitivity",
    "PathConstraint",
    "Phase",
    "PhaseSolution",
    "REFINEMENT_STATUSES",
    "RefinementResult",
    "RefinementStep",
    "RuntimeParameter",
    "SensitivityConditions",
    "Solution",
    "SolverStats",
    "State",
    "Symbols",
    "Transcription",
    "check_linear_solver",
    "collocation",
    "collocation_points",
    "mesh_errors",
    "parametric_sensitivity",
    "refine",
    "split_intervals",
    "split_worst_intervals",
]
