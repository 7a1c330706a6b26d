"""`fcopt simulate`: the rig's response to a voltage profile."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from fcopt.commands._common import (JsonOpt, OutOpt, ParamsOpt, ProblemArg, QuietOpt, SetOpt, Stages,
                                    check_output_size, claim_folder, console, figures_table, handle_errors, load,
                                    print_json, result_line, warn)
from fcopt.errors import DataFileError, InputError


@handle_errors
def simulate(
    problem: ProblemArg,
    out: OutOpt = None,
    constant_voltage: Annotated[Optional[float], typer.Option("--constant-voltage", help="Constant control voltage "
                                                              "in V (default: the problem's \\[baseline] voltage_v)")] = None,
    voltage: Annotated[Optional[Path], typer.Option("--voltage", help="Voltage profile CSV with columns t_s,u_v "
                                                    "(by time) or s_m,u_v (by piston position)")] = None,
    strict: Annotated[bool, typer.Option("--strict", help="Refuse a --voltage profile that starts late or breaks the "
                                         "inverter's slew limit (default: warn and simulate it as given)")] = False,
    set_: SetOpt = None,
    params: ParamsOpt = None,
    quiet: QuietOpt = False,
    json_: JsonOpt = False,
):
    """Simulate the rig's response to a voltage profile; write CSV, JSON and plots."""
    from fcopt.plots import save_simulation_plots
    from fcopt.simulate import (CSV_COLUMNS, ConstantVoltage, profile_warnings, read_voltage_profile,
                                simulate_problem, slew_warning)

    if constant_voltage is not None and voltage is not None:
        raise InputError("--constant-voltage and --voltage: give one of them, not both")
    if strict and voltage is None:
        raise InputError("--strict: checks a --voltage profile; give one")
    prob = load(problem, set_, params)
    inv = prob.inverter
    if voltage is not None:
        schedule = read_voltage_profile(voltage, min_voltage_v=inv.min_voltage_v, max_voltage_v=inv.max_voltage_v)
        notes = profile_warnings(schedule, slew_rate_v_per_s=inv.slew_rate_v_per_s,
                                 start_position_m=prob.cylinder.start_position_m)
        if strict and notes:
            raise DataFileError(f"{notes[0]} (refused with --strict)")
        for note in notes:
            warn(note)
    else:
        u = prob.baseline.voltage_v if constant_voltage is None else constant_voltage
        if not inv.min_voltage_v <= u <= inv.max_voltage_v:
            raise InputError(f"--constant-voltage {u:g}: expected a voltage within the inverter range "
                             f"[{inv.min_voltage_v:g}, {inv.max_voltage_v:g}] V")
        schedule = ConstantVoltage(u)
    check_output_size(prob, columns=len(CSV_COLUMNS))
    with claim_folder(out, "simulate", prob) as folder, Stages("simulate", quiet) as stages:
        stages.stage(f"simulating ({schedule.describe()})")
        result = simulate_problem(prob, schedule)
        if voltage is not None and schedule.by == "position":
            tr = result.trajectory
            note = slew_warning(tr.t_s, tr["u_v"], inv.slew_rate_v_per_s, what=f"{voltage} (simulated u(t))")
            if note and strict:
                raise DataFileError(f"{note} (refused with --strict)")
            if note:
                warn(note)
        stages.stage("writing results")

        def write(tmp: Path):
            result.write(tmp, run=folder.name)
            save_simulation_plots(result, tmp)

        folder.commit(write)
    w = result.window
    if json_:
        print_json(folder.path)
        return
    if not quiet:
        console.print(figures_table(f"fcopt simulate {prob.name} ({schedule.describe()})", [
            ("measuring time", f"{w.duration_s:.3f} s  (valid window, |Δp| ≤ {prob.limits.dp_max_pa:g} Pa)"),
            ("window", f"{w.start_s:.3f} s .. {w.end_s:.3f} s, s = {w.start_position_m:.3f} .. "
                       f"{w.end_position_m:.3f} m, opened by {w.start_reason}, ended by {w.end_reason}"
             if w.duration_s > 0 else "no valid window"),
            ("validity", w.describe()),
            ("peak / end velocity", f"{result.peak_velocity_m_per_s:.4f} / {result.end_velocity_m_per_s:.4f} m/s"),
            ("initial Δp", f"{result.initial.dp_pa:.1f} Pa (valve {'open' if result.initial.valve_open else 'closed'})"),
            ("run", f"stopped by {result.trajectory.stop_reason} at {result.trajectory.stop_time_s:.3f} s, "
                    f"{result.trajectory.stats['n_steps']} steps, {result.wall_time_s:.2f} s wall"),
        ]))
    result_line(f"measuring_time_s={w.duration_s:.4f} results={folder.path}")


def register(app: typer.Typer) -> None:
    """Add the command to the app."""
    app.command()(simulate)
