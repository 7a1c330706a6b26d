"""Shared pieces of the CLI commands: error handling, option types, loading, printing."""

from __future__ import annotations

import contextlib
import functools
import os
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from fcopt.errors import FcoptError

console = Console()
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


def handle_errors(fn):
    """Map fcopt errors to one stderr line and their exit code (no traceback)."""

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


def load(problem: Path, set_: list[str] | None, params: list[Path] | None):
    """Load and validate a problem with CLI overrides and parameter fragments."""
    from fcopt.problem import load_problem

    return load_problem(problem, overrides=set_ or (), params_files=params or ())


def out_dir(out: Path | None, problem_name: str, command: str) -> Path:
    """The result folder: given (must be new or empty) or a fresh default."""
    from fcopt.results import check_out_dir, default_out_dir

    path = out if out is not None else default_out_dir(problem_name, command)
    check_out_dir(path)
    return path


def figures_table(title: str, rows: list[tuple[str, str]]) -> Table:
    """A two-column table of figures for the terminal."""
    table = Table(title=title, show_header=False, title_justify="left")
    table.add_column("figure", style="bold")
    table.add_column("value")
    for k, v in rows:
        table.add_row(k, v)
    return table


def status(message: str, quiet: bool):
    """A spinner while work runs (nothing when quiet)."""
    return contextlib.nullcontext() if quiet else console.status(message, spinner="dots")
