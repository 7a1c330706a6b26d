"""`fcopt fit`: motor, leakage and turbine-meter coefficients from rig logs."""

from __future__ import annotations

import time
from enum import Enum
from pathlib import Path
from typing import Annotated, Optional

import typer

from fcopt.commands._common import (JsonOpt, OutOpt, ParamsOpt, QuietOpt, SetOpt, Stages, claim_folder, console,
                                    err_console, figures_table, handle_errors, load, print_json, result_line,
                                    warn)
from fcopt.errors import InputError, VerificationError
from fcopt.keyvalue import parse_key_values


class FitKind(str, Enum):
    """What to fit."""

    motor = "motor"
    leakage = "leakage"
    turbine = "turbine"
    dynamic = "dynamic"


class LeakLaw(str, Enum):
    """Leakage law against dp."""

    sqrt_law = "sqrt-law"
    annular_gap = "annular-gap"


class ValveMode(str, Enum):
    """How a dynamic fit switches the check valve."""

    logged = "logged"
    smooth = "smooth"


class Loss(str, Enum):
    """Loss of the steady-state fits."""

    linear = "linear"
    soft_l1 = "soft_l1"
    huber = "huber"
    cauchy = "cauchy"


def _f_scale(items: list[str] | None):
    """``--f-scale 2.5`` for every law, ``--f-scale force_n=2.5`` for one output column."""
    scales = parse_key_values(items, option="--f-scale", number=True, default_key="",
                              expected="a residual scale in the unit of the law's output, or COLUMN=SCALE")
    if not scales:
        return None
    if "" in scales and len(scales) > 1:
        raise InputError("--f-scale: give one scale for every law or COLUMN=SCALE values, not both")
    return scales[""] if "" in scales else scales


@handle_errors
def fit(
    kind: Annotated[FitKind, typer.Argument(help="motor (eq. 16 + V/f), leakage (eq. 4/5, annular gap), turbine "
                                            "(eq. 17/18) or dynamic (run logs through the plant model)",
                                            show_default=False)],
    logs: Annotated[list[Path], typer.Argument(help="Log CSV files (formats: docs/logs.md)", show_default=False)],
    problem: Annotated[Optional[Path], typer.Option("--problem", help="Problem file: start values, held values, "
                                                    "gas and geometry (required for dynamic fits)")] = None,
    out: OutOpt = None,
    set_: SetOpt = None,
    params: ParamsOpt = None,
    fix: Annotated[Optional[list[str]], typer.Option("--fix", help="Hold a parameter (problem key) at its problem "
                                                     "value (repeatable)")] = None,
    free: Annotated[Optional[list[str]], typer.Option("--free", help="Fit a parameter that is held by default; "
                                                      "dynamic: add a plant parameter (repeatable)")] = None,
    start: Annotated[Optional[list[str]], typer.Option("--start", help="Start value KEY=VALUE (repeatable)")] = None,
    law: Annotated[Optional[LeakLaw], typer.Option("--law", help="Leakage law against dp (default: the problem's "
                                                   "\\[leakage] model)")] = None,
    max_flow: Annotated[Optional[float], typer.Option("--meter-max-flow-m3-per-h", help="Turbine: maximum flow "
                                                      "v_max of the meter in eq. 18 (default: the problem's "
                                                      "\\[turbine] max_flow_m3_per_h, else 400)")] = None,
    sigma: Annotated[Optional[list[str]], typer.Option("--sigma", help="Dynamic: standard deviation of a channel, "
                                                       "e.g. dp_pa=1.0 (default: estimated from the residuals)")]
    = None,
    estimate_start: Annotated[bool, typer.Option("--estimate-start-position", help="Dynamic: fit each run's start "
                                                 "position")] = False,
    valve: Annotated[ValveMode, typer.Option("--valve", help="Dynamic: valve switching at fitted times (logged) "
                                             "or the optimiser's smooth valve (smooth)")] = ValveMode.logged,
    t_max: Annotated[Optional[float], typer.Option("--t-max-s", help="Dynamic: fit samples up to this time only")]
    = None,
    loss: Annotated[Loss, typer.Option("--loss", help="Steady-state fits: least squares (linear) or a robust loss "
                                       "that downweights outliers")] = Loss.linear,
    f_scale: Annotated[Optional[list[str]], typer.Option("--f-scale", help="Residual scale of a robust loss in the "
                                                         "unit of the law's output, or COLUMN=SCALE (repeatable); "
                                                         "default: 95 %-efficiency multiple of the noise level "
                                                         "estimated from the residuals")] = None,
    force: Annotated[bool, typer.Option("--force", help="Write fitted.toml even when a fitted value sits on a "
                                        "bound the data push it against or is not determined (relative standard "
                                        "error > 100 %)")] = False,
    quiet: QuietOpt = False,
    json_: JsonOpt = False,
):
    """Fit motor, leakage, turbine-meter or plant coefficients to rig logs.

    Writes fit.json (parameters with standard errors, full summaries, provenance), a
    fitted.toml fragment for --params, report.txt and plots.
    """
    from fcopt.fit.export import fitted_parameters, write_fit_folder
    from fcopt.fit.lawfit import check_fit, fit_laws, fragment_refusals
    from fcopt.fit.logs import read_logs
    from fcopt.plots_fit import save_fit_plots

    t0 = time.perf_counter()
    if problem is None and (set_ or params):
        raise InputError("--set/--params: need --problem to apply them to")
    prob = load(problem, set_, params) if problem is not None else None
    kind_name = kind.value
    log_kind = "run" if kind is FitKind.dynamic else kind_name
    runs = read_logs(logs, log_kind)
    starts = parse_key_values(start, option="--start", number=True)
    folder = claim_folder(out, f"fit-{kind_name}", prob, name=None if prob is not None else Path(logs[0]).stem,
                          identity=tuple(log.sha256 for log in runs))
    with folder, Stages("fit", quiet) as stages:
        stages.stage(f"fitting {kind_name} ...")
        if kind is FitKind.dynamic:
            from fcopt.fit.dynamic import DEFAULT_PARAMETERS, DynamicOptions, fit_dynamic

            if prob is None:
                raise InputError("fit dynamic: needs --problem (the plant model is built from it)")
            names = [n for n in DEFAULT_PARAMETERS if n not in (fix or ())]
            for n in fix or ():
                if n not in DEFAULT_PARAMETERS:
                    raise InputError(f"--fix {n!r}: not fitted by default; fitted by default: "
                                     f"{', '.join(DEFAULT_PARAMETERS)}")
            names += [n for n in free or () if n not in names]
            if loss is not Loss.linear or f_scale:
                raise InputError("--loss, --f-scale: options of the steady-state fits (motor, leakage, turbine)")
            options = DynamicOptions(sigma=parse_key_values(sigma, option="--sigma", number=True) or None,
                                     valve=valve.value,
                                     estimate_start_position=estimate_start, t_max_s=t_max)
            fits = (fit_dynamic(prob, runs, names, options=options, start=starts or None),)
        else:
            if sigma or estimate_start or t_max is not None:
                raise InputError("--sigma, --estimate-start-position, --t-max-s: options of `fcopt fit dynamic`")
            fits = fit_laws(kind_name, runs, prob, fix=fix or (), free=free or (),
                            leakage_law=law.value if law is not None else None,
                            options={} if max_flow is None else {"max_flow_m3_per_h": max_flow},
                            start=starts or None, loss=loss.value, f_scale=_f_scale(f_scale))
        for f in fits:
            check_fit(f)
        wall = time.perf_counter() - t0
        refusals = [r for f in fits for r in fragment_refusals(f)]
        stages.stage("writing results")
        write_fit_folder(folder.path, fits, kind=kind_name, problem=prob, wall_time_s=wall,
                         plots=lambda tmp: save_fit_plots(fits, tmp), force=force)
    keys = fitted_parameters(fits)
    if json_:
        print_json(folder.path, "fit.json")
    elif not quiet:
        for f in fits:
            console.print(f.report(), highlight=False, markup=False)
        rows = [(k, f"{p.value:.6g} ± {p.stderr:.2g} {p.unit}") for k, p in keys.items()]
        rows += [(p.name, f"{p.value:.6g} ± {p.stderr:.2g} {p.unit} (no problem key)") for f in fits for p in f.extra]
        console.print(figures_table(f"fcopt fit {kind_name}: {', '.join(f.name for f in fits)}", rows))
    if not quiet:
        for log in runs:
            for note in log.notes:
                err_console.print(f"note: {log.path}: {note}", highlight=False, markup=False, soft_wrap=True)
    for f in fits:
        for warning in getattr(f, "warnings", ()):
            warn(str(warning))
    if refusals and force:
        for reason in refusals:
            warn(f"fitted.toml written with --force despite: {reason}")
    if refusals and not force:
        more = f" (and {len(refusals) - 1} more, see fit.json)" if len(refusals) > 1 else ""
        outliers = any(getattr(f, "warnings", ()) for f in fits)
        hint = ("check the outlier rows named above or refit with --loss soft_l1; " if outliers else "")
        raise VerificationError(f"fitted.toml not written: {refusals[0]}{more}; {hint}fit.json, report.txt and the "
                                f"plots are in {folder.path}; --force writes it anyway")
    if not json_:
        result_line(f"fitted={len(keys)} wall_s={wall:.2f} results={folder.path}")


def register(app: typer.Typer) -> None:
    """Add the command to the app."""
    app.command()(fit)
