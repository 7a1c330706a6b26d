"""The measured tables of docs/optimize.md: optima of the bundled problems, and the price of validity.

For each problem file the verified optimum (``fcopt optimize`` with default settings) against
the nominal baseline, the best constant voltage and the kinematic bound; then the same problem
with the loosest ``[limits]`` keys (``fcopt.problem.BARE_BAND_LIMITS``: only the ±dp_max band
and the stroke bound the window, the paper's definition) side by side with the default valid
window. Prints both tables as Markdown, or with ``--write`` replaces them in docs/optimize.md
between the ``<!-- optimize-tables:begin -->`` and ``<!-- optimize-tables:end -->`` markers.

Run: ``python tools/optimize_tables.py [--write] [--problem NAME ...]`` (about 2 min on 2 cores).
"""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

from fcopt import __version__
from fcopt.design.optimize import optimize_problem
from fcopt.problem import BARE_BAND_LIMITS, load_problem

from docblock import replace_block  # tools/ is the script's own directory

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "optimize.md"
BEGIN, END = "<!-- optimize-tables:begin -->", "<!-- optimize-tables:end -->"
PROBLEMS = ("prototype-116", "prototype-065", "natural-gas-50bar")


def _window_row(label: str, res) -> str:
    w = res.simulation.window
    best = res.best_constant
    return (f"| {label} | **{res.measuring_time_s:.3f} s** ({'verified' if res.verified else 'NOT verified'}) | "
            f"{best.voltage_v:.3f} V: {best.measuring_time_s:.3f} s | {res.bound.bound_s:.3f} s | "
            f"{100 * w.leak_fraction_window:+.3f} % | {100 * w.meter_flow_swing_window:.3f} % | "
            f"{w.max_valve_flow_fraction_window:.1e} | {w.mean_dp_window_pa:+.1f} / {w.rms_dp_window_pa:.1f} Pa | "
            f"{w.window_limited_by} |")


def tables(names: tuple[str, ...]) -> str:
    """Both tables as Markdown, with how and where they were measured."""
    results, bare = {}, {}
    t0 = time.perf_counter()
    for name in names:
        problem = load_problem(ROOT / "problems" / f"{name}.toml")
        results[name] = optimize_problem(problem)
        bare[name] = optimize_problem(problem.replace(**BARE_BAND_LIMITS))
    wall = time.perf_counter() - t0
    lines = ["| problem | nominal | best constant | kinematic bound | optimum (verified) | of the bound | "
             "gain vs best constant | IPOPT |", "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for name, res in results.items():
        p, best, s = res.problem, res.best_constant, res.solver
        gain = res.measuring_time_s / best.measuring_time_s if best.measuring_time_s > 0 else float("nan")
        lines.append(f"| {name} | {p.baseline.voltage_v:g} V: {res.baseline.measuring_time_s:.3f} s | "
                     f"{best.voltage_v:.3f} V: {best.measuring_time_s:.3f} s | {res.bound.bound_s:.3f} s | "
                     f"**{res.measuring_time_s:.3f} s** ({'verified' if res.verified else 'NOT verified'}) | "
                     f"{100 * res.measuring_time_s / res.bound.bound_s:.1f} % | {gain:.2f}× | "
                     f"{s.get('iterations', '–')} iterations |")
    lines += ["", "The price of validity: the same problems with the loosest keys (`--set "
              "limits.max_valve_flow_fraction=1 --set limits.meter_flow_tolerance=1 --set "
              "limits.max_leak_fraction=1`, the paper's bare band) beside the default valid window. "
              "Leak: leaked over swept volume in the window; meter swing: max |Q − mean| / mean; valve: "
              "largest check-valve flow over the nominal mass flow; Δp: mean / rms over the window; the best "
              "constant voltage and the bound under the same definition.", "",
              "| problem, window | measuring time | best constant | kinematic bound | leak | meter swing | valve | "
              "Δp mean / rms | limited by |", "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for name in results:
        lines.append(_window_row(f"{name}, valid window (default)", results[name]))
        lines.append(_window_row(f"{name}, bare band (loosest keys)", bare[name]))
    lines += ["", f"Measured by `python tools/optimize_tables.py --write` (fcopt {__version__}, Python "
              f"{platform.python_version()}, {platform.machine()}; {wall:.0f} s for the {2 * len(results)} "
              "optimisations on 2 cores shared with other jobs; timings: `benchmarks/bench_optimize.py`)."]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", action="store_true", help=f"replace the tables in {DOC.relative_to(ROOT)}")
    ap.add_argument("--problem", action="append", choices=PROBLEMS, help="only this problem (repeatable)")
    args = ap.parse_args()
    text = tables(tuple(args.problem or PROBLEMS))
    if not args.write:
        print(text)
        return
    doc = DOC.read_text(encoding="utf-8")
    DOC.write_text(replace_block(doc, BEGIN, END, f"{BEGIN}\n{text}\n{END}", DOC), encoding="utf-8")
    print(f"wrote {DOC}")


if __name__ == "__main__":
    main()
