"""Collocation kernels: nodes, quadrature weights, differentiation and interpolation.

Everything here is plain numpy on the unit interval tau in [0, 1]. An interval carries the
polynomial through ``d + 1`` nodes: tau_0 = 0 (the interval start) and the ``d`` collocation
points tau_1..tau_d.

- Radau IIA (Legendre-Gauss-Radau, right end included): tau_d = 1, so the last collocation
  point is the interval end and state continuity is built in. Quadrature is exact for
  polynomials of degree 2d - 2.
- Gauss-Legendre: all collocation points are interior; the end value is extrapolated from
  the polynomial (``end`` coefficients). Quadrature is exact to degree 2d - 1.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.polynomial import legendre

from fcopt.errors import OptionError

SCHEMES = ("radau", "legendre")
MAX_DEGREE = 10


def collocation_points(degree: int, scheme: str = "radau") -> np.ndarray:
    """Collocation points tau_1..tau_d on [0, 1] for ``scheme`` ("radau" or "legendre")."""
    _check(degree, scheme)
    if scheme == "radau":
        # Right Radau points: roots of P_d(x) - P_{d-1}(x) on [-1, 1]; x = 1 is one of them.
        coef = np.zeros(degree + 1)
        coef[degree] = 1.0
        coef[degree - 1] = -1.0
    else:
        coef = np.zeros(degree + 1)
        coef[degree] = 1.0
    x = np.sort(np.real(legendre.legroots(coef)))
    tau = (x + 1.0) / 2.0
    if scheme == "radau":
        tau[-1] = 1.0  # exact, not 1 - 1e-16
    return tau


def barycentric_weights(nodes: np.ndarray) -> np.ndarray:
    """Barycentric weights w_r = 1 / prod_{m != r} (t_r - t_m)."""
    t = np.asarray(nodes, dtype=float)
    diff = t[:, None] - t[None, :]
    np.fill_diagonal(diff, 1.0)
    return 1.0 / np.prod(diff, axis=1)


def lagrange_basis(nodes: np.ndarray, tau: np.ndarray | float) -> np.ndarray:
    """Values of the Lagrange basis through ``nodes`` at ``tau``: shape (len(tau), len(nodes))."""
    t = np.asarray(nodes, dtype=float)
    s = np.atleast_1d(np.asarray(tau, dtype=float))
    w = barycentric_weights(t)
    diff = s[:, None] - t[None, :]
    exact = np.isclose(diff, 0.0, rtol=0.0, atol=1e-14)
    rows = np.any(exact, axis=1)
    out = exact.astype(float)  # at a node the basis is a unit vector
    if np.any(~rows):
        terms = w[None, :] / diff[~rows]
        out[~rows] = terms / terms.sum(axis=1, keepdims=True)
    return out


def lagrange_basis_derivative(nodes: np.ndarray, tau: np.ndarray | float) -> np.ndarray:
    """d/dtau of the Lagrange basis through ``nodes`` at ``tau``: (len(tau), len(nodes))."""
    t = np.asarray(nodes, dtype=float)
    s = np.atleast_1d(np.asarray(tau, dtype=float))
    n = t.size
    out = np.empty((s.size, n))
    # Product-rule form: l_r'(s) = sum_{m != r} prod_{q != r, m} (s - t_q) / prod_{q != r} (t_r - t_q);
    # valid at nodes too, and n <= 11 keeps the O(n^3) loop cheap.
    w = barycentric_weights(t)
    for r in range(n):
        acc = np.zeros(s.size)
        for m in range(n):
            if m == r:
                continue
            prod = np.ones(s.size)
            for q in range(n):
                if q not in (r, m):
                    prod *= s - t[q]
            acc += prod
        out[:, r] = w[r] * acc
    return out


@dataclass(frozen=True, eq=False)
class Collocation:
    """Collocation scheme of one degree on the unit interval.

    Attributes
    ----------
    scheme, degree
        "radau" or "legendre", and the number of collocation points d.
    nodes
        (d + 1,) interpolation nodes: 0 then the collocation points.
    points
        (d,) collocation points (``nodes[1:]``).
    weights
        (d,) quadrature weights at the collocation points (sum to 1).
    diff
        (d, d + 1) matrix: ``diff @ X`` gives dX/dtau at the collocation points from the
        values ``X`` at ``nodes``.
    end
        (d + 1,) coefficients: ``end @ X`` is the polynomial's value at tau = 1.
    """

    scheme: str
    degree: int
    nodes: np.ndarray
    points: np.ndarray
    weights: np.ndarray
    diff: np.ndarray
    end: np.ndarray

    @property
    def end_is_node(self) -> bool:
        """True when tau = 1 is a collocation point (Radau)."""
        return self.scheme == "radau"

    def basis(self, tau: np.ndarray | float) -> np.ndarray:
        """Lagrange basis through ``nodes`` at ``tau``: (len(tau), d + 1)."""
        return lagrange_basis(self.nodes, tau)

    def basis_derivative(self, tau: np.ndarray | float) -> np.ndarray:
        """d/dtau of the basis through ``nodes`` at ``tau``: (len(tau), d + 1)."""
        return lagrange_basis_derivative(self.nodes, tau)

    def test_points(self) -> np.ndarray:
        """Midpoints between consecutive nodes (and the last point and 1 for Gauss)."""
        pts = np.append(self.nodes, 1.0) if not self.end_is_node else self.nodes
        return 0.5 * (pts[:-1] + pts[1:])


def _check(degree: int, scheme: str) -> None:
    if scheme not in SCHEMES:
        raise OptionError(f"scheme must be one of {SCHEMES}, got {scheme!r}")
    if isinstance(degree, bool) or not isinstance(degree, (int, np.integer)):
        raise OptionError(f"degree must be an integer, got {degree!r}")
    if not 1 <= degree <= MAX_DEGREE:
        raise OptionError(f"degree must be in 1..{MAX_DEGREE}, got {degree}")


def collocation(degree: int = 3, scheme: str = "radau") -> Collocation:
    """The :class:`Collocation` of ``scheme`` and ``degree`` (cached)."""
    _check(degree, scheme)  # before the cache: True would hit the entry of 1
    return _collocation(int(degree), scheme)


@lru_cache(maxsize=64)
def _collocation(degree: int, scheme: str) -> Collocation:
    pts = collocation_points(degree, scheme)
    nodes = np.concatenate([[0.0], pts])
    dmat = lagrange_basis_derivative(nodes, pts)
    end = lagrange_basis(nodes, 1.0)[0]
    # Weights: integrate the basis through the collocation points exactly with a Gauss rule of
    # degree + 1 points (exact for polynomials of degree 2d + 1 > d - 1).
    gx, gw = legendre.leggauss(degree + 1)
    gs = (gx + 1.0) / 2.0
    weights = (gw / 2.0) @ lagrange_basis(pts, gs)
    for arr in (nodes, pts, weights, dmat, end):
        arr.setflags(write=False)
    return Collocation(scheme, int(degree), nodes, pts, weights, dmat, end)
