"""Validation of the arguments of the least-squares entry points (one-line InputErrors).

Every message starts with the argument's name (``p0: ...``, ``sigma: ...``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from fcopt.errors import InputError
from fcopt.fit.statistics import LOSSES

__all__ = ["EPS", "Options", "positive_float", "validate_data", "validate_options"]

#: Machine epsilon: the smallest tolerance trf accepts.
EPS = float(np.finfo(float).eps)


@dataclass(frozen=True)
class Options:
    """Validated solver settings shared by both entry points."""

    names: tuple[str, ...]
    p0: np.ndarray
    free: np.ndarray  # bool mask over names
    lower: np.ndarray
    upper: np.ndarray
    loss: str
    f_scale: float
    absolute_sigma: bool
    ftol: float
    xtol: float
    gtol: float
    max_nfev: int
    polish: bool
    rcond: float
    symbolic: str


def validate_options(
    p0: Any,
    bounds: Any,
    fixed: Any,
    loss: Any,
    f_scale: Any,
    absolute_sigma: Any,
    ftol: Any,
    xtol: Any,
    gtol: Any,
    max_nfev: Any,
    polish: Any,
    rcond: Any,
    symbolic: Any,
) -> Options:
    if not isinstance(p0, Mapping) or len(p0) == 0:
        raise InputError("p0: expected a non-empty mapping of parameter names to start values")
    names = tuple(p0)
    for name in names:
        if not isinstance(name, str) or not name:
            raise InputError(f"p0: parameter names must be non-empty strings, got {name!r}")
    try:
        start = np.array([float(p0[n]) for n in names])
    except (TypeError, ValueError) as exc:
        raise InputError(f"p0: start values must be real numbers ({exc})") from None
    if not np.all(np.isfinite(start)):
        bad = [n for n, v in zip(names, start, strict=True) if not math.isfinite(v)]
        raise InputError(f"p0: start values must be finite, not for {', '.join(bad)}")

    if isinstance(fixed, str):
        fixed = (fixed,)
    try:
        fixed_names = tuple(fixed)
    except TypeError:
        raise InputError("fixed: expected an iterable of parameter names") from None
    unknown = [n for n in fixed_names if n not in p0]
    if unknown:
        raise InputError(f"fixed: unknown parameter name(s) {', '.join(map(repr, unknown))}")
    free = np.array([n not in fixed_names for n in names])
    if not free.any():
        raise InputError("fixed: every parameter is fixed; nothing to fit")

    lower = np.full(len(names), -np.inf)
    upper = np.full(len(names), np.inf)
    if bounds is not None:
        if not isinstance(bounds, Mapping):
            raise InputError("bounds: expected a mapping of parameter names to (lo, hi)")
        for name, pair in bounds.items():
            if name not in p0:
                raise InputError(f"bounds: unknown parameter name {name!r}")
            try:
                lo, hi = (float(v) for v in pair)
            except (TypeError, ValueError):
                raise InputError(f"bounds: {name!r} needs a pair (lo, hi) of numbers, got {pair!r}") from None
            if math.isnan(lo) or math.isnan(hi) or not lo < hi:
                raise InputError(f"bounds: {name!r} needs lo < hi, got ({lo}, {hi})")
            i = names.index(name)
            if not lo <= start[i] <= hi:
                raise InputError(f"p0: {name!r} = {start[i]} lies outside its bounds ({lo}, {hi})")
            lower[i], upper[i] = lo, hi

    if not isinstance(loss, str) or loss not in LOSSES:
        raise InputError(f"loss: expected one of {', '.join(LOSSES)}, got {loss!r}")
    f_scale = positive_float("f_scale", f_scale)
    if not isinstance(absolute_sigma, bool):
        raise InputError(f"absolute_sigma: expected True or False, got {absolute_sigma!r}")
    if not isinstance(polish, bool):
        raise InputError(f"polish: expected True or False, got {polish!r}")
    tols = {}
    for key, value in (("ftol", ftol), ("xtol", xtol), ("gtol", gtol)):
        tols[key] = positive_float(key, value)
        if tols[key] < EPS:
            raise InputError(f"{key}: must be at least machine epsilon ({EPS:.3g}), got {tols[key]}")
    n_free = int(free.sum())
    if max_nfev is None:
        # Bennett5 from NIST start 1 needs ~1400 evaluations for 3 parameters.
        max_nfev = 1000 * n_free
    elif isinstance(max_nfev, bool) or not isinstance(max_nfev, (int, np.integer)) or max_nfev < 1:
        raise InputError(f"max_nfev: expected a positive integer, got {max_nfev!r}")
    rcond = positive_float("rcond", rcond)
    if rcond >= 1.0:
        raise InputError(f"rcond: expected a value in (0, 1), got {rcond}")
    if symbolic not in ("SX", "MX"):
        raise InputError(f"symbolic: expected 'SX' or 'MX', got {symbolic!r}")
    return Options(
        names=names,
        p0=start,
        free=free,
        lower=lower,
        upper=upper,
        loss=loss,
        f_scale=f_scale,
        absolute_sigma=absolute_sigma,
        max_nfev=int(max_nfev),
        polish=polish,
        rcond=rcond,
        symbolic=symbolic,
        **tols,
    )


def positive_float(key: str, value: Any) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{key}: expected a positive number, got {value!r}") from None
    if not (math.isfinite(out) and out > 0.0):
        raise InputError(f"{key}: expected a positive finite number, got {value!r}")
    return out


def validate_data(x: Any, y: Any, sigma: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    try:
        y_arr = np.asarray(y, dtype=float)
    except (TypeError, ValueError):
        raise InputError("y: expected an array of numbers") from None
    if y_arr.ndim != 1 or y_arr.size == 0:
        raise InputError(f"y: expected a non-empty 1-D array, got shape {y_arr.shape}")
    n = y_arr.size
    try:
        x_arr = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        raise InputError("x: expected an array of numbers") from None
    if x_arr.ndim not in (1, 2) or x_arr.shape[0] != n:
        hint = " (one row per observation: transpose x?)" if x_arr.ndim == 2 and x_arr.shape[1] == n else ""
        raise InputError(f"x: expected shape ({n},) or ({n}, k) to match y, got {x_arr.shape}{hint}")
    bad_rows = ~np.isfinite(x_arr.reshape(n, -1)).all(axis=1)
    if bad_rows.any():
        raise InputError(f"x: contains NaN or inf (first at row {int(np.argmax(bad_rows))})")
    if not np.all(np.isfinite(y_arr)):
        raise InputError(f"y: contains NaN or inf (first at index {int(np.argmax(~np.isfinite(y_arr)))})")
    if sigma is None:
        sigma_arr = np.ones(n)
    else:
        try:
            sigma_arr = np.asarray(sigma, dtype=float)
        except (TypeError, ValueError):
            raise InputError("sigma: expected a number or an array of numbers") from None
        if sigma_arr.ndim == 0:
            sigma_arr = np.full(n, float(sigma_arr))
        if sigma_arr.shape != (n,):
            raise InputError(f"sigma: expected a scalar or shape ({n},), got {sigma_arr.shape}")
        good = np.isfinite(sigma_arr) & (sigma_arr > 0.0)
        if not good.all():
            raise InputError(f"sigma: must be finite and > 0 (first bad at index {int(np.argmax(~good))})")
    return x_arr, y_arr, sigma_arr
