"""Benchmark: simulate prototype-116 at its baseline to the end of the stroke.

Measured in one run, best of several repetitions, build excluded (and reported):

* real-time factor = simulated time / wall time of ``Simulator.run`` (the whole call: the
  chunked CVODES integration with event location, and the evaluation of the outputs);
* ratio against scipy: ``solve_ivp(method="Radau")`` given the CasADi right-hand side
  ``plant.f`` and its exact dense Jacobian, against a CVODES integrator on the same function.
  Both replay the same valve-event sequence (the one the simulator found): between events the
  valve target is fixed, each segment is one integrator call with the simulator's output grid,
  rtol/atol are the problem's. So the ratio compares integrators, not event handling; and
  both must give the same measuring time within ``AGREEMENT`` (relative).

A profile follows: CVODES' own timers (right-hand side, Jacobian, the rest: BDF and dense LU)
and where the time of ``Simulator.run`` goes beyond the integration. The last line reads
``bench_simulate: realtime_factor=<x> ratio_vs_scipy=<y>``.

Run: ``python benchmarks/bench_simulate.py [--repeat N] [--problem PATH]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import casadi as ca
import numpy as np

from fcopt.plant import build_plant, steady_initial_state
from fcopt.problem import load_problem
from fcopt.simulate import (ConstantVoltage, SimulationOptions, Simulator, WindowCriteria, measuring_window,
                            simulate_problem)
from fcopt.simulate.simulator import output_series
from fcopt.studies.verification import event_segments, radau_functions, radau_replay

ROOT = Path(__file__).resolve().parents[1]
#: Targets: simulated seconds per wall second (CVODES), and how many times faster CVODES is than
#: scipy's Radau on the same run.
TARGET_REALTIME = 100.0
TARGET_RATIO = 20.0
#: Largest relative difference of the measuring times of the two integrators: both run at rtol
#: 1e-6, and the tolerance study finds |T(1e-6) - T(1e-10)| / T ~ 2e-5; 2e-3 leaves room for
#: Radau's different error control without hiding a wrong run (a wrong valve event moves T by
#: far more).
AGREEMENT = 2e-3


def _best(fn, repeat: int) -> tuple[float, object]:
    best, out = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def cvodes_replay(plant, schedule, p, reference, options, *, record_time: bool = False):
    """The reference run's segments with one CVODES integrator each (built here, not timed).

    Returns call, which integrates all segments and returns the times, the states on the output
    grid, the summed CVODES statistics and the valve target of every sample.
    """
    x = ca.SX.sym("x", plant.nx)
    target = ca.SX.sym("valve_target")
    u_expr, q = schedule.expression(x[0], x[1])
    ode = ca.substitute(plant.f(x, u_expr, ca.DM(p), target), q, ca.SX(ca.DM(schedule.values())))
    dae = {"x": x, "p": target, "ode": ode}
    opts = {"abstol": options.atol, "reltol": options.rtol, "max_order": options.max_order,
            "max_num_steps": 10 ** 6, "disable_internal_warnings": True, "record_time": record_time}
    t_ref = np.asarray(reference.trajectory.t_s)
    segments = []
    for a, b, g in event_segments(reference.trajectory):
        grid = np.unique(np.r_[t_ref[(t_ref > a) & (t_ref < b)], b])
        segments.append((a, b, g, ca.integrator("bench_cvodes", "cvodes", dae, a, list(grid), opts)))

    def call():
        xk = np.asarray(reference.initial.x, dtype=float)
        ts, xs, gs, stats = [], [], [], {}
        for a, b, g, integ in segments:
            res = np.array(integ(x0=xk, p=g)["xf"])
            grid = np.unique(np.r_[t_ref[(t_ref > a) & (t_ref < b)], b])
            ts.append(np.r_[a, grid])
            xs.append(np.hstack([xk[:, None], res]))
            gs.append(np.full(grid.size + 1, float(g)))
            for k, v in integ.stats().items():
                if isinstance(v, (int, float)) and (k.startswith("n") or k.startswith("t_wall")):
                    stats[k] = stats.get(k, 0) + v
            xk = res[:, -1]
        return np.concatenate(ts), np.hstack(xs), stats, np.concatenate(gs)

    return call


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problem", default=str(ROOT / "problems" / "prototype-116.toml"))
    ap.add_argument("--repeat", type=int, default=7, help="repetitions of the CVODES runs (scipy: a third)")
    args = ap.parse_args(argv)

    problem = load_problem(args.problem)
    schedule = ConstantVoltage(problem.baseline.voltage_v)
    t0 = time.perf_counter()
    plant = build_plant(problem)
    t_plant = time.perf_counter() - t0
    options = SimulationOptions.from_problem(problem)
    t0 = time.perf_counter()
    sim = Simulator(plant, schedule, options)
    t_sim = time.perf_counter() - t0
    p = plant.parameters(problem)
    t0 = time.perf_counter()
    initial = steady_initial_state(plant, p, s0_m=problem.cylinder.start_position_m)
    t_init = time.perf_counter() - t0
    print(f"problem {problem.name}: {plant.config.cells_per_volume} cells per volume, {plant.config.cells_pipe} pipe "
          f"cells, {plant.nx} states; rtol {options.rtol:g}, atol {options.atol:g}, BDF order <= {options.max_order}, "
          f"output step {options.output_step_s:g} s")
    print(f"build (excluded): plant {t_plant:.3f} s, simulator {t_sim:.3f} s, initial state {t_init:.3f} s")

    # ---- the product: Simulator.run ----------------------------------------------------------
    sim.run(p, initial.x, initial.valve_open, schedule.values())       # warm-up (map functions)
    wall_run, traj = _best(lambda: sim.run(p, initial.x, initial.valve_open, schedule.values()), args.repeat)
    loop_times = [sim.run(p, initial.x, initial.valve_open, schedule.values()).stats["wall_time_s"]
                  for _ in range(args.repeat)]
    wall_loop = min(loop_times)
    t_sim_s = traj.stop_time_s
    reference = simulate_problem(problem, schedule, simulator=sim, initial=initial, p=p)
    if traj.stop_reason != "end of stroke":
        print(f"error: the baseline did not reach the end of the stroke ({traj.stop_reason})", file=sys.stderr)
        return 1
    realtime = t_sim_s / wall_run
    print(f"Simulator.run: {t_sim_s:.3f} s simulated (stopped by {traj.stop_reason}) in {wall_run * 1e3:.1f} ms "
          f"(best of {args.repeat}) -> {realtime:.0f}x real time; integration loop alone {wall_loop * 1e3:.1f} ms "
          f"({t_sim_s / wall_loop:.0f}x), outputs {1e3 * (wall_run - wall_loop):.1f} ms; {traj.stats['n_steps']} "
          f"steps, {traj.stats['n_rhs']} rhs, {traj.n_events} events")

    # ---- integrator against integrator: the same event sequence ---------------------------------
    segs = event_segments(traj)
    replay = cvodes_replay(plant, schedule, p, reference, options)
    replay()
    funcs = radau_functions(plant, schedule, p)
    n_scipy = max(1, args.repeat // 3)
    # interleaved, so that a machine shared with other work slows both alike
    wall_cv, wall_sp, radau = float("inf"), float("inf"), None
    for k in range(args.repeat):
        t0 = time.perf_counter()
        t_cv, x_cv, st_cv, g_cv = replay()
        wall_cv = min(wall_cv, time.perf_counter() - t0)
        if k < n_scipy:
            run = radau_replay(problem, plant, schedule, reference, p=p, functions=funcs)
            wall_sp, radau = min(wall_sp, run.wall_time_s), radau or run
    out_cv = output_series(plant, schedule, x_cv, p, g_cv)
    out_cv["t_s"] = t_cv
    win_cv = measuring_window(out_cv, WindowCriteria.from_problem(problem, plant.nominal_mass_flow_kg_per_s))
    T_sim, T_cv, T_sp = reference.window.duration_s, win_cv.duration_s, radau.window.duration_s
    ratio = wall_sp / wall_cv
    print(f"same {len(segs)} event segments, same output grid, rtol {options.rtol:g}, atol {options.atol:g}:")
    print(f"  CVODES (BDF <= {options.max_order}): {wall_cv * 1e3:.1f} ms (best of {args.repeat}), "
          f"{st_cv.get('nsteps', 0)} steps, {st_cv.get('nfevals', 0)} rhs, {st_cv.get('nlinsetups', 0)} Jacobians")
    print(f"  scipy Radau:       {wall_sp * 1e3:.1f} ms (best of {n_scipy}), {radau.n_rhs} rhs, {radau.n_jac} "
          f"Jacobians, {radau.n_lu} LU")
    print(f"  ratio scipy / CVODES = {ratio:.1f}; scipy / Simulator.run = {wall_sp / wall_run:.1f}")
    print(f"measuring time: Simulator {T_sim:.4f} s, CVODES replay {T_cv:.4f} s, scipy Radau {T_sp:.4f} s")
    rel = max(abs(T_cv - T_sim), abs(T_sp - T_sim)) / T_sim
    agree = rel < AGREEMENT
    print(f"agreement: largest relative difference {rel:.2e} ({'<' if agree else '>='} {AGREEMENT:g})")

    # ---- profile -------------------------------------------------------------------------------
    prof = cvodes_replay(plant, schedule, p, reference, options, record_time=True)
    prof()
    _, (_, _, st, _) = _best(prof, args.repeat)
    total = st.get("t_wall_total", float("nan"))
    rhs, jac = st.get("t_wall_daeF", 0.0), st.get("t_wall_jacF", 0.0)
    print(f"profile of the CVODES integration ({total * 1e3:.1f} ms by its own timers): right-hand side "
          f"{rhs * 1e3:.1f} ms ({rhs / total:.0%}, {st.get('nfevals', 0)} calls), Jacobian {jac * 1e3:.1f} ms "
          f"({jac / total:.0%}, {st.get('n_call_jacF', 0)} calls), BDF + dense LU + CasADi overhead "
          f"{(total - rhs - jac) * 1e3:.1f} ms ({(total - rhs - jac) / total:.0%})")
    rhs_fn, jac_fn = funcs
    t_rhs = _best(lambda: [rhs_fn(initial.x, 1.0) for _ in range(200)], 3)[0] / 200
    t_jac = _best(lambda: [jac_fn(initial.x, 1.0) for _ in range(50)], 3)[0] / 50
    print(f"scipy's callbacks: rhs {t_rhs * 1e6:.1f} us, Jacobian {t_jac * 1e6:.1f} us per call (Python -> CasADi); "
          f"{radau.n_rhs} rhs + {radau.n_jac} Jacobians = {(radau.n_rhs * t_rhs + radau.n_jac * t_jac) * 1e3:.1f} ms "
          f"of its {wall_sp * 1e3:.1f} ms; the rest is scipy's Newton iterations and LU in Python/LAPACK")
    print(f"Simulator.run beyond the bare integration: {1e3 * (wall_run - wall_cv):.1f} ms "
          f"({(wall_run - wall_cv) / wall_run:.0%}): integrator restarts every {Simulator.CHUNK_OUTPUTS} outputs "
          f"({traj.stats['n_steps']} vs {st_cv.get('nsteps', 0)} steps), event location, indicator evaluation at "
          f"every output, and the outputs ({1e3 * (wall_run - wall_loop):.1f} ms)")
    if realtime < TARGET_REALTIME or ratio < TARGET_RATIO:
        print(f"target missed: realtime >= {TARGET_REALTIME:g} ({realtime:.0f}), ratio >= {TARGET_RATIO:g} "
              f"({ratio:.1f})")
    print(f"bench_simulate: realtime_factor={realtime:.1f} ratio_vs_scipy={ratio:.1f}")
    return 0 if agree else 3


if __name__ == "__main__":
    sys.exit(main())
