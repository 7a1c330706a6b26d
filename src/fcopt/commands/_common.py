"""Shared pieces of the CLI commands: error handling, option types, loading, printing.

Output streams: tables and the result line go to stdout; progress, warnings and errors to
stderr. ``--json`` prints the summary object (with the result folder under ``"results"``) on
stdout and nothing else there. ``-q`` prints the result line only. The result line is
printed as plain text and never wrapped. On a terminal, progress is a live display; when
stderr is not a terminal (CI, pipes, logs) it is one plain line per stage.
"""

from __future__ import annotations

import functools
import json
import os
from pathlib import Path
from typing import Annotated, Any, Optional

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from fcopt import interrupt
from fcopt.errors import FcoptError

console = Console()
err_console = Console(stderr=True)

ProblemArg = Annotated[Path, typer.Argument(help="Problem file (TOML), e.g. problems/prototype-116.toml",
                                            show_default=False)]
OutOpt = Annotated[Optional[Path], typer.Option("--out", help="Result folder (new or empty); default "
                                                "results/<problem>-<command>-<UTC time>-<hash>")]
SetOpt = Annotated[Optional[list[str]], typer.Option("--set", help="Override a problem key: section.key=value, "
                                                     "e.g. flow.flow_m3_per_h=90 (repeatable)")]
ParamsOpt = Annotated[Optional[list[Path]], typer.Option("--params", help="Merge a TOML fragment (e.g. fitted.toml "
                                                         "from `fcopt fit`) into the problem (repeatable)")]
QuietOpt = Annotated[bool, typer.Option("--quiet", "-q", help="Print only the result line")]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print the summary as JSON on stdout (nothing else on "
                                       "stdout); the result folder is under \"results\"")]

#: Largest simulation.csv (estimated) written without a warning, and the refused size.
WARN_OUTPUT_BYTES = 100e6
MAX_OUTPUT_ROWS = 2_000_000


def handle_errors(fn):
    """Map fcopt errors to one stderr line and their exit code (no traceback); Ctrl-C to 130."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with interrupt.handling():
            try:
                return fn(*args, **kwargs)
            except typer.Exit:
                raise
            except KeyboardInterrupt:
                _interrupted()
            except FcoptError as exc:
                if interrupt.requested():   # a failure caused by Ctrl-C inside compiled code
                    _interrupted()
                if os.environ.get("FCOPT_DEBUG"):
                    raise
                err_console.print(f"[bold red]error:[/] {escape(str(exc))}", highlight=False, soft_wrap=True)
                raise typer.Exit(exc.exit_code) from None
            except Exception as exc:  # unexpected: still one line, exit code 1
                if interrupt.requested():
                    _interrupted()
                if os.environ.get("FCOPT_DEBUG"):
                    raise
                err_console.print(f"[bold red]error:[/] unexpected failure: {type(exc).__name__}: {escape(str(exc))} "
                                  f"(set FCOPT_DEBUG=1 for a traceback)", highlight=False, soft_wrap=True)
                raise typer.Exit(1) from None

    return wrapper


def _interrupted():
    typer.echo("interrupted", err=True)
    raise typer.Exit(130) from None


def load(problem: Path, set_: list[str] | None, params: list[Path] | None):
    """Load and validate a problem with CLI overrides and parameter fragments."""
    from fcopt.problem import load_problem

    return load_problem(problem, overrides=set_ or (), params_files=params or ())


def claim_folder(out: Path | None, command: str, problem=None, *, name: str | None = None, identity=()):
    """Claim the result folder before any work (exit code 2 if it cannot be written).

    The default name carries a hash of the resolved problem, its fragments and overrides,
    the command and ``identity`` (e.g. the logs of a fit), so runs started in the same second
    with different inputs get different names; equal ones get a suffix.
    """
    from fcopt.results import ResultFolder, run_digest

    parts: list[Any] = [command, *identity]
    if problem is not None:
        parts += [problem.resolved_sha256, *problem.overrides, *(m.sha256 for m in problem.params_fragments)]
    return ResultFolder.claim(out, problem_name=name or (problem.name if problem is not None else "run"),
                              command=command, digest=run_digest(*parts))


def result_line(text: str) -> None:
    """The machine-readable result line: plain, never wrapped."""
    typer.echo(text)


def print_json(folder: Path, summary_file: str = "summary.json") -> None:
    """The run's summary file as one JSON object on stdout, the result folder under ``"results"``."""
    data = json.loads((Path(folder) / summary_file).read_text(encoding="utf-8"))
    typer.echo(json.dumps({"results": str(folder), **data}, indent=2))


def warn(message: str) -> None:
    """A one-line warning on stderr."""
    err_console.print(f"[bold yellow]warning:[/] {escape(message)}", highlight=False, soft_wrap=True)


def check_output_size(problem, *, columns: int = 0, files: str = "simulation.csv") -> None:
    """Refuse or announce a huge output grid (``[simulation] output_step_s`` against duration).

    ``columns`` of the CSV ``files`` are written per output sample (0: nothing is written,
    only the memory of a run counts).
    """
    from fcopt.errors import OptionError

    sim = problem.simulation
    rows = sim.duration_s / sim.output_step_s + 1
    size = rows * columns * 22.0             # ~22 characters a value at full precision
    memory = rows * 100 * 8.0                # states and outputs of a run held as float64
    step = f"[simulation] output_step_s = {sim.output_step_s:g} s over duration_s = {sim.duration_s:g} s"
    what = (f"{files} would be ~{_bytes(size)}, " if columns else "") + f"~{_bytes(memory)} in memory a run"
    if rows > MAX_OUTPUT_ROWS:
        raise OptionError(f"{step}: {rows:.3g} output samples (limit {MAX_OUTPUT_ROWS:.0e}; {what}); choose a "
                          f"larger output_step_s")
    if max(size, memory) > WARN_OUTPUT_BYTES:
        warn(f"{step}: {rows:.3g} output samples; {what}")


def _bytes(n: float) -> str:
    for unit, factor in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= factor:
            return f"{n / factor:.1f} {unit}"
    return f"{n:.0f} B"


#: Longest text of one table cell on the terminal (a few wrapped lines); the result files have it whole.
CELL_TEXT_CHARS = 320


def shortened(text: str, whole_in: str) -> str:
    """``text``, or where it is long its start up to a word's end and where to read the rest."""
    if len(text) <= CELL_TEXT_CHARS:
        return text
    return text[:CELL_TEXT_CHARS].rsplit(" ", 1)[0] + f" … ({whole_in} has the whole text)"


def figures_table(title: str, rows: list[tuple[str, str]]) -> Table:
    """A two-column table of figures for the terminal."""
    table = Table(title=title, show_header=False, title_justify="left")
    table.add_column("figure", style="bold")
    table.add_column("value")
    for k, v in rows:
        table.add_row(k, v)
    return table


class Stages:
    """Progress of a command on stderr: a spinner on a terminal, else one plain line a stage.

    ``stage(text)`` starts a stage; nothing is shown when ``quiet``.
    """

    def __init__(self, command: str, quiet: bool):
        self.command = command
        self.quiet = quiet
        self.interactive = err_console.is_terminal
        self._status = None
        self.current = ""

    def __enter__(self) -> "Stages":
        return self

    def __exit__(self, *exc) -> bool:
        if self._status is not None:
            self._status.__exit__(*exc)
            self._status = None
        return False

    def stage(self, text: str) -> None:
        """Announce a stage (a new line when not on a terminal, only if it changed)."""
        if self.quiet or text == self.current:
            return
        self.current = text
        if not self.interactive:
            typer.echo(f"fcopt {self.command}: {text}", err=True)
            return
        if self._status is None:
            self._status = err_console.status(escape(text), spinner="dots")
            self._status.__enter__()
        else:
            self._status.update(escape(text))
