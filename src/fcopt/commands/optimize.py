"""`fcopt optimize`: the verified control-voltage profile with the longest measuring time."""

from __future__ import annotations

import math
from enum import Enum
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.live import Live
from rich.table import Table

from fcopt.commands._common import (JsonOpt, OutOpt, ParamsOpt, ProblemArg, QuietOpt, SetOpt, check_output_size,
                                    claim_folder, console, err_console, figures_table, handle_errors, load, print_json,
                                    result_line, shortened)
from fcopt.design.collocation import CollocationSettings
from fcopt.design.shooting import SHOOTING_BUDGET
from fcopt.errors import InputError, OptionError, TargetMissedError, VerificationError


_SETTINGS = CollocationSettings()


class Method(str, Enum):
    """Optimisation methods."""

    collocation = "collocation"
    shooting = "shooting"


class Objective(str, Enum):
    """What the optimum is best at."""

    time = "time"
    uncertainty = "uncertainty"


class _ProgressView:
    """Progress on stderr: a live display of stages and IPOPT iterations on a terminal, else
    one plain line per stage (and every 20th IPOPT iteration)."""

    #: IPOPT iterations between two plain progress lines.
    PLAIN_EVERY = 20

    def __init__(self, quiet: bool):
        self.quiet = quiet
        self.interactive = err_console.is_terminal
        self.stage = "starting"
        self.iterations: list[tuple] = []
        self.live = None

    def __enter__(self):
        if not self.quiet and self.interactive:
            self.live = Live(self._render(), console=err_console, refresh_per_second=8, transient=True)
            self.live.__enter__()
        return self

    def __exit__(self, *exc):
        if self.live is not None:
            self.live.__exit__(*exc)
        return False

    def __call__(self, stage: str, info: dict) -> None:
        previous = self.stage
        if stage == "ipopt":
            self.iterations.append((info.get("iter"), info.get("objective"), info.get("inf_pr"), info.get("inf_du"),
                                    info.get("mu")))
            k = info.get("iter") or 0
            if not self.quiet and not self.interactive and k % self.PLAIN_EVERY == 0:
                typer.echo(f"fcopt optimize: ipopt iteration {k}: objective {info.get('objective'):.6g}, "
                           f"inf_pr {info.get('inf_pr'):.2e}, inf_du {info.get('inf_du'):.2e}", err=True)
        elif stage == "shooting":
            self.stage = (f"shooting search: {info['simulations']}/{info['budget']} simulations, best "
                          f"{info['best_s']:.3f} s")
        else:
            text = {"baseline": "simulating the baseline",
                    "best-constant": "searching the best constant voltage over the inverter range",
                    "verify": "verifying by simulation (problem grid, finer grid, profile by position)",
                    "calibrate": "calibrating the verified profile (fcopt calibrate: GUM and Monte Carlo)",
                    "writing": "writing results"}.get(stage)
            self.stage = text or f"{stage}: {info.get('message', info.get('stage', ''))}"
        if self.live is not None:
            self.live.update(self._render())
        elif not self.quiet and stage not in ("ipopt", "shooting") and self.stage != previous:
            typer.echo(f"fcopt optimize: {self.stage}", err=True)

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
    objective: Annotated[Objective, typer.Option("--objective", help="time: the longest measuring time; "
                                                 "uncertainty: the smallest u(f) of the calibration (budget of "
                                                 "`fcopt calibrate`), same window constraints; collocation "
                                                 "only")] = Objective.time,
    shooting_budget: Annotated[Optional[int], typer.Option("--shooting-budget", min=10, help="Simulations the "
                                                           "shooting search may run (--method shooting; default "
                                                           f"{SHOOTING_BUDGET})")] = None,
    jit: Annotated[bool, typer.Option("--jit", help="Compile the NLP with gcc and cache it (~/.cache/fcopt; "
                                      "first build of a structure takes minutes, later builds ~0 s)")] = False,
    linear_solver: Annotated[str, typer.Option("--linear-solver", help="IPOPT linear solver: mumps or spral "
                                               "(pardiso and HSL are refused)")] = "mumps",
    margin_pa: Annotated[Optional[float], typer.Option("--margin-pa", help="Collocation solves with |dp| <= "
                                                       "dp_max - margin and verifies at dp_max (default "
                                                       f"{_SETTINGS.margin_pa:g})")] = None,
    max_refinements: Annotated[Optional[int], typer.Option("--max-refinements", min=0, help="Re-solves on a "
                                                           "refined mesh (and a 1 Pa wider margin) while "
                                                           "verification fails (default "
                                                           f"{_SETTINGS.max_refinements})")] = None,
    robust: Annotated[bool, typer.Option("--robust", help="Also find the robust profile (one profile for the "
                                         "nominal rig and the scenarios of \\[uncertainty]), check it by Monte Carlo "
                                         "with the nominal optimum, the best constant voltage and a dp feedback "
                                         "(docs/robust.md)")] = False,
    scenarios: Annotated[int, typer.Option("--scenarios", min=1, help="--robust: rigs the robust profile is "
                                           "solved for (the nominal one included)")] = 8,
    draws: Annotated[int, typer.Option("--draws", min=1, help="--robust: Monte Carlo rigs drawn from "
                                       "\\[uncertainty]")] = 200,
    seed: Annotated[int, typer.Option("--seed", help="--robust: seed of the Monte Carlo draws and the sensor "
                                      "noise (the same seed gives the same draws)")] = 0,
    spread: Annotated[Optional[float], typer.Option("--spread", help="--robust: distance of the scenarios in "
                                                    "standard uncertainties (default \\[robust] scenario_spread)")] = None,
    frontier: Annotated[str, typer.Option("--frontier", help="--robust: robustness levels (multiples of the "
                                          "scenario spread) of the frontier, each with its own Monte Carlo, "
                                          "comma-separated; 'none' skips them")] = "0.25,0.5,1.5",
    ramp_draws: Annotated[int, typer.Option("--ramp-draws", min=0, help="--robust: training rigs (seed + 1) of the "
                                            "leak-balancing ramp on the nominal optimum; 0 skips it")] = 40,
    loop_draws: Annotated[int, typer.Option("--loop-draws", min=1, help="--robust: training rigs (seed + 1) on "
                                            "which the dp loop's gains are tuned")] = 40,
    workers: Annotated[Optional[int], typer.Option("--workers", min=1, help="--robust: worker processes of the "
                                                   "Monte Carlo's local Dask cluster (default: the cores)")] = None,
    set_: SetOpt = None,
    params: ParamsOpt = None,
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Also print the verification runs and the "
                                          "solver figures")] = False,
    quiet: QuietOpt = False,
    json_: JsonOpt = False,
):
    """Find the control-voltage profile that keeps |dp| <= dp_max longest (or, with --objective uncertainty,
    that calibrates with the smallest u(f)); verify it by simulation."""
    from fcopt.design.collocation import check_options
    from fcopt.design.optimize import optimize_problem
    from fcopt.plots import save_optimize_plots
    from fcopt.simulate import CSV_COLUMNS

    prob = load(problem, set_, params)
    given = {"margin_pa": margin_pa, "max_refinements": max_refinements}
    if objective is Objective.uncertainty and method is Method.shooting:
        raise InputError("--objective uncertainty: needs --method collocation (the shape search maximises the "
                         "measuring time)")
    options = ({"max_simulations": shooting_budget or SHOOTING_BUDGET} if method is Method.shooting else
               {"jit": jit, "linear_solver": linear_solver, **{k: v for k, v in given.items() if v is not None}})
    if objective is Objective.uncertainty:
        options["objective"] = objective.value
    if method is Method.collocation:
        check_options(options)
    check_output_size(prob, columns=len(CSV_COLUMNS), files="trajectory.csv and baseline.csv each")
    if robust:
        if method is not Method.collocation:
            raise OptionError("--robust: needs --method collocation (the multi-scenario problem is a collocation "
                              "problem)")
        if objective is Objective.uncertainty:
            raise OptionError("--robust with --objective uncertainty: the robust problem maximises the common "
                              "measuring time; give one of them")
        if spread is not None and not spread > 0:
            raise OptionError(f"--spread {spread:g}: expected a value > 0")
        levels = _levels(frontier)
        _run_robust(prob, out, options, scenarios, draws, seed, spread, levels, workers, quiet, json_, verbose,
                    ramp_draws, loop_draws)
        return
    with claim_folder(out, "optimize", prob) as folder:
        with _ProgressView(quiet) as view:
            result = optimize_problem(prob, method=method.value, progress=view, options=options)
            view("writing", {})

            def write(tmp: Path):
                result.write(tmp, run=folder.name)
                save_optimize_plots(result, tmp)

            folder.commit(write)
    s = result.summary()
    if json_:
        print_json(folder.path)
    elif not quiet:
        _print_tables(result, s, prob, method, verbose)
    if not json_:
        u_f = f" u_f={result.calibration['u_f']:.3e}" if result.calibration is not None else ""
        result_line(f"measuring_time_s={result.measuring_time_s:.4f} verified={str(result.verified).lower()}{u_f} "
                    f"results={folder.path}")
    if not result.verified:
        raise VerificationError(f"optimum not verified: {result.verification.message} (results kept in "
                                f"{folder.path})")


def _print_tables(result, s: dict, prob, method: Method, verbose: bool) -> None:
    """The figures a metrologist decides on; with ``verbose`` the checks and solver figures."""
    w = result.simulation.window
    best = result.best_constant
    verdict = ("verified" if result.verified else "NOT VERIFIED") + " by simulation"
    gain_base = s["gain_vs_baseline"]
    edge = f", at the {best.search_edge} of the inverter range" if getattr(best, "search_edge", "") else ""
    rows = [
        ("measuring time", f"{result.measuring_time_s:.3f} s  ({verdict}, |Δp| ≤ {prob.limits.dp_max_pa:g} Pa)"),
        ("gain vs best constant", f"{s['gain_vs_best_constant']:.2f}×  ({best.voltage_v:.3f} V: "
                                  f"{best.measuring_time_s:.3f} s{edge})"),
        ("gain vs baseline", (f"{gain_base:.2f}×" if gain_base is not None else "–")
         + f"  ({prob.baseline.voltage_v:g} V: {result.baseline.measuring_time_s:.3f} s)"),
        ("window", f"{w.start_s:.3f} s .. {w.end_s:.3f} s, s = {w.start_position_m:.3f} .. {w.end_position_m:.3f} m, "
                   f"ended by {w.end_reason}; max |Δp| {w.max_abs_dp_pa:.2f} Pa" if w.duration_s > 0 else
         "never in band"),
        ("validity", w.describe()),
        ("inverter input", "profile_position.csv (voltage by piston position); by time: profile_time.csv"),
        ("kinematic bound", f"{result.bound.bound_s:.3f} s ({100 * s['fraction_of_kinematic_bound']:.1f} % reached); "
                            f"{result.bound.bound_with_leak_s:.3f} s with leakage at the band edge"
         if s["fraction_of_kinematic_bound"] is not None else "–"),
    ]
    if result.objective == "uncertainty":
        rows += _uncertainty_rows(result)
    if not result.verified:
        rows.append(("verification", result.verification.message))
    title = f"fcopt optimize {prob.name} (--method {method.value}" + (
        ", --objective uncertainty)" if result.objective == "uncertainty" else ")")
    console.print(figures_table(title, rows))
    if not verbose:
        console.print(f"wall time {result.wall_time_s:.1f} s; --verbose for the verification runs and the solver "
                      f"figures", highlight=False, soft_wrap=True)
        return
    rows = [(f"check: {run.label}", f"{run.measuring_time_s:.4f} s, max |Δp| {run.max_abs_dp_window_pa:.2f} Pa")
            for run in result.verification.runs]
    rows.append(("spread of the checks", f"{100 * result.verification.spread:.3f} % (tolerance "
                                         f"{100 * result.verification.tolerance:g} %)"))
    rows.append(("grid check over the window", f"max |Δp − Δp(finer grid)| "
                                               f"{result.verification.grid_dp_difference_window_pa:.3g} Pa"))
    for key in ("status", "iterations", "refinements", "build_time_s", "solve_time_s", "n_variables",
                "n_constraints", "predicted_measuring_time_s", "max_abs_dp_between_nodes_pa", "n_simulations"):
        if key in result.solver:
            value = result.solver[key]
            rows.append((key.replace("_", " "), f"{value:.4g}" if isinstance(value, float) else str(value)))
    rows.append(("wall time", f"{result.wall_time_s:.1f} s"))
    console.print(figures_table("verification and solver", rows))


def _uncertainty_rows(result) -> list[tuple[str, str]]:
    """u(f) of the verified profile by `fcopt calibrate`, and the collocation's own figures."""
    st = result.solver
    rows = []
    cal = result.calibration
    if cal is not None:
        top = ", ".join(f"{c['quantity']} {c['contribution'] * 1e6:.0f}" for c in cal["largest_contributions"][:3])
        rows.append(("u(f), fcopt calibrate", f"{cal['u_f'] * 1e6:.1f}e-6 ({cal['uncertainty_method']}), bias "
                                              f"{cal['bias'] * 1e6:+.0f}e-6, {cal['pulses']} pulse intervals; "
                                              f"largest (1e-6): {top}"))
    stage = st.get("time_stage") or {}
    if "predicted_u_f" in st:
        rows.append(("u(f), collocation model", f"{st['predicted_u_f'] * 1e6:.1f}e-6 (from the time optimum's "
                                                f"{stage.get('predicted_u_f', float('nan')) * 1e6:.1f}e-6 at "
                                                f"{stage.get('predicted_measuring_time_s', float('nan')):.3f} s)"))
    return rows


class _StudyLines:
    """Study progress into the optimize progress view: every 10 % of a study's rigs.

    The engine runs the Monte Carlo's schedules and the training rigs of the ramp and the loop
    alike; the stage line before says which, so these lines only count rigs.
    """

    def __init__(self, view):
        self.view = view
        self.last = -1

    def __call__(self, p) -> None:
        todo = max(p.total - p.reused, 1)
        step = int(10 * p.done / todo)
        if step != self.last or p.remaining == 0:
            self.last = step
            self.view("montecarlo", {"message": f"  {p.done}/{todo} rigs simulated ({p.reused} reused, "
                                                f"{p.failed} failed)"})


def _levels(text: str) -> tuple[float, ...]:
    """The --frontier levels: positive numbers, comma-separated, or 'none'."""
    if text.strip().lower() == "none":
        return ()
    try:
        levels = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise OptionError(f"--frontier {text!r}: expected comma-separated numbers > 0 (e.g. 0.5,1.5) or none") from None
    if not all(v > 0 for v in levels):
        raise OptionError(f"--frontier {text!r}: expected levels > 0")
    return levels


def _run_robust(prob, out, options, n_scenarios, n_draws, seed, spread, levels, workers, quiet, json_,
                verbose, ramp_draws: int = 40, loop_draws: int = 40) -> None:
    """``--robust``: the report of :func:`fcopt.studies.robust.robust_report` into the result folder."""
    import shutil
    import tempfile

    from fcopt.commands._study import command_line
    from fcopt.plots import save_optimize_plots
    from fcopt.plots_robust import save_robust_plots
    from fcopt.studies.engine import StudyEngine
    from fcopt.studies.robust import robust_report
    from fcopt.studies.store import STORE_NAME
    from fcopt.studies.uncertainty import uncertain_inputs

    uncertain_inputs(prob)            # an empty [uncertainty] is refused before any work
    with claim_folder(out, "optimize", prob, identity=("robust", n_scenarios, n_draws, seed, spread, ramp_draws,
                                                           loop_draws)) as folder:
        with _ProgressView(quiet) as view, tempfile.TemporaryDirectory() as tmp:
            store = Path(tmp) / STORE_NAME
            with StudyEngine(store, workers=workers, progress=_StudyLines(view)) as engine:
                report = robust_report(prob, engine, n_scenarios=n_scenarios, n_draws=n_draws, seed=seed,
                                       spread=spread, options=options, progress=view, frontier_levels=levels,
                                       command=command_line(), ramp_draws=ramp_draws,
                                       loop_draws=loop_draws)
            view("writing", {})

            def write(tmp_dir: Path):
                report.write(tmp_dir, run=folder.name)
                save_optimize_plots(report.nominal, tmp_dir)
                save_robust_plots(report, tmp_dir)
                shutil.copy(store, tmp_dir / "montecarlo.sqlite")

            folder.commit(write)
    if json_:
        print_json(folder.path, "robust.json")
    elif not quiet:
        _print_robust(report, verbose)
    r = report.robust
    t = report.targets[0]
    if not json_:
        result_line(f"status={report.status.replace(' ', '_')} robust_nominal_s={t.nominal_measuring_time_s:.4f} "
                    f"robust_p5_s={t.p5_s:.4f} best_constant_p5_s={t.best_constant_p5_s:.4f} "
                    f"nominal_optimum_s={report.nominal.measuring_time_s:.4f} verified={str(r.verified).lower()} "
                    + (f"ramp_nominal_s={report.ramp.targets.nominal_measuring_time_s:.4f} "
                       f"ramp_p5_s={report.ramp.targets.p5_s:.4f} " if report.ramp is not None else "")
                    + f"results={folder.path}")
    if not r.verified:
        raise VerificationError(f"robust profile not verified: {r.message} (results kept in {folder.path})")
    if not report.met:
        raise TargetMissedError(f"robust profile misses its targets: p5 {t.p5_s:.3f} s = {t.p5_gain:.2f} x the best "
                                f"constant voltage's (target {t.target_p5_gain:g}), nominal T {100 * t.nominal_share:.1f} "
                                f"% of the optimum's (target {100 * t.target_nominal_share:g} %)"
                                + ("" if report.ramp is None else
                                   f"; the leak-balancing ramp: p5 {report.ramp.targets.p5_s:.3f} s = "
                                   f"{report.ramp.targets.p5_gain:.2f} x, nominal T "
                                   f"{100 * report.ramp.targets.nominal_share:.1f} %")
                                + f"; the frontier is in {folder.path}/robust.json and frontier.png")


def _short_windows(counts: dict[str, int], most: int = 2) -> str:
    """" · short windows limited by leak budget 90, dp above band 4" (the commonest first)."""
    if not counts:
        return ""
    return " · short windows limited by " + ", ".join(f"{why} {n}" for why, n in list(counts.items())[:most])


def _print_robust(report, verbose: bool) -> None:
    """The figures a metrologist decides on: targets, the distributions, the scenarios."""
    r = report.robust
    prob = report.problem
    t_pos, t_time = report.targets
    rows = [
        ("status", f"{report.status} (decided on the profile by position, the inverter's input)"),
        ("nominal optimum", f"{report.nominal.measuring_time_s:.3f} s (verified: {str(report.nominal.verified).lower()})"),
        ("robust profile, nominal rig", f"{t_pos.nominal_measuring_time_s:.3f} s by position "
                                        f"({100 * t_pos.nominal_share:.1f} % of the optimum; target "
                                        f"{100 * t_pos.target_nominal_share:g} %), {t_time.nominal_measuring_time_s:.3f} s "
                                        "by time"),
        ("robust p5 / best constant p5", f"{t_pos.p5_gain:.2f}× by position, {t_time.p5_gain:.2f}× by time (target "
                                         f"{t_pos.target_p5_gain:g}×)"),
        ("common window", f"{r.predicted_measuring_time_s:.3f} s over {len(r.checks)} scenarios (shortest simulated "
                          f"{r.min_scenario_measuring_time_s:.3f} s)"),
        ("scenarios", ", ".join(c.name for c in r.checks)),
        ("dp loop", f"on the nominal optimum by position: kp {report.tuning.gains.kp_v_per_pa:g} V/Pa, ki "
                    f"{report.tuning.gains.ki_v_per_pa_s:g} V/(Pa s) (tuned on {report.loop_training_rigs} training "
                    f"rigs), noise {prob.feedback.dp_noise_pa:g} Pa, delay {prob.feedback.inverter_delay_s:g} s"),
        ("robust solve", f"{r.solver['wall_time_s']:.1f} s ({r.solver['iterations']} iterations, "
                         f"{r.solver['n_variables']} variables)"),
    ]
    if report.ramp is not None:
        rc, d = report.ramp, report.ramp.design
        rows += [("leak-balancing ramp", f"{1e3 * d.ramp.start_offset_v:+.0f} mV to s = {d.ramp.ramp_start_m:.2f} m, "
                                         f"linear to {1e3 * d.ramp.end_offset_v:+.0f} mV at s = {d.ramp.ramp_end_m:.2f} m "
                                         f"({d.evaluations} profiles on {d.training_measuring_time_s.size} training "
                                         f"rigs, {d.wall_time_s:.0f} s)"),
                 ("ramp, nominal rig", f"{rc.targets.nominal_measuring_time_s:.3f} s "
                                       f"({100 * rc.targets.nominal_share:.1f} % of the optimum; "
                                       f"{'verified' if rc.verification.verified else 'NOT verified'})"),
                 ("ramp p5 / best constant p5", f"{rc.targets.p5_gain:.2f}× (target {rc.targets.target_p5_gain:g}×)")]
    mc = report.montecarlo
    loop, constant = mc.get("feedback"), mc.get("best_constant")
    if constant.p5 > 0:
        # the loop is no profile and has no target; its ratio says whether a loop would serve better
        rows.append(("dp loop p5 / best constant p5", f"{loop.p5 / constant.p5:.2f}× (a loop, beside the profiles)"))
    console.print(figures_table(f"fcopt optimize --robust {prob.name}", rows))
    # the interval's own coverage: with few draws the sample's extremes cover far less than 95 %
    rows = [(d.label, f"p5 {d.p5:.3f} s ({100 * min(cov, 0.95):.0f} %: {lo:.2f}–{hi:.2f}) · "
                      f"p50 {d.p50:.3f} s · p95 {d.p95:.3f} s · ≥ {d.required_s:g} s: "
                      f"{100 * d.share_required:.0f} %" + (f" · failed {d.n_failed}" if d.n_failed else "")
                      + _short_windows(d.short_limited_by))
            for d in mc.distributions for lo, hi, cov in [d.percentile_interval()]]
    console.print(figures_table(f"Monte Carlo: {len(mc.draws.cases)} rigs, seed {mc.draws.seed}", rows))
    if len(report.frontier) > 2 or verbose:
        rows = [(f"level {p.level:g} (spread {p.spread:g} u)",
                 f"nominal T {p.nominal_measuring_time_s:.3f} s, p5 {p.p5_position_s:.3f} s by position, "
                 f"{p.p5_time_s:.3f} s by time" + (f"; {shortened(p.message, 'robust.json')}" if p.message else "")
                 if math.isfinite(p.nominal_measuring_time_s) else f"not solved: {shortened(p.message, 'robust.json')}")
                for p in report.frontier]
        console.print(figures_table("frontier", rows))
    console.print(f"wall time {report.wall_time_s:.1f} s", highlight=False)


def register(app: typer.Typer) -> None:
    """Add the command to the app."""
    app.command()(optimize)
