"""Figures of a model verification (:class:`fcopt.studies.verification.ModelVerificationReport`).

Each ``plot_*`` function draws one study of a report on given axes (new ones when omitted) and
returns them; :func:`save_verification_plots` writes every figure whose study was run.
Matplotlib is imported lazily with the Agg backend (see :mod:`fcopt.plots`).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from fcopt.plots import _axes, _plt, plot_dp, plot_velocity
from fcopt.studies.verification.records import START_UP_FRACTION
from fcopt.simulate.series import difference_series

#: The file each study's figure is written to.
FIGURE_FILES: dict[str, tuple[str, ...]] = {
    "tolerance": ("tolerance_convergence.png",),
    "grid": ("grid_convergence.png", "grid_transient.png"),
    "voltage": ("velocity_voltage.png",),
    "rise_time": ("velocity_rise_time.png",),
    "flow": ("dp_flow.png",),
    "laws": ("laws.png",),
    "initial_state": ("initial_state.png",),
}


def _labelled(study):
    return [(o.label, o.trajectory) for o in study.outcomes if o.ok]


def _gas_velocity(study) -> float:
    for o in study.outcomes:
        if o.ok:
            return float(o.trajectory["gas_velocity_m_per_s"][0])
    return float("nan")


def plot_start_up(study, *, ax=None, title: str = ""):
    """Piston velocity of every run of a study with its start-up (time to half the gas velocity) marked."""
    v_gas = _gas_velocity(study)
    ax = plot_velocity(_labelled(study), ax=ax, gas_velocity_m_per_s=v_gas if math.isfinite(v_gas) else None)
    if math.isfinite(v_gas):
        ax.axhline(START_UP_FRACTION * v_gas, color="0.6", ls=":", lw=1)
        times = [f.start_up_time_s for f in study.runs if math.isfinite(f.start_up_time_s)]
        ax.plot(times, [START_UP_FRACTION * v_gas] * len(times), "k|", ms=12,
                label=f"start-up: {START_UP_FRACTION:.0%} of the gas velocity")
        ax.legend(loc="best", fontsize="small")
    if title:
        ax.set_title(title, fontsize="medium")
    return ax


def plot_tolerance(study, *, axes=None, tolerance_limit: float | None = None):
    """Differences to the tightest tolerance against rtol: measuring time, velocity, dp."""
    plt = _plt()
    if axes is None:
        _, axes = plt.subplots(1, 2, figsize=(10.0, 3.8), constrained_layout=True)
    runs = [f for f in study.runs if f.label != study.reference and not f.error]
    v_gas = _gas_velocity(study)
    rt = [f.value for f in runs]
    # |dT| can be exactly 0 by chance of the window interpolation: floor it for the log axis
    axes[0].loglog(rt, [max(abs(f.measuring_time_change), 1e-12) for f in runs], "o-", label="|ΔT| / T")
    axes[0].loglog(rt, [f.max_dv_m_per_s / v_gas for f in runs], "s-", label=f"max |Δv| / {v_gas:.3f} m/s")
    if tolerance_limit is not None:
        axes[0].axhline(tolerance_limit, color="k", ls=":", lw=1, label="limit on |ΔT| / T")
    axes[0].set_ylabel(f"difference to {study.reference}")
    axes[0].legend(fontsize="small")
    axes[1].loglog(rt, [f.rms_ddp_pa for f in runs], "o-")
    axes[1].set_ylabel(f"rms Δdp to {study.reference} / Pa")
    for ax in axes:
        ax.set_xlabel("rtol (atol scaled alike)")
        ax.grid(True, which="both", alpha=0.3)
    return axes


def plot_grid_convergence(studies, *, axes=None):
    """rms differences of dp and v to the finest grid, for the cylinder and pipe grid studies."""
    from matplotlib.ticker import NullLocator

    plt = _plt()
    if axes is None:
        _, axes = plt.subplots(1, 2, figsize=(10.0, 3.8), constrained_layout=True)
    for s in studies:
        runs = [f for f in s.runs if f.label != s.reference and not f.error]
        cells = [f.value for f in runs]
        what = "cylinder cells" if s.key == "grid" else "pipe cells"
        axes[0].loglog(cells, [f.rms_ddp_pa for f in runs], "o-", label=f"{what} (vs {s.reference})")
        axes[1].loglog(cells, [f.rms_dv_m_per_s for f in runs], "o-", label=f"{what} (vs {s.reference})")
    axes[0].set_ylabel("rms Δdp / Pa")
    axes[1].set_ylabel("rms Δv / (m/s)")
    ticks = sorted({f.value for s in studies for f in s.runs if f.label != s.reference})
    for ax in axes:
        ax.set_xlabel("cells")
        ax.set_xticks(ticks, [f"{t:g}" for t in ticks])
        ax.xaxis.set_minor_locator(NullLocator())
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize="small")
    return axes


def plot_grid_transient(study, window_s: tuple[float, float], *, axes=None, limit_pa: float | None = None):
    """dp over the start-up transient on every grid, and its difference to the finest grid."""
    plt = _plt()
    if axes is None:
        _, axes = plt.subplots(1, 2, figsize=(10.0, 3.8), constrained_layout=True)
    a, b = window_s
    ok = [o for o in study.outcomes if o.ok]
    ref = study.outcome(study.reference) if any(o.label == study.reference for o in ok) else None
    for o in ok:
        t = np.asarray(o.trajectory.t_s)
        keep = (t >= a) & (t <= b)
        axes[0].plot(t[keep], np.asarray(o.trajectory["dp_pa"])[keep], label=o.label)
        if ref is not None and o is not ref:
            tt, d = difference_series(ref.trajectory, o.trajectory, "dp_pa", t_from_s=a, t_to_s=b)
            axes[1].semilogy(tt, d + 1e-6, label=o.label)
    if limit_pa is not None:
        axes[1].axhline(limit_pa, color="k", ls=":", lw=1, label="limit (problem's grid)")
    axes[0].set_ylabel("Δp / Pa")
    axes[1].set_ylabel(f"|Δp − Δp({study.reference})| / Pa")
    for ax in axes:
        ax.set_xlabel("time t / s")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize="small")
    return axes


def plot_laws(study, *, axes=None):
    """Each changed law coefficient: the change of the baseline's measuring time, and its window."""
    plt = _plt()
    if axes is None:
        _, axes = plt.subplots(1, 2, figsize=(11.0, 0.32 * len(study.runs) + 1.4), sharey=True,
                               constrained_layout=True)
    runs = list(study.runs)
    y = np.arange(len(runs))[::-1]
    change = [100.0 * f.measuring_time_change if math.isfinite(f.measuring_time_change) else 0.0 for f in runs]
    axes[0].barh(y, change, color=["C3" if c < 0 else "C0" for c in change])
    for yi, f, c in zip(y, runs, change, strict=True):
        text = "failed" if f.error else f"{f.measuring_time_s:.2f} s"
        axes[0].annotate(text, xy=(c, yi), xytext=(4 if c >= 0 else -4, 0), textcoords="offset points",
                         ha="left" if c >= 0 else "right", va="center", fontsize="small")
    axes[0].set_yticks(y, [f.label for f in runs])
    axes[0].axvline(0.0, color="k", lw=0.8)
    axes[0].set_xlabel("change of the measuring time / %")
    axes[0].margins(x=0.25)
    nominal = study.run(study.reference)
    for yi, f in zip(y, runs, strict=True):
        if f.measuring_time_s > 0:
            axes[1].plot([f.window_start_s, f.window_end_s], [yi, yi], lw=6, solid_capstyle="butt",
                         color="0.3" if f.label == study.reference else "C0")
    if nominal.measuring_time_s > 0:
        for t in (nominal.window_start_s, nominal.window_end_s):
            axes[1].axvline(t, color="0.3", ls=":", lw=1)
    axes[1].set_xlabel("measuring window / s")
    for ax in axes:
        ax.grid(True, axis="x", alpha=0.3)
    return axes


def plot_initial_state(study, *, ax=None, settle_after_s: float | None = None, bound_m_per_s: float | None = None):
    """|v - v(steady start)| of every perturbed start over time."""
    ax = _axes(ax)
    ref = study.outcomes[0] if study.outcomes else None
    if ref is not None and ref.ok:
        for o in study.outcomes[1:]:
            if o.ok:
                t, d = difference_series(ref.trajectory, o.trajectory, "v_m_per_s")
                ax.semilogy(t, d + 1e-9, label=o.label)
    if bound_m_per_s is not None:
        ax.axhline(bound_m_per_s, color="k", ls=":", lw=1, label="bound")
    if settle_after_s is not None:
        ax.axvline(settle_after_s, color="k", ls="--", lw=1)
    ax.set_xlabel("time t / s")
    ax.set_ylabel("|v - v(steady start)| / (m/s)")
    ax.set_ylim(1e-7, 1.0)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize="small")
    return ax


def save_verification_plots(report, out_dir: Path | str) -> dict[str, list[Path]]:
    """PNG figures of a verification report, by study key; a study that was not run gives none.

    The files are those of :data:`FIGURE_FILES`: the paper's Figs. 6-8, the tolerance and grid
    convergence, the grid transient, the law sensitivities and the perturbed starts.
    """
    plt = _plt()
    out_dir = Path(out_dir)
    keys = {s.key: s for s in report.studies}
    name = report.problem.name
    plan = report.plan
    written: dict[str, list[Path]] = {}

    def save(fig, key, file, title):
        fig.suptitle(f"{name}: {title}", fontsize="medium")
        path = out_dir / file
        fig.savefig(path, dpi=120)
        plt.close(fig)
        written.setdefault(key, []).append(path)

    for key, title in (("voltage", "piston velocity for several control voltages (paper Fig. 6)"),
                       ("rise_time", "piston velocity for several inverter rise times (paper Fig. 7)")):
        if key in keys and _labelled(keys[key]):
            ax = plot_start_up(keys[key])
            save(ax.figure, key, FIGURE_FILES[key][0], title)
    if "flow" in keys and _labelled(keys["flow"]):
        ax = plot_dp(_labelled(keys["flow"]), dp_max_pa=report.problem.limits.dp_max_pa, ylim_pa=(-400.0, 500.0))
        ax.axvspan(*plan.dp_window_s, color="0.85", alpha=0.4, zorder=0)
        save(ax.figure, "flow", "dp_flow.png",
             f"Δp for several flows at {plan.flow_voltage_v:g} V (paper Fig. 8; grey: window of the mean)")
    if "tolerance" in keys:
        axes = plot_tolerance(keys["tolerance"], tolerance_limit=plan.tolerance_limit)
        save(axes[0].figure, "tolerance", "tolerance_convergence.png", "tolerance study")
    grids = [keys[k] for k in ("grid", "pipe_grid") if k in keys]
    if grids:
        axes = plot_grid_convergence(grids)
        save(axes[0].figure, grids[0].key, "grid_convergence.png", "grid convergence (difference to the finest grid)")
    if "grid" in keys:
        axes = plot_grid_transient(keys["grid"], plan.transient_window_s, limit_pa=plan.transient_dp_limit_pa)
        a, b = plan.transient_window_s
        save(axes[0].figure, "grid", "grid_transient.png", f"Δp over the start-up transient {a:g}-{b:g} s by grid")
    if "laws" in keys:
        axes = plot_laws(keys["laws"])
        save(axes[0].figure, "laws", "laws.png", "the baseline's measuring time with one law coefficient changed")
    if "initial_state" in keys:
        ax = plot_initial_state(keys["initial_state"], settle_after_s=plan.settle_after_s,
                                bound_m_per_s=plan.settle_bound_m_per_s)
        save(ax.figure, "initial_state", "initial_state.png", "perturbed starts converge")
    return written


__all__ = ["FIGURE_FILES", "plot_grid_convergence", "plot_grid_transient", "plot_initial_state", "plot_laws",
           "plot_start_up", "plot_tolerance", "save_verification_plots"]
