"""`fcopt calibrate`: the simulated calibration of the turbine meter, with its uncertainty budget."""

from __future__ import annotations

from enum import Enum
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.table import Table

from fcopt.commands._common import (JsonOpt, OutOpt, ParamsOpt, ProblemArg, QuietOpt, SetOpt, Stages, claim_folder,
                                    console, figures_table, handle_errors, load, print_json, result_line)
from fcopt.errors import InputError


class Leakage(str, Enum):
    """Leakage corrections."""

    dp = "dp"
    sensor = "sensor"
    none = "none"


def _e6(value: float) -> str:
    return f"{value * 1e6:+.1f}e-6"


def _single_report(result, prob, quiet: bool) -> None:
    if quiet:
        return
    c = result.comparison
    mc = result.monte_carlo
    r = result.evaluation.readings
    rows = [
        ("f (eq. 2)", f"{result.f:+.6f}  ± {result.U_f_95:.6f} (U, {'k = 2' if c.use == 'GUM' else '95 % MC'})"),
        ("f_true (meter curve)", f"{result.f_true:+.6f} at {result.truth.meter_flow_m3_per_h:.3f} m³/h, "
                                 f"{result.truth.meter_density_kg_per_m3:.4g} kg/m³"),
        ("bias = f - f_true", f"{_e6(result.bias)}  ({result.bias / result.u_f:+.2f} u)  exact instruments: "
                              f"{_e6(result.procedure_bias)}"),
        ("  of which", f"rotor dynamics {_e6(result.bias_parts['meter_dynamics'])}, pulse timing "
                       f"{_e6(result.bias_parts['pulse_timing'])}, prover side "
                       f"{_e6(result.bias_parts['prover_reduction'])}"),
        *([("  prover side", ", ".join(f"{k.replace('_', ' ')} {_e6(v)}" for k, v in
                                         result.bias_parts["prover_reduction_parts"].items()))]
          if "prover_reduction_parts" in result.bias_parts else []),
        ("u(f)", f"GUM {result.gum.u_f * 1e6:.1f}e-6 (random {result.gum.u_random * 1e6:.1f}e-6), Monte Carlo "
                 f"{mc.u_f * 1e6:.1f}e-6 from {mc.draws} draws, 95 % [{mc.interval_95[0]:+.6f}, "
                 f"{mc.interval_95[1]:+.6f}]"),
        ("GUM vs Monte Carlo", "agree within 10 %: use the GUM" if c.agree else c.reason),
        ("measuring time", f"{result.measuring_time_s:.3f} s, {r.pulse_intervals} pulse intervals "
                           f"(K = {result.meter.pulses_per_m3:g} /m³)"),
        ("corrections", result.corrections.describe()),
        ("rotor", f"time constant {result.truth.rotor_time_constant_s:.3f} s at the run's mass flow"),
        ("record", f"mass balance closes to {result.truth.mass_balance_residual:.1e}"),
    ]
    if result.repeatability is not None:
        rep = result.repeatability
        rows.append(("repeatability", f"{rep.runs} runs: s(f) = {rep.std * 1e6:.1f}e-6 against u_random "
                                      f"{rep.predicted * 1e6:.1f}e-6 (ratio {rep.ratio:.2f}, 95 % band "
                                      f"{rep.ratio_interval_95[0]:.2f}..{rep.ratio_interval_95[1]:.2f}"
                                      f"{'' if rep.consistent else ': OUTSIDE'}); no rig variation"))
    console.print(figures_table(f"fcopt calibrate {prob.name} ({result.label})", rows))
    table = Table(title="uncertainty budget, largest first (all rows in budget.csv)", title_justify="left")
    for col, just in (("quantity", "left"), ("u", "right"), ("sensitivity", "right"), ("contribution", "right"),
                      ("share", "right"), ("kind", "left")):
        table.add_column(col, justify=just)
    for row in result.gum.rows[:10]:
        unit = "" if row.unit == "-" else f" {row.unit}"
        table.add_row(row.quantity, f"{row.u:.3g}{unit}", f"{row.sensitivity:.3g}", f"{row.contribution:.2e}",
                      f"{100 * row.share:.1f} %", "sys" if row.kind == "systematic" else "rand")
    console.print(table)


def _comparison_table(prob, rows) -> Table:
    table = Table(title=f"fcopt calibrate {prob.name}: profiles compared by the calibration they give",
                  title_justify="left")
    for col, just in (("profile", "left"), ("time / s", "right"), ("pulses", "right"), ("bias / 1e-6", "right"),
                      ("u(f) / 1e-6", "right"), ("bias / u", "right"), ("largest contributions / 1e-6", "left")):
        table.add_column(col, justify=just)
    for row in rows:
        res = row.result
        if res is None:
            table.add_row(row.name, "-", "-", "-", "-", "-", f"not available: {row.error}")
            continue
        top = "\n".join(f"{r.quantity} {r.contribution * 1e6:.0f}" for r in res.gum.largest(3))
        table.add_row(row.name, f"{res.measuring_time_s:.3f}", str(res.evaluation.readings.pulse_intervals),
                      f"{res.bias * 1e6:+.0f}", f"{res.u_f * 1e6:.0f}", f"{res.bias / res.u_f:+.2f}", top)
    return table


def _folder_names(rows) -> list[str]:
    """One sub-folder name per profile, unique (a repeated name gets -2, -3, ...)."""
    names, seen = [], {}
    for row in rows:
        seen[row.name] = seen.get(row.name, 0) + 1
        names.append(row.name if seen[row.name] == 1 else f"{row.name}-{seen[row.name]}")
    return names


def _comparison_summary(prob, rows) -> dict:
    from fcopt.results import provenance

    out = []
    for row, folder_name in zip(rows, _folder_names(rows), strict=True):
        res = row.result
        if res is None:
            out.append({"profile": row.name, "error": str(row.error)})
            continue
        out.append({"profile": row.name, "note": res.extra.get("profile_note", ""),
                    "measuring_time_s": res.measuring_time_s, "pulses": res.evaluation.readings.pulse_intervals,
                    "f": res.f, "f_true": res.f_true, "bias": res.bias, "procedure_bias": res.procedure_bias,
                    "u_f": res.u_f, "U_f_95": res.U_f_95, "uncertainty_method": res.comparison.use,
                    "largest_contributions": [{"quantity": r.quantity, "contribution": r.contribution}
                                              for r in res.gum.largest(3)],
                    "bias_parts": res.bias_parts, "folder": folder_name})
    return {"command": "calibrate --compare", "problem": prob.name, "profiles": out, "provenance": provenance(prob)}


def _write_comparison_csv(path: Path, rows) -> None:
    import csv

    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["profile", "measuring_time_s", "pulses", "f", "f_true", "bias", "procedure_bias", "u_f", "U_f_95",
                    "contribution_1", "contribution_2", "contribution_3", "error"])
        for row in rows:
            res = row.result
            if res is None:
                w.writerow([row.name] + [""] * 11 + [str(row.error)])
                continue
            top = [f"{r.quantity}={r.contribution!r}" for r in res.gum.largest(3)]
            top += [""] * (3 - len(top))
            w.writerow([row.name, repr(res.measuring_time_s), res.evaluation.readings.pulse_intervals, repr(res.f),
                        repr(res.f_true), repr(res.bias), repr(res.procedure_bias), repr(res.u_f), repr(res.U_f_95),
                        *top, ""])


@handle_errors
def calibrate(
    problem: ProblemArg,
    out: OutOpt = None,
    constant_voltage: Annotated[Optional[float], typer.Option("--constant-voltage", help="Calibrate with a constant "
                                                              "control voltage in V")] = None,
    voltage: Annotated[Optional[Path], typer.Option("--voltage", help="Calibrate with a voltage profile CSV "
                                                    "(t_s,u_v or s_m,u_v)")] = None,
    optimal: Annotated[bool, typer.Option("--optimal", help="Calibrate with the verified optimal profile of `fcopt "
                                          "optimize`, replayed by piston position")] = False,
    compare: Annotated[Optional[str], typer.Option("--compare", help="Comma-separated profiles to compare: baseline, "
                                                   "best-constant, optimal, optimal-uncertainty (fcopt optimize "
                                                   "--objective uncertainty) and/or voltage-profile CSVs")] = None,
    repeat: Annotated[int, typer.Option("--repeat", min=0, help="Also run N calibrations with independent sensor "
                                        "noise and rotor phase; compare their spread with the budget")] = 0,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the noise, the rotor phase and the Monte Carlo "
                                      "draws")] = 0,
    leakage: Annotated[Leakage, typer.Option("--leakage", help="Leakage correction: dp (eq. 4), sensor (eq. 5) or "
                                             "none")] = Leakage.dp,
    no_pulse_timing: Annotated[bool, typer.Option("--no-pulse-timing", help="Count pulses in the window instead of "
                                                  "eq. 3")] = False,
    no_density: Annotated[bool, typer.Option("--no-density", help="No conversion between the cylinder's and the "
                                             "meter's conditions")] = False,
    no_stored_mass: Annotated[bool, typer.Option("--no-stored-mass", help="Ignore the change of the gas stored "
                                                 "between meter and piston")] = False,
    mc_max_draws: Annotated[int, typer.Option("--mc-max-draws", min=10000, help="Largest number of Monte Carlo draws "
                                              "of the adaptive procedure (JCGM 101 §7.9)")] = 200000,
    set_: SetOpt = None,
    params: ParamsOpt = None,
    quiet: QuietOpt = False,
    json_: JsonOpt = False,
):
    """Simulate a calibration of the turbine meter: f (eq. 2), its bias and its uncertainty (GUM, Monte Carlo)."""
    from fcopt.calibration import (Corrections, Instruments, ProfileSource, calibrate_problem, compare_profiles,
                                   comparison_markdown, fitted_standard_errors)
    from fcopt.plots_calibration import save_calibration_plots, save_comparison_plot
    from fcopt.results import write_json
    from fcopt.simulate import ConstantVoltage, read_voltage_profile
    from fcopt.calibration.profiles import Profile

    chosen = [name for name, given in (("--constant-voltage", constant_voltage is not None),
                                       ("--voltage", voltage is not None), ("--optimal", optimal),
                                       ("--compare", compare is not None)) if given]
    if len(chosen) > 1:
        raise InputError(f"{' and '.join(chosen)}: give one of them, not several")
    if repeat == 1:
        raise InputError("--repeat 1: expected 0 (no repeats) or at least 2 runs")
    if compare is not None and repeat:
        raise InputError("--repeat with --compare: repeat one profile at a time")
    prob = load(problem, set_, params)
    instruments = Instruments.from_problem(prob, fitted_standard_errors(params or ()))
    corrections = Corrections(pulse_timing=not no_pulse_timing, leakage=leakage.value, density=not no_density,
                              stored_mass=not no_stored_mass)
    inv = prob.inverter
    if voltage is not None:
        profile = Profile(voltage.name, read_voltage_profile(voltage, min_voltage_v=inv.min_voltage_v,
                                                             max_voltage_v=inv.max_voltage_v), f"from {voltage}")
    elif constant_voltage is not None:
        if not inv.min_voltage_v <= constant_voltage <= inv.max_voltage_v:
            raise InputError(f"--constant-voltage {constant_voltage:g}: expected a voltage within the inverter range "
                             f"[{inv.min_voltage_v:g}, {inv.max_voltage_v:g}] V")
        profile = Profile(f"constant-{constant_voltage:g}V", ConstantVoltage(constant_voltage),
                          f"constant {constant_voltage:g} V")
    else:
        profile = None

    with claim_folder(out, "calibrate", prob) as folder, Stages("calibrate", quiet) as stages:
        if compare is not None:
            names = [n.strip() for n in compare.split(",") if n.strip()]
            rows = compare_profiles(prob, names, instruments=instruments, corrections=corrections, seed=seed,
                                    mc_max_draws=mc_max_draws, progress=stages.stage)
            stages.stage("writing results")

            def write_all(tmp: Path):
                write_json(tmp / "comparison.json", _comparison_summary(prob, rows))
                _write_comparison_csv(tmp / "comparison.csv", rows)
                (tmp / "comparison.md").write_text(comparison_markdown(prob, rows), encoding="utf-8")
                save_comparison_plot(rows, tmp)
                for row, folder_name in zip(rows, _folder_names(rows), strict=True):
                    if row.result is not None:
                        sub = tmp / folder_name
                        sub.mkdir()
                        row.result.write(sub)
                        save_calibration_plots(row.result, sub)

            folder.commit(write_all)
        else:
            if profile is None:
                profile = ProfileSource(prob, stages.stage).resolve("optimal" if optimal else "baseline")
            stages.stage(f"calibrating ({profile.note or profile.name})")
            result, _ = calibrate_problem(prob, profile, instruments=instruments, corrections=corrections, seed=seed,
                                          repeat=repeat, mc_max_draws=mc_max_draws)
            stages.stage("writing results")

            def write(tmp: Path):
                result.write(tmp)
                save_calibration_plots(result, tmp)

            folder.commit(write)

    if compare is not None:
        if json_:
            print_json(folder.path, "comparison.json")
        else:
            if not quiet:
                console.print(_comparison_table(prob, rows))
            result_line(f"profiles={','.join(names)} results={folder.path}")
        failed = [row for row in rows if row.result is None]
        if failed:
            raise failed[0].error
        return
    if json_:
        print_json(folder.path, "calibration.json")
        return
    _single_report(result, prob, quiet)
    result_line(f"f={result.f:.7f} u_f={result.u_f:.2e} bias={result.bias:.2e} measuring_time_s="
                f"{result.measuring_time_s:.4f} results={folder.path}")


def register(app: typer.Typer) -> None:
    """Add the command to the app."""
    app.command()(calibrate)
