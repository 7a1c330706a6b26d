"""Benchmark: the verified `optimize` on the default problem against `--method shooting`.

Measured in one run:

* the whole verified collocation optimize (baselines, best constant voltage, kinematic bound,
  NLP build, IPOPT, verification by simulation on the problem grid, a finer grid and by
  position), with the default structured exact derivatives (per-interval SX blocks, no
  compilation); with ``--jit`` also the compiled NLP from the JIT cache (the first build of a
  structure compiles with gcc for minutes and is reported separately);
* the NLP build time of both;
* the same command with ``--method shooting`` (default budget of simulations): wall time
  and measuring time;
* the valid window of both (where it starts and ends, what limits it, dp, leak, meter swing,
  valve flow, the grid check over it): both maximise the same valid window.

``speedup_vs_shooting`` = shooting wall time / collocation wall time (whole commands, same
baselines and verification inside both); ``time_ratio_vs_shooting`` = collocation measuring
time / shooting measuring time. The last line reads
``bench_optimize: wall_s=<t> build_s=<b> speedup_vs_shooting=<r> time_ratio_vs_shooting=<q>``,
with the default configuration in ``wall_s`` and ``build_s``.

Run: ``python benchmarks/bench_optimize.py [--problem PATH] [--jit]``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from fcopt.design.optimize import optimize_problem
from fcopt.problem import load_problem

ROOT = Path(__file__).resolve().parents[1]
TARGET_WALL_S = 10.0
TARGET_SPEEDUP = 10.0


def _run(problem, method, options):
    t0 = time.perf_counter()
    res = optimize_problem(problem, method=method, options=options)
    return time.perf_counter() - t0, res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problem", default=str(ROOT / "problems" / "prototype-116.toml"))
    ap.add_argument("--jit", action="store_true", help="also time the compiled, cached NLP (needs gcc; the first "
                                                         "build of a structure compiles for minutes)")
    args = ap.parse_args()
    problem = load_problem(args.problem)
    print(f"problem: {problem.name}")

    wall_def, res_def = _run(problem, "collocation", {"jit": False})
    print(f"collocation (default: structured derivatives): wall {wall_def:.2f} s, build "
          f"{res_def.solver['build_time_s']:.2f} s, solve {res_def.solver['solve_time_s']:.2f} s, "
          f"{res_def.solver['iterations']} iterations, measuring time {res_def.measuring_time_s:.4f} s, "
          f"verified {res_def.verified}")
    best = (wall_def, res_def)
    if args.jit:
        t0 = time.perf_counter()
        _, res_cold = _run(problem, "collocation", {"jit": True})   # compiles on a cache miss
        cold = time.perf_counter() - t0
        print(f"collocation (JIT, first run: compile or cache hit): wall {cold:.2f} s, "
              f"build {res_cold.solver['build_time_s']:.2f} s")
        wall_jit, res_jit = _run(problem, "collocation", {"jit": True})
        print(f"collocation (JIT, cached): wall {wall_jit:.2f} s, build {res_jit.solver['build_time_s']:.2f} s, "
              f"solve {res_jit.solver['solve_time_s']:.2f} s, {res_jit.solver['iterations']} iterations, "
              f"measuring time {res_jit.measuring_time_s:.4f} s, verified {res_jit.verified}")
    wall_sh, res_sh = _run(problem, "shooting", {})
    print(f"shooting: wall {wall_sh:.2f} s ({res_sh.shooting.n_simulations} simulations, search "
          f"{res_sh.shooting.wall_time_s:.2f} s), measuring time {res_sh.measuring_time_s:.4f} s")
    wall, res = best
    for name, r in (("collocation", res), ("shooting", res_sh)):
        w = r.simulation.window
        print(f"valid window, {name}: {w.start_s:.3f} .. {w.end_s:.3f} s, limited by {w.window_limited_by}; dp mean "
              f"{w.mean_dp_window_pa:+.1f} Pa rms {w.rms_dp_window_pa:.1f} Pa, "
              f"leak {100 * w.leak_fraction_window:+.3f} %, "
              f"meter swing {100 * w.meter_flow_swing_window:.2f} %, valve {w.max_valve_flow_fraction_window:.1e}; "
              f"grid check {r.verification.grid_dp_difference_window_pa:.2f} Pa")
    search_colloc = res.solver["build_time_s"] + res.solver["solve_time_s"]
    print(f"search only: shooting {res_sh.shooting.wall_time_s:.2f} s vs collocation build+solve {search_colloc:.2f} s "
          f"({res_sh.shooting.wall_time_s / search_colloc:.1f}x)")
    speedup = wall_sh / wall
    ratio = res.measuring_time_s / res_sh.measuring_time_s
    missed = []
    if wall > TARGET_WALL_S:
        missed.append(f"wall <= {TARGET_WALL_S:g} s ({wall:.1f})")
    if speedup < TARGET_SPEEDUP:
        missed.append(f"speedup >= {TARGET_SPEEDUP:g} ({speedup:.1f})")
    if ratio < 1.0:
        missed.append(f"measuring time >= shooting ({ratio:.4f})")
    print("targets met" if not missed else "target missed: " + ", ".join(missed))
    print(f"bench_optimize: wall_s={wall:.2f} build_s={res.solver['build_time_s']:.2f} "
          f"speedup_vs_shooting={speedup:.2f} time_ratio_vs_shooting={ratio:.4f}")


if __name__ == "__main__":
    main()
