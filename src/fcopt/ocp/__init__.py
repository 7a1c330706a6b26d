"""Generic direct collocation for multi-phase optimal control (Radau IIA / Gauss-Legendre).

Knows nothing about the Flow Comparator. Declare states, controls and parameters once,
describe phases, build once (:meth:`OCP.build` -> :class:`Problem`), solve many times with
new runtime parameters and warm starts, refine the mesh with :func:`refine`.
See docs/ocp.md.
"""

from fcopt.ocp.collocation import Collocation, collocation, collocation_points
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
from fcopt.ocp.refine import MeshError, RefinementResult, RefinementStep, mesh_errors, refine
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
from fcopt.ocp.transcription import Guess, Problem

__all__ = [
    "OCP",
    "BoundaryConstraint",
    "Collocation",
    "ConstraintLabel",
    "ConstraintRow",
    "ConstraintTable",
    "Control",
    "DEFAULT_IPOPT_OPTIONS",
    "Duration",
    "Guess",
    "IterationInfo",
    "LINEAR_SOLVERS",
    "MeshError",
    "Parameter",
    "PathConstraint",
    "Phase",
    "PhaseSolution",
    "Problem",
    "RefinementResult",
    "RefinementStep",
    "RuntimeParameter",
    "Solution",
    "SolverStats",
    "State",
    "Symbols",
    "check_linear_solver",
    "collocation",
    "collocation_points",
    "mesh_errors",
    "refine",
]
