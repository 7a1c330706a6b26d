"""What limits the Monte Carlo: the nominal optimum and the best constant voltage on the drawn rigs,
their windows judged with other leak budgets, and what bounds the short ones.

The profiles are those of ``fcopt optimize`` on the problem (optimised with the problem's own
``[limits] max_leak_fraction``); each is replayed, by position and by time, on the same drawn
rigs as ``fcopt optimize --robust`` (``fcopt.studies.montecarlo``, seed and count as given), once
per leak budget: the rigs' ``[limits] max_leak_fraction`` is set to the budget, nothing else
changes. Per schedule and budget it prints p5, p50, the share of rigs that keep
``[robust] required_measuring_time_s`` and, of the others, which condition of the valid window
bounds their window. ``--set`` changes the problem first (e.g. the leakage law), as in
``fcopt optimize``; then the optimum is that problem's. Run from the repository root:

    python tools/leak_budget_study.py                                    # budgets 0.005,0.01,0.015
    python tools/leak_budget_study.py --set leakage.model=annular-gap --set leakage.gap_m=8.3e-4
    python tools/leak_budget_study.py --profile robust=RESULTS/profile_robust_position.csv

``--profile LABEL=CSV`` adds a profile file (``fcopt simulate --voltage``'s format; RESULTS the
folder of an ``fcopt optimize --robust``).

About 1 min per budget on 2 cores (200 draws, 3 schedules) after the optimisation.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from fcopt.design.optimize import optimize_problem
from fcopt.problem import load_problem, with_values
from fcopt.simulate import ConstantVoltage, read_voltage_profile
from fcopt.studies.engine import StudyEngine
from fcopt.studies.montecarlo import draw_rigs, monte_carlo

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problem", default=str(ROOT / "problems" / "prototype-116.toml"))
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--budgets", default="0.005,0.01,0.015", help="leak budgets (fractions), comma-separated")
    ap.add_argument("--draws", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--profile", action="append", default=[], metavar="LABEL=CSV", help="another profile to replay")
    args = ap.parse_args()
    problem = load_problem(args.problem, overrides=args.overrides)
    result = optimize_problem(problem)
    best = result.best_constant
    print(f"{problem.name}{' with ' + ', '.join(args.overrides) if args.overrides else ''}: nominal optimum "
          f"{result.measuring_time_s:.3f} s ({'verified' if result.verified else 'NOT verified'}; leak budget "
          f"{problem.limits.max_leak_fraction:g}), best constant voltage {best.voltage_v:.4f} V "
          f"{best.measuring_time_s:.3f} s; {args.draws} rigs, seed {args.seed}")
    draws = draw_rigs(problem, args.draws, args.seed)
    tasks = {"nominal_position": ("nominal optimum by position", result.profile_position),
             "nominal_time": ("nominal optimum by time", result.profile_time),
             "best_constant": (f"best constant voltage {best.voltage_v:.4f} V", ConstantVoltage(best.voltage_v))}
    for item in args.profile:
        label, _, path = item.partition("=")
        tasks[label] = (f"{label} ({Path(path).name})", read_voltage_profile(Path(path)))
    print("| leak budget | schedule | p5 | p50 | share ≥ required | windows < required limited by |")
    print("| --- | --- | --- | --- | --- | --- |")
    with tempfile.TemporaryDirectory() as tmp:
        for budget in (float(b) for b in args.budgets.split(",")):
            judged = with_values(problem, {"limits.max_leak_fraction": budget}, origin="leak budget study")
            with StudyEngine(Path(tmp) / f"budget-{budget:g}.sqlite", workers=args.workers) as engine:
                mc = monte_carlo(judged, engine, tasks, draws)
            for d in mc.distributions:
                short = ", ".join(f"{why} {n}" for why, n in d.short_limited_by.items()) or "–"
                print(f"| {100 * budget:g} % | {d.describe} | {d.p5:.3f} s | {d.p50:.3f} s | "
                      f"{100 * d.share_required:.0f} % (≥ {d.required_s:g} s) | {short} |", flush=True)


if __name__ == "__main__":
    main()
