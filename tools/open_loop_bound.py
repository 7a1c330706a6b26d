"""How long a p5 any feedforward profile could keep: an estimate from the rigs' dp offsets.

A profile by position gives every rig the same voltage at the same piston position; a rig off
the model sees about the nominal rig's dp plus an offset of its own (its thrust and resistance
differ). Where the leak budget decides (`[limits] max_leak_fraction`), a rig's window must hold
its dp near zero on average, so it sits around the position where the rig's dp crosses zero,
and the band (2 dp_max) bounds how fast dp may change across it. For the rigs whose offsets lie
in an interval of width W, the crossings spread over W / k of stroke at a slope k, each rig
needs L / 2 of stroke on both sides, and k L <= 2 dp_max, so that no profile gives them all
more than

    L = S / (1 + (W - 2 eps) / (2 dp_max))

with S the stroke time (the kinematic bound, generous: it ignores the meter flow's settling)
and eps the steady dp offset whose leak just fills the budget (each rig may sit that far off
zero). With W the narrowest interval holding 95 % of the drawn rigs' offsets, L estimates the
longest p5 a profile without feedback could reach. An estimate, not a proof: the offset is not
the same along the stroke (its spread is printed), and the leak law is not linear in dp.

    python tools/open_loop_bound.py                         # the nominal optimum by position
    python tools/open_loop_bound.py --profile RESULTS/profile_ramp_position.csv

About 1 min (200 rigs, one process) after the optimisation.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from scipy.optimize import brentq

from fcopt.design.baselines import kinematic_bound
from fcopt.design.optimize import optimize_problem
from fcopt.design.runs import RigSimulations
from fcopt.problem import load_problem
from fcopt.simulate import read_voltage_profile
from fcopt.studies.montecarlo import draw_rigs

ROOT = Path(__file__).resolve().parents[1]


def narrowest_interval(values: np.ndarray, share: float) -> tuple[float, float]:
    """The shortest interval holding ``share`` of ``values``."""
    v = np.sort(values)
    m = int(np.ceil(share * v.size))
    widths = v[m - 1:] - v[:v.size - m + 1]
    i = int(np.argmin(widths))
    return float(v[i]), float(v[i + m - 1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problem", default=str(ROOT / "problems" / "prototype-116.toml"))
    ap.add_argument("--profile", help="a profile by position (fcopt simulate --voltage's format); default: the "
                                      "nominal optimum's")
    ap.add_argument("--draws", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--share", type=float, default=0.95, help="share of the rigs the interval W holds")
    args = ap.parse_args()
    problem = load_problem(args.problem)
    if args.profile:
        profile, what = read_voltage_profile(Path(args.profile)), Path(args.profile).name
    else:
        profile, what = optimize_problem(problem).profile_position, "the nominal optimum by position"
    nominal = RigSimulations(problem)
    run = nominal.run(profile)
    w = run.window
    grid = np.linspace(w.start_position_m, w.end_position_m, 30)

    def dp_along(runs: RigSimulations) -> np.ndarray:
        tr = runs.run(profile).trajectory
        s, dp = tr["s_m"], tr["dp_pa"]
        k = int(np.argmax(s)) + 1          # the forward stroke
        return np.interp(grid, s[:k], dp[:k], right=np.nan)

    dp_nominal = dp_along(nominal)
    draws = draw_rigs(problem, args.draws, args.seed)
    offsets = np.array([dp_along(RigSimulations(c.resolve(problem))) - dp_nominal for c in draws.cases])
    mean = np.nanmean(offsets, axis=1)
    along = np.nanstd(offsets, axis=1)
    lo, hi = narrowest_interval(mean, args.share)
    width = hi - lo
    bound = kinematic_bound(nominal)
    band = 2.0 * problem.limits.dp_max_pa
    q_swept = problem.flow.flow_m3_per_h / 3600.0
    budget = problem.limits.max_leak_fraction * q_swept
    v_gas = bound.gas_velocity_m_per_s

    def leak(dp):
        return float(nominal.plant.leak_volume_flow(dp, v_gas, nominal.p)) - budget

    eps = brentq(leak, 0.0, problem.limits.dp_max_pa) if leak(0.0) < 0 < leak(problem.limits.dp_max_pa) else 0.0
    s_time = bound.bound_s
    estimate = s_time / (1.0 + max(width - 2.0 * eps, 0.0) / band)
    print(f"{problem.name}: {args.draws} rigs (seed {args.seed}) under {what}, its nominal window "
          f"{w.start_position_m:.2f}-{w.end_position_m:.2f} m ({w.duration_s:.3f} s)")
    print(f"dp offset from the nominal rig (mean over the window's positions): p5 {np.percentile(mean, 5):+.1f} Pa, "
          f"p50 {np.percentile(mean, 50):+.1f} Pa, p95 {np.percentile(mean, 95):+.1f} Pa; its spread along the "
          f"stroke (per rig) median {np.median(along):.1f} Pa, largest {np.max(along):.1f} Pa")
    print(f"narrowest interval holding {100 * args.share:g} % of the rigs: {lo:+.1f} … {hi:+.1f} Pa, W = {width:.1f} Pa")
    print(f"S = kinematic bound {s_time:.3f} s; band 2 dp_max = {band:g} Pa; leak budget "
          f"{100 * problem.limits.max_leak_fraction:g} % filled by a steady offset eps = {eps:.1f} Pa")
    print(f"estimate of the longest p{100 * (1 - args.share):g} of a feedforward profile: S / (1 + (W - 2 eps) / "
          f"(2 dp_max)) = {estimate:.3f} s (with eps = 0: {s_time / (1 + width / band):.3f} s)")


if __name__ == "__main__":
    main()
