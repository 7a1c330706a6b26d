"""`fcopt make-log`: synthetic rig logs from the model, for demos and twin experiments."""

from __future__ import annotations

from enum import Enum
from pathlib import Path
from typing import Annotated, Optional

import typer

from fcopt.commands._common import (JsonOpt, OutOpt, ParamsOpt, ProblemArg, QuietOpt, SetOpt, Stages, claim_folder,
                                    console, figures_table, handle_errors, load, print_json, result_line, warn)
from fcopt.errors import InputError
from fcopt.keyvalue import parse_key_values


class LogKind(str, Enum):
    """Kind of log to synthesise."""

    motor = "motor"
    leakage = "leakage"
    turbine = "turbine"
    run = "run"


def _noise(items: list[str] | None):
    """``--noise 2`` scales the default noise, ``--noise force_n=1.5`` sets one column."""
    out = parse_key_values(items, option="--noise", number=True, default_key="scale",
                           expected="a scale factor (e.g. 2, 0 for none) or COLUMN=SD")
    for key, number in out.items():
        if not number >= 0:
            raise InputError(f"--noise {key}={number:g}: expected a value >= 0")
    return out or None


@handle_errors
def make_log(
    problem: ProblemArg,
    kind: Annotated[LogKind, typer.Option("--kind", help="motor, leakage, turbine or run", show_default=False)],
    noise: Annotated[Optional[list[str]], typer.Option("--noise", help="Scale of the default noise (0: none) or "
                                                       "COLUMN=SD (repeatable)")] = None,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the noise generator")] = 0,
    out: OutOpt = None,
    set_: SetOpt = None,
    params: ParamsOpt = None,
    with_current: Annotated[bool, typer.Option("--with-current", help="motor: log the current i_a too")] = False,
    constant_voltage: Annotated[Optional[list[float]], typer.Option("--constant-voltage", help="run: constant "
                                                                    "control voltage in V; repeat for several runs "
                                                                    "(default: the baseline)")] = None,
    voltage: Annotated[Optional[Path], typer.Option("--voltage", help="run: voltage profile CSV (t_s,u_v or "
                                                    "s_m,u_v)")] = None,
    output_step: Annotated[float, typer.Option("--output-step-s", help="run: sampling interval")] = 0.01,
    quiet: QuietOpt = False,
    json_: JsonOpt = False,
):
    """Write synthetic logs in the formats of docs/logs.md, made with the model's own laws.

    The problem (with --set/--params) is the truth; make-log.json records it with the noise.
    """
    from fcopt.fit import synthetic
    from fcopt.results import provenance, write_json

    prob = load(problem, set_, params)
    levels = _noise(noise)
    if kind is not LogKind.run and (constant_voltage or voltage is not None):
        raise InputError("--constant-voltage/--voltage: options of --kind run")
    if kind is not LogKind.motor and with_current:
        raise InputError("--with-current: an option of --kind motor")
    if constant_voltage and voltage is not None:
        raise InputError("--constant-voltage and --voltage: give one of them, not both")
    if not output_step > 0:
        raise InputError(f"--output-step-s {output_step:g}: expected a sampling interval > 0 s")
    if kind is LogKind.run and prob.simulation.duration_s / output_step > 2e6:
        raise InputError(f"--output-step-s {output_step:g}: {prob.simulation.duration_s / output_step:.3g} rows over "
                         f"[simulation] duration_s = {prob.simulation.duration_s:g} s (limit 2e6); choose a larger "
                         f"sampling interval")
    folder = claim_folder(out, f"make-log-{kind.value}", prob,
                          identity=(seed, with_current, output_step, *(noise or ()), *(constant_voltage or ()),
                                    str(voltage or "")))
    with folder, Stages("make-log", quiet) as stages:
        stages.stage(f"synthesising {kind.value} log ...")
        if kind is LogKind.motor:
            made = [synthetic.motor_log(prob, with_current=with_current, noise=levels, rng=seed)]
        elif kind is LogKind.leakage:
            made = [synthetic.leakage_log(prob, noise=levels, rng=seed),
                    synthetic.sensor_log(prob, noise=levels, rng=seed + 1)]
        elif kind is LogKind.turbine:
            made = [synthetic.turbine_log(prob, noise=levels, rng=seed)]
        else:
            from fcopt.plant import build_plant
            from fcopt.simulate import ConstantVoltage, profile_warnings, read_voltage_profile

            inv = prob.inverter
            if voltage is not None:
                schedules = [read_voltage_profile(voltage, min_voltage_v=inv.min_voltage_v,
                                                  max_voltage_v=inv.max_voltage_v)]
                for note in profile_warnings(schedules[0], slew_rate_v_per_s=inv.slew_rate_v_per_s,
                                             start_position_m=prob.cylinder.start_position_m):
                    warn(note)
            else:
                volts = constant_voltage or [prob.baseline.voltage_v]
                for u in volts:
                    if not inv.min_voltage_v <= u <= inv.max_voltage_v:
                        raise InputError(f"--constant-voltage {u:g}: expected a voltage within the inverter range "
                                         f"[{inv.min_voltage_v:g}, {inv.max_voltage_v:g}] V")
                schedules = [ConstantVoltage(u) for u in volts]
            plant = build_plant(prob)
            made = [synthetic.run_log(prob, sch, output_step_s=output_step, noise=levels, rng=seed + k, plant=plant,
                                      name="run" if len(schedules) == 1 else f"run-{k + 1}")
                    for k, sch in enumerate(schedules)]

        def write(tmp: Path):
            for lg in made:
                lg.write(tmp)
            write_json(tmp / "make-log.json", {"command": "make-log", "kind": kind.value, "seed": seed,
                                               "logs": [lg.describe() for lg in made],
                                               "provenance": provenance(prob)})

        folder.commit(write)
    if json_:
        print_json(folder.path, "make-log.json")
        return
    if not quiet:
        console.print(figures_table(f"fcopt make-log {prob.name} --kind {kind.value}", [
            (f"{lg.name}.csv", f"{len(next(iter(lg.columns.values())))} rows: {', '.join(lg.columns)}")
            for lg in made]))
    result_line(f"logs={len(made)} results={folder.path}")


def register(app: typer.Typer) -> None:
    """Add the command to the app."""
    app.command("make-log")(make_log)
