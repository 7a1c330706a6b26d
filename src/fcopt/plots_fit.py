"""Figures of fit results: data and fitted law, residuals, logged against simulated runs.

Like :mod:`fcopt.plots`: every function takes ``ax=`` (or ``axes=``), returns what it drew
on, imports matplotlib lazily (Agg backend) and reads result objects only
(:class:`fcopt.fit.lawfit.LawFit`, :class:`fcopt.fit.dynamic.DynamicFit`).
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


#: Points drawn per figure at most: larger logs are thinned evenly (every k-th point), the
#: flagged outliers always drawn; the fit is computed on every point.
MAX_PLOT_POINTS = 20_000
#: Outliers labelled with their file row.
MAX_LABELLED_OUTLIERS = 10


def _groups(values: np.ndarray) -> list[float]:
    return sorted(set(np.round(np.asarray(values, dtype=float), 9)))


def _shown(n: int) -> tuple[np.ndarray, int]:
    """Indices of the points to draw and the thinning stride."""
    stride = max(1, -(-n // MAX_PLOT_POINTS))
    return np.arange(0, n, stride), stride


def _thinned_note(fit) -> str:
    n = fit.result.ndata
    _, stride = _shown(n)
    return f" (1 in {stride} of {n} points drawn)" if stride > 1 else ""


def _mark_outliers(ax, fit, x: np.ndarray, y: np.ndarray, *, where: str = "", clip: bool = False) -> None:
    """Ring the flagged points and label the first ones with their file row.

    With ``clip``, outliers far beyond the other points are drawn at the edge of an axis
    scaled to the others (a triangle pointing towards them, labelled with their value).
    """
    idx = np.asarray(fit.result.studentized.outliers, dtype=int)
    if not idx.size:
        return
    y_shown = np.array(y[idx], dtype=float)
    if clip:
        others = np.delete(np.asarray(y, dtype=float), idx)
        span = float(np.max(np.abs(others))) * 1.3 if others.size else 0.0
        if span > 0.0 and np.max(np.abs(y_shown)) > 3.0 * span:
            ax.set_ylim(-span, span)
            y_shown = np.clip(y_shown, -0.95 * span, 0.95 * span)
            for i, yc in zip(idx, y_shown, strict=True):
                if abs(y[i]) > span:
                    ax.plot(x[i], yc, "^" if y[i] > 0 else "v", color="tab:red", ms=7)
    ax.plot(x[idx], y_shown, "o", ms=10, mfc="none", mec="tab:red", mew=1.5,
            label=f"outlier{where} ({idx.size}, |t| > {fit.result.studentized.threshold:.2g})")
    rows = getattr(fit, "rows", np.zeros(0, dtype=int))
    for i, yc in zip(idx[:MAX_LABELLED_OUTLIERS], y_shown, strict=True):
        label = f"row {int(rows[i])}" if rows.size else f"point {int(i)}"
        if yc != y[i]:
            label += f": {y[i]:.4g}"
        ax.annotate(label, (x[i], yc), textcoords="offset points", xytext=(6, -10 if yc > 0 else 6),
                    fontsize="x-small", color="tab:red")


def plot_motor_fit(fit, *, ax=None):
    """Force over velocity, one line per control voltage, data and fit (paper Fig. 5)."""
    ax = _axes(ax)
    d = fit.data
    shown = np.zeros(fit.result.ndata, dtype=bool)
    shown[_shown(fit.result.ndata)[0]] = True
    outliers = np.zeros(fit.result.ndata, dtype=bool)
    outliers[list(fit.result.studentized.outliers)] = True
    for u in _groups(d["u_v"]):
        sel = np.isclose(d["u_v"], u)
        # an outlier far off the others would squash the curves: drawn, but not scaling the axes
        pts = ax.plot(d["v_m_per_s"][sel & shown & ~outliers], d[fit.law.output][sel & shown & ~outliers], "o",
                      ms=4, label=f"{u:g} V")[0]
        v = np.linspace(0.0, max(float(d["v_m_per_s"][sel].max()) * 1.1, 1e-3), 60)
        cols = {"u_v": np.full(v.size, u), "v_m_per_s": v}
        if "i_a" in fit.law.inputs:
            cols["i_a"] = np.full(v.size, float(np.mean(d["i_a"][sel])))
        ax.plot(v, fit.predict(cols), "-", color=pts.get_color(), lw=1.2)
    ax.set_xlabel(_LABELS["v_m_per_s"])
    ax.set_ylabel(_LABELS["force_n"])
    _mark_outliers(ax, fit, d["v_m_per_s"], np.asarray(fit.result.best_fit), where=" (ringed on the fit)")
    ax.set_title(f"{fit.law.title}: data (points) and fit (lines){_thinned_note(fit)}", fontsize="medium")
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
        idx, _ = _shown(x.size)
        ax.plot(x[idx], d[out][idx], "o", ms=4, label="log")
        _mark_outliers(ax, fit, x, d[out])
        grid = np.linspace(float(x.min()), float(x.max()), 120)
        ax.plot(grid, fit.predict({x_name: grid}), "-", lw=1.2, label="fit")
        ax.set_xlabel(_LABELS.get(x_name, x_name))
        ax.set_ylabel(_LABELS.get(out, out))
        ax.legend(loc="best", fontsize="small")
    ax.set_title(fit.law.title + _thinned_note(fit), fontsize="medium")
    ax.grid(True, alpha=0.3)
    return ax


def plot_law_residuals(fit, *, ax=None):
    """Residuals (data - fit) of a law over its first input, in the output's unit."""
    ax = _axes(ax, figsize=(7.0, 3.0))
    d = fit.data
    x_name = fit.law.inputs[1] if fit.law.name.startswith("motor-force") else fit.law.inputs[0]
    resid = d[fit.law.output] - np.asarray(fit.result.best_fit)
    ax.axhline(0.0, color="0.4", lw=1)
    idx, _ = _shown(resid.size)
    ax.plot(d[x_name][idx], resid[idx], "o", ms=4)
    _mark_outliers(ax, fit, d[x_name], resid, clip=True)
    if fit.result.studentized.outliers:
        ax.legend(loc="best", fontsize="small")
    ax.set_xlabel(_LABELS.get(x_name, x_name))
    ax.set_ylabel(f"residual / {fit.law.output_unit}")
    rms = f"rms {np.sqrt(np.mean(resid ** 2)):.3g} {fit.law.output_unit}"
    if fit.result.studentized.outliers:
        inliers = np.delete(resid, list(fit.result.studentized.outliers))
        rms += f", {np.sqrt(np.mean(inliers ** 2)):.3g} without the outliers" if inliers.size else ""
    ax.set_title(f"{fit.law.name}: residuals, {rms}" + _thinned_note(fit), fontsize="medium")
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
    for ax, ch in zip(axes, ("s_m", "v_m_per_s", "dp_pa"), strict=True):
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
    for ax, ch in zip(axes, run.channels, strict=True):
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
