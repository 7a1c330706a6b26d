"""Fit results out: ``fit.json`` (figures, full summaries, provenance) and ``fitted.toml``.

``fitted.toml`` is a problem-file fragment that any command merges with ``--params
fitted.toml``. It is complete: the fitted problem keys, and the keys the fit held that the
fitted values depend on (the turbine's ``coeff_b`` normalises eq. 18, the motor's alpha
turns alpha·c into c), each marked as held, so that merging it into a problem with other
values reproduces the fitted laws. It is checked against the problem schema before it is
written (a fitted value outside a key's allowed range is a :class:`VerificationError`, exit
code 3). It is not written when :func:`fcopt.fit.lawfit.fragment_refusals` finds a value on a
bound the data push it against or a strictly positive quantity with a relative standard
error above 100 %, unless forced; ``fit.json``, ``report.txt`` and the plots are written
either way. Quantities without a problem key (motor products without a current log, valve
switching times) are listed as comments.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

from fcopt.errors import InputError, ProblemFileError, VerificationError
from fcopt.fit.lawfit import fragment_refusals
from fcopt.fit.parameters import FittedParameter, is_problem_key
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


def held_parameters(fits: Sequence) -> dict[str, tuple[float, str]]:
    """Problem keys held by a fit: key -> (value, the fit that held it).

    A key fitted by one fit and held by another (at a different value) is an error: the
    fragment could not reproduce both fits.
    """
    fitted = fitted_parameters(fits)
    out: dict[str, tuple[float, str]] = {}
    for fit in fits:
        for key, value in fit.held.items():
            if not is_problem_key(key):
                continue
            if key in fitted:
                if fitted[key].value != value:
                    raise InputError(f"{key}: held by {fit.name} at {value:.8g} but fitted by {fitted[key].source} "
                                     f"({fitted[key].value:.8g}); fit them from separate logs")
                continue
            if key in out and out[key][0] != value:
                raise InputError(f"{key}: held at {out[key][0]:.8g} by {out[key][1]} and at {value:.8g} by "
                                 f"{fit.name}")
            out.setdefault(key, (float(value), fit.name))
    return out


def fit_summary(fits: Sequence, *, kind: str, problem: Problem | None, wall_time_s: float | None = None,
                fragment: Mapping[str, object] | None = None) -> dict:
    """The content of ``fit.json``.

    ``parameters`` maps problem keys to ``{value, stderr, ci95, unit, ...}``; ``derived``
    holds the quantities without problem keys; ``fits`` the full summary of each fit;
    ``fitted_toml`` whether the fragment was written, what speaks against it and whether
    it was forced.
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
    solver = {"least_squares": "trf(x_scale='jac') + Gauss-Newton polish (fcopt.fit.core)",
              "loss": sorted({fit.result.loss for fit in fits})}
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
        "warnings": [w for fit in fits for w in getattr(fit, "warnings", ())],
        "fitted_toml": dict(fragment) if fragment is not None else None,
        "fits": [fit.summary() for fit in fits],
        "provenance": provenance(problem, solver=solver, discretisation=discretisation, wall_time_s=wall_time_s),
    }


def _toml_value(value: float) -> str:
    if not math.isfinite(value):
        raise VerificationError(f"fitted value {value!r} is not finite; nothing to write")
    return repr(float(value))


def fitted_toml(fits: Sequence, *, kind: str, problem: Problem | None, forced: Sequence[str] = ()) -> str:
    """The ``fitted.toml`` fragment: fitted and held problem keys, errors as comments.

    ``forced`` lists the reasons against writing it that ``--force`` overrode; they are
    recorded at the top.
    """
    params = fitted_parameters(fits)
    held = held_parameters(fits)
    lines = [f"# fcopt fit {kind}: coefficients fitted from " + ", ".join(
        sorted({str(log.path) for fit in fits for log in fit.logs}))]
    if problem is not None:
        lines.append(f"# problem: {problem.source} (sha256 {problem.sha256[:16]}...)")
    lines.append("# merge into any command with: --params fitted.toml   (value  # +- standard error)")
    lines.append("# keys marked 'held' were not fitted: the fitted values hold together with them")
    for reason in forced:
        lines.append(f"# WRITTEN WITH --force despite: {reason}")
    for fit in fits:
        for key, value in fit.held.items():
            if not is_problem_key(key):
                lines.append(f"# held by {fit.name}: {key} = {value:.8g}")
    sections: dict[str, list[str]] = {}
    for key, p in params.items():
        section, name = key.split(".")
        err = f"+- {p.stderr:.3g}" if math.isfinite(p.stderr) else "+- n/a"
        unit = "" if p.unit == "-" else f" {p.unit}"
        sections.setdefault(section, []).append(f"{name} = {_toml_value(p.value)}  # {err}{unit} ({p.source})")
    for key, (value, source) in held.items():
        section, name = key.split(".")
        sections.setdefault(section, []).append(f"{name} = {_toml_value(value)}  # held by {source}, not fitted")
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
                     wall_time_s: float | None = None, plots: Callable[[Path], object] | None = None,
                     force: bool = False) -> Path:
    """Write ``fit.json``, ``fitted.toml``, ``report.txt`` and (through ``plots(folder)``) the figures.

    ``fitted.toml`` is left out when :func:`fcopt.fit.lawfit.fragment_refusals` finds reasons
    against it, unless ``force``; the rest is written either way, so that the report and the
    plots show what went wrong. The folder is written completely or not at all
    (:func:`fcopt.results.write_result_folder`).
    """
    fits = tuple(fits)
    refusals = tuple(r for fit in fits for r in fragment_refusals(fit))
    write_fragment = not refusals or force
    toml_text = fitted_toml(fits, kind=kind, problem=problem, forced=refusals if force else ())
    check_fragment(toml_text, problem)
    fragment = {"written": write_fragment, "refused_because": list(refusals), "forced": bool(force and refusals)}
    summary = fit_summary(fits, kind=kind, problem=problem, wall_time_s=wall_time_s, fragment=fragment)

    def writer(tmp: Path) -> None:
        write_json(tmp / "fit.json", summary)
        if write_fragment:
            (tmp / "fitted.toml").write_text(toml_text, encoding="utf-8")
        (tmp / "report.txt").write_text("\n\n".join(fit.report() for fit in fits) + "\n", encoding="utf-8")
        if plots is not None:
            plots(tmp)

    return write_result_folder(Path(out_dir), writer)
