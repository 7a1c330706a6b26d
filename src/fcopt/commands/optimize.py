"""`fcopt optimize`: the verified control-voltage profile with the longest measuring time."""

from __future__ import annotations

from enum import Enum
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.live import Live
from rich.table import Table

from fcopt.commands._common import (OutOpt, ParamsOpt, ProblemArg, QuietOpt, SetOpt, console, figures_table,
                                    handle_errors, load, out_dir)
from fcopt.errors import VerificationError


class Method(str, Enum):
    """Optimisation methods."""

    collocation = "collocation"
    shooting = "shooting"


class _ProgressView:
    """Live display: stages, the shooting search, IPOPT iterations."""

    def __init__(self, quiet: bool):
        self.quiet = quiet
        self.stage = "starting"
        self.lines: list[str] = []
        self.iterations: list[tuple] = []
        self.live = None

    def __enter__(self):
        if not self.quiet:
            self.live = Live(self._render(), console=console, refresh_per_second=8, transient=True)
            self.live.__enter__()
        return self

    def __exit__(self, *exc):
        if self.live is not None:
            self.live.__exit__(*exc)
        return False

    def __call__(self, stage: str, info: dict) -> None:
        if stage == "ipopt":
            self.iterations.append((info.get("iter"), info.get("objective"), info.get("inf_pr"), info.get("inf_du"),
                                    info.get("mu")))
        elif stage == "shooting":
            self.stage = (f"shooting search: {info['simulations']}/{info['budget']} simulations, best "
                          f"{info['best_s']:.3f} s")
        else:
            text = {"baseline": "simulating the baseline", "best-constant": "searching the best constant voltage",
                    "verify": "verifying by simulation (problem grid, finer grid, profile by position)"}.get(stage)
            self.stage = text or f"{stage}: {info.get('message', info.get('stage', ''))}"
        if self.live is not None:
            self.live.update(self._render())

    def _render(self):
        table = Table(title=self.stage, title_justify="left", show_edge=False)
        if self.iterations:
            for col in ("iter", "objective", "inf_pr", "inf_du", "mu"):
                table.add_column(col, justify="right")
            for it in self.iterations[-8:]:
                table.add_row(*(f"{v:.3e}" if isinstance(v, float) else str(v) for v in it))
        return table


@handle_errors
def optimize(
    problem: ProblemArg,
    out: OutOpt = None,
    method: Annotated[Method, typer.Option("--method", help="collocation (direct collocation + IPOPT) or shooting "
                                           "(the paper's peak-return-ramp shape tuned by simulations)")] = Method.collocation,
    shooting_budget: Annotated[int, typer.Option("--shooting-budget", min=10, help="Simulations the shooting "
                                                 "search may run (--method shooting)")] = 250,
    jit: Annotated[bool, typer.Option("--jit", help="Compile the NLP with gcc and cache it (~/.cache/fcopt; "
                                      "first build of a structure takes minutes, later builds ~0 s)")] = False,
    linear_solver: Annotated[str, typer.Option("--linear-solver", help="IPOPT linear solver: mumps or spral "
                                               "(pardiso and HSL are refused)")] = "mumps",
    margin_pa: Annotated[float, typer.Option("--margin-pa", help="Collocation solves with |dp| <= dp_max - margin "
                                             "and verifies at dp_max")] = 4.0,
    max_refinements: Annotated[int, typer.Option("--max-refinements", min=0, help="Re-solves on a refined mesh "
                                                 "(and a 1 Pa wider margin) while verification fails")] = 2,
    set_: SetOpt = None,
    params: ParamsOpt = None,
    quiet: QuietOpt = False,
):
    """Find the control-voltage profile that keeps |dp| <= dp_max longest; verify it by simulation."""
    from fcopt.design.optimize import optimize_problem
    from fcopt.plots import save_optimize_plots
    from fcopt.results import write_result_folder

    prob = load(problem, set_, params)
    folder = out_dir(out, prob.name, "optimize")
    with _ProgressView(quiet) as view:
        options = ({"max_simulations": shooting_budget} if method is Method.shooting else
                   {"jit": jit, "linear_solver": linear_solver, "margin_pa": margin_pa,
                    "max_refinements": max_refinements})
        result = optimize_problem(prob, method=method.value, progress=view, options=options)

    def write(tmp: Path):
        result.write(tmp)
        save_optimize_plots(result, tmp)

    write_result_folder(folder, write)
    s = result.summary()
    if not quiet:
        rows = [
            ("measuring time", f"{result.measuring_time_s:.3f} s  ({'verified' if result.verified else 'NOT VERIFIED'}"
                               f" by simulation, |Δp| ≤ {prob.limits.dp_max_pa:g} Pa)"),
            ("best constant voltage", f"{result.best_constant.voltage_v:.3f} V: "
                                      f"{result.best_constant.measuring_time_s:.3f} s  (gain "
                                      f"{s['gain_vs_best_constant']:.2f}x)"),
            ("baseline", f"{prob.baseline.voltage_v:g} V: {result.baseline.measuring_time_s:.3f} s"),
            ("kinematic bound", f"{result.bound.bound_s:.3f} s at the gas velocity "
                                f"({100 * s['fraction_of_kinematic_bound']:.1f} % reached); "
                                f"{result.bound.bound_with_leak_s:.3f} s with leakage at the band edge"),
            ("max |Δp| in window", f"{s['max_abs_dp_window_pa']:.2f} Pa"),
        ]
        for run in result.verification.runs:
            rows.append((f"check: {run.label}", f"{run.measuring_time_s:.4f} s"))
        for key in ("status", "iterations", "build_time_s", "solve_time_s", "n_variables", "n_simulations"):
            if key in result.solver:
                value = result.solver[key]
                rows.append((key.replace("_", " "), f"{value:.2f}" if isinstance(value, float) else str(value)))
        rows.append(("wall time", f"{result.wall_time_s:.1f} s"))
        console.print(figures_table(f"fcopt optimize {prob.name} (--method {method.value})", rows))
    console.print(f"measuring_time_s={result.measuring_time_s:.4f} verified={str(result.verified).lower()} "
                  f"results={folder}")
    if not result.verified:
        raise VerificationError(f"optimum not verified: {result.verification.message} (results kept in {folder})")


def register(app: typer.Typer) -> None:
    """Add the command to the app."""
    app.command()(optimize)
