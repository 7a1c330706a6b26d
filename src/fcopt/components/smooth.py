"""Smooth approximations of non-smooth functions, with a width that is a setting.

Each function takes a ``width``; ``width = 0`` gives the exact (non-smooth) law, and every
approximation converges to it pointwise as the width goes to zero (tested in
``tests/test_components.py``). The optimiser needs smooth laws; the simulator can use either.
"""

from __future__ import annotations

import casadi as ca


def _is_zero(width) -> bool:
    """True for a numeric zero width (symbolic widths are never treated as exact)."""
    return isinstance(width, (int, float)) and width == 0


def smooth_sign(x, width: float):
    """``sign(x)`` approximated by ``tanh(x / width)``; exact for ``width == 0``."""
    if _is_zero(width):
        return ca.sign(x)
    return ca.tanh(x / width)


def smooth_abs(x, width: float):
    """``|x|`` approximated by ``sqrt(x**2 + width**2)``; exact for ``width == 0``.

    Its error is at most ``width`` (at x = 0) and vanishes like width**2/(2|x|).
    """
    if _is_zero(width):
        return ca.fabs(x)
    return ca.sqrt(x * x + width * width)


def smooth_signed_sqrt(x, width: float):
    """``sign(x) * sqrt(|x|)`` with a finite slope at 0: ``x / (x**2 + width**2)**(1/4)``.

    The exact law has an infinite slope at x = 0 (orifice laws); the approximation is linear
    for |x| << width, like the laminar limit of a real orifice, and equals the exact law to
    relative order (width/x)**2 for |x| >> width.
    """
    if _is_zero(width):
        return ca.sign(x) * ca.sqrt(ca.fabs(x))
    return x / (x * x + width * width) ** 0.25


def smooth_min(a, b, width: float):
    """``min(a, b)`` approximated by ``(a + b - sqrt((a - b)**2 + width**2)) / 2``; exact for 0.

    Below both arguments everywhere, by at most ``width / 2`` (where a = b).
    """
    if _is_zero(width):
        return ca.fmin(a, b)
    return 0.5 * (a + b - ca.sqrt((a - b) ** 2 + width * width))


def smooth_max(a, b, width: float):
    """``max(a, b)`` approximated by ``(a + b + sqrt((a - b)**2 + width**2)) / 2``; exact for 0."""
    if _is_zero(width):
        return ca.fmax(a, b)
    return 0.5 * (a + b + ca.sqrt((a - b) ** 2 + width * width))


def smooth_relu(x, width: float):
    """``max(x, 0)`` approximated by ``(x + sqrt(x**2 + width**2)) / 2``; exact for ``width == 0``.

    Positive everywhere (it decays like width**2 / (4|x|) for x << -width), so a flow law built
    on it never changes sign.
    """
    if _is_zero(width):
        return ca.fmax(x, 0.0)
    return 0.5 * (x + ca.sqrt(x * x + width * width))


def smooth_one_sided_sqrt(x, width: float):
    """``sqrt(max(x, 0))`` with a finite slope at 0, never negative.

    ``r / (r**2 + width**2)**(1/4)`` with ``r = smooth_relu(x, width)``: linear in r for
    r << width (the laminar limit of an orifice), equal to sqrt(x) to relative order
    (width/x)**2 for x >> width, and of order width**(3/2) / |x| for x << -width.
    """
    if _is_zero(width):
        return ca.sqrt(ca.fmax(x, 0.0))
    r = smooth_relu(x, width)
    return r / (r * r + width * width) ** 0.25


def logistic_step(x, width: float):
    """Heaviside step ``x > 0`` approximated by ``1 / (1 + exp(-x / width))``."""
    if _is_zero(width):
        return ca.if_else(x > 0, 1.0, 0.0)
    return 0.5 * (1.0 + ca.tanh(0.5 * x / width))
