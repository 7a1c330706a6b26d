"""Regenerate the measured section and the figures of docs/robust.md.

Runs ``fcopt optimize --robust`` on prototype-116 with its defaults spelled out (8 scenarios at
1 u, 200 draws, seed 0, the frontier at 0.25, 0.5 and 1.5 times the spread; about 40 min on 2
shared cores) into a result folder, or reads one that exists, and writes the
tables between the markers ``<!-- measured:begin -->`` and ``<!-- measured:end -->`` and the
figures docs/figures/robust-*.png. Run from the repository root:

    python tools/robust_doc.py                          # run, print the section
    python tools/robust_doc.py --update                 # run, rewrite docs/robust.md and the figures
    python tools/robust_doc.py --from RESULTS --update  # from an existing result folder
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from docblock import replace_block  # tools/ is the script's own directory

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "robust.md"
FIGURES = ROOT / "docs" / "figures"
BEGIN, END = "<!-- measured:begin -->", "<!-- measured:end -->"
# the defaults (8 scenarios at 1 u, 200 draws, seed 0, the frontier at 0.25, 0.5, 1.5), spelled out
COMMAND = ["optimize", str(ROOT / "problems" / "prototype-116.toml"), "--robust", "--scenarios", "8", "--draws", "200",
           "--seed", "0", "--spread", "1", "--frontier", "0.25,0.5,1.5", "--workers", "2", "--quiet"]
PLOTS = {"montecarlo_ecdf.png": "robust-ecdf.png", "frontier.png": "robust-frontier.png",
         "robust_profile.png": "robust-profile.png", "profiles_position.png": "robust-profiles-position.png"}


def run(out: Path) -> None:
    """The command; exit codes 0 (targets met) and 4 (missed) both leave a full result."""
    res = subprocess.run([sys.executable, "-m", "fcopt", *COMMAND, "--out", str(out)], check=False)
    if res.returncode not in (0, 4):
        raise SystemExit(f"fcopt optimize --robust failed with exit code {res.returncode}")


def _p5_interval(folder: Path, label: str):
    """The p5's interval from montecarlo.csv (a folder written before robust.json carried it)."""
    import csv

    import numpy as np

    from fcopt.studies.montecarlo import Distribution

    with open(folder / "montecarlo.csv", encoding="utf-8") as fh:
        rows = list(csv.DictReader(line for line in fh if not line.startswith("#")))
    column = f"T_{label}_s"
    if not rows or column not in rows[0]:
        return None
    t = np.array([float(r[column]) for r in rows])
    return Distribution(label, label, t, 0, 0.0).percentile_interval()[:2]


def section(folder: Path) -> str:
    s = json.loads((folder / "robust.json").read_text(encoding="utf-8"))
    r = s["robust"]
    sv = r["solver"]
    lines = [f"Measured with `fcopt {' '.join(COMMAND[:1] + ['problems/prototype-116.toml'] + COMMAND[2:])}` "
             f"(fcopt {s['provenance']['fcopt_version']}, CasADi {s['provenance']['casadi_version']}; 2 cores shared "
             f"with other jobs; whole command {s['provenance']['wall_time_s']:.0f} s). Status: **{s['status']}**.", ""]
    lines += ["| | by position (inverter input) | by time |", "| --- | --- | --- |"]
    tp, tt = s["targets"]
    lines.append(f"| robust profile, nominal rig | {tp['nominal_measuring_time_s']:.3f} s "
                 f"({100 * tp['nominal_share']:.1f} % of the optimum's {tp['nominal_optimum_s']:.3f} s; target "
                 f"{100 * tp['target_nominal_share']:g} %) | {tt['nominal_measuring_time_s']:.3f} s |")
    lines.append(f"| robust p5 / best constant p5 | {tp['p5_gain']:.2f} (target {tp['target_p5_gain']:g}) | "
                 f"{tt['p5_gain']:.2f} |")
    ramp = s.get("ramp")
    if ramp:
        rt = ramp["targets"]
        lines.append(f"| leak-balancing ramp, nominal rig | {rt['nominal_measuring_time_s']:.3f} s "
                     f"({100 * rt['nominal_share']:.1f} %; {'verified' if ramp['verified'] else 'NOT verified'}) | – |")
        lines.append(f"| ramp p5 / best constant p5 | {rt['p5_gain']:.2f} (target {rt['target_p5_gain']:g}) | – |")
    dists = {d["label"]: d for d in s["montecarlo"]["distributions"]}
    if "feedback" in dists and dists["best_constant"]["p5_s"] > 0:
        lines.append(f"| dp loop p5 / best constant p5 (a loop, no target) | "
                     f"{dists['feedback']['p5_s'] / dists['best_constant']['p5_s']:.2f} | – |")
    lines += ["", f"Monte Carlo over {s['montecarlo']['n_draws']} rigs (seed {s['montecarlo']['seed']}), problem grid:",
              "", "| schedule | p5 (95 % interval) | p50 | p95 | mean | share ≥ required | failed | windows < required "
              "limited by |",
              "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for d in s["montecarlo"]["distributions"]:
        short = ", ".join(f"{why} {n}" for why, n in d.get("short_windows_limited_by", {}).items()) or "–"
        ci = d.get("p5_interval_s") or _p5_interval(folder, d["label"])
        cov = d.get("p5_interval_coverage", 0.95)
        p5 = f"{d['p5_s']:.3f} s" + (f" ({ci[0]:.2f}–{ci[1]:.2f}" + ("" if cov >= 0.95 else
                                                                     f", covers {100 * cov:.0f} %") + ")" if ci else "")
        lines.append(f"| {d['label']}: {d['schedule']} | {p5} | {d['p50_s']:.3f} s | {d['p95_s']:.3f} s | "
                     f"{d['mean_s']:.3f} s | {100 * d['share_at_least_required']:.0f} % (≥ {d['required_s']:g} s) | "
                     f"{d['n_failed']} | {short} |")
    lines += ["", f"Scenarios ({sv['n_scenarios']}, spread {r['scenarios']['spread']:g} u; the robust profile "
              "simulated on each, problem grid):", "", "| scenario | why | T by time | T by position |",
              "| --- | --- | --- | --- |"]
    for sc, c in zip(r["scenarios"]["scenarios"], r["checks"], strict=True):
        lines.append(f"| {sc['name']} | {sc['reason'].replace('|', chr(92) + '|')} | {c['measuring_time_by_time_s']:.3f} s | "
                     f"{c['measuring_time_by_position_s']:.3f} s |")
    lines += ["", f"Robust solve (level 1): {sv['wall_time_s']:.0f} s, {sv['iterations']} IPOPT iterations, "
              f"{sv['n_variables']} variables, {sv['refinements']} refinements, start: {sv['guess']}; common window "
              f"{r['predicted_measuring_time_s']:.3f} s, shortest simulated {r['min_scenario_measuring_time_s']:.3f} s.",
              "", "Frontier (level: multiple of the scenario spread; 0 = the nominal optimum):", "",
              "| level | spread | nominal T (by position) | p5 by position | p5 by time | verified |",
              "| --- | --- | --- | --- | --- | --- |"]
    def sec(v):
        return "–" if v is None else f"{v:.3f} s"

    for p in s["frontier"]:
        note = f" ({p['message'][:160]})" if p["message"] else ""      # a failure, or an unconverged iterate
        lines.append(f"| {p['level']:g} | {p['spread']:g} u | {sec(p['nominal_measuring_time_s'])} | "
                     f"{sec(p['p5_position_s'])} | {sec(p['p5_time_s'])} | {str(p['verified']).lower()}{note} |")
    if ramp:
        r_ = ramp["ramp"]
        lines += ["", f"Leak-balancing ramp on the nominal optimum by position: {1e3 * r_['start_offset_v']:+.1f} mV from "
                  f"s = {r_['from_m']:.3f} m to {r_['ramp_start_m']:.3f} m, linear to {1e3 * r_['end_offset_v']:+.1f} mV "
                  f"at {r_['ramp_end_m']:.3f} m, held to the end; {ramp['evaluations']} profiles simulated on "
                  f"{ramp['n_training_rigs']} training rigs (seed {s['montecarlo']['seed'] + 1}) and the nominal rig in "
                  f"{ramp['wall_time_s']:.0f} s; the training rigs' lowest tenth {ramp['tail_mean_s']:.3f} s on average "
                  f"(the nominal optimum's {ramp['reference_tail_mean_s']:.3f} s)."]
    fb = s["feedback"]
    g = fb["gains"]
    # a folder written before the loop moved to the nominal optimum tuned it on the scenarios
    tuned = (f"on the {fb['feedforward']}, tuned on {fb['n_training_rigs']} training rigs (seed "
             f"{s['montecarlo']['seed'] + 1}) and the nominal rig by their lowest tenth" if "feedforward" in fb else
             "on the robust profile by position, tuned on the scenarios at twice the spread")
    lines += ["", f"dp loop {tuned}: kp {g['kp_v_per_pa']:g} V/Pa, ki {g['ki_v_per_pa_s']:g} V/(Pa s), from s = "
              f"{fb['start_position_m']:.3f} m, sensor noise "
              f"{s['feedback']['dp_noise_pa']:g} Pa every {s['feedback']['dp_sample_time_s']:g} s, delay "
              f"{s['feedback']['inverter_delay_s']:g} s.", "",
              "![ECDF of the measuring time](figures/robust-ecdf.png)", "",
              "![frontier](figures/robust-frontier.png)", "", "![profiles](figures/robust-profile.png)", "",
              "![profiles by position](figures/robust-profiles-position.png)"]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--from", dest="folder", type=Path, help="an existing result folder of the command")
    ap.add_argument("--update", action="store_true", help="rewrite docs/robust.md and docs/figures/robust-*.png")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.folder
        if folder is None:
            folder = Path(tmp) / "robust"
            run(folder)
        text = section(folder)
        if not args.update:
            print(text)
            return
        doc = DOC.read_text(encoding="utf-8")
        DOC.write_text(replace_block(doc, BEGIN, END, f"{BEGIN}\n{text}\n{END}", DOC), encoding="utf-8")
        FIGURES.mkdir(exist_ok=True)
        for src, dst in PLOTS.items():
            shutil.copy(folder / src, FIGURES / dst)


if __name__ == "__main__":
    main()
