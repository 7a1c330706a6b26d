"""Figures of fit results: data and fitted law, residuals, logged against simulated runs.

Like :mod:`fcopt.plots`: every function takes ``ax=`` (or ``axes=``), returns what it drew
on, imports matplotlib lazily (Agg backend) and reads result objects only
(:class:`fcopt.fit.laws.LawFit`, :class:`fcopt.fit.dynamic.DynamicFit`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from fcopt.plots import _axes, _plt

_LABELS = {
    "u_v": "control voltage U / V",
    "v_m_per_s": "piston velocity v / (m/s)",
    "force_n": "motor force F / N",
    "i_a": "motor current I / A",
    "dp_pa": "differential pressure Δp / Pa",
    "leak_m3_per_h": "leakage / (m³/h)",
    "sensor_v_m_per_s": "flow-sensor velocity / (m/s)",
    "flow_true_m3_per_h": "true flow / (m³/h)",
    "flow_indicated_m3_per_h": "indicated flow / (m³/h)",
    "meter_dp_pa": "meter pressure loss Δp / Pa",
    "s_m": "piston position s / m",
}


def _groups(values: np.ndarray) -> list[float]:
    return sorted(set(np.round(np.asarray(values, dtype=float), 9)))


def plot_motor_fit(fit, *, ax=None):
    """Force over velocity, one line per control voltage, data and fit (paper Fig. 5)."""
    ax = _axes(ax)
    d = fit.data
    for u in _groups(d["u_v"]):
        sel = np.isclose(d["u_v"], u)
        pts = ax.plot(d["v_m_per_s"][sel], d[fit.law.output][sel], "o", ms=4, label=f"{u:g} V")[0]
        v = np.linspace(0.0, max(float(d["v_m_per_s"][sel].max()) * 1.1, 1e-3), 60)
        cols = {"u_v": np.full(v.size, u), "v_m_per_s": v}
        if "i_a" in fit.law.inputs:
            cols["i_a"] = np.full(v.size, float(np.mean(d["i_a"][sel])))
        ax.plot(v, fit.predict(cols), "-", color=pts.get_color(), lw=1.2)
    ax.set_xlabel(_LABELS["v_m_per_s"])
    ax.set_ylabel(_LABELS["force_n"])
    ax.set_title(f"{fit.law.title}: data (points) and fit (lines)", fontsize="medium")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small", title="voltage")
    return ax


def plot_law_fit(fit, *, ax=None):
    """Data and fitted curve of a law (per voltage for the motor, per density for the meter)."""
    name = fit.law.name
    if name.startswith("motor-force"):
        return plot_motor_fit(fit, ax=ax)
    ax = _axes(ax)
    d = fit.data
    x_name = fit.law.inputs[0]
    out = fit.law.output
    if name.startswith("turbine"):
        for rho in _groups(d["density_kg_per_m3"]):
            sel = np.isclose(d["density_kg_per_m3"], rho)
            q = d["flow_true_m3_per_h"][sel]
            grid = np.linspace(q.min(), q.max(), 80)
            model = fit.predict({"flow_true_m3_per_h": grid, "density_kg_per_m3": np.full(grid.size, rho)})
            if name == "turbine-indication":
                pts = ax.plot(q, 100.0 * (d[out][sel] / q - 1.0), "o", ms=4, label=f"ρ = {rho:g} kg/m³")[0]
                ax.plot(grid, 100.0 * (model / grid - 1.0), "-", color=pts.get_color(), lw=1.2)
            else:
                pts = ax.plot(q, d[out][sel], "o", ms=4, label=f"ρ = {rho:g} kg/m³")[0]
                ax.plot(grid, model, "-", color=pts.get_color(), lw=1.2)
        ax.set_xlabel(_LABELS["flow_true_m3_per_h"])
        ax.set_ylabel("meter error (v_i - v)/v / %" if name == "turbine-indication" else _LABELS[out])
        ax.legend(loc="best", fontsize="small")
    else:
        x = d[x_name]
        ax.plot(x, d[out], "o", ms=4, label="log")
        grid = np.linspace(float(x.min()), float(x.max()), 120)
        ax.plot(grid, fit.predict({x_name: grid}), "-", lw=1.2, label="fit")
        ax.set_xlabel(_LABELS.get(x_name, x_name))
        ax.set_ylabel(_LABELS.get(out, out))
        ax.legend(loc="best", fontsize="small")
    ax.set_title(fit.law.title, fontsize="medium")
    ax.grid(True, alpha=0.3)
    return ax


def plot_law_residuals(fit, *, ax=None):
    """Residuals (data - fit) of a law over its first input, in the output's unit."""
    ax = _axes(ax, figsize=(7.0, 3.0))
    d = fit.data
    x_name = fit.law.inputs[1] if fit.law.name.startswith("motor-force") else fit.law.inputs[0]
    resid = d[fit.law.output] - np.asarray(fit.result.best_fit)
    ax.axhline(0.0, color="0.4", lw=1)
    ax.plot(d[x_name], resid, "o", ms=4)
    ax.set_xlabel(_LABELS.get(x_name, x_name))
    ax.set_ylabel(f"residual / {fit.law.output_unit}")
    ax.set_title(f"{fit.law.name}: residuals, rms {np.sqrt(np.mean(resid ** 2)):.3g} {fit.law.output_unit}",
                 fontsize="medium")
    ax.grid(True, alpha=0.3)
    return ax


def plot_run_fit(run, *, axes=None, title: str | None = None):
    """Logged against simulated position, velocity and dp of one run (three panels).

    ``run`` is a :class:`fcopt.fit.dynamic.RunFit`: points are the log, the solid line the
    model with the fitted parameters, the dashed line the model with the start values.
    """
    if axes is None:
        plt = _plt()
        _, axes = plt.subplots(3, 1, figsize=(7.5, 8.0), sharex=True, constrained_layout=True)
    t = run.t_s
    for ax, ch in zip(axes, ("s_m", "v_m_per_s", "dp_pa")):
        if ch in run.data:
            ax.plot(t, run.data[ch], ".", ms=2, color="0.35", label="log" + ("" if ch in run.channels else
                                                                             " (not fitted)"))
        ax.plot(t, run.start[ch], "--", lw=1.0, color="tab:orange", label="model, start values")
        ax.plot(t, run.fitted[ch], "-", lw=1.2, color="tab:blue", label="model, fitted")
        for sw in run.switches:
            ax.axvline(sw.time_s, color="0.6", ls=":", lw=1)
        ax.set_ylabel(_LABELS[ch])
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="best", fontsize="small")
    axes[-1].set_xlabel("time t / s")
    axes[0].set_title(title or f"{run.log.path.name}: logged and simulated run", fontsize="medium")
    return axes


def plot_run_residuals(run, *, axes=None):
    """Residuals (model - log) of the fitted channels of one run over time."""
    if axes is None:
        plt = _plt()
        _, axes = plt.subplots(len(run.channels), 1, figsize=(7.5, 2.2 * len(run.channels)), sharex=True,
                               constrained_layout=True, squeeze=False)
        axes = axes[:, 0]
    for ax, ch in zip(axes, run.channels):
        ax.axhline(0.0, color="0.4", lw=1)
        ax.plot(run.t_s, run.fitted[ch] - run.data[ch], ".", ms=2)
        ax.set_ylabel(f"Δ {ch}")
        ax.set_title(f"{ch}: rms {run.rms[ch]:.3g}", fontsize="small")
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time t / s")
    return axes


def save_fit_plots(fits: Sequence, out_dir: str | Path) -> list[Path]:
    """Write the figures of law fits (``<law>.png``, ``<law>-residuals.png``) or a dynamic
    fit (``run-<k>.png``, ``run-<k>-residuals.png``) into ``out_dir``."""
    plt = _plt()
    out = Path(out_dir)
    paths = []

    def save(fig, name):
        paths.append(out / name)
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)

    for fit in fits:
        if getattr(fit, "name", "") == "dynamic":
            for k, run in enumerate(fit.runs, start=1):
                axes = plot_run_fit(run)
                save(axes[0].figure, f"run-{k}.png")
                axes = plot_run_residuals(run)
                save(axes[0].figure, f"run-{k}-residuals.png")
        else:
            save(plot_law_fit(fit).figure, f"{fit.law.name}.png")
            save(plot_law_residuals(fit).figure, f"{fit.law.name}-residuals.png")
    return paths
