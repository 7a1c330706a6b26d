"""Command-line interface: parse, call the library, print, set exit codes.

Exit codes: 0 ok, 1 unexpected failure, 2 bad input, 3 infeasible or unverified, 130
interrupted (Ctrl-C). Every error is one line on stderr, never a traceback (set
``FCOPT_DEBUG=1`` to see one). Each command lives in its own module of
:mod:`fcopt.commands` with a ``register(app)`` function; they are discovered here.
"""

from __future__ import annotations

import importlib
import pkgutil
from typing import Annotated, Optional

import typer

import fcopt
import fcopt.commands

app = typer.Typer(no_args_is_help=True, pretty_exceptions_enable=False,
                  context_settings={"help_option_names": ["-h", "--help"]},
                  help="Optimal control-voltage profiles, simulation and calibration for the PTB Flow Comparator.")


def _version(value: bool) -> None:
    if value:
        typer.echo(f"fcopt {fcopt.__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[Optional[bool], typer.Option("--version", callback=_version, is_eager=True,
                                                    help="Print the version and exit")] = None,
) -> None:
    """fcopt: verified optimal control-voltage profiles for the PTB Flow Comparator."""


for _mod in sorted(m.name for m in pkgutil.iter_modules(fcopt.commands.__path__) if not m.name.startswith("_")):
    importlib.import_module(f"fcopt.commands.{_mod}").register(app)


def main() -> None:  # pragma: no cover - console entry point
    """Entry point of the ``fcopt`` console script and of ``python -m fcopt``."""
    app(prog_name="fcopt")


if __name__ == "__main__":  # pragma: no cover
    main()
