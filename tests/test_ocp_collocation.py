"""Collocation kernel against closed-form nodes, weights and polynomial exactness.

Tolerances: the kernels are a few dozen floating-point operations on O(1) numbers, so
closed-form values must match to 1e-13 (about 500 ulp). Quadrature of monomials up to the
exact degree must be within 1e-14 (measured <= 3e-16); the first inexact degree must miss
by more than 1e-10 (its true error is >= 3.5e-10 up to degree 8), so the test pins the
order. Derivatives of random degree-d polynomials use 1e-11/1e-10: the differentiation
weights grow like d^2 and amplify rounding at degree 8.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from fcopt.errors import OptionError
from fcopt.ocp import collocation, collocation_points
from fcopt.ocp.collocation import lagrange_basis, lagrange_basis_derivative

S6 = math.sqrt(6.0)

RADAU = {
    1: [1.0],
    2: [1.0 / 3.0, 1.0],
    3: [(4.0 - S6) / 10.0, (4.0 + S6) / 10.0, 1.0],
}
RADAU_WEIGHTS = {
    1: [1.0],
    2: [0.75, 0.25],
    3: [(16.0 - S6) / 36.0, (16.0 + S6) / 36.0, 1.0 / 9.0],
}
GAUSS = {
    1: [0.5],
    2: [0.5 - math.sqrt(3.0) / 6.0, 0.5 + math.sqrt(3.0) / 6.0],
    3: [0.5 - math.sqrt(15.0) / 10.0, 0.5, 0.5 + math.sqrt(15.0) / 10.0],
}
GAUSS_WEIGHTS = {1: [1.0], 2: [0.5, 0.5], 3: [5.0 / 18.0, 4.0 / 9.0, 5.0 / 18.0]}


@pytest.mark.parametrize("d", [1, 2, 3])
def test_radau_nodes_and_weights_closed_form(d: int) -> None:
    c = collocation(d, "radau")
    np.testing.assert_allclose(c.points, RADAU[d], rtol=0, atol=1e-13)
    np.testing.assert_allclose(c.weights, RADAU_WEIGHTS[d], rtol=0, atol=1e-13)
    assert c.points[-1] == 1.0  # exact, so the interval end is a node
    assert c.end_is_node
    np.testing.assert_allclose(c.end, np.eye(d + 1)[-1], atol=1e-13)


@pytest.mark.parametrize("d", [1, 2, 3])
def test_gauss_nodes_and_weights_closed_form(d: int) -> None:
    c = collocation(d, "legendre")
    np.testing.assert_allclose(c.points, GAUSS[d], rtol=0, atol=1e-13)
    np.testing.assert_allclose(c.weights, GAUSS_WEIGHTS[d], rtol=0, atol=1e-13)
    assert not c.end_is_node


@pytest.mark.parametrize("scheme", ["radau", "legendre"])
@pytest.mark.parametrize("d", range(1, 9))
def test_points_match_casadi(scheme: str, d: int) -> None:
    ref = np.array(ca.collocation_points(d, scheme))
    np.testing.assert_allclose(collocation_points(d, scheme), ref, rtol=0, atol=1e-12)


@pytest.mark.parametrize("scheme, exact_deg", [("radau", lambda d: 2 * d - 2), ("legendre", lambda d: 2 * d - 1)])
@pytest.mark.parametrize("d", range(1, 9))
def test_quadrature_exactness(scheme: str, exact_deg, d: int) -> None:
    c = collocation(d, scheme)
    top = exact_deg(d)
    for k in range(top + 1):
        assert c.weights @ c.points**k == pytest.approx(1.0 / (k + 1), abs=1e-14)
    # One degree higher is not exact: the rule really has the stated order, no more.
    k = top + 1
    assert abs(c.weights @ c.points**k - 1.0 / (k + 1)) > 1e-10


@pytest.mark.parametrize("scheme", ["radau", "legendre"])
@pytest.mark.parametrize("d", range(1, 9))
def test_differentiation_exact_on_polynomials(scheme: str, d: int) -> None:
    c = collocation(d, scheme)
    rng = np.random.default_rng(d)
    coef = rng.normal(size=d + 1)  # degree d: representable on d + 1 nodes
    p = np.polynomial.Polynomial(coef)
    np.testing.assert_allclose(c.diff @ p(c.nodes), p.deriv()(c.points), rtol=0, atol=1e-11)
    # End-point extrapolation and interpolation at arbitrary points are exact as well.
    assert c.end @ p(c.nodes) == pytest.approx(p(1.0), abs=1e-12)
    s = np.linspace(0.0, 1.0, 7)
    np.testing.assert_allclose(c.basis(s) @ p(c.nodes), p(s), rtol=0, atol=1e-12)
    np.testing.assert_allclose(c.basis_derivative(s) @ p(c.nodes), p.deriv()(s), rtol=0, atol=1e-10)


def test_basis_is_a_partition_of_unity_and_interpolates() -> None:
    nodes = np.array([0.0, 0.2, 0.7, 1.0])
    s = np.array([0.0, 0.1, 0.2, 0.55, 1.0])
    B = lagrange_basis(nodes, s)
    np.testing.assert_allclose(B.sum(axis=1), 1.0, atol=1e-14)
    np.testing.assert_allclose(lagrange_basis(nodes, nodes), np.eye(4), atol=1e-14)
    np.testing.assert_allclose(lagrange_basis_derivative(nodes, s).sum(axis=1), 0.0, atol=1e-12)


def test_test_points_lie_between_nodes() -> None:
    for scheme in ("radau", "legendre"):
        c = collocation(3, scheme)
        tp = c.test_points()
        ends = np.append(c.nodes, 1.0) if scheme == "legendre" else c.nodes
        assert tp.size == ends.size - 1
        assert np.all((tp > ends[:-1]) & (tp < ends[1:]))


@pytest.mark.parametrize("bad", [0, 11, 2.5, True])
def test_bad_degree_is_refused(bad) -> None:
    with pytest.raises(OptionError, match="degree"):
        collocation(bad, "radau")


def test_bad_scheme_is_refused() -> None:
    with pytest.raises(OptionError, match="scheme"):
        collocation(3, "lobatto")
