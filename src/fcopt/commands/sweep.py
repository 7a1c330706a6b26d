"""`fcopt sweep`: many cases of one task over a grid or a sample of problem keys, on Dask."""

from __future__ import annotations

from enum import Enum
from pathlib import Path
from typing import Annotated, Optional

import typer

from fcopt.commands._common import JsonOpt, print_json, result_line, ParamsOpt, ProblemArg, QuietOpt, SetOpt, console, figures_table, handle_errors, load
from fcopt.commands._study import (RetryOpt, SchedulerOpt, SeedOpt, StudyOutOpt, StudyProgressView, WorkersOpt,
                                   command_line, study_folder)
from fcopt.errors import InputError, OptionError


class Design(str, Enum):
    """Space-filling designs of --sample."""

    lhs = "lhs"
    sobol = "sobol"


class Method(str, Enum):
    """Optimisation methods of --task optimize."""

    collocation = "collocation"
    shooting = "shooting"


def schedule_from_options(prob, voltage: Path | None, constant_voltage: float | None):
    """The schedule of --voltage / --constant-voltage (None: each case's baseline voltage)."""
    from fcopt.simulate import ConstantVoltage, read_voltage_profile

    if constant_voltage is not None and voltage is not None:
        raise InputError("--constant-voltage and --voltage: give one of them, not both")
    inv = prob.inverter
    if voltage is not None:
        return read_voltage_profile(voltage, min_voltage_v=inv.min_voltage_v, max_voltage_v=inv.max_voltage_v)
    if constant_voltage is not None:
        if not inv.min_voltage_v <= constant_voltage <= inv.max_voltage_v:
            raise InputError(f"--constant-voltage {constant_voltage:g}: expected a voltage within the inverter range "
                             f"[{inv.min_voltage_v:g}, {inv.max_voltage_v:g}] V")
        return ConstantVoltage(constant_voltage)
    return None


@handle_errors
def sweep(
    problem: ProblemArg,
    vary: Annotated[list[str], typer.Option("--vary", help="A varied key: KEY=V1,V2,... or KEY=START:STOP:N "
                                            "(with --sample: KEY=START:STOP); repeatable, the grid is their "
                                            "product", show_default=False)],
    sample: Annotated[Optional[int], typer.Option("--sample", min=2, help="Draw N space-filling points in the "
                                                  "box of the --vary ranges instead of a grid")] = None,
    design: Annotated[Design, typer.Option("--design", help="Design of --sample: Latin hypercube or scrambled "
                                           "Sobol' points (N a power of 2)")] = Design.lhs,
    seed: SeedOpt = 0,
    task: Annotated[str, typer.Option("--task", help="What each case computes: simulate (the schedule below) or "
                                      "optimize (fcopt optimize)")] = "simulate",
    voltage: Annotated[Optional[Path], typer.Option("--voltage", help="simulate: voltage profile CSV, t_s,u_v (by "
                                                    "time) or s_m,u_v (by piston position)")] = None,
    constant_voltage: Annotated[Optional[float], typer.Option("--constant-voltage", help="simulate: constant "
                                                              "control voltage in V (default: each case's "
                                                              "\\[baseline] voltage_v)")] = None,
    method: Annotated[Method, typer.Option("--method", help="optimize: collocation or shooting")] = Method.collocation,
    workers: WorkersOpt = None,
    scheduler: SchedulerOpt = None,
    retry_failed: RetryOpt = False,
    out: StudyOutOpt = None,
    set_: SetOpt = None,
    params: ParamsOpt = None,
    quiet: QuietOpt = False,
    json_: JsonOpt = False,
):
    """Run a task over a grid or a space-filling sample of problem keys on a Dask cluster.

    Writes study.sqlite (every case, resumable), results.csv and results.parquet, summary.json,
    summary.md and plots; re-running with the same --out computes only what is missing.
    """
    from fcopt.plots_studies import MAX_SERIES, save_sweep_plots
    from fcopt.studies.engine import StudyEngine
    from fcopt.studies.export import study_table, write_json_file, write_table_csv, write_table_parquet, write_text
    from fcopt.studies.store import STORE_NAME
    from fcopt.studies.sweep import check_cases, make_design, run_sweep
    from fcopt.studies.tasks import make_task, task_names

    if task not in task_names():
        raise OptionError(f"--task {task!r}: expected one of {', '.join(task_names())}")
    if task != "simulate" and (voltage is not None or constant_voltage is not None):
        raise OptionError(f"--voltage/--constant-voltage: only for --task simulate (the task is {task})")
    prob = load(problem, set_, params)
    plan = make_design(vary, prob, sample=sample, design=design.value, seed=seed)
    check_cases(prob, plan)
    schedule = schedule_from_options(prob, voltage, constant_voltage)
    the_task = make_task(task, schedule=schedule, method=method.value)
    folder = study_folder(out, prob.name, "sweep")
    label = f"sweep {prob.name} ({task}, {len(plan.cases)} cases)"
    with StudyProgressView(label, quiet or json_) as view, StudyEngine(folder / STORE_NAME, workers=workers,
                                                              scheduler=scheduler, progress=view,
                                                              retry_failed=retry_failed) as engine:
        # time series are plotted for small sweeps only; larger ones keep them in the store
        result = run_sweep(prob, plan, the_task, engine, command=command_line(),
                           series=len(plan.cases) <= MAX_SERIES)
    rows = study_table(result.study)
    write_table_csv(rows, folder / "results.csv")
    write_table_parquet(rows, folder / "results.parquet")
    write_json_file(folder / "summary.json", result.summary())
    write_text(folder / "summary.md", result.markdown())
    save_sweep_plots(result, folder)
    s = result.summary()
    st = result.study
    if json_:
        print_json(folder, "summary.json")
        return
    if not quiet:
        table_rows = [("cases", f"{len(st.cases)} ({st.n_computed} computed, {st.n_reused} from the store)"),
                      ("statuses", ", ".join(f"{k} {v}" for k, v in st.statuses().items())),
                      ("workers", f"{st.workers} (Dask {'scheduler ' + scheduler if scheduler else 'LocalCluster'})"
                       if st.workers else "none needed"),
                      ("wall time", f"{st.wall_time_s:.1f} s")]
        best = s["best_case"]
        if best is not None:
            where = ", ".join(f"{k}={v!r}" for k, v in best["overrides"].items())
            table_rows.insert(2, ("longest measuring time", f"{best['measuring_time_s']:.3f} s at {where}"))
        for f in s["failures"][:5]:
            where = ", ".join(f"{k}={v!r}" for k, v in f["overrides"].items())
            table_rows.append((f"{f['status']}: case {f['case']}", f"{where}: {f['message'][:120]}"))
        console.print(figures_table(f"fcopt sweep {prob.name} (--task {task}, {plan.design})", table_rows))
    result_line(f"cases={len(st.cases)} computed={st.n_computed} reused={st.n_reused} failed={st.n_failed} "
                f"results={folder}")


def register(app: typer.Typer) -> None:
    """Add the command to the app."""
    app.command()(sweep)
