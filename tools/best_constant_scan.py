"""How close `fcopt optimize`'s best constant voltage is to the best of a dense scan.

The gain an optimised profile reports is measured against the best constant voltage, so a
search that stops on the lower of two maxima of T(U) overstates the gain. T(U) is non-zero on a
band a few tenths of a volt wide and has maxima of nearly the same height a few hundredths of a
volt apart (the window ends by the band on one, by the stroke or the leak budget on another).
For each flow this prints the best constant voltage as `fcopt optimize` finds and reports it
(the search on the optimisation grid, its best re-simulated on the problem's grid) beside the
best of a scan on the problem's grid every ``--step-v`` within ``--half-width-v`` of it (inside the
usable voltage range), and the difference.

    python tools/best_constant_scan.py                          # prototype-116, 90-150 m3/h
    python tools/best_constant_scan.py PROBLEM --flows 100,120 --step-v 0.002

About 13 s a flow (one process): the search's ~55 runs and the scan's 61.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from fcopt.design.baselines import best_constant_voltage, reported_on, usable_voltage_range
from fcopt.design.collocation import CollocationSettings
from fcopt.design.runs import RigSimulations
from fcopt.errors import InfeasibleError, InputError
from fcopt.problem import load_problem
from fcopt.simulate import ConstantVoltage

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("problem", nargs="?", default=str(ROOT / "problems" / "prototype-116.toml"))
    ap.add_argument("--flows", default="90,100,110,116,120,130,140,150", help="flows in m3/h, comma-separated")
    ap.add_argument("--half-width-v", type=float, default=0.15, help="the scan's half width around the search's best")
    ap.add_argument("--step-v", type=float, default=0.005, help="the scan's step")
    args = ap.parse_args()
    try:
        flows = [float(q) for q in args.flows.split(",")]
    except ValueError:
        raise SystemExit(f"best_constant_scan: --flows {args.flows!r}: expected numbers separated by commas") from None
    try:
        base = load_problem(args.problem)
    except InputError as err:
        raise SystemExit(f"best_constant_scan: {err}") from None
    settings = CollocationSettings()
    print("flow_m3_per_h search_v search_s scan_v scan_s difference_s difference_percent search_runs search_wall_s")
    for q in flows:
        problem = base.replace(**{"flow.flow_m3_per_h": q})
        try:
            runs = RigSimulations(problem)
            coarse = RigSimulations(problem, cells_per_volume=settings.cells_per_volume,
                                    cells_pipe=settings.cells_pipe)
        except InfeasibleError as err:          # e.g. no steady state of the held piston
            print(f"{q:g} infeasible: {err}", flush=True)
            continue
        t0 = time.perf_counter()
        found = reported_on(best_constant_voltage(coarse), runs)      # as fcopt optimize reports it
        search_s = found.measuring_time_s
        wall = time.perf_counter() - t0
        lo, hi = usable_voltage_range(problem)
        volts = np.arange(max(lo, found.voltage_v - args.half_width_v),
                          min(hi, found.voltage_v + args.half_width_v) + 1e-9, args.step_v)
        times = np.array([runs.measuring_time(ConstantVoltage(float(u))) for u in volts])
        k = int(np.argmax(times))
        diff = float(times[k]) - search_s
        print(f"{q:g} {found.voltage_v:.4f} {search_s:.4f} {volts[k]:.4f} {times[k]:.4f} {diff:+.4f} "
              f"{100 * diff / search_s:+.2f} {len(found.evaluations)} {wall:.1f}", flush=True)


if __name__ == "__main__":
    main()
