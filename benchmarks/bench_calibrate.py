"""Benchmark: ``fcopt calibrate PROBLEM --compare baseline,best-constant,optimal`` by stage.

The target: the whole comparison on prototype-116 in under a minute on 2 cores. The
stages, measured in one run: the optimum (``optimize_problem``, which also finds the best
constant voltage), and for each profile its simulation at the calibration's tolerances and its
calibration (readings, data reduction, GUM, adaptive Monte Carlo, corrections). The ratio
``calibration / optimisation`` says what the calibration adds on top of the optimum the user
would compute anyway. Plots and files are not timed.

The last line reads ``bench_calibrate: total_s=<x> optimise_s=<y> calibration_s=<z> ratio=<z/y>``.

Run: ``python benchmarks/bench_calibrate.py [--problem PATH]``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from fcopt.calibration import CalibrationRecord, Instruments, ProfileSource, TurbineMeter, calibrate_record
from fcopt.calibration.profiles import simulate_for_calibration
from fcopt.problem import load_problem

ROOT = Path(__file__).resolve().parents[1]
TARGET_TOTAL_S = 60.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problem", default=str(ROOT / "problems" / "prototype-116.toml"))
    args = parser.parse_args()
    problem = load_problem(args.problem)
    t0 = time.perf_counter()
    source = ProfileSource(problem)
    source.optimum()
    t_opt = time.perf_counter() - t0
    t_sim = t_cal = 0.0
    print(f"{'profile':14s} {'simulate / s':>13s} {'calibrate / s':>14s} {'MC draws':>9s}")
    for name in ("baseline", "best-constant", "optimal"):
        profile = source.resolve(name)
        a = time.perf_counter()
        record = CalibrationRecord.from_simulation(simulate_for_calibration(problem, profile.schedule))
        b = time.perf_counter()
        result = calibrate_record(record, TurbineMeter.from_problem(problem), Instruments.from_problem(problem))
        c = time.perf_counter()
        t_sim += b - a
        t_cal += c - b
        print(f"{name:14s} {b - a:13.2f} {c - b:14.2f} {result.monte_carlo.draws:9d}")
    total = time.perf_counter() - t0
    print(f"optimum (with the best constant voltage): {t_opt:.1f} s; target for the whole comparison: "
          f"< {TARGET_TOTAL_S:g} s ({'met' if total < TARGET_TOTAL_S else 'NOT met'})")
    print(f"bench_calibrate: total_s={total:.1f} optimise_s={t_opt:.1f} calibration_s={t_sim + t_cal:.1f} "
          f"ratio={(t_sim + t_cal) / t_opt:.2f}")


if __name__ == "__main__":
    main()
