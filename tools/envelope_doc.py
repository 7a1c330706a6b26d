"""The measured part of docs/envelope.md: the prototype's envelope in air and in natural gas.

Runs two envelopes on the studies engine (2 workers) as ``fcopt envelope`` does:

* ``prototype-116.toml`` in air at the hall's pressure, flows 80..240 m3/h in 9 steps;
* ``natural-gas-50bar.toml`` (the same rig in natural gas) at 20, 55 and 90 bar, flows
  80, 120 and 160 m3/h, without bisection (each point takes minutes on a loaded machine);

* ``prototype-116.toml`` in air with ``--robust`` (2 scenarios at 1 u, 30 draws, seed 0), flows
  80, 120 and 160 m3/h with 2 bisection steps: the robust headline;

all with T_req = 3 s. It keeps their ``envelope.csv`` and
``envelope.json`` in ``docs/data/envelope/<name>/`` (the notebook 06 draws from them), writes the
figures to ``docs/figures/``, and replaces the block between ``<!-- envelope:begin -->`` and
``<!-- envelope:end -->`` of docs/envelope.md with the headline table. The studies' stores stay
in ``--work`` (default ``results/envelope-doc``), so a second run reuses every point.

Run: ``python tools/envelope_doc.py [--write] [--work DIR]`` (tens of minutes on 2 shared cores);
without ``--write`` it prints the block.
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
from pathlib import Path

from fcopt import __version__
from fcopt.errors import FcoptError
from fcopt.plots_envelope import save_envelope_plots
from fcopt.problem import load_problem
from fcopt.studies.engine import StudyEngine
from fcopt.studies.envelope import EnvelopePointTask, make_plan, read_envelope, run_envelope, write_envelope
from fcopt.studies.envelope_robust import RobustOptions

from docblock import replace_block  # tools/ is the script's own directory

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "envelope.md"
DATA = ROOT / "docs" / "data" / "envelope"
FIGURES = ROOT / "docs" / "figures"
MARKERS = ("<!-- envelope:begin -->", "<!-- envelope:end -->")
REQUIRED_TIME_S = 3.0
#: The robust stage of the robust envelope (as ``--robust --scenarios 2 --draws 30 --seed 0 --spread 1``).
ROBUST = {"n_scenarios": 2, "n_draws": 30, "seed": 0, "spread": 1.0}
#: (name, problem file, --flow, --pressure in bar or None, bisection steps, robust stage or None)
ENVELOPES = (
    ("prototype-air", "problems/prototype-116.toml", "80:240:9", None, 5, None),
    ("natural-gas", "problems/natural-gas-50bar.toml", "80:160:3", "20,55,90", 0, None),
    ("robust-prototype-air", "problems/prototype-116.toml", "80:160:3", None, 2, ROBUST),
)


def _machine() -> str:
    return (f"fcopt {__version__}, Python {platform.python_version()} on {platform.machine()} "
            f"({platform.system()}), 2 cores shared with other jobs")


def run_one(name: str, path: str, flow: str, pressure: str | None, steps: int, robust: dict | None,
            work: Path) -> Path:
    """Run (or resume) one envelope into ``work/name``; copy its table and summary to the docs."""
    problem = load_problem(path)
    plan = make_plan(problem, flow, pressure_bar=pressure, required_time_s=REQUIRED_TIME_S, bisection_steps=steps)
    folder = work / name
    folder.mkdir(parents=True, exist_ok=True)
    task = EnvelopePointTask(reference_flow_m3_per_h=plan.flows_m3_per_h[0], required_time_s=REQUIRED_TIME_S,
                             robust=RobustOptions.for_problem(problem, **robust) if robust else None)
    with StudyEngine(folder / "study.sqlite", workers=2) as engine:
        result = run_envelope(problem, plan, engine, task=task, parallel=2,
                              command=f"tools/envelope_doc.py ({name})")
    write_envelope(result, folder, run=name)
    out = DATA / name
    out.mkdir(parents=True, exist_ok=True)
    for f in ("envelope.csv", "envelope.json"):
        shutil.copyfile(folder / f, out / f)
    return out


def _flow(h: dict, kind: str) -> str:
    v = h.get(f"max_flow_{kind}_m3_per_h")
    br = h.get(f"{kind}_bracket_m3_per_h") or [None, None]
    if v is None:
        return f"< {br[1]:g}" if br[1] is not None else "–"
    gaps = h.get(f"{kind}_gaps_m3_per_h") or []
    holes = f", not at {', '.join(f'{q:.4g}' for q in gaps)}" if gaps else ""
    return f"{v:.4g}" + (f" (< {br[1]:.4g}{holes})" if br[1] is not None else f" (top of grid{holes})")


def block(folders: dict[str, Path], figures: bool) -> str:
    """The headline table (Markdown), a line per envelope and the figures' links (``figures``:
    draw them too)."""
    lines = [f"T_req = {REQUIRED_TIME_S:g} s. Measured with {_machine()} by `python tools/envelope_doc.py --write`.",
             "", "| envelope | medium | pressure (bar) | max flow, constant (m³/h) | max flow, optimised (m³/h) | "
             "what limits the optimised profile |", "| --- | --- | --- | --- | --- | --- |"]
    notes = [""]
    robust_lines = []
    for name, folder in folders.items():
        rows, summary = read_envelope(folder)
        for h in summary["headline"]:
            limit = h.get("optimal_limit", "").replace("|", "/")
            lines.append(f"| {name} | {h['medium']} | {h['pressure_bar']:.4g} | {_flow(h, 'constant')} | "
                         f"{_flow(h, 'optimal')} | {limit} |")
        st = summary["statuses"]
        plan = summary["plan"]
        notes.append(f"`{name}` ({summary['problem']}): flows {', '.join(f'{q:g}' for q in plan['flows_m3_per_h'])} "
                     f"m³/h, {plan['bisection_steps']} bisection steps; {summary['n_points']} points "
                     f"({', '.join(f'{k} {v}' for k, v in st.items())}), wall time "
                     f"{summary['provenance'].get('wall_time_s', float('nan')):.0f} s for the points computed in the "
                     "last run.")
        for sec in summary.get("second_starts", []):
            notes.append(f"Second start at {sec['flow_m3_per_h']:g} m³/h, {sec['pressure_pa'] / 1e5:.4g} bar: the first "
                         f"optimisation {sec['first_status']} ({sec['first_message'].split('; ')[0][:160]}); from the solved "
                         f"{sec['from_flow_m3_per_h']:g} m³/h point: {sec['status']}"
                         + (f" ({sec['message'][:160]})" if sec["message"] else "") + ".")
        notes.append("")
        if summary.get("robust"):
            robust_lines += robust_table(name, rows, summary)
        if figures:
            for p in save_envelope_plots(rows, summary, FIGURES):
                p.replace(FIGURES / f"envelope-{name}-{p.stem}.png")
        notes += [f"![{p.stem}](figures/{p.name})" for p in sorted(FIGURES.glob(f"envelope-{name}-*.png"))]
        notes.append("")
    return "\n".join(lines + robust_lines + notes) + "\n"


def _s(v) -> str:
    return f"{v:.3f}" if isinstance(v, float) else "–"


def robust_table(name: str, rows: list[dict], summary: dict) -> list[str]:
    """The robust headline and, per point, nominal T and the Monte Carlo p5s (Markdown lines)."""
    rob = summary["robust"]
    out = ["", f"Robust (`{name}`: {rob['n_scenarios']} scenarios at {rob['spread']:g} u, {rob['n_draws']} drawn "
           f"rigs, seed {rob['seed']}; p5 of the measuring time by position, the inverter's input):", "",
           "| medium | pressure (bar) | max flow, robust p5 ≥ T_req (m³/h) | what limits it |", "| --- | --- | --- | --- |"]
    for h in summary["headline"]:
        limit = str(h.get("robust_limit", "")).replace("|", "/")
        out.append(f"| {h['medium']} | {h['pressure_bar']:.4g} | {_flow(h, 'robust')} | {limit} |")
    out += ["", "| flow (m³/h) | kind | optimised T | robust T (nominal rig) | robust p5 | nominal optimum p5 | "
            "best constant p5 | robust status | robust stage (s) |", "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in sorted((r for r in rows if r.get("robust_status")), key=lambda r: r["flow_m3_per_h"]):
        wall = r.get("robust_wall_time_s")
        out.append(f"| {r['flow_m3_per_h']:.4g} | {r['kind']} | {_s(r.get('measuring_time_s'))} | "
                   f"{_s(r.get('robust_measuring_time_s'))} | {_s(r.get('robust_p5_s'))} | {_s(r.get('nominal_p5_s'))} | "
                   f"{_s(r.get('best_constant_p5_s'))} | {r['robust_status']} | "
                   f"{f'{wall:.0f}' if isinstance(wall, float) else '–'} |")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", action="store_true", help=f"replace the block in {DOC.relative_to(ROOT)}")
    ap.add_argument("--work", type=Path, default=ROOT / "results" / "envelope-doc",
                    help="folder of the studies (their stores make a second run cheap)")
    ap.add_argument("--only", choices=[e[0] for e in ENVELOPES], help="run one envelope only")
    ap.add_argument("--no-run", action="store_true", help="only redraw from docs/data/envelope")
    args = ap.parse_args()
    os.chdir(ROOT)
    FIGURES.mkdir(parents=True, exist_ok=True)
    folders = {}
    for name, path, flow, pressure, steps, robust in ENVELOPES:
        if not args.no_run and args.only in (None, name):
            try:
                folders[name] = run_one(name, path, flow, pressure, steps, robust, args.work)
            except FcoptError as err:       # docs/envelope.md is not rewritten
                raise SystemExit(f"envelope_doc: {name}: {err}") from None
        elif (DATA / name / "envelope.json").is_file():
            folders[name] = DATA / name
    text = block(folders, figures=args.write)
    if not args.write:
        print(text)
        return
    doc = DOC.read_text(encoding="utf-8")
    begin, end = MARKERS
    DOC.write_text(replace_block(doc, begin, end, f"{begin}\n{text}{end}", DOC), encoding="utf-8")
    print(f"wrote {DOC}")


if __name__ == "__main__":
    main()
