"""The dp loop on other feedforwards: its Monte Carlo with the same gains on the nominal optimum,
the robust profile, the ramp (each by position) and the best constant voltage.

Reads the result folder of ``fcopt optimize --robust`` (its profiles, best constant voltage,
loop start and seed) and replays the loop with the given gains on the same drawn rigs, each
with its sensor noise as in the command. Run from the repository root:

    python tools/loop_feedforward_study.py RESULTS                       # the folder's gains
    python tools/loop_feedforward_study.py RESULTS --kp 2.5e-3 --ki 2.5e-3
    python tools/loop_feedforward_study.py RESULTS --only nominal --kp 1e-3 --ki 1e-3
    python tools/loop_feedforward_study.py RESULTS --only nominal --set feedback.inverter_delay_s=0.1

``--set`` changes the problem (e.g. the sensor's noise or the inverter's delay) as in ``fcopt
optimize``; the profiles stay those of the folder.

``--training N`` judges the gains where ``fcopt optimize --robust`` tunes them instead: on the
nominal rig and N rigs drawn with the Monte Carlo's seed + 1 (the command's 40 by default), by
the mean of the lowest tenth of their measuring times, the minimum and the mean (the tuning
table's columns), e.g. gains off the command's grid:

    python tools/loop_feedforward_study.py RESULTS --only nominal --training 40 --kp 5e-4 --ki 2e-3

About 2 min per feedforward (200 rigs, 2 workers).
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from fcopt.problem import load_problem
from fcopt.simulate import ConstantVoltage, read_voltage_profile
from fcopt.simulate.feedback import FeedbackGains
from fcopt.studies.engine import StudyEngine
from fcopt.studies.montecarlo import draw_rigs, feedback_task, monte_carlo

ROOT = Path(__file__).resolve().parents[1]
FEEDFORWARDS = ("nominal", "robust", "ramp", "constant")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", type=Path, help="result folder of fcopt optimize --robust")
    ap.add_argument("--problem", default=str(ROOT / "problems" / "prototype-116.toml"))
    ap.add_argument("--kp", type=float, help="V/Pa (default: the folder's tuned gain)")
    ap.add_argument("--ki", type=float, help="V/(Pa s) (default: the folder's tuned gain)")
    ap.add_argument("--only", default=",".join(FEEDFORWARDS), help="feedforwards, comma-separated")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--training", type=int, metavar="N",
                    help="judge on the loop's training rigs (nominal + N drawn with seed + 1), not the Monte Carlo's")
    args = ap.parse_args()
    summary = json.loads((args.results / "robust.json").read_text(encoding="utf-8"))
    fb, mc = summary["feedback"], summary["montecarlo"]
    gains = FeedbackGains(fb["gains"]["kp_v_per_pa"] if args.kp is None else args.kp,
                          fb["gains"]["ki_v_per_pa_s"] if args.ki is None else args.ki)
    s_on, seed = float(fb["start_position_m"]), int(mc["seed"])
    schedules = {"nominal": ("nominal optimum by position", "profile_position.csv"),
                 "robust": ("robust optimum by position", "profile_robust_position.csv"),
                 "ramp": ("nominal optimum by position + leak-balancing ramp", "profile_ramp_position.csv"),
                 "constant": (f"best constant voltage {summary['best_constant_voltage_v']:.4f} V", None)}
    tasks = {}
    for key in args.only.split(","):
        if key not in schedules:
            raise SystemExit(f"--only {key}: expected some of {', '.join(FEEDFORWARDS)}")
        what, name = schedules[key]
        if name is not None and not (args.results / name).exists():
            print(f"{key}: {name} not in {args.results}, skipped")
            continue
        sched = ConstantVoltage(summary["best_constant_voltage_v"]) if name is None else \
            read_voltage_profile(args.results / name)
        tasks[key] = (f"loop on the {what}", feedback_task(sched, gains, s_on, seed))
    problem = load_problem(args.problem, overrides=args.overrides)
    if args.training is not None:
        training(problem, tasks, gains, args.training, seed, args.workers)
        return
    draws = draw_rigs(problem, int(mc["n_draws"]), seed)
    print(f"{problem.name}: dp loop kp {gains.kp_v_per_pa:g} V/Pa, ki {gains.ki_v_per_pa_s:g} V/(Pa s) from s = "
          f"{s_on:.3f} m on {len(draws.cases)} rigs (seed {seed}); sensor noise {problem.feedback.dp_noise_pa:g} Pa, "
          f"inverter delay {problem.feedback.inverter_delay_s:g} s" + (f"; {', '.join(args.overrides)}" if args.overrides
                                                                     else ""))
    print("| feedforward | p5 (95 % interval) | p50 | mean | share ≥ required | windows < required limited by |")
    print("| --- | --- | --- | --- | --- | --- |")
    with tempfile.TemporaryDirectory() as tmp, StudyEngine(Path(tmp) / "loop.sqlite", workers=args.workers) as engine:
        result = monte_carlo(problem, engine, tasks, draws)
    for d in result.distributions:
        lo, hi, _ = d.percentile_interval()
        short = ", ".join(f"{why} {n}" for why, n in d.short_limited_by.items()) or "–"
        print(f"| {d.describe} | {d.p5:.3f} s ({lo:.2f}–{hi:.2f}) | {d.p50:.3f} s | {d.measuring_time_s.mean():.3f} s | "
              f"{100 * d.share_required:.0f} % (≥ {d.required_s:g} s) | {short} |", flush=True)


def training(problem, tasks, gains, n_train: int, seed: int, workers: int) -> None:
    """The loop's tuning figures of ``gains`` on the training rigs of ``fcopt optimize --robust``."""
    from fcopt.design.ramp import tail_mean
    from fcopt.studies.robust import training_times

    print(f"{problem.name}: dp loop kp {gains.kp_v_per_pa:g} V/Pa, ki {gains.ki_v_per_pa_s:g} V/(Pa s) on the nominal "
          f"rig and {n_train} training rigs (seed {seed + 1})")
    print("| feedforward | lowest tenth, mean | min | mean |")
    print("| --- | --- | --- | --- |")
    with tempfile.TemporaryDirectory() as tmp, StudyEngine(Path(tmp) / "loop.sqlite", workers=workers) as engine:
        times = training_times(problem, engine, n_train, seed + 1, "tools/loop_feedforward_study.py", "loop_training")
        for what, task in tasks.values():
            t = times(task)
            print(f"| {what} | {tail_mean(t):.4f} s | {t.min():.4f} s | {t.mean():.4f} s |", flush=True)


if __name__ == "__main__":
    main()
