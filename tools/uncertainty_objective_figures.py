"""Regenerate the measured part of "Beyond the proxy" in docs/calibrate.md: time- against u(f)-optimal.

For each problem the verified time optimum (``fcopt optimize``) and the verified u(f) optimum
(``fcopt optimize --objective uncertainty``) are calibrated the same way (``fcopt calibrate
--compare optimal,optimal-uncertainty``: default instruments, all corrections, seed 0) and
shown side by side, with the bias (and its rotor part) and √(u(f)² + bias²) beside u(f), the
collocation model's own u(f) of both, which iterate the u(f) optimum is, and one figure per problem
(voltage, Δp with the windows, the budget's largest contributions). Run from the repository
root (several minutes per problem on 2 shared cores):

    python tools/uncertainty_objective_figures.py                  # print the section
    python tools/uncertainty_objective_figures.py --update         # rewrite it and the figures
    python tools/uncertainty_objective_figures.py --problems prototype-116

The section sits between ``<!-- uncertainty-objective:begin -->`` and
``<!-- uncertainty-objective:end -->``; the figures are ``docs/figures/uncertainty-objective-<problem>.png``.
"""

from __future__ import annotations

import argparse
import math
import datetime as _dt
import sys
import time
from pathlib import Path

from fcopt.calibration import ProfileSource, compare_profiles
from fcopt.problem import load_problem

from docblock import replace_block  # tools/ is the script's own directory

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "calibrate.md"
FIGURES = ROOT / "docs" / "figures"
BEGIN, END = "<!-- uncertainty-objective:begin -->", "<!-- uncertainty-objective:end -->"
PROFILES = ["optimal", "optimal-uncertainty"]
DEFAULT_PROBLEMS = ("prototype-116", "prototype-065")


def _say(message: str) -> None:
    print(f"  {message}", file=sys.stderr, flush=True)


def _problem_part(name: str, figures: bool) -> list[str]:
    problem = load_problem(ROOT / "problems" / f"{name}.toml")
    source = ProfileSource(problem, _say)
    t0 = time.perf_counter()
    rows = compare_profiles(problem, PROFILES, source=source, progress=_say)
    wall = time.perf_counter() - t0
    lines = [f"**{name}** ({problem.flow.flow_m3_per_h:g} m³/h, {problem.gas.medium}; u, bias and contributions "
             f"in 1e-6; u(f) by `fcopt calibrate`, the model's by the collocation problem)", "",
             "| profile | window | pulses | max \\|Δp\\| | bias | of which rotor | u(f) | of which random | "
             "√(u² + bias²) | u(f) of the model | largest contributions |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |"]
    model = {}
    opt_u = source.computed_optimum_uncertainty
    if opt_u is not None and "predicted_u_f" in opt_u.solver:
        model["optimal-uncertainty"] = opt_u.solver["predicted_u_f"]
        stage = opt_u.solver.get("time_stage") or {}
        model["optimal"] = stage.get("predicted_u_f", float("nan"))
    for row in rows:
        res = row.result
        if res is None:
            lines.append(f"| {row.name} | not available: {row.error} | | | | | | | | | |")
            continue
        top = ", ".join(f"{r.quantity} {r.contribution * 1e6:.0f}" for r in res.gum.largest(4))
        m = model.get(row.name, float("nan"))
        lines.append(f"| {row.name} | {res.measuring_time_s:.3f} s | {res.evaluation.readings.pulse_intervals} | "
                     f"{row.simulation.window.max_abs_dp_pa:.1f} Pa | {res.bias * 1e6:+.0f} | "
                     f"{res.bias_parts['meter_dynamics'] * 1e6:+.0f} | {res.u_f * 1e6:.0f} | "
                     f"{res.gum.u_random * 1e6:.0f} | {math.hypot(res.u_f, res.bias) * 1e6:.0f} | {m * 1e6:.0f} | "
                     f"{top} |")
    done = {r.name: r.result for r in rows if r.result is not None}
    lines.append("")
    if len(done) == 2:
        a, b = done["optimal"].u_f, done["optimal-uncertainty"].u_f
        verdict = "no larger" if b <= a else "LARGER"
        lines.append(f"The u(f)-optimal profile's u(f) is {verdict} than the time-optimal one's: "
                     f"{b * 1e6:.0f}e-6 against {a * 1e6:.0f}e-6 ({100 * (b / a - 1):+.0f} %), for a window "
                     f"{done['optimal-uncertainty'].measuring_time_s:.3f} s instead of "
                     f"{done['optimal'].measuring_time_s:.3f} s.")
        ea, eb = (math.hypot(done[k].u_f, done[k].bias) for k in ("optimal", "optimal-uncertainty"))
        lines.append(f"Its bias is {done['optimal-uncertainty'].bias * 1e6:+.0f}e-6 against "
                     f"{done['optimal'].bias * 1e6:+.0f}e-6, so the root of u(f)² + bias² is "
                     f"{eb * 1e6:.0f}e-6 against {ea * 1e6:.0f}e-6 ({100 * (eb / ea - 1):+.0f} %).")
        if opt_u is not None:
            st = opt_u.solver
            lines.append(f"Collocation: {st.get('iterations')} IPOPT iterations in all (time stage "
                         f"{(st.get('time_stage') or {}).get('iterations')}), {st.get('refinements')} refinement(s), "
                         f"last IPOPT status {st.get('status')}{_kept(st)}; "
                         f"wall time of both optima and both calibrations {wall:.0f} s (2 shared cores).")
        lines.append("")
    if figures and done:
        from fcopt.plots import _plt
        from fcopt.plots_calibration import plot_profiles_by_uncertainty

        plt = _plt()
        axes = plot_profiles_by_uncertainty(rows)
        FIGURES.mkdir(exist_ok=True)
        path = FIGURES / f"uncertainty-objective-{name}.png"
        axes[0].figure.savefig(path, dpi=110)
        plt.close(axes[0].figure)
        lines += [f"![time- against u(f)-optimal profile, {name}](figures/{path.name})", ""]
    return lines


def _kept(stats: dict) -> str:
    """Which unconverged iterate the u(f) optimum is, if it is one (rows of its own, the last, solve)."""
    rows = [r for r in stats.get("unconverged_iterates") or []
            if r.get("usable") and r.get("solve") == stats.get("refinements")]
    if not rows:
        return ""
    best = min(rows, key=lambda r: r["objective"])
    where = f" (iteration {best['iteration']})" if best.get("iteration") is not None else ""
    return (f", kept the {best['iterate']} iterate{where}, feasible to a scaled violation of "
            f"{best['max_violation']:.0e}")


def section(problems, figures: bool) -> str:
    """The measured section, as Markdown (and the figures, if ``figures``)."""
    parts = [BEGIN, "", f"Generated by `python tools/uncertainty_objective_figures.py --update` on "
                        f"{_dt.date.today().isoformat()}.", ""]
    for name in problems:
        _say(f"{name}: {', '.join(PROFILES)}")
        parts += _problem_part(name, figures)
    parts.append(END)
    return "\n".join(parts)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--update", action="store_true", help="rewrite the section in docs/calibrate.md and the "
                                                              "figures in docs/figures")
    parser.add_argument("--problems", default=",".join(DEFAULT_PROBLEMS), help="comma-separated problem names")
    args = parser.parse_args()
    text = section([p.strip() for p in args.problems.split(",") if p.strip()], figures=args.update)
    if not args.update:
        print(text)
        return
    DOC.write_text(replace_block(DOC.read_text(encoding="utf-8"), BEGIN, END, text, DOC), encoding="utf-8")
    print(f"updated {DOC}", file=sys.stderr)


if __name__ == "__main__":
    main()
