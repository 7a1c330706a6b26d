"""Benchmark: the multi-scenario collocation problem against the nominal one.

Measured in one run on prototype-116 (optimisation grid, the same collocation settings):

* the nominal problem from its best simulated guess (``CollocationSession.first``): build, IPOPT
  iterations, solve time;
* the K-scenario problem (``robust_optimum``: scenarios from the screening at ``--spread``,
  one cold start from the best guess, with its verification on every scenario) for each K;
  from the default starting guesses (the nominal optimum, the best constant voltage and the
  peak-return-ramp shapes);
* with ``--blend``, the same K-scenario problems with the starting guesses between the best
  constant voltage and the nominal optimum added (``blend_shares=BLEND_SHARES``), in the
  same run.

``ratio_vs_nominal`` = robust wall time / nominal solve wall time (same machine, same run);
``ratio_vs_default`` = the blended start's wall time / the default's.
The issue's target is K >= 8 in <= 120 s on 2 cores. The machine these figures come from is
shared, so only ratios within one run mean much.

Run: ``python benchmarks/bench_robust.py [--k 1,2,4,8] [--spread 1] [--blend] [--ipopt KEY=VALUE ...]``
(``--ipopt``: IPOPT options of the K-scenario problems over ``ROBUST_IPOPT_OPTIONS``, e.g.
``mumps_mem_percent=1000``, IPOPT's own value).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from fcopt.design.session import CollocationSession
from fcopt.design.robust import BLEND_SHARES, choose_scenarios, robust_optimum
from fcopt.errors import InputError
from fcopt.keyvalue import parse_key_values
from fcopt.problem import load_problem

ROOT = Path(__file__).resolve().parents[1]
TARGET_K = 8
TARGET_WALL_S = 120.0


def run(problem, k: int, spread: float, nominal, **kwargs) -> tuple[float, float, object]:
    """(wall time of screening and solve, screening time, result)."""
    t1 = time.perf_counter()
    scen = choose_scenarios(problem, k, nominal.profile_time, spread=spread)
    t_screen = time.perf_counter() - t1
    r = robust_optimum(problem, scen, reference_profiles=[nominal.profile_time], **kwargs)
    return time.perf_counter() - t1, t_screen, r


def line(label: str, k: int, wall: float, t_screen: float, r) -> str:
    sv = r.solver
    return (f"{label} K={k}: wall {wall:.1f} s (screening {t_screen:.1f} s, build {sv['build_time_s']:.1f} s, "
            f"solve {sv['solve_time_s']:.1f} s, {sv['iterations']} iterations, {sv['n_variables']} variables; "
            f"guess {sv['guess']}), common window {r.predicted_measuring_time_s:.6f} s, shortest simulated "
            f"{r.min_scenario_measuring_time_s:.6f} s, verified {r.verified}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--problem", type=Path, default=ROOT / "problems" / "prototype-116.toml")
    ap.add_argument("--k", default="1,2,4,8", help="scenario counts, comma-separated")
    ap.add_argument("--spread", type=float, default=1.0)
    ap.add_argument("--blend", action="store_true", help="also solve from the blended starting guesses")
    ap.add_argument("--ipopt", action="append", default=[], metavar="KEY=VALUE",
                    help="an IPOPT option of the K-scenario problems (repeatable)")
    args = ap.parse_args()
    try:
        options = {"ipopt_options": parse_key_values(args.ipopt, option="--ipopt")} if args.ipopt else {}
    except InputError as exc:
        raise SystemExit(f"bench_robust: {exc}") from None
    problem = load_problem(args.problem)
    print("shared machine: 2 cores shared with other jobs; only ratios within one run mean much")
    t0 = time.perf_counter()
    session = CollocationSession(problem)
    nominal = session.first()
    t_nom = time.perf_counter() - t0
    print(f"nominal: wall {t_nom:.1f} s, {session.iterations} iterations, {nominal.stats['n_variables']} variables, "
          f"T {nominal.predicted_measuring_time_s:.4f} s")
    for k in (int(v) for v in args.k.split(",")):
        wall, t_screen, r = run(problem, k, args.spread, nominal, **options)
        target = (f"; target {TARGET_WALL_S:g} s {'met' if wall <= TARGET_WALL_S else 'missed'}"
                  if k >= TARGET_K else "")
        print(line("default", k, wall, t_screen, r) + f"; ratio_vs_nominal {wall / t_nom:.1f}" + target, flush=True)
        if args.blend:
            bw, bs, br = run(problem, k, args.spread, nominal, blend_shares=BLEND_SHARES, **options)
            print(line("blended start", k, bw, bs, br) + f"; ratio_vs_nominal {bw / t_nom:.1f}; ratio_vs_default "
                  f"{bw / wall:.2f}", flush=True)


if __name__ == "__main__":
    main()
