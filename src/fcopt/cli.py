"""Command-line interface: parse, call the library, print, set exit codes.

Exit codes (DESIGN.md §5): 0 ok, 1 unexpected failure, 2 bad input, 3 infeasible or
unverified. Every error is one line on stderr, never a traceback (set ``FCOPT_DEBUG=1`` to
see one).
"""

from __future__ import annotations

import functools
import os
import sys
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from fcopt.errors import FcoptError, InputError

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="Optimal control-voltage profiles, simulation and calibration for the PTB Flow Comparator.")
console = Console()


@app.callback()
def _root() -> None:
    """fcopt: verified optimal control-voltage profiles for the PTB Flow Comparator."""

err_console = Console(stderr=True)

ProblemArg = Annotated[Path, typer.Argument(help="Problem file (TOML), e.g. problems/prototype-116.toml",
                                            show_default=False)]
OutOpt = Annotated[Optional[Path], typer.Option("--out", help="Result folder (new or empty); default "
                                                "results/<problem>-<command>-<timestamp>")]
SetOpt = Annotated[Optional[list[str]], typer.Option("--set", help="Override a problem key: section.key=value "
                                                     "(repeatable)")]
ParamsOpt = Annotated[Optional[list[Path]], typer.Option("--params", help="Merge a TOML fragment (e.g. fitted.toml "
                                                         "from `fcopt fit`) into the problem (repeatable)")]
QuietOpt = Annotated[bool, typer.Option("--quiet", "-q", help="Print only the result line")]


def _handle_errors(fn):
    """Map fcopt errors to one stderr line and their exit code."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except typer.Exit:
            raise
        except FcoptError as exc:
            if os.environ.get("FCOPT_DEBUG"):
                raise
            err_console.print(f"[bold red]error:[/] {escape(str(exc))}", highlight=False, soft_wrap=True)
            raise typer.Exit(exc.exit_code) from None
        except KeyboardInterrupt:
            err_console.print("error: interrupted", highlight=False)
            raise typer.Exit(130) from None
        except Exception as exc:  # unexpected: still one line, exit code 1
            if os.environ.get("FCOPT_DEBUG"):
                raise
            err_console.print(f"[bold red]error:[/] unexpected failure: {type(exc).__name__}: {escape(str(exc))} "
                              f"(set FCOPT_DEBUG=1 for a traceback)", highlight=False, soft_wrap=True)
            raise typer.Exit(1) from None

    return wrapper


def _load(problem: Path, set_: list[str] | None, params: list[Path] | None):
    from fcopt.problem import load_problem

    return load_problem(problem, overrides=set_ or (), params_files=params or ())


def _out_dir(out: Path | None, problem_name: str, command: str) -> Path:
    from fcopt.results import check_out_dir, default_out_dir

    path = out if out is not None else default_out_dir(problem_name, command)
    check_out_dir(path)
    return path


def _figures_table(title: str, rows: list[tuple[str, str]]) -> Table:
    table = Table(title=title, show_header=False, title_justify="left")
    table.add_column("figure", style="bold")
    table.add_column("value")
    for k, v in rows:
        table.add_row(k, v)
    return table


@app.command()
@_handle_errors
def simulate(
    problem: ProblemArg,
    out: OutOpt = None,
    constant_voltage: Annotated[Optional[float], typer.Option("--constant-voltage", help="Constant control voltage "
                                                              "in V (default: the problem's [baseline] voltage_v)")] = None,
    voltage: Annotated[Optional[Path], typer.Option("--voltage", help="Voltage profile CSV with columns t_s,u_v "
                                                    "(by time) or s_m,u_v (by piston position)")] = None,
    set_: SetOpt = None,
    params: ParamsOpt = None,
    quiet: QuietOpt = False,
):
    """Simulate the rig's response to a voltage profile; write CSV, JSON and plots."""
    from fcopt.plots import save_simulation_plots
    from fcopt.results import write_result_folder
    from fcopt.simulate import ConstantVoltage, read_voltage_profile, simulate_problem

    if constant_voltage is not None and voltage is not None:
        raise InputError("--constant-voltage and --voltage: give one of them, not both")
    prob = _load(problem, set_, params)
    inv = prob.inverter
    if voltage is not None:
        schedule = read_voltage_profile(voltage, min_voltage_v=inv.min_voltage_v, max_voltage_v=inv.max_voltage_v)
    else:
        u = prob.baseline.voltage_v if constant_voltage is None else constant_voltage
        if not inv.min_voltage_v <= u <= inv.max_voltage_v:
            raise InputError(f"--constant-voltage {u:g}: expected a voltage within the inverter range "
                             f"[{inv.min_voltage_v:g}, {inv.max_voltage_v:g}] V")
        schedule = ConstantVoltage(u)
    out_dir = _out_dir(out, prob.name, "simulate")
    with console.status("simulating ...", spinner="dots") if not quiet else _nullcontext():
        result = simulate_problem(prob, schedule)

    def write(tmp: Path):
        result.write(tmp)
        save_simulation_plots(result, tmp)

    write_result_folder(out_dir, write)
    w = result.window
    if not quiet:
        console.print(_figures_table(f"fcopt simulate {prob.name} ({schedule.describe()})", [
            ("measuring time", f"{w.duration_s:.3f} s  (|Δp| ≤ {prob.limits.dp_max_pa:g} Pa)"),
            ("window", f"{w.start_s:.3f} s .. {w.end_s:.3f} s, s = {w.start_position_m:.3f} .. "
                       f"{w.end_position_m:.3f} m, ended by {w.end_reason}" if w.duration_s > 0 else "never in band"),
            ("peak / end velocity", f"{result.peak_velocity_m_per_s:.4f} / {result.end_velocity_m_per_s:.4f} m/s"),
            ("initial Δp", f"{result.initial.dp_pa:.1f} Pa (valve {'open' if result.initial.valve_open else 'closed'})"),
            ("run", f"stopped by {result.trajectory.stop_reason} at {result.trajectory.stop_time_s:.3f} s, "
                    f"{result.trajectory.stats['n_steps']} steps, {result.wall_time_s:.2f} s wall"),
        ]))
    console.print(f"measuring_time_s={w.duration_s:.4f} results={out_dir}")


class _nullcontext:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def main() -> None:  # pragma: no cover - console entry point
    """Entry point of the ``fcopt`` console script."""
    app()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(app())
