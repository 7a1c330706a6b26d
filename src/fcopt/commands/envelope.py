"""`fcopt envelope`: measuring times over flow x inlet pressure x medium, and the highest usable flow."""

from __future__ import annotations

from typing import Annotated, Optional

import typer

from fcopt.commands._common import (JsonOpt, ParamsOpt, ProblemArg, QuietOpt, SetOpt, console, figures_table,
                                    handle_errors, load, print_json, result_line, shortened)
from fcopt.commands._study import (RetryOpt, SchedulerOpt, StudyOutOpt, StudyProgressView, WorkersOpt, command_line,
                                   study_folder)
from fcopt.studies.envelope_robust import DEFAULT_DRAWS, DEFAULT_SCENARIOS


@handle_errors
def envelope(
    problem: ProblemArg,
    flow: Annotated[str, typer.Option("--flow", help="Flow axis in m3/h: START:STOP:N or Q1,Q2,...",
                                      show_default=False)],
    required_time_s: Annotated[Optional[float], typer.Option(
        "--required-time-s", help="Measuring time a calibration needs (s): the headline is the highest flow that "
        "gives it (default: the problem's robust.required_measuring_time_s)", show_default=False)] = None,
    pressure: Annotated[Optional[str], typer.Option("--pressure", help="Inlet pressures in bar (absolute): "
                                                    "START:STOP:N or P1,P2,... (default: the problem's)")] = None,
    medium: Annotated[Optional[str], typer.Option("--medium", help="Media, e.g. air,natural-gas-typical "
                                                  "(default: the problem's)")] = None,
    robust: Annotated[bool, typer.Option("--robust", help="Also, at every point with a verified optimum, the "
                                         "robust profile (multi-scenario collocation) and the Monte Carlo p5 of "
                                         "its measuring time, with its headline flow (docs/envelope.md)")] = False,
    scenarios: Annotated[int, typer.Option("--scenarios", min=1, help="--robust: rigs of the robust problem per "
                                           "point, the nominal one included (a solve takes 1-2 min with 2, "
                                           "~10 with 8)")] = DEFAULT_SCENARIOS,
    draws: Annotated[int, typer.Option("--draws", min=1, help="--robust: Monte Carlo rigs per point, drawn "
                                       "from the problem's uncertainty section")] = DEFAULT_DRAWS,
    seed: Annotated[int, typer.Option("--seed", help="--robust: seed of the draws (the same rigs at every "
                                      "point)")] = 0,
    spread: Annotated[Optional[float], typer.Option("--spread", help="--robust: distance of the scenarios in "
                                                    "standard uncertainties (default: the problem's "
                                                    "robust.scenario_spread)")] = None,
    bisection_steps: Annotated[int, typer.Option("--bisection-steps", min=0, help="Bisection rounds of each "
                                                 "headline flow once the grid brackets it (each halves it)")] = 5,
    workers: WorkersOpt = None,
    scheduler: SchedulerOpt = None,
    retry_failed: RetryOpt = False,
    out: StudyOutOpt = None,
    set_: SetOpt = None,
    params: ParamsOpt = None,
    quiet: QuietOpt = False,
    json_: JsonOpt = False,
):
    """The operating envelope: best constant voltage, verified optimal profile and kinematic bound
    at every flow x pressure (x medium), and the highest flow that still gives --required-time-s.

    Writes study.sqlite (resumable: the same --out computes only what is missing), envelope.csv,
    envelope.json (headline and provenance), profiles/<flow>-<pressure>.csv with profiles/index.csv,
    and plots. With --robust also profiles/<flow>-<pressure>-robust.csv and the robust headline
    (highest flow whose robust profile keeps a Monte Carlo p5 >= --required-time-s).
    """
    from fcopt.plots_envelope import save_envelope_plots
    from fcopt.studies.engine import StudyEngine, default_workers
    from fcopt.studies.envelope import EnvelopePointTask, make_plan, run_envelope, write_envelope
    from fcopt.studies.envelope_robust import RobustOptions
    from fcopt.studies.store import STORE_NAME

    prob = load(problem, set_, params)
    plan = make_plan(prob, flow, pressure_bar=pressure, media=medium, required_time_s=required_time_s,
                     bisection_steps=bisection_steps)
    rob = (RobustOptions.for_problem(prob, n_scenarios=scenarios, n_draws=draws, seed=seed, spread=spread)
           if robust else None)
    task = EnvelopePointTask(reference_flow_m3_per_h=plan.flows_m3_per_h[0], required_time_s=plan.required_time_s,
                             robust=rob)
    folder = study_folder(out, prob.name, "envelope")
    folder.mkdir(parents=True, exist_ok=True)
    n = len(plan.chains()) * len(plan.flows_m3_per_h)
    # the bisection of the headlines adds points after the grid's: the counts below grow past n
    label = f"envelope {prob.name} ({n} grid points" + (", then the headlines' bisection)" if plan.bisection_steps
                                                        else ")")
    parallel = workers or (default_workers() if scheduler is None else 4)
    with StudyProgressView(label, quiet or json_) as view, StudyEngine(folder / STORE_NAME, workers=workers,
                                                              scheduler=scheduler, progress=view,
                                                              retry_failed=retry_failed) as engine:
        result = run_envelope(prob, plan, engine, task=task, command=command_line(), parallel=parallel,
                              progress=view)
    write_envelope(result, folder, run=folder.name)
    save_envelope_plots(result.rows(), result.summary(), folder)
    if json_:
        print_json(folder, "envelope.json")
        return
    if not quiet:
        rows = [("points", f"{len(result.points)} ({result.n_computed} computed, {result.n_reused} from the store)"),
                ("statuses", ", ".join(f"{k} {v}" for k, v in result.statuses().items())),
                ("wall time", f"{result.wall_time_s:.1f} s")]
        if result.second_starts:
            rows.append(("second starts", "; ".join(
                f"{s.flow_m3_per_h:.4g} m3/h, {s.pressure_pa / 1e5:.4g} bar{'' if len(plan.media) == 1 else ', ' + s.medium}: "
                f"{s.first_status}, from {s.from_flow_m3_per_h:.4g} m3/h {s.status}" for s in result.second_starts)))
        for h in result.headlines:
            where = f"{h.medium}, {h.pressure_pa / 1e5:.4g} bar"
            value = "below the lowest flow" if h.max_flow_m3_per_h is None else f"{h.max_flow_m3_per_h:.4g} m3/h"
            if h.gaps_m3_per_h:     # holes below the max flow, before the limit's text is cut
                value += f" (not at {', '.join(f'{q:.4g}' for q in h.gaps_m3_per_h)} m3/h)"
            rows.append((f"max flow ({h.kind}), {where}", f"{value}; {shortened(h.limit, 'envelope.json')}"))
        console.print(figures_table(f"fcopt envelope {prob.name} (T_req {plan.required_time_s:g} s)", rows))
    heads = " ".join(f"max_flow_{h.kind}={h.max_flow_m3_per_h}" for h in result.headlines)
    st = result.statuses()
    result_line(f"points={len(result.points)} computed={result.n_computed} reused={result.n_reused} "
                f"infeasible={st.get('infeasible', 0)} {heads} results={folder}")


def register(app: typer.Typer) -> None:
    """Add the command to the app."""
    app.command()(envelope)
