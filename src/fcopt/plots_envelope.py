"""Figures of an envelope: measuring time over flow x pressure with the T_req contours, and
the measuring times along the flow per pressure."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fcopt.plots import _plt


def plot_envelope_lines(result, medium: str, ax=None):
    """Optimised and best-constant measuring times and the kinematic bound over the flow."""
    plt = _plt()
    if ax is None:
        _, ax = plt.subplots(figsize=(7.0, 4.2), constrained_layout=True)
    flows = np.asarray(result.plan.flows_m3_per_h)
    t_opt, t_con = result.grid(medium), result.grid(medium, "best_constant_measuring_time_s")
    bound = result.grid(medium, "kinematic_bound_s")
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, p in enumerate(result.plan.pressures_pa):
        c = colors[i % len(colors)]
        label = f"{p / 1e5:.4g} bar"
        ax.plot(flows, t_opt[i], "o-", color=c, label=f"optimised, {label}")
        ax.plot(flows, t_con[i], "s--", color=c, alpha=0.8, label=f"best constant, {label}")
        ax.plot(flows, bound[i], ":", color=c, alpha=0.6, label=f"kinematic bound, {label}")
    ax.axhline(result.plan.required_time_s, color="k", lw=1.0, label=f"T_req = {result.plan.required_time_s:g} s")
    for h in result.headlines:
        if h.medium == medium and h.max_flow_m3_per_h is not None:
            ax.axvline(h.max_flow_m3_per_h, color="k", lw=0.6, ls="-" if h.kind == "optimal" else "--")
    ax.set_xlabel("flow (m³/h)")
    ax.set_ylabel("measuring time (s)")
    ax.set_title(f"{result.problem.name}, {medium}: valid measuring window")
    ax.legend(fontsize=7, ncol=2)
    ax.grid(alpha=0.3)
    return ax


def plot_envelope_heatmap(result, medium: str, ax=None):
    """Optimised measuring time over flow x pressure; T_req contours of constant and optimised."""
    plt = _plt()
    if ax is None:
        _, ax = plt.subplots(figsize=(7.0, 4.6), constrained_layout=True)
    flows = np.asarray(result.plan.flows_m3_per_h)
    bars = np.asarray(result.plan.pressures_pa) / 1e5
    t_opt, t_con = result.grid(medium), result.grid(medium, "best_constant_measuring_time_s")
    mesh = ax.pcolormesh(flows, bars, np.ma.masked_invalid(t_opt), shading="nearest", cmap="viridis")
    ax.figure.colorbar(mesh, ax=ax, label="optimised measuring time (s)")
    t_req = result.plan.required_time_s
    for data, style in ((t_opt, "-"), (t_con, "--")):
        if np.isfinite(data).sum() >= 4 and np.nanmin(data) < t_req < np.nanmax(data):
            ax.contour(flows, bars, np.nan_to_num(data, nan=0.0), levels=[t_req], colors="w", linestyles=style)
    ax.plot([], [], "w-", label=f"T_req = {t_req:g} s, optimised")
    ax.plot([], [], "w--", label=f"T_req = {t_req:g} s, best constant")
    ax.set_xlabel("flow (m³/h)")
    ax.set_ylabel("inlet pressure (bar)")
    ax.set_title(f"{result.problem.name}, {medium}")
    ax.legend(fontsize=7, loc="upper right", facecolor="0.4")
    return ax


def save_envelope_plots(result, out_dir: Path | str) -> list[Path]:
    """``envelope_<medium>.png`` (lines) and, with two or more pressures, ``heatmap_<medium>.png``."""
    plt = _plt()
    out_dir = Path(out_dir)
    paths = []
    for medium in result.plan.media:
        ax = plot_envelope_lines(result, medium)
        paths.append(out_dir / f"envelope_{medium}.png")
        ax.figure.savefig(paths[-1], dpi=120)
        plt.close(ax.figure)
        if len(result.plan.pressures_pa) >= 2 and len(result.plan.flows_m3_per_h) >= 2:
            ax = plot_envelope_heatmap(result, medium)
            paths.append(out_dir / f"heatmap_{medium}.png")
            ax.figure.savefig(paths[-1], dpi=120)
            plt.close(ax.figure)
    return paths
