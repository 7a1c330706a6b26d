"""`fcopt sensitivity`: which rig coefficients a profile's measuring time depends on."""

from __future__ import annotations

from enum import Enum
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.table import Table

from fcopt.commands._common import JsonOpt, print_json, result_line, ParamsOpt, ProblemArg, QuietOpt, SetOpt, console, handle_errors, load
from fcopt.commands._study import (RetryOpt, SchedulerOpt, SeedOpt, StudyOutOpt, StudyProgressView, WorkersOpt,
                                   command_line, study_folder)
from fcopt.commands.sweep import schedule_from_options
from fcopt.errors import OptionError


class GlobalMethod(str, Enum):
    """Global sensitivity methods."""

    none = "none"
    morris = "morris"
    sobol = "sobol"


def _split(values: list[str] | None) -> list[str]:
    return [v.strip() for text in values or () for v in text.split(",") if v.strip()]


@handle_errors
def sensitivity(
    problem: ProblemArg,
    profile: Annotated[Optional[Path], typer.Option("--profile", help="Voltage profile CSV (t_s,u_v by time or "
                                                    "s_m,u_v by piston position, as fcopt optimize writes)")] = None,
    constant_voltage: Annotated[Optional[float], typer.Option("--constant-voltage", help="A constant control "
                                                              "voltage in V (default, without --profile: the "
                                                              "\\[baseline] voltage)")] = None,
    optimal: Annotated[bool, typer.Option("--optimal", help="Sensitivity of the optimum instead: dT*/dp of the "
                                          "optimal measuring time from the NLP's parametric sensitivity (envelope "
                                          "theorem), checked by re-optimisation")] = False,
    fd_keys: Annotated[Optional[int], typer.Option("--fd-keys", min=0, help="--optimal: keys (largest "
                                                   "elasticities) checked by central differences of warm-started "
                                                   "re-optimisation (default 5)")] = None,
    keys: Annotated[Optional[list[str]], typer.Option("--keys", help="Coefficients to study, comma-separated or "
                                                      "repeated (default: every key of \\[uncertainty]; with "
                                                      "--optimal every NLP parameter)")] = None,
    multiples: Annotated[str, typer.Option("--multiples", help="Multiples of the standard uncertainty, each "
                                           "simulated both ways")] = "1,2,3",
    loss: Annotated[float, typer.Option("--loss", help="Share of the measuring time whose loss defines a "
                                        "coefficient's tolerance")] = 0.1,
    local: Annotated[bool, typer.Option("--local/--no-local", help="One-at-a-time analysis: T at the multiples "
                                        "and the tolerances")] = True,
    global_: Annotated[GlobalMethod, typer.Option("--global", help="Global indices with SALib over the joint "
                                                  "uncertainty: morris (N (G+1) runs) or sobol (N (G+2) runs)")]
    = GlobalMethod.none,
    samples: Annotated[Optional[int], typer.Option("--samples", min=2, help="N of the global design (default: "
                                                   "10 Morris trajectories, 64 Sobol' base points)")] = None,
    seed: SeedOpt = 0,
    workers: WorkersOpt = None,
    scheduler: SchedulerOpt = None,
    retry_failed: RetryOpt = False,
    out: StudyOutOpt = None,
    set_: SetOpt = None,
    params: ParamsOpt = None,
    quiet: QuietOpt = False,
    json_: JsonOpt = False,
):
    """Sensitivity of a fixed profile's measuring time to the rig coefficients (or, with
    --optimal, of the optimal measuring time).

    One at a time: T at +-1, 2, 3 standard uncertainties and each coefficient's tolerance (the
    smallest change each way that costs --loss of T), tornado plot, table sorted by tolerance.
    With --global: Sobol' or Morris indices over the \\[uncertainty] section or a fit's
    covariance (--params fitted.toml with its fit.json). Writes sensitivity.json,
    sensitivity.md, sensitivity.csv, cases.csv/.parquet, plots and study.sqlite (resumable).
    With --optimal: dT*/dp of the verified optimum for every NLP parameter (envelope theorem,
    strict complementarity and LICQ checked, central differences of re-optimisation for the
    --fd-keys largest); writes sensitivity.json/.md/.csv, elasticities.png and optimum/.
    """
    from fcopt.plots_studies import save_sensitivity_plots
    from fcopt.results import provenance
    from fcopt.studies.engine import StudyEngine
    from fcopt.studies.export import study_table, write_json_file, write_table_csv, write_table_parquet, write_text
    from fcopt.studies.sensitivity import global_cases, global_sensitivity, local_sensitivity
    from fcopt.studies.store import STORE_NAME
    from fcopt.studies.uncertainty import uncertain_inputs, with_fit_uncertainty

    if profile is not None and constant_voltage is not None:
        raise OptionError("--profile and --constant-voltage: give one of them, not both")
    if optimal:
        if profile is not None or constant_voltage is not None:
            raise OptionError("--optimal: the profile is the optimum's; drop --profile/--constant-voltage")
        if global_ is not GlobalMethod.none:
            raise OptionError("--optimal with --global: run the global study on a fixed profile (--profile)")
        if workers is not None or scheduler is not None:
            raise OptionError("--optimal runs in this process (one optimisation, warm-started re-solves); drop "
                              "--workers/--scheduler")
        return _optimal(problem, set_, params, _split(keys) or None, 5 if fd_keys is None else fd_keys, out, quiet,
                        json_)
    if fd_keys is not None:
        raise OptionError("--fd-keys: only with --optimal")
    if not local and global_ is GlobalMethod.none:
        raise OptionError("--no-local without --global: nothing to do")
    try:
        mults = [float(m) for m in multiples.split(",") if m.strip()]
    except ValueError:
        raise OptionError(f"--multiples {multiples!r}: expected numbers, e.g. 1,2,3") from None
    if not mults or any(m <= 0 for m in mults):
        raise OptionError(f"--multiples {multiples!r}: expected positive multiples of u, e.g. 1,2,3")
    prob = with_fit_uncertainty(load(problem, set_, params), params or ())
    key_list = _split(keys) or None
    inputs = uncertain_inputs(prob, key_list)          # every key has a standard uncertainty, before any work
    schedule = schedule_from_options(prob, profile, constant_voltage)
    n_global = samples if samples is not None else (64 if global_ is GlobalMethod.sobol else 10)
    if global_ is not GlobalMethod.none:
        global_cases(prob, inputs, global_.value, n_global, seed)    # a bad N or draw: an error before any work
    folder = study_folder(out, prob.name, "sensitivity")
    command = command_line()
    local_result = glob = None
    with StudyProgressView(f"sensitivity {prob.name}", quiet or json_) as view, StudyEngine(
            folder / STORE_NAME, workers=workers, scheduler=scheduler, progress=view,
            retry_failed=retry_failed) as engine:
        def stage(name: str) -> None:
            view.label = f"sensitivity {prob.name}: {name}"

        if local:
            local_result = local_sensitivity(prob, engine, schedule=schedule, keys=key_list, multiples=mults,
                                             loss=loss, command=command, stage=stage)
        if global_ is not GlobalMethod.none:
            glob = global_sensitivity(prob, engine, method=global_.value, n=n_global, seed=seed, schedule=schedule,
                                      keys=key_list, command=command, stage=stage)
    summary = {"command": "sensitivity", "problem": prob.name,
               "uncertainty": prob.uncertainty.to_dict(),
               "local": None if local_result is None else local_result.summary(),
               "global": None if glob is None else glob.summary(),
               "store": STORE_NAME, "provenance": provenance(prob)}
    md = [f"# fcopt sensitivity {prob.name}", ""]
    if local_result is not None:
        md += ["## One coefficient at a time", "", local_result.markdown()]
        write_table_csv(local_result.table(), folder / "sensitivity.csv")
    if glob is not None:
        md += ["## Global", "", glob.markdown()]
    studies = list(local_result.studies if local_result else ()) + ([glob.study] if glob else [])
    rows = [row for s in studies for row in study_table(s)]
    columns = list(dict.fromkeys(k for row in rows for k in row))
    rows = [{k: row.get(k) for k in columns} for row in rows]
    write_table_csv(rows, folder / "cases.csv")
    write_table_parquet(rows, folder / "cases.parquet")
    write_json_file(folder / "sensitivity.json", summary)
    write_text(folder / "sensitivity.md", "\n".join(md))
    save_sensitivity_plots(local_result, glob, folder)
    if json_:
        print_json(folder, "sensitivity.json")
        return
    if not quiet and local_result is not None:
        table = Table(title=f"fcopt sensitivity {prob.name}: T0 = {local_result.nominal_measuring_time_s:.3f} s, "
                            f"tolerance = change that costs {100 * loss:g} % of T", title_justify="left")
        for col in ("key", "u", "T(−u) / s", "T(+u) / s", "tolerance down", "tolerance up"):
            table.add_column(col, justify="left" if col == "key" else "right", no_wrap=True)
        from fcopt.studies.sensitivity import format_tolerance

        for k in local_result.by_tolerance():
            table.add_row(k.key, f"{k.standard_uncertainty:.3g}", f"{k.at(-1.0):.3f}", f"{k.at(1.0):.3f}",
                          format_tolerance(k.down, reason=False), format_tolerance(k.up, reason=False))
        table.caption = ("'>': no such loss up to the search's limit (100 % of the value) or the end of the "
                         "key's valid range; sensitivity.md gives which")
        console.print(table)
    if not quiet and glob is not None:
        console.print(glob.markdown(), highlight=False, soft_wrap=True)
    n_sim = (local_result.n_simulations if local_result else 0) + (glob.n_cases + 1 if glob else 0)
    tightest = local_result.by_tolerance()[0] if local_result and local_result.keys else None
    extra = f" tightest={tightest.key}" if tightest is not None else ""
    result_line(f"simulations={n_sim}{extra} results={folder}")


def _optimal(problem: Path, set_, params, keys, fd_keys: int, out, quiet: bool, json_: bool) -> None:
    """``--optimal``: dT*/dp of the verified optimum (:mod:`fcopt.studies.optimum`)."""
    from fcopt.commands._common import Stages, claim_folder
    from fcopt.errors import VerificationError
    from fcopt.plots_studies import plot_optimum_elasticities
    from fcopt.plots import _plt
    from fcopt.results import provenance
    from fcopt.studies.export import write_json_file, write_table_csv, write_text
    from fcopt.studies.optimum import _resolve_keys, optimum_sensitivity

    prob = load(problem, set_, params)
    _resolve_keys(prob, keys)                     # a key that is no NLP parameter: exit 2 before any work
    texts = {"baseline": "simulating the baseline", "best-constant": "searching the best constant voltage",
             "collocation": "optimising (collocation)", "verify": "verifying the optimum by simulation"}
    with claim_folder(out, "sensitivity-optimal", prob) as folder, Stages("sensitivity", quiet or json_) as stages:
        def progress(stage: str, info: dict) -> None:
            if stage == "ipopt":
                return
            text = info.get("message", "") if stage in ("sensitivity",) else texts.get(stage, stage)
            stages.stage(text)

        result = optimum_sensitivity(prob, keys=keys, fd_keys=fd_keys, progress=progress)
        stages.stage("writing results")
        opt = result.optimize_result
        summary = {"command": "sensitivity", "mode": "optimal", **result.summary(),
                   "provenance": provenance(prob, solver={"collocation": result.settings["collocation"],
                                                          "tight_ipopt": result.settings["tight_ipopt"]},
                                            discretisation=opt.solver.get("discretisation", {}),
                                            wall_time_s=result.timing["total"])}

        def write(tmp: Path) -> None:
            write_json_file(tmp / "sensitivity.json", summary)
            write_text(tmp / "sensitivity.md", f"# fcopt sensitivity --optimal {prob.name}\n\n{result.markdown()}\n")
            write_table_csv(result.table(), tmp / "sensitivity.csv")
            (tmp / "optimum").mkdir()
            opt.write(tmp / "optimum", run=folder.name)
            plt = _plt()
            ax = plot_optimum_elasticities(result)
            ax.figure.savefig(tmp / "elasticities.png", dpi=120)
            plt.close(ax.figure)

        folder.commit(write)
    if json_:
        print_json(folder.path, "sensitivity.json")
    elif not quiet:
        c = result.conditions
        table = Table(title=f"fcopt sensitivity --optimal {prob.name}: T* = {result.nlp_measuring_time_s:.4f} s (NLP), "
                            f"{result.verified_measuring_time_s:.4f} s verified", title_justify="left")
        for col in ("key", "value", "dT*/dp", "elasticity", "FD check"):
            table.add_column(col, justify="left" if col in ("key", "FD check") else "right", no_wrap=col != "FD check")
        for k in result.keys[:max(10, fd_keys)]:
            ch = k.check
            table.add_row(k.key, f"{k.value:.6g}", f"{k.dT_dp:.4g}", f"{k.elasticity:.4g}",
                          "–" if ch is None else f"{'ok' if ch.agrees else 'DIFFERS'} ({100 * ch.error_T:.2f} %)"
                          + (f": {ch.note}" if ch.note else ""))
        table.caption = (f"strict complementarity {'holds' if c.strict_complementarity else 'fails'} "
                         f"({c.n_weakly_active} weakly active), LICQ {'holds' if c.licq else 'fails'} (rank deficiency "
                         f"{c.rank_deficiency}); all {len(result.keys)} keys and the conditions: sensitivity.md")
        console.print(table)
    if not json_:
        top = result.keys[0] if result.keys else None
        extra = f" largest={top.key} elasticity={top.elasticity:.4g}" if top is not None else ""
        result_line(f"measuring_time_s={result.verified_measuring_time_s:.4f} checks_agree="
                    f"{str(result.all_agree).lower()}{extra} results={folder.path}")
    if not result.verified:
        raise VerificationError(f"optimum not verified: {opt.verification.message} (results kept in {folder.path})")


def register(app: typer.Typer) -> None:
    """Add the command to the app."""
    app.command()(sensitivity)
