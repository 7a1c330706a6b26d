"""The node and variable layout of a transcription, computed once from the OCP, and its symbols.

Per phase the NLP vector holds the state node values ``X`` (n_x x n_nodes, column-major),
the control values ``U`` (n_u x n_controls), the duration variables ``T`` (none for a fixed
duration, one, or one per interval), and after the last phase the static parameters.
Interval ``k`` owns the nodes ``k * step .. k * step + block - 1``: Radau intervals share
their end node with the next interval (``step = d``, ``block = d + 1``), Gauss intervals
carry an extra end node (``step = block - 1 = d + 1``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from fcopt.ocp.collocation import Collocation
from fcopt.ocp.model import OCP


def _frozen(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class PhaseGrid:
    """Nodes, control points and NLP offsets of one phase.

    Attributes
    ----------
    index, name
        Position and name of the phase.
    fractions
        (N,) interval fractions of the phase (sum 1).
    starts
        (N,) phase fraction at each interval start.
    node_interval, node_tau
        (n_nodes,) the interval of each state node and its position in it (0..1).
    node_fraction
        (n_nodes,) phase fraction of each state node.
    block_nodes
        (N, block) node indices of each interval's polynomial (Gauss: and its end node).
    n_controls
        Control columns: N + 1 for linear controls (mesh points), N for constant ones.
    n_durations
        Duration variables: 0 (fixed), 1 (scalar mode) or N (per interval).
    offset_x, offset_u, offset_t
        Start of X, U and T in the NLP vector.
    """

    index: int
    name: str
    fractions: np.ndarray
    starts: np.ndarray
    node_interval: np.ndarray
    node_tau: np.ndarray
    node_fraction: np.ndarray
    block_nodes: np.ndarray
    n_controls: int
    n_durations: int
    offset_x: int
    offset_u: int
    offset_t: int

    @property
    def n_intervals(self) -> int:
        """Number of mesh intervals."""
        return int(self.fractions.size)

    @property
    def n_nodes(self) -> int:
        """Number of state nodes."""
        return int(self.node_interval.size)

    @property
    def mesh_fraction(self) -> np.ndarray:
        """(N + 1,) phase fractions of the interval boundaries, the last exactly 1."""
        edges = np.concatenate([[0.0], np.cumsum(self.fractions)])
        edges[-1] = 1.0
        return edges

    def control_fraction(self, linear: bool) -> np.ndarray:
        """Phase fractions where the control values sit: mesh points (linear) or interval
        midpoints (constant)."""
        edges = self.mesh_fraction
        return edges if linear else 0.5 * (edges[:-1] + edges[1:])

    def split(self, w: np.ndarray, n_x: int, n_u: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(X, U, T) of this phase from the (scaled) NLP vector ``w``."""
        X = w[self.offset_x:self.offset_x + n_x * self.n_nodes].reshape((n_x, self.n_nodes), order="F")
        U = w[self.offset_u:self.offset_u + n_u * self.n_controls].reshape((n_u, self.n_controls), order="F")
        T = w[self.offset_t:self.offset_t + self.n_durations]
        return X, U, T


@dataclass(frozen=True, eq=False)
class Grid:
    """The layout of all phases and of the static parameters in the NLP vector.

    Attributes
    ----------
    phases
        One :class:`PhaseGrid` per phase.
    step, block
        Node index advance per interval and nodes per interval block (see the module).
    offset_parameters, n_parameters
        Start and count of the static parameters.
    n_variables
        Length of the NLP vector.
    """

    phases: tuple[PhaseGrid, ...]
    step: int
    block: int
    offset_parameters: int
    n_parameters: int
    n_variables: int

    @classmethod
    def of(cls, ocp: OCP, collocation: Collocation) -> Grid:
        """The layout of ``ocp`` transcribed with ``collocation``."""
        d = collocation.degree
        step = d if collocation.end_is_node else d + 1
        block = d + 1 if collocation.end_is_node else d + 2
        taus = np.append(collocation.nodes, 1.0)  # index d + 1: the interval end (Gauss)
        nx, nu = ocp.n_x, ocp.n_u
        phases = []
        off = 0
        for i, ph in enumerate(ocp.phases):
            N = ph.n_intervals
            frac = np.asarray(ph.mesh, dtype=float).copy()
            starts = np.concatenate([[0.0], np.cumsum(frac)[:-1]])
            n_nodes = N * step + 1
            node_interval = np.minimum(np.arange(n_nodes) // step, N - 1)
            node_tau = taus[np.arange(n_nodes) - node_interval * step]
            node_fraction = starts[node_interval] + node_tau * frac[node_interval]
            block_nodes = np.arange(N)[:, None] * step + np.arange(block)[None, :]
            n_c = N + 1 if ocp.control_form == "linear" else N
            if ph.duration.is_fixed:
                n_t = 0
            else:
                n_t = 1 if ocp.duration_mode == "scalar" else N
            off_x = off
            off_u = off_x + nx * n_nodes
            off_t = off_u + nu * n_c
            off = off_t + n_t
            phases.append(PhaseGrid(
                index=i, name=ph.name, fractions=_frozen(frac), starts=_frozen(starts),
                node_interval=_frozen(node_interval), node_tau=_frozen(node_tau),
                node_fraction=_frozen(node_fraction), block_nodes=_frozen(block_nodes),
                n_controls=n_c, n_durations=n_t, offset_x=off_x, offset_u=off_u, offset_t=off_t,
            ))
        n_static = sum(1 for p in ocp.static_parameters)
        return cls(tuple(phases), step, block, off, n_static, off + n_static)


@dataclass(frozen=True, eq=False)
class PhaseSymbols:
    """The MX symbols of one phase's variables and the times built from them.

    ``X`` (n_x x n_nodes) and ``U`` (n_u x n_controls) are scaled; ``T`` is the scaled
    duration variable (None for a fixed duration); ``interval_durations`` (1 x N),
    ``duration`` and ``start_time`` are in seconds.
    """

    X: ca.MX
    U: ca.MX
    T: ca.MX | None
    interval_durations: Any
    duration: Any
    start_time: Any
