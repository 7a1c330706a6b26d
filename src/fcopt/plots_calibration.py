"""Figures of calibration results: the window with pulses and triggers, the budget, f on the meter's curve.

Like :mod:`fcopt.plots`: every function takes ``ax=`` (or ``axes=``), returns what it drew
on, imports matplotlib lazily (Agg backend) and reads result objects only
(:class:`fcopt.calibration.CalibrationResult`, :class:`fcopt.calibration.ComparisonRow`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from fcopt.plots import _axes, _plt


def plot_calibration_timeline(result, *, axes=None, margin_s: float = 0.4):
    """The measuring window: Δp and triggers, true and indicated meter flow, pulses at the triggers.

    Top: Δp with the band, the window shaded, the triggers. Middle: the true meter flow, the
    rotor's indication and the flow each pulse interval gives (3600 / (K Δt)). Bottom: the
    pulse edges around the start and the end trigger, with the first pulse after each (eq. 3).
    """
    plt = _plt()
    if axes is None:
        fig = plt.figure(figsize=(8.0, 7.2), constrained_layout=True)
        grid = fig.add_gridspec(3, 2, height_ratios=(1.0, 1.0, 0.55))
        axes = [fig.add_subplot(grid[0, :]), fig.add_subplot(grid[1, :]), fig.add_subplot(grid[2, 0]),
                fig.add_subplot(grid[2, 1])]
    ax_dp, ax_q, ax_s, ax_e = axes
    rec = result.record
    r = result.evaluation.readings
    tr = r.triggers
    t = rec.t_s
    view = (t >= tr.start_s - margin_s * tr.duration_s) & (t <= tr.end_s + margin_s * tr.duration_s)
    ax_dp.plot(t[view], rec["dp_pa"][view], color="C0", lw=1)
    dp_max = result.problem.limits.dp_max_pa if result.problem is not None else None
    if dp_max is not None:
        for sign in (-1, 1):
            ax_dp.axhline(sign * dp_max, color="0.4", ls="--", lw=0.8)
    for ax in (ax_dp, ax_q):
        ax.axvspan(tr.start_s, tr.end_s, color="C2", alpha=0.08, label="measuring window")
        for x in (tr.start_s, tr.end_s):
            ax.axvline(x, color="C2", lw=1)
    ax_dp.set_ylabel("Δp / Pa")
    ax_dp.set_title(f"{result.label or result.record.description}: window {tr.duration_s:.3f} s, "
                    f"s = {tr.start_position_m:.3f} .. {tr.end_position_m:.3f} m", fontsize="medium")
    ax_dp.grid(True, alpha=0.3)
    rotor = r.rotor
    ax_q.plot(t[view], rec["meter_flow_m3_per_h"][view], color="C0", lw=1.2, label="true meter flow")
    ax_q.plot(rotor.t_s[view], rotor.indicated_flow_m3_per_h[view], color="C1", lw=1.2, label="rotor indication")
    pulses = r.pulse_times_s
    mid = 0.5 * (pulses[1:] + pulses[:-1])
    sel = (mid >= t[view][0]) & (mid <= t[view][-1])
    if np.any(sel):
        q_pulse = 3600.0 / (result.meter.pulses_per_m3 * np.diff(pulses))
        ax_q.plot(mid[sel], q_pulse[sel], ".", color="C1", ms=2, alpha=0.5, label="from pulse intervals")
    ax_q.set_xlabel("time t / s")
    ax_q.set_ylabel("meter flow / (m³/h)")
    ax_q.grid(True, alpha=0.3)
    ax_q.legend(loc="best", fontsize="small")
    period = (r.last_pulse_s - r.first_pulse_s) / max(r.pulse_intervals, 1)
    for ax, trigger, first, title in ((ax_s, r.t_start_s, r.first_pulse_s, "start trigger"),
                                      (ax_e, r.t_end_s, r.last_pulse_s, "end trigger")):
        lo, hi = trigger - 3.5 * period, trigger + 3.5 * period
        near = pulses[(pulses >= lo) & (pulses <= hi)]
        ax.vlines((near - trigger) * 1e3, 0, 1, color="C1", lw=1.2, label="pulses")
        ax.vlines((first - trigger) * 1e3, 0, 1.2, color="C3", lw=2, label="first pulse after")
        ax.axvline(0.0, color="C2", lw=1.5, label="trigger")
        ax.set_ylim(0, 1.3)
        ax.set_yticks([])
        ax.set_xlabel(f"time after the {title} / ms")
        ax.grid(True, axis="x", alpha=0.3)
    ax_s.legend(loc="upper left", fontsize="x-small")
    return axes


def plot_budget_contributions(result, *, ax=None, top: int = 12):
    """Contributions |c_i| u_i of the largest quantities as horizontal bars, u(f) as a line."""
    ax = _axes(ax, figsize=(7.5, 4.2))
    rows = list(result.gum.rows[:top])[::-1]
    colors = ["C0" if r.kind == "systematic" else "C1" for r in rows]
    y = np.arange(len(rows))
    ax.barh(y, [r.contribution * 1e6 for r in rows], color=colors)
    ax.set_yticks(y, [r.quantity for r in rows], fontsize="small")
    ax.axvline(result.gum.u_f * 1e6, color="k", ls="--", lw=1, label=f"u(f) = {result.gum.u_f * 1e6:.0f}e-6 (GUM)")
    if result.monte_carlo is not None:
        ax.axvline(result.monte_carlo.u_f * 1e6, color="0.5", ls=":", lw=1.5,
                   label=f"u(f) = {result.monte_carlo.u_f * 1e6:.0f}e-6 (Monte Carlo)")
    ax.bar(0, 0, color="C0", label="systematic")
    ax.bar(0, 0, color="C1", label="random (run to run)")
    ax.set_xlabel("contribution |c u| to u(f) / 1e-6")
    ax.grid(True, axis="x", alpha=0.3)
    ax.legend(loc="lower right", fontsize="small")
    return ax


def plot_meter_curve(result, *, ax=None, flow_range_m3_per_h: tuple[float, float] | None = None):
    """The meter's true error curve at the run's density, with f ± U and f_true at the run's flow."""
    ax = _axes(ax)
    meter = result.meter
    q_run = result.truth.meter_flow_m3_per_h
    rho = result.truth.meter_density_kg_per_m3
    lo, hi = flow_range_m3_per_h or (0.05 * meter.max_flow_m3_per_h, meter.max_flow_m3_per_h)
    q = np.linspace(lo, hi, 300)
    ax.plot(q, 100 * np.asarray(meter.error(q, rho), dtype=float), color="C0",
            label=f"meter curve (eq. 18) at ρ = {rho:.3g} kg/m³")
    ax.errorbar([q_run], [100 * result.f], yerr=[[100 * result.U_f_95]], fmt="o", color="C3", capsize=4,
                label=f"calibration f ± U (k=2): {100 * result.f:.3f} %")
    ax.plot([q_run], [100 * result.f_true], "x", color="k", ms=8, label=f"f_true {100 * result.f_true:.3f} %")
    ax.set_xlabel("flow through the meter / (m³/h)")
    ax.set_ylabel("relative error f / %")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    return ax


def plot_comparison(rows: Sequence, *, ax=None):
    """Bias ± U of each profile of a comparison (profiles without a result are skipped)."""
    ax = _axes(ax, figsize=(6.5, 3.6))
    done = [r for r in rows if r.result is not None]
    x = np.arange(len(done))
    ax.errorbar(x, [1e6 * r.result.bias for r in done], yerr=[1e6 * r.result.U_f_95 for r in done], fmt="o",
                capsize=5, color="C3", label="bias = f - f_true, ± U(f)")
    ax.plot(x, [1e6 * r.result.procedure_bias for r in done], "s", mfc="none", color="k",
            label="bias with exact instruments")
    ax.axhline(0.0, color="0.4", lw=0.8)
    ax.set_xticks(x, [f"{r.name}\n{r.result.measuring_time_s:.2f} s" for r in done], fontsize="small")
    ax.set_ylabel("bias / 1e-6")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    return ax


def save_calibration_plots(result, out_dir: Path) -> list[Path]:
    """``timeline.png``, ``contributions.png`` and ``meter_curve.png`` into ``out_dir``."""
    plt = _plt()
    out_dir = Path(out_dir)
    paths = []
    for name, draw in (("timeline.png", lambda: plot_calibration_timeline(result)[0]),
                       ("contributions.png", lambda: plot_budget_contributions(result)),
                       ("meter_curve.png", lambda: plot_meter_curve(result))):
        ax = draw()
        path = out_dir / name
        ax.figure.savefig(path, dpi=120)
        plt.close(ax.figure)
        paths.append(path)
    return paths


def save_comparison_plot(rows: Sequence, out_dir: Path) -> Path:
    """``comparison.png`` into ``out_dir``."""
    plt = _plt()
    ax = plot_comparison(rows)
    path = Path(out_dir) / "comparison.png"
    ax.figure.savefig(path, dpi=120)
    plt.close(ax.figure)
    return path


def plot_profiles_by_uncertainty(rows: Sequence, *, axes=None, top: int = 6):
    """Profiles compared by their calibration: voltage, Δp with each window, and the budget's largest terms.

    ``rows`` are :class:`fcopt.calibration.ComparisonRow` with results and simulations (e.g. the
    time-optimal and the u(f)-optimal profile). Returns the three axes.
    """
    done = [r for r in rows if r.result is not None and r.simulation is not None]
    if axes is None:
        plt = _plt()
        fig, axes = plt.subplots(1, 3, figsize=(13.5, 3.8), constrained_layout=True)
    ax_u, ax_dp, ax_c = axes
    for k, row in enumerate(done):
        tr = row.simulation.trajectory
        trig = row.result.evaluation.readings.triggers
        color = f"C{k}"
        ax_u.plot(tr.t_s, tr["u_v"], color=color, label=row.name)
        ax_dp.plot(tr.t_s, tr["dp_pa"], color=color, lw=1, label=f"{row.name}: window {trig.duration_s:.2f} s")
        ax_dp.axvspan(trig.start_s, trig.end_s, color=color, alpha=0.08)
    dp_max = done[0].result.problem.limits.dp_max_pa if done and done[0].result.problem is not None else None
    if dp_max is not None:
        for sign in (-1, 1):
            ax_dp.axhline(sign * dp_max, color="0.4", ls="--", lw=0.8)
        ax_dp.set_ylim(-1.3 * dp_max, 1.3 * dp_max)
    ax_u.set_xlabel("time since release / s")
    ax_u.set_ylabel("control voltage / V")
    ax_dp.set_xlabel("time since release / s")
    ax_dp.set_ylabel("Δp across the piston / Pa")
    for ax in (ax_u, ax_dp):
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize="small")
    names = []
    for row in done:
        for r in row.result.gum.rows[:top]:
            if r.quantity not in names:
                names.append(r.quantity)
    y = np.arange(len(names))
    width = 0.8 / max(len(done), 1)
    for k, row in enumerate(done):
        by_name = {r.quantity: r.contribution for r in row.result.gum.rows}
        ax_c.barh(y + (k - 0.5 * (len(done) - 1)) * width, [1e6 * by_name.get(n, 0.0) for n in names], height=width,
                  color=f"C{k}", label=f"{row.name}: u(f) = {1e6 * row.result.u_f:.0f}e-6")
    ax_c.set_yticks(y, names, fontsize="small")
    ax_c.invert_yaxis()
    ax_c.set_xlabel("contribution |c u| to u(f) / 1e-6")
    ax_c.grid(True, axis="x", alpha=0.3)
    ax_c.legend(loc="lower right", fontsize="small")
    return axes
