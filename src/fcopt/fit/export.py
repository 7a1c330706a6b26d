"""Fit results out: ``fit.json`` (figures, full summaries, provenance) and ``fitted.toml``.

``fitted.toml`` is a problem-file fragment holding the fitted problem keys only; any command
merges it with ``--params fitted.toml``. It is checked against the problem schema before it is
written (a fitted value outside a key's allowed range is a :class:`VerificationError`, exit
code 3), and quantities without a problem key (turbine coefficients of eq. 18, motor
products without a current log, valve switching times) are listed as comments.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Callable, Sequence
from pathlib import Path

from fcopt.errors import InputError, ProblemFileError, VerificationError
from fcopt.fit.laws import FittedParameter
from fcopt.problem import Problem, with_values
from fcopt.results import provenance, write_json, write_result_folder


def fitted_parameters(fits: Sequence) -> dict[str, FittedParameter]:
    """Problem keys fitted by any of ``fits`` (a key fitted twice is an error)."""
    out: dict[str, FittedParameter] = {}
    for fit in fits:
        for p in fit.parameters:
            if p.name in out:
                raise InputError(f"{p.name}: fitted by both {out[p.name].source} and {p.source}; fit them from "
                                 f"separate logs")
            out[p.name] = p
    return out


def derived_parameters(fits: Sequence) -> dict[str, FittedParameter]:
    """Fitted or derived quantities without a problem key."""
    return {p.name: p for fit in fits for p in fit.extra}


def fit_summary(fits: Sequence, *, kind: str, problem: Problem | None, wall_time_s: float | None = None) -> dict:
    """The content of ``fit.json``.

    ``parameters`` maps problem keys to ``{value, stderr, ci95, unit, ...}``; ``derived``
    holds the quantities without problem keys; ``fits`` the full summary of each fit.
    """
    logs = []
    seen = set()
    for fit in fits:
        for log in fit.logs:
            if str(log.path) not in seen:
                seen.add(str(log.path))
                logs.append(log.describe())
    held: dict[str, float] = {}
    for fit in fits:
        held.update(fit.held)
    solver = {"least_squares": "trf(x_scale='jac') + Gauss-Newton polish (fcopt.fit.core)"}
    if kind == "dynamic":
        o = fits[0].options
        solver.update({"integrator": "cvodes (SUNDIALS, BDF, through CasADi), single shooting with forward "
                                     "sensitivities", "rtol": o.rtol, "atol_scaled": o.atol,
                       "sensitivity_rtol": o.sensitivity_rtol, "sensitivity_atol": o.sensitivity_atol,
                       "max_order": o.max_order, "valve": o.valve})
    discretisation = None
    if kind == "dynamic" and problem is not None:
        discretisation = {"cells_per_volume": problem.grid.cells_per_volume, "cells_pipe": problem.grid.cells_pipe}
    return {
        "command": "fit",
        "kind": kind,
        "problem": problem.name if problem is not None else None,
        "logs": logs,
        "parameters": {k: p.to_dict() for k, p in fitted_parameters(fits).items()},
        "derived": {k: p.to_dict() for k, p in derived_parameters(fits).items()},
        "held": held,
        "notes": [n for fit in fits for n in fit.notes],
        "fits": [fit.summary() for fit in fits],
        "provenance": provenance(problem, solver=solver, discretisation=discretisation, wall_time_s=wall_time_s),
    }


def _toml_value(value: float) -> str:
    if not math.isfinite(value):
        raise VerificationError(f"fitted value {value!r} is not finite; nothing to write")
    return repr(float(value))


def fitted_toml(fits: Sequence, *, kind: str, problem: Problem | None) -> str:
    """The ``fitted.toml`` fragment: fitted problem keys with their errors as comments."""
    params = fitted_parameters(fits)
    lines = [f"# fcopt fit {kind}: coefficients fitted from " + ", ".join(
        sorted({str(log.path) for fit in fits for log in fit.logs}))]
    if problem is not None:
        lines.append(f"# problem: {problem.source} (sha256 {problem.sha256[:16]}...)")
    lines.append("# merge into any command with: --params fitted.toml   (value  # +- standard error)")
    for fit in fits:
        for key, value in fit.held.items():
            lines.append(f"# held by {fit.name}: {key} = {value:.8g}")
    sections: dict[str, list[str]] = {}
    for key, p in params.items():
        section, name = key.split(".")
        err = f"+- {p.stderr:.3g}" if math.isfinite(p.stderr) else "+- n/a"
        unit = "" if p.unit == "-" else f" {p.unit}"
        sections.setdefault(section, []).append(f"{name} = {_toml_value(p.value)}  # {err}{unit} ({p.source})")
    for section, entries in sections.items():
        lines += ["", f"[{section}]"] + entries
    derived = derived_parameters(fits)
    if derived:
        lines += ["", "# fitted quantities without a problem-file key (see fit.json):"]
        for key, p in derived.items():
            unit = "" if p.unit == "-" else f" {p.unit}"
            lines.append(f"# {key} = {p.value:.10g} +- {p.stderr:.3g}{unit}")
    return "\n".join(lines) + "\n"


def check_fragment(text: str, problem: Problem | None, origin: str = "fitted.toml") -> None:
    """Parse a fragment and, with a problem, validate it against the schema and cross-checks."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:  # pragma: no cover - we write it ourselves
        raise VerificationError(f"{origin}: not valid TOML ({exc})") from None
    if problem is None:
        return
    flat = {f"{s}.{k}": v for s, table in raw.items() for k, v in table.items()}
    try:
        with_values(problem, flat, origin=origin)
    except ProblemFileError as exc:
        raise VerificationError(f"fitted values do not form a valid problem: {exc}") from None


def write_fit_folder(out_dir: str | Path, fits: Sequence, *, kind: str, problem: Problem | None,
                     wall_time_s: float | None = None, plots: Callable[[Path], object] | None = None) -> Path:
    """Write ``fit.json``, ``fitted.toml`` and (through ``plots(folder)``) the figures.

    The folder is written completely or not at all (:func:`fcopt.results.write_result_folder`).
    """
    fits = tuple(fits)
    summary = fit_summary(fits, kind=kind, problem=problem, wall_time_s=wall_time_s)
    toml_text = fitted_toml(fits, kind=kind, problem=problem)
    check_fragment(toml_text, problem)

    def writer(tmp: Path) -> None:
        write_json(tmp / "fit.json", summary)
        (tmp / "fitted.toml").write_text(toml_text, encoding="utf-8")
        (tmp / "report.txt").write_text("\n\n".join(fit.report() for fit in fits) + "\n", encoding="utf-8")
        if plots is not None:
            plots(tmp)

    return write_result_folder(Path(out_dir), writer)
