"""The envelope driver: headline bisection on a stand-in with a known answer, the chain hand-over
of warm starts, an infeasible corner stored (not fatal), a killed envelope resumed without
recomputing a finished point, the files; and once the real task on a small prototype envelope."""

from __future__ import annotations

import csv
import json
import os
import signal
import sqlite3
import subprocess
import sys
import textwrap
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import cloudpickle
import numpy as np
import pytest

from fcopt.errors import InfeasibleError, OptionError, SolverError
from fcopt.problem import load_problem
from fcopt.studies.engine import StudyEngine
from fcopt.studies.envelope import (EnvelopePointTask, make_plan, point_id, problem_point_id, run_envelope,
                                    write_envelope)
from fcopt.studies.tasks import TaskOutput

ROOT = Path(__file__).resolve().parents[1]
P116 = ROOT / "problems" / "prototype-116.toml"

cloudpickle.register_pickle_by_value(sys.modules[__name__])


@dataclass(frozen=True)
class LinearStandIn:
    """Measuring times falling linearly with the flow: T_opt = 8 - 0.02 q, T_const = 5 - 0.02 q
    (s, q in m3/h), shifted by +0.1 s per bar of inlet pressure. Infeasible above ``infeasible_above``
    m3/h at the lowest pressure (a corner); its optimisation fails at ``fails_at`` and, at the
    flows of ``fails_from_below``, unless it starts from a neighbour at a higher flow. Its
    series carry the flow as a warm start, its figures the flow it was warm-started from."""

    reference_flow_m3_per_h: float = 0.0
    required_time_s: float = 3.0
    constant_only: bool = False
    warm: Mapping[str, Any] = field(default_factory=dict, compare=False)
    infeasible_above: float = float("inf")
    fails_at: float | None = None
    fails_from_below: tuple[float, ...] = ()
    second_start: bool = False
    name: str = "linear-stand-in"

    def spec(self):
        return {"task": self.name, "constant_only": self.constant_only, "infeasible_above": self.infeasible_above,
                "fails_at": self.fails_at, "fails_from_below": list(self.fails_from_below),
                "second_start": self.second_start}

    def __call__(self, problem):
        q = problem.flow.flow_m3_per_h
        bar = problem.gas.inlet_pressure_pa / 1e5
        if q > self.infeasible_above and bar < 2:
            raise InfeasibleError(f"stand-in: infeasible at {q:g} m3/h, {bar:g} bar")
        if q == self.fails_at and not self.constant_only:
            raise SolverError(f"stand-in: the optimiser failed at {q:g} m3/h")
        warm = self.warm.get(problem_point_id(problem))
        if q in self.fails_from_below and not self.constant_only and not (warm and warm["warm_scalars"][0] > q):
            raise SolverError(f"stand-in: the optimiser failed at {q:g} m3/h from below")
        figures = {"best_constant_measuring_time_s": 5.0 - 0.02 * q + 0.1 * bar,
                   "kinematic_bound_s": 9.0 - 0.02 * q,
                   "measuring_time_s": float("nan") if self.constant_only else 8.0 - 0.02 * q + 0.1 * bar,
                   "warm_from": float(warm["warm_scalars"][0]) if warm else -1.0}
        series = None if self.constant_only else {"warm_scalars": np.array([q, 1.0])}
        return TaskOutput(figures, series)


def _rows(path):
    with open(path, encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def analytic_flow(t0: float, t_req: float, bar: float) -> float:
    return (t0 + 0.1 * bar - t_req) / 0.02


@pytest.fixture(scope="module")
def problem():
    return load_problem(P116)



def _engine(path, cluster):
    return StudyEngine(path, scheduler=cluster.scheduler_address)


def test_bisection_brackets_the_analytic_headline_flow(tmp_path, problem, cluster):
    """Grid 50..250 m3/h in steps of 50; T_req 3 s. Analytic limits at 1.01325 bar: constant
    (5 + 0.101 - 3) / 0.02 = 105.07 m3/h, optimal (8 + 0.101 - 3) / 0.02 = 255.07 m3/h (above
    the grid: not reached). At 10 bar: 150 and 300. After 4 steps the bracket is 50 / 16 wide."""
    plan = make_plan(problem, "50:250:5", pressure_bar="1.01325,10", required_time_s=3.0, bisection_steps=4)
    with _engine(tmp_path / "study.sqlite", cluster) as engine:
        res = run_envelope(problem, plan, engine, task=LinearStandIn(), parallel=1)
    heads = {(round(h.pressure_pa / 1e5, 5), h.kind): h for h in res.headlines}
    for bar, t0, kind in ((1.01325, 5.0, "constant"), (10.0, 5.0, "constant")):
        h = heads[(bar, kind)]
        q = analytic_flow(t0, 3.0, bar)
        lo, hi = h.bracket_m3_per_h
        assert lo <= q < hi, (bar, kind, lo, q, hi)
        assert hi - lo == pytest.approx(50.0 / 2 ** 4, rel=1e-12)
        assert h.max_flow_m3_per_h == lo
    for bar in (1.01325, 10.0):
        h = heads[(bar, "optimal")]
        assert h.bracket_m3_per_h == (250.0, None) and h.max_flow_m3_per_h == 250.0
        assert h.limit.startswith("not reached")
    # every grid point after the first was warm-started from its lower neighbour
    for pt in res.points:
        if pt.kind == "grid":
            expected = -1.0 if pt.flow_m3_per_h == 50.0 else pt.flow_m3_per_h - 50.0
            assert pt.case.figure("warm_from") == expected
    # the bisection of the constant voltage ran constant-only cases
    assert all(np.isnan(pt.case.figure("measuring_time_s")) for pt in res.points if pt.kind == "bisection-constant")


def test_a_lowest_flow_that_misses_t_req_has_no_headline(tmp_path, problem, cluster):
    plan = make_plan(problem, "200:250:2", required_time_s=3.5, bisection_steps=2)
    with _engine(tmp_path / "study.sqlite", cluster) as engine:
        res = run_envelope(problem, plan, engine, task=LinearStandIn(), parallel=2)
    const = next(h for h in res.headlines if h.kind == "constant")
    assert const.max_flow_m3_per_h is None and const.bracket_m3_per_h == (None, 200.0)
    assert sum(pt.kind.startswith("bisection") for pt in res.points) == 2     # only the optimal one bisects


def test_an_infeasible_corner_is_stored_and_the_envelope_goes_on(tmp_path, problem, cluster):
    plan = make_plan(problem, "50:250:5", pressure_bar="1.01325,10", required_time_s=3.0, bisection_steps=3)
    task = LinearStandIn(infeasible_above=180.0)
    with _engine(tmp_path / "study.sqlite", cluster) as engine:
        res = run_envelope(problem, plan, engine, task=task, parallel=2)
    status = {(pt.pressure_pa, pt.flow_m3_per_h): pt.case.status for pt in res.points if pt.kind == "grid"}
    assert status[(101325.0, 200.0)] == status[(101325.0, 250.0)] == "infeasible"
    assert all(s == "ok" for (p, q), s in status.items() if not (p == 101325.0 and q > 180.0))
    low = next(h for h in res.headlines if h.kind == "optimal" and h.pressure_pa == 101325.0)
    lo, hi = low.bracket_m3_per_h
    assert lo <= 180.0 < hi and low.limit.startswith("infeasible")
    write_envelope(res, tmp_path)
    rows = _rows(tmp_path / "envelope.csv")
    corner = [r for r in rows if r["status"] == "infeasible"]
    assert corner and all(r["diagnosis"].startswith("stand-in: infeasible") for r in corner)
    assert all(float(r["measuring_time_s"]) == 0.0 for r in corner)
    summary = json.loads((tmp_path / "envelope.json").read_text())
    assert summary["statuses"]["infeasible"] == len(corner)
    h = next(e for e in summary["headline"] if e["pressure_pa"] == 101325.0)
    assert h["max_flow_optimal_m3_per_h"] == lo and h["max_flow_constant_m3_per_h"] is not None
    assert summary["provenance"]["fcopt_version"]


def test_a_failed_point_below_the_headline_is_a_hole_in_it(tmp_path, problem, cluster):
    # every flow would give >= 3 s optimised, but the optimisation fails at 100 m3/h: the headline
    # (the highest flow that gives T_req) stays 250 and must name the hole below it
    plan = make_plan(problem, "50:250:5", required_time_s=3.0, bisection_steps=0)
    with _engine(tmp_path / "study.sqlite", cluster) as engine:
        res = run_envelope(problem, plan, engine, task=LinearStandIn(fails_at=100.0), parallel=1)
    opt = next(h for h in res.headlines if h.kind == "optimal")
    assert opt.max_flow_m3_per_h == 250.0 and opt.gaps_m3_per_h == (100.0,)
    assert opt.limit == ("not reached: the top of the grid, 250 m3/h, gives >= 3 s; "
                         "below it 100 m3/h (failed) did not give >= 3 s")
    const = next(h for h in res.headlines if h.kind == "constant")
    # the stand-in's failed case carries no figures at all: for the constant voltage that is the
    # point just above the usable range, not a hole below it
    assert const.bracket_m3_per_h == (50.0, 100.0) and const.gaps_m3_per_h == ()
    # it was tried once more from its neighbour above, and failed there too
    assert [(s.flow_m3_per_h, s.first_status, s.from_flow_m3_per_h, s.status) for s in res.second_starts] == [
        (100.0, "failed", 150.0, "failed")]
    write_envelope(res, tmp_path)
    entry = json.loads((tmp_path / "envelope.json").read_text())["headline"][0]
    assert entry["optimal_gaps_m3_per_h"] == [100.0] and entry["constant_gaps_m3_per_h"] == []


def test_a_point_that_fails_from_below_is_solved_from_above_and_the_chain_refills(tmp_path, problem, cluster):
    # the optimisation fails at 100 and 150 m3/h unless started from a higher flow: 100 fails from
    # 50, 150 (whose neighbour below failed) fails cold. The second starts: 150 from 200, then 100
    # from the now solved 150; both hold their values and the headline has no hole
    plan = make_plan(problem, "50:250:5", required_time_s=3.0, bisection_steps=0)
    with _engine(tmp_path / "study.sqlite", cluster) as engine:
        res = run_envelope(problem, plan, engine, task=LinearStandIn(fails_from_below=(100.0, 150.0)), parallel=1)
    assert [(s.flow_m3_per_h, s.first_status, s.from_flow_m3_per_h, s.status) for s in res.second_starts] == [
        (150.0, "failed", 200.0, "ok"), (100.0, "failed", 150.0, "ok")]
    grid = {pt.flow_m3_per_h: pt for pt in res.points if pt.kind == "grid"}
    assert len(grid) == 5 and all(pt.case.status == "ok" for pt in grid.values())
    assert grid[100.0].case.figure("warm_from") == 150.0 and grid[150.0].case.figure("warm_from") == 200.0
    assert grid[100.0].measuring_time_s == pytest.approx(8.0 - 2.0 + 0.101325, rel=1e-12)
    opt = next(h for h in res.headlines if h.kind == "optimal")
    assert opt.gaps_m3_per_h == () and opt.limit.startswith("not reached: every flow")
    write_envelope(res, tmp_path)
    summary = json.loads((tmp_path / "envelope.json").read_text())
    assert [s["status"] for s in summary["second_starts"]] == ["ok", "ok"] and summary["failures"] == []
    rows = [r for r in _rows(tmp_path / "envelope.csv") if r["kind"] == "grid"]
    assert len(rows) == 5 and {r["status"] for r in rows} == {"ok"}


def test_the_command_lists_second_starts_and_holes_on_the_terminal(tmp_path, problem, cluster, monkeypatch):
    """`fcopt envelope` end to end on the stand-in (patched in for the real point task): the
    terminal names each second start (flow, pressure, first status, the neighbour it started
    from, the outcome) and a hole in the headline."""
    from typer.testing import CliRunner

    import fcopt.studies.envelope as envelope_module
    from fcopt.cli import app

    monkeypatch.setattr(envelope_module, "EnvelopePointTask",
                        lambda **kw: LinearStandIn(fails_from_below=(150.0,), fails_at=100.0))
    out = tmp_path / "env"
    res = CliRunner().invoke(app, ["envelope", str(P116), "--flow", "50:250:5", "--required-time-s", "3",
                                   "--bisection-steps", "0", "--scheduler", cluster.scheduler_address,
                                   "--out", str(out)])
    assert res.exit_code == 0, res.output
    text = " ".join(res.stdout.replace("│", " ").split())      # rich wraps the cells
    assert ("second starts 150 m3/h, 1.013 bar: failed, from 200 m3/h ok; "
            "100 m3/h, 1.013 bar: failed, from 150 m3/h failed") in text, text
    assert "250 m3/h (not at 100 m3/h)" in text
    # the failed case stored no figures: its message, not "holds nan s"
    assert "max flow (constant), air, 1.013 bar 50 m3/h; failed at 100 m3/h: stand-in: the optimiser failed" in text
    assert json.loads(next(out.rglob("envelope.json")).read_text())["second_starts"][0]["flow_m3_per_h"] == 150.0


def test_bad_axes_are_one_line_errors(problem):
    with pytest.raises(OptionError, match="--flow 1:2"):
        make_plan(problem, "1:2", required_time_s=3.0)
    with pytest.raises(OptionError, match="--required-time-s"):
        make_plan(problem, "100:120:3", required_time_s=0.0)
    with pytest.raises(OptionError, match="--pressure"):
        make_plan(problem, "100:120:3", pressure_bar="-1,2", required_time_s=3.0)


# ---- kill -9 of an envelope, then resume -------------------------------------------------------

SCRIPT = textwrap.dedent('''
    import os, sys, time
    from dataclasses import dataclass, field
    from typing import Any, Mapping
    import numpy as np
    from fcopt.problem import load_problem
    from fcopt.studies.engine import StudyEngine
    from fcopt.studies.envelope import make_plan, problem_point_id, run_envelope
    from fcopt.studies.tasks import TaskOutput

    @dataclass(frozen=True)
    class Slow:
        log: str
        reference_flow_m3_per_h: float = 0.0
        required_time_s: float = 3.0
        constant_only: bool = False
        warm: Mapping[str, Any] = field(default_factory=dict, compare=False)
        name: str = "slow-stand-in"

        def spec(self):
            return {"task": self.name, "constant_only": self.constant_only}

        def __call__(self, problem):
            time.sleep(0.4)
            q = problem.flow.flow_m3_per_h
            with open(self.log, "a") as fh:
                fh.write(f"{self.constant_only} {q!r}\\n")
            return TaskOutput({"best_constant_measuring_time_s": 5.0 - 0.02 * q, "kinematic_bound_s": 9.0,
                               "measuring_time_s": 8.0 - 0.02 * q}, {"warm_scalars": np.array([q, 1.0])})

    if __name__ == "__main__":      # the cluster's worker processes import this file too
        problem = load_problem(sys.argv[1])
        plan = make_plan(problem, "50:250:9", required_time_s=3.0, bisection_steps=3)
        with StudyEngine(sys.argv[2], workers=1) as engine:
            res = run_envelope(problem, plan, engine, task=Slow(sys.argv[3]), parallel=1)
        print("HEAD", " ".join(f"{h.kind}={h.max_flow_m3_per_h!r}" for h in res.headlines),
              "computed", res.n_computed, "reused", res.n_reused)
''')


def _stored(store: Path) -> dict:
    with sqlite3.connect(store, timeout=30) as db:
        return {k: (f, r) for k, f, r in db.execute("SELECT case_key, finished_utc, run_id FROM cases")}


def test_a_killed_envelope_resumes_without_recomputing_finished_points(tmp_path):
    import psutil

    script = tmp_path / "envelope_run.py"
    script.write_text(SCRIPT, encoding="utf-8")
    store, log = tmp_path / "study.sqlite", tmp_path / "log.txt"
    cmd = [sys.executable, str(script), str(P116), str(store), str(log)]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    children: list = []
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            try:
                if store.exists() and len(_stored(store)) >= 3:
                    break
            except sqlite3.OperationalError:
                pass
            time.sleep(0.02)
        assert proc.poll() is None, proc.stderr.read().decode()
        children = psutil.Process(proc.pid).children(recursive=True)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.stdout.close()
        proc.stderr.close()
    _, alive = psutil.wait_procs(children, timeout=30)
    for p in alive:                                   # pragma: no cover - only if they hang
        p.kill()
    before = _stored(store)
    assert 3 <= len(before) < 9
    n_logged = len(log.read_text().splitlines())
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    after = _stored(store)
    assert all(after[k] == v for k, v in before.items())     # not one stored point written again
    lines = log.read_text().splitlines()
    # the resumed run computed exactly the points that were not stored (at most one was in flight)
    assert len(lines) - n_logged == len(after) - len(before)
    # analytic: constant (5 - 3) / 0.02 = 100, bracket 25 / 8 wide below it; optimal 250 (the top)
    head = next(line for line in res.stdout.splitlines() if line.startswith("HEAD"))
    assert "optimal=250.0" in head
    q_const = float(head.split("constant=")[1].split()[0])
    assert 100.0 - 25.0 / 8 <= q_const <= 100.0


# ---- the real task, small ------------------------------------------------------------------------

def test_a_small_prototype_envelope_with_its_infeasible_corner(tmp_path, problem):
    """Two flows of the prototype: 170 m3/h is optimised and verified; at 260 m3/h the motor cannot
    drive the piston to the gas velocity (the corner is infeasible, by kinematics, stored); one
    bisection step at 215 m3/h. The optimised headline is 170 m3/h, named by its limit."""
    plan = make_plan(problem, "170,260", required_time_s=2.5, bisection_steps=1)
    task = EnvelopePointTask(reference_flow_m3_per_h=170.0, required_time_s=2.5)
    with StudyEngine(tmp_path / "study.sqlite", workers=1) as engine:
        res = run_envelope(problem, plan, engine, task=task, parallel=1)
    by = {(pt.flow_m3_per_h, pt.kind): pt for pt in res.points}
    ok = by[(170.0, "grid")]
    assert ok.case.status == "ok" and ok.case.figure("verified") is True
    t, t_const, bound = ok.measuring_time_s, ok.constant_time_s, ok.case.figure("kinematic_bound_s")
    assert t_const < t <= bound          # better than constant, within the kinematic bound
    corner = by[(260.0, "grid")]
    assert corner.case.status == "infeasible" and "physical (motor velocity)" in corner.case.message
    opt = next(h for h in res.headlines if h.kind == "optimal")
    mid = by[(215.0, "bisection-optimal")]
    assert opt.bracket_m3_per_h == ((215.0, 260.0) if mid.measuring_time_s >= 2.5 else (170.0, 215.0))
    write_envelope(res, tmp_path)
    index = _rows(tmp_path / "profiles" / "index.csv")
    files = [r["profile"] for r in index if r["profile"]]
    assert "profiles/170-1.01325.csv" in files
    text = (tmp_path / "profiles" / "170-1.01325.csv").read_text()
    assert text.startswith("# fcopt") and "\ns_m,u_v\n" in text
    assert point_id("air", 101325.0, 170.0) in {problem_point_id(pt.case.case.resolve(problem)) for pt in res.points}


@pytest.mark.parametrize("args, message", [
    (["--flow", "100:120", "--required-time-s", "3"], "error: --flow 100:120: expected START:STOP:N"),
    (["--flow", "100:120:3", "--required-time-s", "3", "--robust", "--spread", "0"], "error: --spread 0: expected "
                                                                                     "a value > 0"),
    (["--flow", "100:120:3", "--required-time-s", "3", "--pressure", "0"], "error: --pressure 0: expected positive"),
    (["--flow", "100:120:3", "--required-time-s", "3", "--medium", "helium"], "error: "),
])
def test_the_command_refuses_bad_input_before_any_work(tmp_path, args, message):
    from typer.testing import CliRunner

    from fcopt.cli import app

    out = tmp_path / "env"
    res = CliRunner().invoke(app, ["envelope", str(P116), *args, "--out", str(out)])
    assert res.exit_code == 2, res.output
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith(message), lines
    assert not out.exists()


def test_required_time_defaults_to_the_problems(problem):
    """Without --required-time-s the plan takes [robust] required_measuring_time_s (one T_req for
    fcopt optimize --robust and fcopt envelope); a problem whose value is 0 gets an error naming the key."""
    from fcopt.problem import with_values

    plan = make_plan(problem, "100:120:3")
    assert plan.required_time_s == problem.robust.required_measuring_time_s > 0
    assert make_plan(problem, "100:120:3", required_time_s=3.0).required_time_s == 3.0
    zero = with_values(problem, {"robust.required_measuring_time_s": 0.0}, origin="test")
    with pytest.raises(OptionError, match=r"\[robust\] required_measuring_time_s is 0 s: give --required-time-s"):
        make_plan(zero, "100:120:3")
