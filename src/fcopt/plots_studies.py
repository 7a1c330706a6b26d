"""Figures of studies (sweeps and sensitivities), from their result objects.

Same conventions as :mod:`fcopt.plots`: every function takes ``ax=`` (or ``axes=``), returns
what it drew on, and imports matplotlib lazily with the Agg backend. Failed cases are drawn
as red crosses (line plots) or grey hatched cells (heat maps), never left out silently.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path
from typing import Sequence

import numpy as np

from fcopt.plots import _axes, _plt, plot_dp, plot_velocity, plot_voltage

#: Axis labels of the figures a study reports.
FIGURE_LABELS = {
    "measuring_time_s": "measuring time T / s",
    "peak_velocity_m_per_s": "peak velocity / (m/s)",
    "end_velocity_m_per_s": "end velocity / (m/s)",
    "max_acceleration_m_per_s2": "max acceleration / (m/s²)",
    "min_dp_pa": "min Δp / Pa",
    "max_dp_pa": "max Δp / Pa",
    "end_dp_pa": "Δp at the end / Pa",
    "best_constant_measuring_time_s": "best constant voltage: T / s",
    "gain_vs_best_constant": "gain over the best constant voltage",
    "kinematic_bound_s": "kinematic bound / s",
    "fraction_of_kinematic_bound": "share of the kinematic bound",
}

#: Most series overlaid in one plot (more would be unreadable).
MAX_SERIES = 12


def _numeric(values: Sequence) -> bool:
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)


def _positions(values: Sequence) -> tuple[np.ndarray, list[str] | None]:
    """x positions of axis values: the numbers themselves, or 0..n-1 with labels for text."""
    if _numeric(values):
        return np.asarray(values, dtype=float), None
    return np.arange(len(values), dtype=float), [str(v) for v in values]


def _fmt(v) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def plot_sweep_line(result, figure: str = "measuring_time_s", *, ax=None):
    """A figure against the first varied key, one line per value of the other keys (grids).

    Failed cases are red crosses on the x axis.
    """
    ax = _axes(ax)
    design = result.design
    first = design.axes[0]
    x, labels = _positions(first.values)
    values = result.grid(figure)
    others = design.axes[1:]
    combos = list(itertools.product(*(range(len(a.values)) for a in others))) or [()]
    ok = np.array([c.ok for c in result.study.cases]).reshape(design.shape)
    if len(combos) > MAX_SERIES:
        combos = combos[:MAX_SERIES]
    failed_drawn = False
    for combo in combos:
        idx = (slice(None),) + tuple(combo)
        y = values[idx]
        label = ", ".join(f"{a.key}={_fmt(a.values[i])}" for a, i in zip(others, combo, strict=True)) or None
        ax.plot(x, y, marker="o", ms=4, label=label)
        bad = ~ok[idx]
        if bad.any():
            ax.plot(x[bad], np.zeros(bad.sum()), "x", color="red", ms=8,
                    label=None if failed_drawn else "failed case")
            failed_drawn = True
    if labels is not None:
        ax.set_xticks(x, labels)
    ax.set_xlabel(first.key)
    ax.set_ylabel(FIGURE_LABELS.get(figure, figure))
    ax.grid(True, alpha=0.3)
    if len(combos) > 1 or failed_drawn:
        ax.legend(loc="best", fontsize="small")
    return ax


def plot_sweep_heatmap(result, figure: str = "measuring_time_s", *, ax=None):
    """A figure over a two-key grid as a heat map, values written in the cells (small grids)."""
    ax = _axes(ax, figsize=(7.0, 5.0))
    design = result.design
    if len(design.axes) != 2 or design.design != "grid":
        raise ValueError("plot_sweep_heatmap: needs a grid of two keys")
    a, b = design.axes
    z = result.grid(figure)
    ok = np.array([c.ok for c in result.study.cases]).reshape(design.shape)
    masked = np.ma.masked_invalid(np.where(ok, z, np.nan))
    mesh = ax.imshow(masked.T, origin="lower", aspect="auto", cmap="viridis",
                     extent=(-0.5, len(a.values) - 0.5, -0.5, len(b.values) - 0.5))
    ax.figure.colorbar(mesh, ax=ax, label=FIGURE_LABELS.get(figure, figure))
    for i, j in zip(*np.nonzero(~ok), strict=True):
        ax.add_patch(_plt().Rectangle((i - 0.5, j - 0.5), 1, 1, facecolor="0.85", hatch="xx", edgecolor="0.5"))
    if z.size <= 144:
        lo, hi = np.nanmin(masked), np.nanmax(masked)
        for i in range(z.shape[0]):
            for j in range(z.shape[1]):
                if ok[i, j] and math.isfinite(z[i, j]):
                    bright = hi > lo and (z[i, j] - lo) / (hi - lo) > 0.6   # viridis turns yellow
                    ax.text(i, j, f"{z[i, j]:.3g}", ha="center", va="center", fontsize="x-small",
                            color="k" if bright else "w")
    ax.set_xticks(range(len(a.values)), [_fmt(v) for v in a.values], rotation=45 if len(a.values) > 8 else 0)
    ax.set_yticks(range(len(b.values)), [_fmt(v) for v in b.values])
    ax.set_xlabel(a.key)
    ax.set_ylabel(b.key)
    return ax


def plot_sweep_scatter(result, figure: str = "measuring_time_s", *, axes=None):
    """A figure against each varied key (samples, or grids of more than two keys)."""
    plt = _plt()
    keys = [a.key for a in result.design.axes]
    if axes is None:
        n = len(keys)
        cols = min(n, 3)
        rows = math.ceil(n / cols)
        fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 3.0 * rows), squeeze=False,
                                 constrained_layout=True)
        for extra in axes.flat[n:]:
            extra.set_visible(False)
        axes = list(axes.flat[:n])
    y = result.figure(figure)
    ok = np.array([c.ok for c in result.study.cases])
    for ax, key in zip(axes, keys, strict=True):
        x, labels = _positions(result.values(key))
        ax.plot(x[ok], y[ok], "o", ms=3, alpha=0.7)
        if (~ok).any():
            ax.plot(x[~ok], np.zeros((~ok).sum()), "x", color="red", ms=6, label="failed")
            ax.legend(loc="best", fontsize="x-small")
        if labels is not None:
            ax.set_xticks(x, labels)
        ax.set_xlabel(key)
        ax.set_ylabel(FIGURE_LABELS.get(figure, figure))
        ax.grid(True, alpha=0.3)
    return axes


def plot_sample_plane(result, figure: str = "measuring_time_s", *, ax=None):
    """A sample of two keys: the points in their plane, coloured by a figure."""
    ax = _axes(ax, figsize=(7.0, 5.0))
    a, b = (axis.key for axis in result.design.axes)
    x, y = np.asarray(result.values(a), float), np.asarray(result.values(b), float)
    z = result.figure(figure)
    ok = np.array([c.ok for c in result.study.cases])
    points = ax.scatter(x[ok], y[ok], c=z[ok], cmap="viridis", s=30)
    ax.figure.colorbar(points, ax=ax, label=FIGURE_LABELS.get(figure, figure))
    if (~ok).any():
        ax.plot(x[~ok], y[~ok], "x", color="red", ms=7, label="failed")
        ax.legend(loc="best", fontsize="small")
    ax.set_xlabel(a)
    ax.set_ylabel(b)
    ax.grid(True, alpha=0.3)
    return ax


def plot_sweep_series(result, *, axes=None, dp_max_pa: float | None = None):
    """Velocity, dp and voltage over time of the cases (at most :data:`MAX_SERIES`), labelled
    by their varied values - the paper's Figs. 6-8 for a one-key sweep."""
    plt = _plt()
    if axes is None:
        _, axes = plt.subplots(3, 1, figsize=(7.5, 8.5), sharex=True, constrained_layout=True)
    runs = []
    for c in result.study.cases:
        series = c.series()
        if not series or len(runs) >= MAX_SERIES:
            continue
        label = ", ".join(f"{k}={_fmt(v)}" for k, v in c.case.overrides)
        if c.ok:
            label += f": T = {c.figure('measuring_time_s'):.2f} s"
        runs.append((label, series))
    plot_velocity(runs, ax=axes[0])
    plot_dp(runs, ax=axes[1], dp_max_pa=dp_max_pa if dp_max_pa is not None else result.problem.limits.dp_max_pa)
    plot_voltage(runs, ax=axes[2])
    for ax in axes[:-1]:
        ax.set_xlabel("")
    return axes


def save_sweep_plots(result, out_dir: Path | str) -> list[Path]:
    """The figures of a sweep: line plots (one key), a heat map (two keys) or scatter panels
    (samples, more keys), and the time series when the cases have them."""
    plt = _plt()
    out_dir = Path(out_dir)
    paths: list[Path] = []
    design = result.design
    figures = [f for f in result.report_figures()
               if np.isfinite(result.figure(f)).any() and f not in ("verified",)][:4] or ["measuring_time_s"]
    title = f"{result.problem.name}: fcopt sweep ({result.task_name}, {len(result.study.cases)} cases)"
    if design.design == "grid" and len(design.axes) <= 2:
        cols = min(len(figures), 2)
        rows = math.ceil(len(figures) / cols)
        fig, axes = plt.subplots(rows, cols, figsize=(6.0 * cols, 3.8 * rows), squeeze=False,
                                 constrained_layout=True)
        for extra in axes.flat[len(figures):]:
            extra.set_visible(False)
        for ax, f in zip(axes.flat, figures, strict=True):
            plot_sweep_line(result, f, ax=ax)
        fig.suptitle(title)
        paths.append(out_dir / "sweep.png")
        fig.savefig(paths[-1], dpi=120)
        plt.close(fig)
        if len(design.axes) == 2:
            ax = plot_sweep_heatmap(result, "measuring_time_s")
            ax.set_title(title)
            paths.append(out_dir / "heatmap.png")
            ax.figure.savefig(paths[-1], dpi=120)
            plt.close(ax.figure)
    else:
        axes = plot_sweep_scatter(result, "measuring_time_s")
        axes[0].figure.suptitle(title)
        paths.append(out_dir / "scatter.png")
        axes[0].figure.savefig(paths[-1], dpi=120)
        plt.close(axes[0].figure)
        if design.design != "grid" and len(design.axes) == 2:
            ax = plot_sample_plane(result, "measuring_time_s")
            ax.set_title(title)
            paths.append(out_dir / "plane.png")
            ax.figure.savefig(paths[-1], dpi=120)
            plt.close(ax.figure)
    if any(c.series() for c in result.study.cases[:1]) and len(result.study.cases) <= MAX_SERIES:
        axes = plot_sweep_series(result)
        axes[0].set_title(title)
        paths.append(out_dir / "series.png")
        axes[0].figure.savefig(paths[-1], dpi=120)
        plt.close(axes[0].figure)
    return paths


# ---- sensitivity ---------------------------------------------------------------------------

def plot_tornado(local, *, ax=None, multiples: Sequence[float] = (3.0, 1.0)):
    """Tornado: T with each coefficient at -m u and +m u (bars from T0), tightest tolerance on
    top; the line at (1 - loss) T0 is the tolerance's threshold."""
    keys = list(local.by_tolerance())
    ax = _axes(ax, figsize=(8.0, 0.45 * len(keys) + 1.6))
    t0 = local.nominal_measuring_time_s
    y = np.arange(len(keys))[::-1]
    # the widest multiple drawn faintest, so the narrower bars stay visible on top of it
    ordered = sorted(multiples, reverse=True)
    shades = {m: 0.35 + 0.65 * i / max(len(ordered) - 1, 1) for i, m in enumerate(ordered)}
    for m in sorted(multiples, reverse=True):
        lo = np.array([k.at(-m) for k in keys])
        hi = np.array([k.at(m) for k in keys])
        alpha = shades[m]
        ax.barh(y, np.nan_to_num(lo - t0), left=t0, height=0.6, color="tab:blue", alpha=alpha,
                label=f"−{m:g} u")
        ax.barh(y, np.nan_to_num(hi - t0), left=t0, height=0.6, color="tab:orange", alpha=alpha,
                label=f"+{m:g} u")
        for yy, a, b in zip(y, lo, hi, strict=True):
            if not math.isfinite(a):
                ax.plot(t0, yy, "x", color="red")
            if not math.isfinite(b):
                ax.plot(t0, yy, "x", color="red")
    ax.axvline(t0, color="k", lw=1)
    ax.axvline((1 - local.loss) * t0, color="k", ls=":", lw=1, label=f"−{100 * local.loss:g} % T0")
    ax.set_yticks(y, [k.key for k in keys], fontsize="small")
    ax.set_xlabel("measuring time T / s")
    ax.set_title(f"{local.problem.name}: T0 = {t0:.3f} s; one coefficient at a time")
    ax.grid(True, axis="x", alpha=0.3)
    ax.legend(loc="lower right", fontsize="x-small", ncol=2)
    return ax


def plot_tolerances(local, *, ax=None):
    """Each coefficient's tolerance each way, in units of its standard uncertainty (log scale);
    open bars reached the search's limit without losing T."""
    keys = list(local.by_tolerance())
    ax = _axes(ax, figsize=(8.0, 0.45 * len(keys) + 1.6))
    y = np.arange(len(keys))[::-1]
    for offset, name, colour in ((-0.18, "down", "tab:blue"), (0.18, "up", "tab:orange")):
        for yy, k in zip(y, keys, strict=True):
            tol = getattr(k, name)
            width = tol.limit_multiple_of_u if tol.censored else tol.multiple_of_u
            if not math.isfinite(width):
                continue
            ax.barh(yy + offset, width, height=0.34, color="none" if tol.censored else colour, edgecolor=colour,
                    hatch="//" if tol.censored else None)
    ax.axvline(1.0, color="k", lw=1)
    ax.axvline(3.0, color="k", ls=":", lw=1)
    ax.set_xscale("log")
    from matplotlib.patches import Patch
    from matplotlib.ticker import FixedLocator, FuncFormatter, NullFormatter

    lo, hi = ax.get_xlim()
    ticks = [v for v in (0.1, 0.2, 0.5, 1, 2, 3, 5, 10, 20, 50, 100, 200, 500, 1000, 1e4, 1e5) if lo <= v <= hi]
    ax.xaxis.set_major_locator(FixedLocator(ticks))
    ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set_yticks(y, [k.key for k in keys], fontsize="small")
    ax.set_xlabel(f"change that costs {100 * local.loss:g} % of T / standard uncertainties u")
    ax.set_title(f"{local.problem.name}: tolerances of T0 = {local.nominal_measuring_time_s:.3f} s")
    ax.grid(True, axis="x", alpha=0.3)
    ax.legend(handles=[Patch(color="tab:blue", label="down"), Patch(color="tab:orange", label="up"),
                       Patch(facecolor="none", edgecolor="0.3", hatch="//", label="no loss up to the limit")],
              loc="lower right", fontsize="x-small")
    return ax


def plot_global_indices(glob, *, ax=None):
    """Sobol' S1 and ST with their 95 % intervals, or Morris μ* (with interval) and σ."""
    names = list(glob.ranking())
    ax = _axes(ax, figsize=(8.0, 0.45 * len(names) + 1.6))
    y = np.arange(len(names))[::-1]
    idx = glob.indices
    if glob.method == "sobol":
        for off, key, colour in ((-0.18, "S1", "tab:blue"), (0.18, "ST", "tab:orange")):
            vals = np.array([idx[n][key] for n in names])
            conf = np.array([idx[n][f"{key}_conf"] for n in names])
            ax.barh(y + off, vals, xerr=conf, height=0.34, color=colour, label=key, capsize=2)
        ax.set_xlabel("Sobol' index of the measuring time")
    else:
        vals = np.array([idx[n]["mu_star_s"] for n in names])
        conf = np.array([idx[n]["mu_star_conf_s"] for n in names])
        sig = np.array([idx[n]["sigma_s"] for n in names])
        ax.barh(y + 0.18, vals, xerr=conf, height=0.34, color="tab:blue", label="μ*", capsize=2)
        ax.barh(y - 0.18, np.nan_to_num(sig), height=0.34, color="tab:gray", label="σ")
        ax.set_xlabel("Morris elementary effect of T / (s per u)")
    ax.set_yticks(y, names, fontsize="small")
    ax.set_title(f"{glob.method.capitalize()}: {glob.n_cases} simulations, N = {glob.n_base}, seed {glob.seed}")
    ax.grid(True, axis="x", alpha=0.3)
    ax.legend(loc="lower right", fontsize="small")
    return ax


def plot_optimum_elasticities(result, *, ax=None, n: int = 15):
    """Elasticities p/T* dT*/dp of the optimum (the ``n`` largest), with the central differences
    of the re-optimisations as markers where they were checked."""
    keys = [k for k in result.keys if k.elasticity != 0][:n]
    ax = _axes(ax, figsize=(8.0, 0.42 * max(len(keys), 1) + 1.8))
    y = np.arange(len(keys))[::-1]
    e = np.array([k.elasticity for k in keys])
    ax.barh(y, e, height=0.6, color=np.where(e >= 0, "tab:orange", "tab:blue"), label="dT*/dp (envelope + penalty)")
    checked = [(yy, k) for yy, k in zip(y, keys, strict=True) if k.check is not None]
    if checked:
        ax.plot([k.check.dT_dp_central * k.value / result.nlp_measuring_time_s for _, k in checked],
                [yy for yy, _ in checked], "kD", ms=5, label="central differences of re-optimisation")
    ax.axvline(0.0, color="k", lw=1)
    ax.set_yticks(y, [k.key for k in keys], fontsize="small")
    ax.set_xlabel("elasticity of the optimal measuring time  p/T* · dT*/dp")
    ax.set_title(f"{result.problem.name}: T* = {result.nlp_measuring_time_s:.3f} s (NLP), "
                 f"{result.verified_measuring_time_s:.3f} s verified")
    ax.grid(True, axis="x", alpha=0.3)
    ax.legend(loc="lower right", fontsize="x-small")
    return ax


def save_sensitivity_plots(local, glob, out_dir: Path | str) -> list[Path]:
    """``tornado.png`` and ``tolerances.png`` (local), ``global.png`` (global); those present."""
    plt = _plt()
    out_dir = Path(out_dir)
    paths = []
    draws = []
    if local is not None:
        draws += [("tornado.png", lambda: plot_tornado(local)), ("tolerances.png", lambda: plot_tolerances(local))]
    if glob is not None:
        draws.append(("global.png", lambda: plot_global_indices(glob)))
    for name, draw in draws:
        ax = draw()
        paths.append(out_dir / name)
        ax.figure.savefig(paths[-1], dpi=120)
        plt.close(ax.figure)
    return paths


__all__ = ["FIGURE_LABELS", "MAX_SERIES", "plot_global_indices", "plot_optimum_elasticities", "plot_sample_plane", "plot_sweep_heatmap", "plot_sweep_line",
           "plot_sweep_scatter", "plot_sweep_series", "plot_tolerances", "plot_tornado", "save_sensitivity_plots",
           "save_sweep_plots"]
