"""Command-line interface: parse, call the library, print, set exit codes.

Exit codes (DESIGN.md §5): 0 ok, 1 unexpected failure, 2 bad input, 3 infeasible or
unverified. Every error is one line on stderr, never a traceback (set ``FCOPT_DEBUG=1`` to
see one). Each command lives in its own module of :mod:`fcopt.commands` with a
``register(app)`` function; they are discovered here.
"""

from __future__ import annotations

import importlib
import pkgutil
import sys

import typer

import fcopt.commands

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="Optimal control-voltage profiles, simulation and calibration for the PTB Flow Comparator.")


@app.callback()
def _root() -> None:
    """fcopt: verified optimal control-voltage profiles for the PTB Flow Comparator."""


for _mod in sorted(m.name for m in pkgutil.iter_modules(fcopt.commands.__path__) if not m.name.startswith("_")):
    importlib.import_module(f"fcopt.commands.{_mod}").register(app)


def main() -> None:  # pragma: no cover - console entry point
    """Entry point of the ``fcopt`` console script."""
    app()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(app())
