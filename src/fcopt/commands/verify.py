"""`fcopt verify`: verification of the plant model (the paper's §4 and the numerics behind it)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from fcopt.commands._common import (JsonOpt, OutOpt, ParamsOpt, ProblemArg, QuietOpt, SetOpt, check_output_size,
                                    claim_folder, console, err_console, handle_errors, load, print_json, result_line)
from fcopt.errors import InputError


@handle_errors
def verify(
    problem: ProblemArg,
    out: OutOpt = None,
    quick: Annotated[bool, typer.Option("--quick", help="Skip the 32-cell grid, rtol 1e-10 and the BDF-order-5 "
                                        "runs (about half the time)")] = False,
    study: Annotated[Optional[list[str]], typer.Option("--study", help="Run only this study (repeatable): "
                                                       "tolerance, grid, pipe_grid, settings, voltage, rise_time, "
                                                       "flow, laws, initial_state, solver")] = None,
    set_: SetOpt = None,
    params: ParamsOpt = None,
    quiet: QuietOpt = False,
    json_: JsonOpt = False,
):
    """Verify the plant model: tolerances, grids, the paper's Figs. 6-8, laws, initial states, a second integrator.

    Writes verification.json, verification.md and PNG plots; exits 3 if a check fails.
    """
    from fcopt.plots_verification import save_verification_plots
    from fcopt.results import write_json
    from fcopt.studies import verification

    keys = None
    if study:
        keys = list(dict.fromkeys(study))
        unknown = [k for k in keys if k not in verification.STUDY_KEYS]
        if unknown:
            raise InputError(f"--study {unknown[0]}: unknown study; expected one of "
                             f"{', '.join(verification.STUDY_KEYS)}")
    prob = load(problem, set_, params)
    check_output_size(prob)
    with claim_folder(out, "verify", prob, identity=(quick, *(keys or ()))) as folder:
        interactive = err_console.is_terminal
        with Progress(TextColumn("[bold]verify[/]"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                      TextColumn("{task.description}"), console=err_console, transient=True,
                      disable=quiet or not interactive) as bar:
            task = bar.add_task("building ...", total=None)
            last = {"tenth": -1}

            def progress(done: int, total: int, label: str) -> None:
                bar.update(task, completed=done, total=total, description=escape(label))
                # without a terminal: a plain line at every tenth of the runs
                tenth = 10 * done // max(total, 1)
                if not quiet and not interactive and tenth != last["tenth"]:
                    last["tenth"] = tenth
                    typer.echo(f"fcopt verify: {done}/{total} runs (last: {label})", err=True)

            report = verification.run_verification(prob, quick=quick, studies=keys, progress=progress)

        def write(tmp: Path):
            write_json(tmp / "verification.json", report.summary())
            figures = save_verification_plots(report, tmp)
            names = {key: [p.name for p in paths] for key, paths in figures.items()}
            (tmp / "verification.md").write_text(report.markdown(names), encoding="utf-8")

        folder.commit(write)
    failed = report.failed
    if json_:
        print_json(folder.path, "verification.json")
    else:
        if not quiet:
            table = Table(title=f"fcopt verify {prob.name}{' (quick)' if quick else ''}", title_justify="left")
            for col in ("check", "value", "limit", "result"):
                table.add_column(col, justify="right" if col in ("value", "limit") else "left")
            for c in report.checks:
                table.add_row(c.name, f"{c.value:.3g}", f"{c.limit:.3g}", "pass" if c.passed else "[bold red]FAIL[/]")
            console.print(table)
        result_line(f"verification: {len(report.checks) - len(failed)}/{len(report.checks)} checks pass, "
                    f"{report.wall_time_s:.1f} s, results={folder.path}")
    if failed:
        err_console.print(f"[bold red]error:[/] verification failed: {escape('; '.join(c.name for c in failed))}",
                          highlight=False, soft_wrap=True)
        raise typer.Exit(3)


def register(app: typer.Typer) -> None:
    """Add the command to the app."""
    app.command()(verify)
