"""Figures of an envelope: measuring time over flow x pressure with the T_req contours, and
the measuring times along the flow per pressure (with ``--robust`` also the robust profile's
Monte Carlo p5 and its T_req contour).

They draw from the envelope's table and summary (``EnvelopeResult.rows()`` and ``.summary()``,
or ``envelope.csv`` and ``envelope.json`` read back by :func:`fcopt.studies.envelope.read_envelope`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fcopt.plots import _plt


def _grid(rows, summary, medium: str, name: str) -> np.ndarray:
    plan = summary["plan"]
    ip = {float(p): i for i, p in enumerate(plan["pressures_pa"])}
    iq = {float(q): j for j, q in enumerate(plan["flows_m3_per_h"])}
    out = np.full((len(ip), len(iq)), np.nan)
    for r in rows:
        if r["kind"] == "grid" and r["medium"] == medium:
            v = r.get(name)
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                out[ip[float(r["inlet_pressure_pa"])], iq[float(r["flow_m3_per_h"])]] = v
    return out


def _robust_p5_grid(rows, summary, medium: str) -> np.ndarray:
    """The robust profile's Monte Carlo p5 where its stage succeeded (0 where it failed, as the
    headline counts it; nan where it was not run)."""
    p5 = _grid(rows, summary, medium, "robust_p5_s")
    status = {(float(r["inlet_pressure_pa"]), float(r["flow_m3_per_h"])): r.get("robust_status")
              for r in rows if r["kind"] == "grid" and r["medium"] == medium}
    plan = summary["plan"]
    for i, p in enumerate(plan["pressures_pa"]):
        for j, q in enumerate(plan["flows_m3_per_h"]):
            if status.get((float(p), float(q))) in ("failed", "unverified"):
                p5[i, j] = 0.0
    return p5


def plot_envelope_lines(rows, summary, medium: str, ax=None):
    """Optimised and best-constant measuring times and the kinematic bound over the flow (and,
    for a robust envelope, the Monte Carlo p5 of the robust profile and of the best constant)."""
    plt = _plt()
    if ax is None:
        _, ax = plt.subplots(figsize=(7.0, 4.2), constrained_layout=True)
    plan = summary["plan"]
    flows = np.asarray(plan["flows_m3_per_h"], dtype=float)
    t_opt = _grid(rows, summary, medium, "measuring_time_s")
    t_con = _grid(rows, summary, medium, "best_constant_measuring_time_s")
    bound = _grid(rows, summary, medium, "kinematic_bound_s")
    robust = summary.get("robust") is not None
    if robust:
        p5_rob = _robust_p5_grid(rows, summary, medium)
        p5_con = _grid(rows, summary, medium, "best_constant_p5_s")
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, p in enumerate(plan["pressures_pa"]):
        c = colors[i % len(colors)]
        label = f"{p / 1e5:.4g} bar"
        ax.plot(flows, t_opt[i], "o-", color=c, label=f"optimised, {label}")
        ax.plot(flows, t_con[i], "s--", color=c, alpha=0.8, label=f"best constant, {label}")
        ax.plot(flows, bound[i], ":", color=c, alpha=0.6, label=f"kinematic bound, {label}")
        if robust:
            ax.plot(flows, p5_rob[i], "^-.", color=c, label=f"robust profile, Monte Carlo p5, {label}")
            if np.any(np.isfinite(p5_con[i])):
                ax.plot(flows, p5_con[i], "v:", color=c, alpha=0.8, label=f"best constant, Monte Carlo p5, {label}")
    for kind, name, marker in (("bisection-optimal", "measuring_time_s", "x"),
                               ("bisection-constant", "best_constant_measuring_time_s", "+"),
                               ("bisection-robust", "robust_p5_s", "1")):
        pts = [(r["flow_m3_per_h"], r[name]) for r in rows if r["kind"] == kind and r["medium"] == medium
               and isinstance(r.get(name), float)]
        if pts:
            ax.plot(*zip(*pts, strict=True), marker, color="k", ms=5, ls="none", label=f"{kind} points")
    t_req = summary["required_time_s"]
    ax.axhline(t_req, color="k", lw=1.0, label=f"T_req = {t_req:g} s")
    ax.set_xlabel("flow (m³/h)")
    ax.set_ylabel("measuring time (s)")
    ax.set_title(f"{summary['problem']}, {medium}: valid measuring window")
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=7, ncol=2)
    ax.grid(alpha=0.3)
    return ax


def plot_envelope_heatmap(rows, summary, medium: str, ax=None):
    """Optimised measuring time over flow x pressure; T_req contours of constant and optimised
    (and of the robust profile's p5), and the headline flows (found by bisection) as markers."""
    plt = _plt()
    if ax is None:
        _, ax = plt.subplots(figsize=(7.0, 4.6), constrained_layout=True)
    plan = summary["plan"]
    flows = np.asarray(plan["flows_m3_per_h"], dtype=float)
    bars = np.asarray(plan["pressures_pa"], dtype=float) / 1e5
    t_opt = _grid(rows, summary, medium, "measuring_time_s")
    t_con = _grid(rows, summary, medium, "best_constant_measuring_time_s")
    mesh = ax.pcolormesh(flows, bars, np.ma.masked_invalid(t_opt), shading="nearest", cmap="viridis")
    ax.figure.colorbar(mesh, ax=ax, label="optimised measuring time (s)")
    t_req = summary["required_time_s"]
    robust = summary.get("robust") is not None
    contours = [(t_opt, "-"), (t_con, "--")]
    if robust:
        contours.append((_robust_p5_grid(rows, summary, medium), ":"))
    for data, style in contours:
        if data.shape[0] >= 2 and data.shape[1] >= 2 and np.nanmin(data) < t_req < np.nanmax(data):
            ax.contour(flows, bars, np.nan_to_num(data, nan=0.0), levels=[t_req], colors="w", linestyles=style)
    for h in summary["headline"]:
        if h["medium"] != medium:
            continue
        for key, marker in (("max_flow_optimal_m3_per_h", "o"), ("max_flow_constant_m3_per_h", "s"),
                            ("max_flow_robust_m3_per_h", "^")):
            if h.get(key) is not None:
                ax.plot(h[key], h["pressure_bar"], marker, mfc="none", mec="w")
    ax.plot([], [], "w-o", mfc="none", label=f"T_req = {t_req:g} s, optimised")
    ax.plot([], [], "w--s", mfc="none", label=f"T_req = {t_req:g} s, best constant")
    if robust:
        ax.plot([], [], "w:^", mfc="none", label=f"T_req = {t_req:g} s, robust profile's Monte Carlo p5")
    ax.set_xlabel("flow (m³/h)")
    ax.set_ylabel("inlet pressure (bar)")
    ax.set_title(f"{summary['problem']}, {medium}: optimised measuring time")
    ax.legend(fontsize=7, loc="upper right", facecolor="0.4", labelcolor="w")
    return ax


def save_envelope_plots(rows, summary, out_dir: Path | str) -> list[Path]:
    """``envelope_<medium>.png`` (lines) and, with two or more pressures, ``heatmap_<medium>.png``."""
    plt = _plt()
    out_dir = Path(out_dir)
    paths = []
    plan = summary["plan"]
    for medium in plan["media"]:
        ax = plot_envelope_lines(rows, summary, medium)
        paths.append(out_dir / f"envelope_{medium}.png")
        ax.figure.savefig(paths[-1], dpi=120)
        plt.close(ax.figure)
        if len(plan["pressures_pa"]) >= 2 and len(plan["flows_m3_per_h"]) >= 2:
            ax = plot_envelope_heatmap(rows, summary, medium)
            paths.append(out_dir / f"heatmap_{medium}.png")
            ax.figure.savefig(paths[-1], dpi=120)
            plt.close(ax.figure)
    return paths
