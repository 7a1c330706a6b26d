"""Benchmark: the multi-scenario collocation problem against the nominal one.

Measured in one run on prototype-116 (optimisation grid, the same collocation settings):

* the nominal problem from its best simulated guess (``CollocationSession.first``): build, IPOPT
  iterations, solve time;
* the K-scenario problem (``robust_optimum``: scenarios from the screening at ``--spread``,
  one cold start from the best guess, with its verification on every scenario) for each K.

``ratio_vs_nominal`` = robust wall time / nominal solve wall time (same machine, same run).
The issue's target is K >= 8 in <= 120 s on 2 cores. The machine these figures come from is
shared, so only ratios within one run mean much.

Run: ``python benchmarks/bench_robust.py [--k 1,2,4,8] [--spread 1]``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from fcopt.design.session import CollocationSession
from fcopt.design.robust import choose_scenarios, robust_optimum
from fcopt.problem import load_problem

ROOT = Path(__file__).resolve().parents[1]
TARGET_K = 8
TARGET_WALL_S = 120.0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--problem", type=Path, default=ROOT / "problems" / "prototype-116.toml")
    ap.add_argument("--k", default="1,2,4,8", help="scenario counts, comma-separated")
    ap.add_argument("--spread", type=float, default=1.0)
    args = ap.parse_args()
    problem = load_problem(args.problem)
    t0 = time.perf_counter()
    session = CollocationSession(problem)
    nominal = session.first()
    t_nom = time.perf_counter() - t0
    print(f"nominal: wall {t_nom:.1f} s, {session.iterations} iterations, {nominal.stats['n_variables']} variables, "
          f"T {nominal.predicted_measuring_time_s:.4f} s")
    for k in (int(v) for v in args.k.split(",")):
        t1 = time.perf_counter()
        scen = choose_scenarios(problem, k, nominal.profile_time, spread=args.spread)
        t_screen = time.perf_counter() - t1
        r = robust_optimum(problem, scen, reference_profiles=[nominal.profile_time])
        wall = time.perf_counter() - t1
        sv = r.solver
        print(f"K={k}: wall {wall:.1f} s (screening {t_screen:.1f} s, solve {sv['solve_time_s']:.1f} s, "
              f"{sv['iterations']} iterations, {sv['n_variables']} variables), common window "
              f"{r.predicted_measuring_time_s:.4f} s, verified {r.verified}; ratio_vs_nominal {wall / t_nom:.1f}"
              + (f"; target {TARGET_WALL_S:g} s {'met' if wall <= TARGET_WALL_S else 'missed'}" if k >= TARGET_K
                 else ""))


if __name__ == "__main__":
    main()
