"""Fitted parameters named by problem keys: their schema bounds and units, and the propagation
of a fit's covariance to derived problem keys."""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import casadi as ca
import numpy as np
import scipy.stats

from fcopt.fit.core import FitResult
from fcopt.problem import Problem


INF = float("inf")


def schema_field(key: str) -> dataclasses.Field:
    """The problem-schema declaration (unit, range, meaning) of ``section.key``."""
    section, name = key.split(".")
    cls = typing.get_type_hints(Problem)[section]
    return {f.name: f for f in dataclasses.fields(cls)}[name]


def schema_bounds(key: str) -> tuple[float, float]:
    """Allowed range of a problem key (the fit's bounds, so fitted values load again)."""
    meta = schema_field(key).metadata
    lo = -INF if meta["minimum"] is None else float(meta["minimum"])
    hi = INF if meta["maximum"] is None else float(meta["maximum"])
    return lo, hi


def schema_unit(key: str) -> str:
    """Unit of a problem key."""
    return schema_field(key).metadata["unit"]


def is_problem_key(name: str) -> bool:
    """True if ``name`` (``section.key``) is a key of the problem schema."""
    try:
        schema_field(name)
    except (KeyError, ValueError):
        return False
    return True


def excludes_zero(key: str) -> bool:
    """True if the schema's range of ``key`` excludes zero (a strictly positive quantity)."""
    meta = schema_field(key).metadata
    lo, hi = meta["minimum"], meta["maximum"]
    if lo is not None and (lo > 0.0 or (lo == 0.0 and meta["exclusive_minimum"])):
        return True
    return hi is not None and hi < 0.0


@dataclass(frozen=True)
class FittedParameter:
    """A fitted (or derived) quantity with its uncertainty.

    Attributes
    ----------
    name : problem-file key (``motor.sync_velocity_m_per_s_v``) or, for quantities without
        one, a dotted name (``turbine.coeff_a``, ``motor.alpha_times_current_per_volt``).
    value, stderr : estimate and standard error (nan when unavailable).
    ci95 : 95 % interval (Student's t with the fit's degrees of freedom).
    unit, description : for reports.
    in_problem : True if ``name`` is a problem-file key (goes into ``fitted.toml``).
    source : the law or fit that produced it.
    """

    name: str
    value: float
    stderr: float
    ci95: tuple[float, float]
    unit: str
    description: str
    in_problem: bool
    source: str

    @property
    def relative_stderr(self) -> float:
        """stderr / |value| (nan for a zero value)."""
        return self.stderr / abs(self.value) if self.value != 0 else float("nan")

    def to_dict(self) -> dict:
        """JSON-safe form (``fit.json``)."""
        return {"value": self.value, "stderr": self.stderr, "ci95": list(self.ci95), "unit": self.unit,
                "description": self.description, "in_problem": self.in_problem, "source": self.source}


def t_quantile(result: FitResult) -> float:
    """The factor of the 95 % intervals of ``result`` (as the core computes them)."""
    if result.absolute_sigma or result.nfree <= 0:
        return float(scipy.stats.norm.ppf(0.975))
    return float(scipy.stats.t.ppf(0.975, result.nfree))


def propagate(result: FitResult, exprs: Mapping[str, Callable[[Mapping], object]],
              meta: Mapping[str, tuple[str, str, bool]], source: str) -> tuple[FittedParameter, ...]:
    """Quantities derived from fitted values, with standard errors by the delta method.

    Parameters
    ----------
    result : the fit.
    exprs : name -> function of a mapping (parameter name -> CasADi symbol) returning the
        quantity (e.g. ``lambda p: p["k"] / 89.0``).
    meta : name -> (unit, description, in_problem).
    source : recorded in each result.
    """
    names = result.names
    syms = {n: ca.SX.sym(n.replace(".", "_")) for n in names}
    vec = ca.vertcat(*[syms[n] for n in names])
    free = [names.index(n) for n in result.var_names]
    values = np.array([result.values[n] for n in names])
    q = t_quantile(result)
    out = []
    for name, fn in exprs.items():
        expr = ca.SX(fn(types.MappingProxyType(syms)))
        f = ca.Function("derived", [vec], [expr, ca.jacobian(expr, vec)])
        val, jac = f(values)
        val = float(val)
        if result.covar is None:
            err = float("nan")
        else:
            g = np.array(jac).ravel()[free]
            err = float(math.sqrt(max(float(g @ result.covar @ g), 0.0)))
        ci = (val - q * err, val + q * err) if math.isfinite(err) else (float("nan"), float("nan"))
        unit, desc, in_problem = meta[name]
        out.append(FittedParameter(name, val, err, ci, unit, desc, in_problem, source))
    return tuple(out)
