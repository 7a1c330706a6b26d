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
converge to the same optimum unless a start lands in a neighbouring local one), and their best
constant voltages (``dT const``, ``dU const``: the chain's minus the cold path's; ``runs``: the
simulations of each search).

Run: ``python benchmarks/bench_envelope.py [--flow 100:160:7] [--problem PATH]``.
The last line reads ``bench_envelope: points=<n> amortised_s_per_point=<x> cold_s_per_point=<y>
speedup=<z> clock=cpu``.

``--factorizations`` runs the continued chain only, with IPOPT's detailed log in a temporary
file, and counts per point the KKT factorisations (MUMPS numerical factorisations), the
iterations whose first factorisation had the wrong inertia (IPOPT then adds a Hessian
regularisation and factorises again) and the most surplus negative eigenvalues seen: where a
continued point's solve time goes besides the iteration count. No times are printed in that
mode (the detailed log slows the solve).

``--chain-ipopt KEY=VALUE`` (repeatable) and ``--chain-jit`` give the continued chain other IPOPT
options or the compiled NLP (the cold path keeps ``fcopt optimize``'s); ``--continued-only``
skips the cold path and prints the chain's points alone (compare their measuring times with a
default run's).
"""

from __future__ import annotations

import argparse
import os
import re
import tempfile
import time
from pathlib import Path

import numpy as np

from fcopt.design.collocation import CollocationSettings
from fcopt.design.continuation import FlowChain, at_flow
from fcopt.design.optimize import optimize_problem
from fcopt.errors import InputError
from fcopt.keyvalue import parse_key_values
from fcopt.problem import load_problem

ROOT = Path(__file__).resolve().parents[1]
TARGET_S_PER_POINT = 3.0


def _clocks():
    return time.process_time(), time.perf_counter()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problem", default=str(ROOT / "problems" / "prototype-116.toml"))
    ap.add_argument("--flow", default="100:160:7", help="START:STOP:N in m3/h")
    ap.add_argument("--factorizations", action="store_true",
                    help="count KKT factorisations per point of the continued chain (no timing)")
    ap.add_argument("--chain-ipopt", action="append", default=[], metavar="KEY=VALUE",
                    help="an IPOPT option of the continued chain (repeatable)")
    ap.add_argument("--chain-jit", action="store_true", help="the continued chain on the compiled NLP")
    ap.add_argument("--continued-only", action="store_true", help="skip the cold path")
    args = ap.parse_args()
    lo, hi, n = (float(v) for v in args.flow.split(":"))
    flows = np.linspace(lo, hi, int(n))
    problem = load_problem(args.problem)
    try:
        chain_options = parse_key_values(args.chain_ipopt, option="--chain-ipopt")
    except InputError as exc:
        raise SystemExit(f"bench_envelope: {exc}") from None
    settings = CollocationSettings(jit=args.chain_jit)
    if args.factorizations:
        factorizations(problem, flows, settings, chain_options)
        return
    if args.continued_only:
        continued_only(problem, flows, settings, chain_options)
        return
    print(f"bench_envelope: {problem.name}, flows {', '.join(f'{q:g}' for q in flows)} m3/h; "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (shared machine)")

    cpu0, wall0 = _clocks()
    cold = []
    for q in flows:
        r = optimize_problem(at_flow(problem, q))
        cold.append((r.measuring_time_s, r.verified, r.best_constant.measuring_time_s, r.solver.get("iterations"),
                     r.best_constant.voltage_v, len(r.best_constant.evaluations)))
    cold_cpu, cold_wall = (b - a for a, b in zip((cpu0, wall0), _clocks(), strict=True))

    cpu0, wall0 = _clocks()
    chain = FlowChain(at_flow(problem, flows[0]), settings, chain_options)
    cont, warm = [], None
    for q in flows:
        r = chain.point(at_flow(problem, q), warm)
        warm = r.warm
        cont.append((r.measuring_time_s, r.status == "ok", r.best_constant.measuring_time_s, r.iterations, r.start,
                     r.best_constant.voltage_v, len(r.best_constant.evaluations)))
    cont_cpu, cont_wall = (b - a for a, b in zip((cpu0, wall0), _clocks(), strict=True))

    # the best constant voltage: the cold path searches the whole range, the chain +-0.3 V around
    # the neighbour's best scaled by the flow ratio; dT/dU const: chain minus cold, runs: cold/chain
    print(f"{'flow':>7} {'T cold':>9} {'T cont':>9} {'dT':>9} {'T const':>8} {'dT const':>9} {'dU const':>9} "
          f"{'runs':>7} {'it cold':>7} {'it cont':>7}  start")
    for q, c, k in zip(flows, cold, cont, strict=True):
        print(f"{q:7.1f} {c[0]:9.5f} {k[0]:9.5f} {k[0] - c[0]:9.2e} {k[2]:8.4f} {k[2] - c[2]:9.2e} {k[5] - c[4]:9.2e} "
              f"{c[5]:>3}/{k[6]:<3} {c[3]!s:>7} {k[3]!s:>7}  {k[4][:60]}")
    m = len(flows)
    print(f"cold:      {cold_cpu / m:.2f} s CPU/point, {cold_wall / m:.2f} s wall/point")
    print(f"continued: {cont_cpu / m:.2f} s CPU/point, {cont_wall / m:.2f} s wall/point (NLP build "
          f"{chain.build_time_s:.2f} s once)")
    print(f"verified: cold {sum(c[1] for c in cold)}/{m}, continued {sum(k[1] for k in cont)}/{m}; target "
          f"<= {TARGET_S_PER_POINT:g} s/point: {'met' if cont_cpu / m <= TARGET_S_PER_POINT else 'missed'}; "
          f"load average now {os.getloadavg()[0]:.1f}")
    print(f"bench_envelope: points={m} amortised_s_per_point={cont_cpu / m:.3f} cold_s_per_point={cold_cpu / m:.3f} "
          f"speedup={cold_cpu / cont_cpu:.2f} clock=cpu")


def continued_only(problem, flows, settings: CollocationSettings, options: dict) -> None:
    """The continued chain alone: per point its measuring time, iterations and CPU time."""
    print(f"bench_envelope continued: {problem.name}, chain IPOPT options {options or 'default'}"
          f"{', compiled NLP' if settings.jit else ''}; load average {os.getloadavg()[0]:.1f}")
    chain = FlowChain(at_flow(problem, flows[0]), settings, options)
    print(f"{'flow':>7} {'T cont':>9} {'it':>5} {'solve s':>8} {'CPU s':>7}  status, start")
    warm, cpu_total, its = None, 0.0, 0
    for q in flows:
        cpu0 = time.process_time()
        r = chain.point(at_flow(problem, q), warm)
        cpu = time.process_time() - cpu0
        warm, cpu_total, its = r.warm, cpu_total + cpu, its + r.iterations
        print(f"{q:7.1f} {r.measuring_time_s:9.5f} {r.iterations:5d} {r.solve_time_s:8.2f} {cpu:7.2f}  {r.status}, "
              f"{r.start[:50]}", flush=True)
    print(f"bench_envelope continued: points={len(flows)} s_per_point={cpu_total / len(flows):.3f} iterations={its} "
          f"clock=cpu")


_WRONG_INERTIA = re.compile(r"negevals_ = (\d+), but numberOfNegEVals = (\d+)")
_TRIALS = re.compile(r"Number of trial factorizations performed: (\d+)")


def factorizations(problem, flows, settings: CollocationSettings, options: dict) -> None:
    """Per point of the continued chain: iterations, KKT factorisations, wrong-inertia trials."""
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "ipopt.log"
        chain = FlowChain(at_flow(problem, flows[0]), settings,
                          {**options, "output_file": str(log), "file_print_level": 7})
        print(f"{'flow':>7} {'iter':>5} {'factorisations':>14} {'per iter':>8} {'wrong inertia':>13} "
              f"{'surplus neg. eigenvalues':>24}  start")
        warm, total_it, total_f, seen = None, 0, 0, 0
        for q in flows:
            r = chain.point(at_flow(problem, q), warm)
            warm = r.warm
            # IPOPT keeps the file open across the chain's solves: this point's part is what was added
            text = log.read_text(errors="replace") if log.exists() else ""
            text, seen = (text[seen:] if len(text) >= seen else text), len(text)
            n_fact = text.count("Calling MUMPS-2 for numerical factorization")
            wrong = [int(a) - int(b) for a, b in _WRONG_INERTIA.findall(text)]
            # one line per search direction; more than one trial: the first had the wrong inertia
            n_reg = sum(int(k) > 1 for k in _TRIALS.findall(text))
            surplus = f"{min(wrong)}..{max(wrong)}" if wrong else "-"
            print(f"{q:7.1f} {r.iterations:5d} {n_fact:14d} {n_fact / max(r.iterations, 1):8.2f} {n_reg:13d} "
                  f"{surplus:>24}  {r.start[:40]}")
            total_it += r.iterations
            total_f += n_fact
        print(f"bench_envelope factorizations: points={len(flows)} iterations={total_it} factorizations={total_f} "
              f"per_iteration={total_f / max(total_it, 1):.2f}")


if __name__ == "__main__":
    main()
