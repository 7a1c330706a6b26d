"""Matplotlib figures from result objects (never from compute internals).

Every function takes ``ax=`` (a new figure when omitted), returns the axes it drew on, and
imports matplotlib lazily with the non-interactive Agg backend, so no compute module needs
matplotlib and the CLI works without a display.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterable, Sequence


def _plt():
    import matplotlib

    if matplotlib.get_backend().lower() not in ("agg", "module://matplotlib_inline.backend_inline"):
        try:
            matplotlib.use("Agg")
        except Exception:  # pragma: no cover - backend already fixed by the caller
            pass
    import matplotlib.pyplot as plt

    return plt


def _axes(ax, figsize=(7.0, 3.6)):
    if ax is not None:
        return ax
    plt = _plt()
    _, ax = plt.subplots(figsize=figsize, constrained_layout=True)
    return ax


def plot_velocity(runs: Sequence[tuple[str, object]], *, ax=None, gas_velocity_m_per_s: float | None = None):
    """Piston velocity over time for labelled trajectories (paper Figs. 6, 7, 9, 11, 13).

    Parameters
    ----------
    runs : (label, trajectory-like) pairs; a trajectory-like has ``t_s`` and
        ``outputs["v_m_per_s"]`` (:class:`fcopt.simulate.Trajectory`) or is a mapping of columns.
    gas_velocity_m_per_s : drawn as a dashed line (the velocity to match).
    """
    ax = _axes(ax)
    for label, tr in runs:
        t, cols = _columns(tr)
        ax.plot(t, cols["v_m_per_s"], label=label)
    if gas_velocity_m_per_s is not None:
        ax.axhline(gas_velocity_m_per_s, color="0.4", ls="--", lw=1, label="gas velocity")
    ax.set_xlabel("time t / s")
    ax.set_ylabel("piston velocity v / (m/s)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    return ax


def plot_dp(runs: Sequence[tuple[str, object]], *, ax=None, dp_max_pa: float | None = None,
            windows: Iterable | None = None, ylim_pa: tuple[float, float] | None = (-300.0, 400.0)):
    """Differential pressure over time (paper Figs. 8, 10, 14) with the +-dp_max band.

    ``windows`` (same order as ``runs``) are :class:`fcopt.simulate.MeasuringWindow` objects;
    each is shaded in its line's colour.
    """
    ax = _axes(ax)
    windows = list(windows) if windows is not None else [None] * len(runs)
    n_marked = 0
    for (label, tr), win in zip(runs, windows, strict=True):
        t, cols = _columns(tr)
        line, = ax.plot(t, cols["dp_pa"], label=label)
        if win is not None and win.duration_s > 0:
            ax.axvspan(win.start_s, win.end_s, color=line.get_color(), alpha=0.12)
            ax.annotate(f"{win.duration_s:.2f} s", xy=(win.end_s, 0.0), xytext=(-4, 6 + 14 * n_marked),
                        textcoords="offset points", color=line.get_color(), ha="right", va="bottom",
                        fontsize="small")
            n_marked += 1
    if dp_max_pa is not None:
        for sign in (1, -1):
            ax.axhline(sign * dp_max_pa, color="k", ls=":", lw=1)
    if ylim_pa is not None:
        ax.set_ylim(*ylim_pa)
    ax.set_xlabel("time t / s")
    ax.set_ylabel("differential pressure Δp / Pa")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    return ax


def plot_voltage(runs: Sequence[tuple[str, object]], *, ax=None, by: str = "time"):
    """Control voltage over time or over piston position (paper Fig. 12)."""
    ax = _axes(ax)
    for label, tr in runs:
        t, cols = _columns(tr)
        x = t if by == "time" else cols["s_m"]
        ax.plot(x, cols["u_v"], label=label)
    ax.set_xlabel("time t / s" if by == "time" else "piston position s / m")
    ax.set_ylabel("control voltage U / V")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    return ax


def simulation_figure(result, path: Path | str | None = None):
    """Three panels for one simulation: velocity, dp with the window, voltage. Saved if ``path``."""
    plt = _plt()
    fig, axes = plt.subplots(3, 1, figsize=(7.5, 8.0), sharex=True, constrained_layout=True)
    label = result.schedule.describe()
    runs = [(label, result.trajectory)]
    plot_velocity(runs, ax=axes[0], gas_velocity_m_per_s=float(result.trajectory["gas_velocity_m_per_s"][0]))
    plot_dp(runs, ax=axes[1], dp_max_pa=result.problem.limits.dp_max_pa, windows=[result.window])
    plot_voltage(runs, ax=axes[2])
    axes[0].set_title(f"{result.problem.name}: measuring time {result.window.duration_s:.3f} s "
                      f"(|Δp| ≤ {result.problem.limits.dp_max_pa:g} Pa)")
    for ax in axes[:-1]:
        ax.set_xlabel("")
    if path is not None:
        fig.savefig(path, dpi=120)
        plt.close(fig)
    return fig


def save_simulation_plots(result, out_dir: Path | str) -> list[Path]:
    """Write ``velocity.png``, ``dp.png`` and ``overview.png`` for a simulation result."""
    plt = _plt()
    out_dir = Path(out_dir)
    runs = [(result.schedule.describe(), result.trajectory)]
    paths = []
    ax = plot_velocity(runs, gas_velocity_m_per_s=float(result.trajectory["gas_velocity_m_per_s"][0]))
    ax.set_title(f"{result.problem.name}: piston velocity")
    paths.append(out_dir / "velocity.png")
    ax.figure.savefig(paths[-1], dpi=120)
    plt.close(ax.figure)
    ax = plot_dp(runs, dp_max_pa=result.problem.limits.dp_max_pa, windows=[result.window])
    ax.set_title(f"{result.problem.name}: Δp across the piston, measuring time {result.window.duration_s:.3f} s")
    paths.append(out_dir / "dp.png")
    ax.figure.savefig(paths[-1], dpi=120)
    plt.close(ax.figure)
    paths.append(out_dir / "overview.png")
    simulation_figure(result, paths[-1])
    return paths


def _columns(tr):
    """(t, mapping of columns) from a Trajectory or a mapping of arrays."""
    if hasattr(tr, "outputs"):
        return tr.t_s, tr.outputs
    return tr["t_s"], tr


def save_optimize_plots(result, out_dir: Path | str) -> list[Path]:
    """Figures like the paper's 12-14: voltage, velocity and dp, optimised against baseline.

    Writes ``voltage.png``, ``velocity.png``, ``dp.png`` and ``overview.png``.
    """
    plt = _plt()
    out_dir = Path(out_dir)
    opt_label = f"optimised ({result.method}): {result.measuring_time_s:.3f} s"
    base_label = f"baseline {result.problem.baseline.voltage_v:g} V: {result.baseline.measuring_time_s:.3f} s"
    runs = [(opt_label, result.simulation.trajectory), (base_label, result.baseline.trajectory)]
    windows = [result.simulation.window, result.baseline.window]
    v_gas = float(result.simulation.trajectory["gas_velocity_m_per_s"][0])
    dp_max = result.problem.limits.dp_max_pa
    paths = []
    for name, draw in (("voltage.png", lambda ax: plot_voltage(runs, ax=ax)),
                       ("velocity.png", lambda ax: plot_velocity(runs, ax=ax, gas_velocity_m_per_s=v_gas)),
                       ("dp.png", lambda ax: plot_dp(runs, ax=ax, dp_max_pa=dp_max, windows=windows))):
        ax = draw(None)
        ax.set_title(f"{result.problem.name}: {name[:-4]}")
        paths.append(out_dir / name)
        ax.figure.savefig(paths[-1], dpi=120)
        plt.close(ax.figure)
    fig, axes = plt.subplots(3, 1, figsize=(7.5, 8.5), sharex=True, constrained_layout=True)
    plot_voltage(runs, ax=axes[0])
    plot_velocity(runs, ax=axes[1], gas_velocity_m_per_s=v_gas)
    plot_dp(runs, ax=axes[2], dp_max_pa=dp_max, windows=windows)
    verdict = "verified" if result.verified else "NOT VERIFIED"
    axes[0].set_title(f"{result.problem.name}: {result.measuring_time_s:.3f} s ({verdict}); best constant "
                      f"{result.best_constant.voltage_v:.3f} V: {result.best_constant.measuring_time_s:.3f} s; "
                      f"bound {result.bound.bound_s:.3f} s", fontsize="medium")
    for ax in axes[:-1]:
        ax.set_xlabel("")
    paths.append(out_dir / "overview.png")
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)
    ax = plot_voltage([(opt_label, result.simulation.trajectory)], by="position")
    ax.set_title(f"{result.problem.name}: profile by piston position (inverter input)")
    paths.append(out_dir / "voltage_by_position.png")
    ax.figure.savefig(paths[-1], dpi=120)
    plt.close(ax.figure)
    return paths
