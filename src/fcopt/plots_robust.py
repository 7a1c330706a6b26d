"""Figures of ``fcopt optimize --robust``: Monte Carlo distributions, the frontier, the profiles.

Same conventions as :mod:`fcopt.plots`: every function takes ``ax=``, returns what it drew on,
and imports matplotlib lazily with the Agg backend.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fcopt.plots import _axes, _plt

_STYLE = {"nominal_time": ("C0", "--"), "nominal_position": ("C0", "-"), "robust_time": ("C3", "--"),
          "robust_position": ("C3", "-"), "best_constant": ("C7", "-"), "feedback": ("C2", "-"),
          "ramp_position": ("C1", "-")}


def plot_ecdf(mc, *, ax=None, required_s: float | None = None):
    """Empirical distribution function of T for every schedule of a Monte Carlo result."""
    ax = _axes(ax)
    for d in mc.distributions:
        t = np.sort(d.measuring_time_s)
        color, ls = _STYLE.get(d.label, (None, "-"))
        ax.step(t, np.arange(1, t.size + 1) / t.size, where="post", color=color, ls=ls,
                label=f"{d.label} (p5 {d.p5:.2f} s)")
    if required_s is not None:
        ax.axvline(required_s, color="k", lw=0.8, ls=":", label=f"required {required_s:g} s")
    ax.axhline(0.05, color="k", lw=0.5, alpha=0.4)
    ax.set_xlabel("measuring time T / s")
    ax.set_ylabel("share of drawn rigs with T ≤ x")
    ax.set_ylim(0, 1)
    ax.legend(fontsize=7, loc="upper left")
    ax.set_title(f"Monte Carlo over {len(mc.draws.cases)} rigs (seed {mc.draws.seed})", fontsize=9)
    return ax


def plot_histograms(mc, *, ax=None, bins: int = 30):
    """Histograms of T (step outlines) for every schedule."""
    ax = _axes(ax)
    t_max = max(float(np.max(d.measuring_time_s)) for d in mc.distributions)
    edges = np.linspace(0.0, max(t_max, 1e-3) * 1.02, bins + 1)
    for d in mc.distributions:
        color, ls = _STYLE.get(d.label, (None, "-"))
        ax.hist(d.measuring_time_s, bins=edges, histtype="step", color=color, ls=ls, label=d.label)
    ax.set_xlabel("measuring time T / s")
    ax.set_ylabel("drawn rigs")
    ax.legend(fontsize=7)
    return ax


def plot_frontier(frontier, *, ax=None, best_constant_p5_s: float | None = None, target_p5_gain: float | None = None,
                  nominal_optimum_s: float | None = None, target_nominal_share: float | None = None,
                  ramp_point: tuple[float, float] | None = None):
    """Nominal measuring time against the Monte Carlo 5th percentile over robustness levels
    (``ramp_point``: the leak-balancing ramp's (p5, nominal T), drawn beside them)."""
    ax = _axes(ax, figsize=(5.0, 3.8))
    pts = [p for p in frontier if np.isfinite(p.nominal_measuring_time_s)]
    x = [p.p5_position_s for p in pts]
    y = [p.nominal_measuring_time_s for p in pts]
    ax.plot(x, y, "o-", color="C3", label="robust levels (by position)")
    ax.plot([p.p5_time_s for p in pts], y, "s--", color="C3", alpha=0.5, label="by time")
    for p in pts:
        ax.annotate(f"{p.level:g}", (p.p5_position_s, p.nominal_measuring_time_s), fontsize=7,
                    xytext=(3, 3), textcoords="offset points")
    if ramp_point is not None:
        ax.plot([ramp_point[0]], [ramp_point[1]], "*", ms=11, color="C1", label="leak-balancing ramp (by position)")
    if best_constant_p5_s is not None and target_p5_gain is not None:
        ax.axvline(target_p5_gain * best_constant_p5_s, color="k", ls=":", lw=0.8,
                   label=f"target p5 = {target_p5_gain:g} × best constant's")
    if nominal_optimum_s is not None and target_nominal_share is not None:
        ax.axhline(target_nominal_share * nominal_optimum_s, color="k", ls="--", lw=0.8,
                   label=f"target nominal T = {100 * target_nominal_share:g} % of the optimum")
    ax.set_xlabel("5th percentile of T over the drawn rigs / s")
    ax.set_ylabel("nominal T / s")
    ax.legend(fontsize=7)
    ax.set_title("frontier (labels: scenario spread multiple; 0 = nominal optimum)", fontsize=9)
    return ax


def plot_profiles(report, *, ax=None):
    """The nominal and the robust profile by time."""
    ax = _axes(ax)
    for label, prof, color in (("nominal optimum", report.nominal.profile_time, "C0"),
                               ("robust", report.robust.profile_time, "C3")):
        t = np.asarray(prof.knots)
        ax.plot(t, prof.voltages_v, color=color, label=label)
    ax.axhline(report.nominal.best_constant.voltage_v, color="C7", lw=0.8, label="best constant")
    ax.set_xlabel("t / s")
    ax.set_ylabel("control voltage U / V")
    ax.legend(fontsize=7)
    return ax


def plot_position_profiles(report, *, ax=None):
    """The profiles by piston position (the inverter's input): nominal, robust and the ramp's."""
    ax = _axes(ax)
    profiles = [("nominal optimum", report.nominal.profile_position, "C0"),
                ("robust", report.robust.profile_position, "C3")]
    if report.ramp is not None:
        profiles.append(("nominal + leak-balancing ramp", report.ramp.design.profile_position, "C1"))
    for label, prof, color in profiles:
        ax.plot(prof.knots, prof.voltages_v, color=color, label=label)
    ax.axhline(report.nominal.best_constant.voltage_v, color="C7", lw=0.8, label="best constant")
    u = np.concatenate([np.asarray(p.voltages_v)[np.asarray(p.knots) > report.problem.cylinder.start_position_m + 0.2]
                        for _, p, _ in profiles])
    if u.size:
        ax.set_ylim(float(np.min(u)) - 0.05, float(np.max(u)) + 0.05)
    ax.set_xlabel("piston position s / m")
    ax.set_ylabel("control voltage U / V")
    ax.legend(fontsize=7)
    return ax


def save_robust_plots(report, out_dir: Path | str) -> list[Path]:
    """montecarlo_ecdf.png, montecarlo_hist.png, frontier.png, robust_profile.png, profiles_position.png."""
    plt = _plt()
    out_dir = Path(out_dir)
    paths = []
    mc = report.montecarlo
    for name, fn in (("montecarlo_ecdf.png", lambda ax: plot_ecdf(mc, ax=ax,
                                                                 required_s=report.problem.robust.required_measuring_time_s)),
                     ("montecarlo_hist.png", lambda ax: plot_histograms(mc, ax=ax)),
                     ("robust_profile.png", lambda ax: plot_profiles(report, ax=ax)),
                     ("profiles_position.png", lambda ax: plot_position_profiles(report, ax=ax))):
        fig, ax = plt.subplots(figsize=(7.0, 3.8), constrained_layout=True)
        fn(ax)
        paths.append(out_dir / name)
        fig.savefig(paths[-1], dpi=120)
        plt.close(fig)
    fig, ax = plt.subplots(figsize=(5.5, 4.0), constrained_layout=True)
    t = report.targets[0]
    plot_frontier(report.frontier, ax=ax, best_constant_p5_s=t.best_constant_p5_s, target_p5_gain=t.target_p5_gain,
                  nominal_optimum_s=t.nominal_optimum_s, target_nominal_share=t.target_nominal_share,
                  ramp_point=None if getattr(report, "ramp", None) is None else
                  (report.ramp.targets.p5_s, report.ramp.targets.nominal_measuring_time_s))
    paths.append(out_dir / "frontier.png")
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)
    return paths


__all__ = ["plot_ecdf", "plot_frontier", "plot_histograms", "plot_position_profiles", "plot_profiles",
           "save_robust_plots"]
