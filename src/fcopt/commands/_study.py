"""Shared pieces of the study commands (sweep, sensitivity): cluster options, the study
folder, and the live progress display."""

from __future__ import annotations

import math
import shlex
import sys
import time
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from fcopt.commands._common import err_console
from fcopt.errors import InputError

WorkersOpt = Annotated[Optional[int], typer.Option("--workers", min=1, help="Worker processes of the local Dask "
                                                   "cluster (default: the machine's cores)")]
SchedulerOpt = Annotated[Optional[str], typer.Option("--scheduler", help="Run on an existing Dask cluster: its "
                                                     "scheduler's address, e.g. tcp://10.0.0.5:8786")]
RetryOpt = Annotated[bool, typer.Option("--retry-failed", help="Compute again the stored cases that failed")]
StudyOutOpt = Annotated[Optional[Path], typer.Option("--out", help="Study folder: new, empty, or a study folder "
                                                     "to resume (finished cases are not computed again); default "
                                                     "results/<problem>-<command>-<timestamp>")]
SeedOpt = Annotated[int, typer.Option("--seed", help="Seed of the sample (the same seed gives the same cases)")]


def study_folder(out: Path | None, problem_name: str, command: str) -> Path:
    """The study's folder: a new one, an empty one, or an existing study folder to resume.

    Unlike other commands' result folders it is kept when the study stops (an error, Ctrl-C,
    a kill): its store holds the finished cases, and the same command resumes it.
    """
    from fcopt.results import default_out_dir
    from fcopt.studies.store import STORE_NAME

    if out is None:
        return default_out_dir(problem_name, command)
    if out.exists():
        if not out.is_dir():
            raise InputError(f"--out {out}: exists and is not a folder")
        if any(out.iterdir()) and not (out / STORE_NAME).is_file():
            raise InputError(f"--out {out}: folder is not empty and holds no {STORE_NAME}; choose a new folder or "
                             f"a study folder to resume")
    return out


def command_line() -> str:
    """The command as typed (for the store's record of runs)."""
    return "fcopt " + " ".join(shlex.quote(a) for a in sys.argv[1:])


def _eta(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "ETA –"
    if seconds >= 3600:
        return f"ETA {seconds / 3600:.1f} h"
    if seconds >= 90:
        return f"ETA {seconds / 60:.0f} min"
    return f"ETA {seconds:.0f} s"


class StudyProgressView:
    """Live progress of a study on stderr: a rich bar on a terminal, plain lines otherwise.

    Shows cases done (of the cases to compute), failed, running, rate and ETA; cases found in
    the store are counted as reused.
    """

    PLAIN_INTERVAL_S = 5.0

    def __init__(self, label: str, quiet: bool = False):
        self.label = label
        self.quiet = quiet
        self.tty = err_console.is_terminal
        self._bar = None
        self._task = None
        self._last_plain = -math.inf
        self._last = None

    def __enter__(self):
        if not self.quiet and self.tty:
            self._bar = Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                                 TextColumn("{task.fields[info]}"), TimeElapsedColumn(), console=err_console,
                                 transient=True)
            self._bar.__enter__()
            self._task = self._bar.add_task(self.label, total=None, info="starting the cluster ...")
        return self

    def __exit__(self, *exc):
        if self._bar is not None:
            self._bar.__exit__(*exc)
            if self._last is not None and exc[0] is None:   # the bar is transient: leave its last state
                err_console.print(self._line(self._last), highlight=False, soft_wrap=True)
        return False

    def _info(self, p) -> str:
        return (f"failed {p.failed} · running {p.running} · reused {p.reused} · "
                f"{p.rate_per_s:.2f} cases/s · {_eta(p.eta_s)}")

    def _line(self, p) -> str:
        todo = p.total - p.reused
        return f"{self.label}: {p.done}/{todo} computed, {self._info(p)}"

    def __call__(self, p) -> None:
        self._last = p
        if self.quiet:
            return
        if self._bar is not None:
            self._bar.update(self._task, description=self.label, completed=p.done, total=max(p.total - p.reused, 1),
                             info=self._info(p))
            return
        now = time.monotonic()
        if now - self._last_plain >= self.PLAIN_INTERVAL_S or p.remaining == 0:
            self._last_plain = now
            err_console.print(self._line(p), highlight=False, soft_wrap=True)
