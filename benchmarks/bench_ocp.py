"""Benchmark: build and IPOPT iteration cost of the derivative modes of ``fcopt.ocp``.

Measured in one run, for every mode of ``Transcription(derivatives=...)`` ("structured",
"expand", "mx"), on two problems:

* ``chain``: the 20-state chain of masses of ``tests/test_ocp_perf.py`` (100 intervals of
  Radau-3, runtime x0 and spring constants), solved from the default guess;
* ``prototype-116``: the measuring-time problem of ``fcopt.design.collocation`` (3 phases,
  16 + 8 + 50 intervals, 21 states), solved from the guess the design code uses (the best
  simulated start-up schedule, found by ``CollocationSession.first``).

Per build and solve: build time, IPOPT iterations, solve time, time per iteration (IPOPT,
MUMPS and the NLP functions), CasADi's time in the NLP functions, and in the Hessian and
Jacobian alone. With ``--repeat N`` the modes are run N times in turn (so a load change on
the shared machine hits all modes alike) and each row is printed. The last line reads
``bench_ocp: <problem>/<mode> build_s=<b> ms_per_iteration=<t> ...`` for the best run of
each.

Run: ``python benchmarks/bench_ocp.py [--repeat N] [--only chain|prototype] [--modes ...]``.
"""

from __future__ import annotations

import argparse
import importlib.util
import time
from pathlib import Path

import numpy as np

from fcopt.ocp import DERIVATIVES

ROOT = Path(__file__).resolve().parents[1]


class _Captured(Exception):
    """Raised by the capturing session to stop ``first()`` once the guess is known."""


def _chain_ocp():
    """The chain of ``tests/test_ocp_perf.py``, loaded from the file (one definition)."""
    spec = importlib.util.spec_from_file_location("_ocp_perf", ROOT / "tests" / "test_ocp_perf.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.chain(10, 100)


def _prototype(path: Path):
    """The design's OCP and the (x0, guess) its first solve starts from."""
    from fcopt.design import collocation as colloc
    from fcopt.design.session import CollocationSession
    from fcopt.problem import load_problem

    problem = load_problem(path)
    settings = colloc.CollocationSettings()
    t0 = time.perf_counter()
    mt = colloc.MeasuringTimeOCP(problem, settings)  # builds with the design's own settings
    print(f"prototype: MeasuringTimeOCP with the design settings: {time.perf_counter() - t0:.2f} s "
          f"(NLP build {mt.build_time_s:.2f} s)")

    class Capture(CollocationSession):
        def _build(self, settings, meshes=None, relaxed_duration_s=None):
            return mt

        def _solve(self, mt_, guess):
            self.captured = (self.init_x, guess)
            raise _Captured

    session = Capture(problem)
    try:
        session.first()
    except _Captured:
        pass
    x0, guess = session.captured
    build = dict(linear_solver=settings.linear_solver, ipopt_options=colloc.IPOPT_OPTIONS)
    return mt.ocp, build, dict(x0=x0, guess=guess)


def _run(label: str, ocp, mode: str, build: dict, solve: dict) -> dict:
    pb = ocp.build(derivatives=mode, **build)
    sol = pb.solve(**solve)
    s = sol.stats
    raw = pb.solver.stats()
    row = dict(problem=label, mode=mode, build_s=pb.build_time, iterations=s.iterations,
               solve_s=s.solve_time, ms_per_iteration=1e3 * s.time_per_iteration,
               functions_s=s.function_time, hessian_s=float(raw.get("t_wall_nlp_hess_l", 0.0)),
               jacobian_s=float(raw.get("t_wall_nlp_jac_g", 0.0)), objective=sol.objective, status=s.status)
    print(f"{label:10s} {mode:10s} build {row['build_s']:6.3f} s | {s.iterations:3d} it, solve {s.solve_time:6.3f} s, "
          f"{row['ms_per_iteration']:6.1f} ms/it | functions {s.function_time:5.2f} s "
          f"(hessian {row['hessian_s']:5.3f}, jacobian {row['jacobian_s']:5.3f}) | "
          f"objective {sol.objective:.10g} {s.status} | {pb.n_variables} vars, {pb.n_constraints} rows")
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=1, help="runs of every mode (interleaved)")
    ap.add_argument("--only", choices=("chain", "prototype"), default=None)
    ap.add_argument("--modes", nargs="+", choices=DERIVATIVES, default=list(DERIVATIVES))
    ap.add_argument("--problem", default=str(ROOT / "problems" / "prototype-116.toml"))
    args = ap.parse_args()
    cases = []
    if args.only in (None, "chain"):
        cases.append(("chain", _chain_ocp(), {}, dict(x0=np.zeros(20))))
    if args.only in (None, "prototype"):
        ocp, build, solve = _prototype(Path(args.problem))
        cases.append(("prototype", ocp, build, solve))
    rows = []
    for label, ocp, build, solve in cases:
        for _ in range(args.repeat):
            for mode in args.modes:
                rows.append(_run(label, ocp, mode, build, solve))
    for label, *_ in cases:
        for mode in args.modes:
            mine = [r for r in rows if r["problem"] == label and r["mode"] == mode]
            b = min(r["build_s"] for r in mine)
            t = min(r["ms_per_iteration"] for r in mine)
            total = min(r["build_s"] + r["solve_s"] for r in mine)
            its = sorted({r["iterations"] for r in mine})
            print(f"bench_ocp: {label}/{mode} build_s={b:.3f} ms_per_iteration={t:.1f} "
                  f"build_plus_solve_s={total:.2f} iterations={','.join(map(str, its))}")


if __name__ == "__main__":
    main()
