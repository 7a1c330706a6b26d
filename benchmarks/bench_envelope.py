"""Benchmark: an envelope's flow chain by continuation against solving every point cold.

One run, one process, the same points (prototype-116 at flows START..STOP):

* ``cold``: :func:`fcopt.design.optimize.optimize_problem` at every point - the production path
  of ``fcopt optimize`` (baselines, best constant voltage over the whole range, kinematic bound,
  NLP build, guesses from simulated start-ups, solve, verification, refinement if needed);
* ``continued``: one :class:`fcopt.design.continuation.FlowChain` (one NLP build at the lowest
  flow) through the points in order, each from its solved neighbour (best constant searched
  near the neighbour's, the start simulated from the neighbour's scaled profile), with the same
  verification. The first point of the chain starts cold.

Per point both give the best constant voltage, the verified optimum and the kinematic bound.
Times are the process's CPU time (one core: the machine is shared, its load is printed, and the
CPU time is what the process itself needed) and its wall time. ``speedup`` = cold CPU s per
point over continued CPU s per point. The measuring times of both paths are compared too (they
converge to the same optimum unless a start lands in a neighbouring local one).

Run: ``python benchmarks/bench_envelope.py [--flow 100:160:7] [--problem PATH]``.
The last line reads ``bench_envelope: points=<n> amortised_s_per_point=<x> cold_s_per_point=<y>
speedup=<z> clock=cpu``.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

from fcopt.design.continuation import FlowChain, at_flow
from fcopt.design.optimize import optimize_problem
from fcopt.problem import load_problem

ROOT = Path(__file__).resolve().parents[1]
TARGET_S_PER_POINT = 3.0


def _clocks():
    return time.process_time(), time.perf_counter()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problem", default=str(ROOT / "problems" / "prototype-116.toml"))
    ap.add_argument("--flow", default="100:160:7", help="START:STOP:N in m3/h")
    args = ap.parse_args()
    lo, hi, n = (float(v) for v in args.flow.split(":"))
    flows = np.linspace(lo, hi, int(n))
    problem = load_problem(args.problem)
    print(f"bench_envelope: {problem.name}, flows {', '.join(f'{q:g}' for q in flows)} m3/h; "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (shared machine)")

    cpu0, wall0 = _clocks()
    cold = []
    for q in flows:
        r = optimize_problem(at_flow(problem, q))
        cold.append((r.measuring_time_s, r.verified, r.best_constant.measuring_time_s, r.solver.get("iterations")))
    cold_cpu, cold_wall = (b - a for a, b in zip((cpu0, wall0), _clocks(), strict=True))

    cpu0, wall0 = _clocks()
    chain = FlowChain(at_flow(problem, flows[0]))
    cont, warm = [], None
    for q in flows:
        r = chain.point(at_flow(problem, q), warm)
        warm = r.warm
        cont.append((r.measuring_time_s, r.status == "ok", r.best_constant.measuring_time_s, r.iterations, r.start))
    cont_cpu, cont_wall = (b - a for a, b in zip((cpu0, wall0), _clocks(), strict=True))

    print(f"{'flow':>7} {'T cold':>9} {'T cont':>9} {'dT':>9} {'T const':>8} {'it cold':>7} {'it cont':>7}  start")
    for q, c, k in zip(flows, cold, cont, strict=True):
        print(f"{q:7.1f} {c[0]:9.5f} {k[0]:9.5f} {k[0] - c[0]:9.2e} {k[2]:8.4f} {c[3]!s:>7} {k[3]!s:>7}  {k[4][:60]}")
    m = len(flows)
    print(f"cold:      {cold_cpu / m:.2f} s CPU/point, {cold_wall / m:.2f} s wall/point")
    print(f"continued: {cont_cpu / m:.2f} s CPU/point, {cont_wall / m:.2f} s wall/point (NLP build "
          f"{chain.build_time_s:.2f} s once)")
    print(f"verified: cold {sum(c[1] for c in cold)}/{m}, continued {sum(k[1] for k in cont)}/{m}; target "
          f"<= {TARGET_S_PER_POINT:g} s/point: {'met' if cont_cpu / m <= TARGET_S_PER_POINT else 'missed'}; "
          f"load average now {os.getloadavg()[0]:.1f}")
    print(f"bench_envelope: points={m} amortised_s_per_point={cont_cpu / m:.3f} cold_s_per_point={cold_cpu / m:.3f} "
          f"speedup={cold_cpu / cont_cpu:.2f} clock=cpu")


if __name__ == "__main__":
    main()
