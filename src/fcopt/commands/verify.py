"""`fcopt verify`: verification of the plant model (paper §4, seed 000's time-step study)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from fcopt.commands._common import (JsonOpt, OutOpt, ParamsOpt, ProblemArg, QuietOpt, SetOpt, check_output_size,
                                    claim_folder, console, err_console, handle_errors, load, print_json, result_line)
from fcopt.errors import InputError


@handle_errors
def verify(
    problem: ProblemArg,
    out: OutOpt = None,
    quick: Annotated[bool, typer.Option("--quick", help="Skip the 32-cell grid, rtol 1e-10 and the BDF-order-5 "
                                        "runs (about half the time)")] = False,
    study: Annotated[Optional[list[str]], typer.Option("--study", help="Run only this study (repeatable): "
                                                       "tolerance, grid, pipe_grid, settings, voltage, rise_time, "
                                                       "flow, initial_state, solver")] = None,
    set_: SetOpt = None,
    params: ParamsOpt = None,
    quiet: QuietOpt = False,
    json_: JsonOpt = False,
):
    """Verify the plant model: tolerances, grids, the paper's Figs. 6-8, initial states, a second integrator.

    Writes verification.json, verification.md and PNG plots; exits 3 if a check fails.
    """
    from fcopt.results import write_json
    from fcopt.studies import verification

    keys = None
    if study:
        keys = list(dict.fromkeys(study))
        unknown = [k for k in keys if k not in verification.STUDY_KEYS]
        if unknown:
            raise InputError(f"--study {unknown[0]}: unknown study; expected one of "
                             f"{', '.join(verification.STUDY_KEYS)}")
    prob = load(problem, set_, params)
    check_output_size(prob)
    with claim_folder(out, "verify", prob, identity=(quick, *(keys or ()))) as folder:
        interactive = err_console.is_terminal
        with Progress(TextColumn("[bold]verify[/]"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                      TextColumn("{task.description}"), console=err_console, transient=True,
                      disable=quiet or not interactive) as bar:
            task = bar.add_task("building ...", total=None)
            last = {"tenth": -1}

            def progress(done: int, total: int, label: str) -> None:
                bar.update(task, completed=done, total=total, description=escape(label))
                # without a terminal: a plain line at every tenth of the runs
                tenth = 10 * done // max(total, 1)
                if not quiet and not interactive and tenth != last["tenth"]:
                    last["tenth"] = tenth
                    typer.echo(f"fcopt verify: {done}/{total} runs (last: {label})", err=True)

            report = verification.run_verification(prob, quick=quick, studies=keys, progress=progress)

        def write(tmp: Path):
            write_json(tmp / "verification.json", report.summary())
            (tmp / "verification.md").write_text(report.markdown(), encoding="utf-8")
            save_verification_plots(report, tmp)

        folder.commit(write)
    failed = report.failed
    if json_:
        print_json(folder.path, "verification.json")
    else:
        if not quiet:
            table = Table(title=f"fcopt verify {prob.name}{' (quick)' if quick else ''}", title_justify="left")
            for col in ("check", "value", "limit", "result"):
                table.add_column(col, justify="right" if col in ("value", "limit") else "left")
            for c in report.checks:
                table.add_row(c.name, f"{c.value:.3g}", f"{c.limit:.3g}", "pass" if c.passed else "[bold red]FAIL[/]")
            console.print(table)
        result_line(f"verification: {len(report.checks) - len(failed)}/{len(report.checks)} checks pass, "
                    f"{report.wall_time_s:.1f} s, results={folder.path}")
    if failed:
        err_console.print(f"[bold red]error:[/] verification failed: {escape('; '.join(c.name for c in failed))}",
                          highlight=False, soft_wrap=True)
        raise typer.Exit(3)


# ---- plots --------------------------------------------------------------------------------------

def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_verification_plots(report, out_dir: Path) -> list[Path]:
    """PNG figures of a verification report; a study that was not run gives no figure.

    ``velocity_voltage.png``, ``velocity_rise_time.png``, ``dp_flow.png`` (paper Figs. 6-8),
    ``tolerance_convergence.png``, ``grid_convergence.png`` and ``initial_state.png``.
    """
    from fcopt.plots import plot_dp, plot_velocity
    from fcopt.studies.verification import difference_series

    plt = _pyplot()
    from matplotlib.ticker import NullLocator

    out_dir = Path(out_dir)
    keys = {s.key: s for s in report.studies}
    paths: list[Path] = []
    name = report.problem.name

    def save(fig, file):
        paths.append(out_dir / file)
        fig.savefig(paths[-1], dpi=120)
        plt.close(fig)

    def labelled(study):
        return [(f.label, r.trajectory) for f, r in zip(study.runs, study.results) if r is not None]

    for key, file, title in (("voltage", "velocity_voltage.png", "piston velocity for several control voltages "
                              "(paper Fig. 6)"),
                             ("rise_time", "velocity_rise_time.png", "piston velocity for several inverter rise "
                              "times (paper Fig. 7)")):
        if key in keys and labelled(keys[key]):
            ax = plot_velocity(labelled(keys[key]))
            ax.set_title(f"{name}: {title}", fontsize="medium")
            save(ax.figure, file)
    if "flow" in keys and labelled(keys["flow"]):
        s = keys["flow"]
        ax = plot_dp(labelled(s), dp_max_pa=report.problem.limits.dp_max_pa, ylim_pa=(-400.0, 500.0))
        ax.axvspan(*report.plan.dp_window_s, color="0.85", alpha=0.4, zorder=0)
        ax.set_title(f"{name}: Δp for several flows at {report.plan.flow_voltage_v:g} V (paper Fig. 8; grey: window "
                     "of the mean)", fontsize="medium")
        save(ax.figure, "dp_flow.png")
    if "tolerance" in keys:
        s = keys["tolerance"]
        runs = [f for f in s.runs if f.label != s.reference and not f.error]
        cyl = report.problem.cylinder
        v_gas = report.problem.flow.flow_m3_per_h / 3600.0 / (math.pi / 4.0 * cyl.diameter_m ** 2)
        fig, axes = plt.subplots(1, 2, figsize=(10.0, 3.8), constrained_layout=True)
        rt = [f.value for f in runs]
        # |dT| can be exactly 0 by chance of the window interpolation: floor it for the log axis
        axes[0].loglog(rt, [max(abs(f.measuring_time_change), 1e-12) for f in runs], "o-", label="|ΔT| / T")
        axes[0].loglog(rt, [f.max_dv_m_per_s / v_gas for f in runs], "s-", label=f"max |Δv| / {v_gas:.3f} m/s")
        axes[0].axhline(report.plan.tolerance_limit, color="k", ls=":", lw=1, label="limit on |ΔT| / T")
        axes[0].set_xlabel("rtol (atol scaled alike)")
        axes[0].set_ylabel(f"difference to {s.reference}")
        axes[0].legend(fontsize="small")
        axes[1].loglog(rt, [f.rms_ddp_pa for f in runs], "o-")
        axes[1].set_xlabel("rtol (atol scaled alike)")
        axes[1].set_ylabel(f"rms Δdp to {s.reference} / Pa")
        for ax in axes:
            ax.grid(True, which="both", alpha=0.3)
        fig.suptitle(f"{name}: tolerance study", fontsize="medium")
        save(fig, "tolerance_convergence.png")
    grids = [keys[k] for k in ("grid", "pipe_grid") if k in keys]
    if grids:
        fig, axes = plt.subplots(1, 2, figsize=(10.0, 3.8), constrained_layout=True)
        for s in grids:
            runs = [f for f in s.runs if f.label != s.reference and not f.error]
            cells = [f.value for f in runs]
            what = "cylinder cells" if s.key == "grid" else "pipe cells"
            axes[0].loglog(cells, [f.rms_ddp_pa for f in runs], "o-", label=f"{what} (vs {s.reference})")
            axes[1].loglog(cells, [f.rms_dv_m_per_s for f in runs], "o-", label=f"{what} (vs {s.reference})")
        axes[0].set_ylabel("rms Δdp / Pa")
        axes[1].set_ylabel("rms Δv / (m/s)")
        ticks = sorted({f.value for s in grids for f in s.runs if f.label != s.reference})
        for ax in axes:
            ax.set_xlabel("cells")
            ax.set_xticks(ticks, [f"{t:g}" for t in ticks])
            ax.xaxis.set_minor_locator(NullLocator())
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(fontsize="small")
        fig.suptitle(f"{name}: grid convergence (difference to the finest grid)", fontsize="medium")
        save(fig, "grid_convergence.png")
    if "initial_state" in keys:
        s = keys["initial_state"]
        ref = s.results[0]
        fig, ax = plt.subplots(figsize=(7.0, 3.8), constrained_layout=True)
        if ref is not None:
            for f, r in zip(s.runs[1:], s.results[1:]):
                if r is not None:
                    t, d = difference_series(ref.trajectory, r.trajectory, "v_m_per_s")
                    ax.semilogy(t, d + 1e-9, label=f.label)
        ax.axhline(report.plan.settle_bound_m_per_s, color="k", ls=":", lw=1, label="bound")
        ax.axvline(report.plan.settle_after_s, color="k", ls="--", lw=1)
        ax.set_xlabel("time t / s")
        ax.set_ylabel("|v - v(steady start)| / (m/s)")
        ax.set_ylim(1e-7, 1.0)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize="small")
        ax.set_title(f"{name}: perturbed starts converge", fontsize="medium")
        save(fig, "initial_state.png")
    return paths


def register(app: typer.Typer) -> None:
    """Add the command to the app."""
    app.command()(verify)
