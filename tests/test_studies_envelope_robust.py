"""The robust stage of the envelope (studies/envelope_robust.py and its driver in studies/envelope.py):
the robust headline bisected on a stand-in with a known answer, a failed robust stage stored
(not fatal), case keys that keep a robust and a nominal envelope apart; and once the real
stage on a tiny prototype envelope, its p5 recomputed independently from the written profile."""

from __future__ import annotations

import csv
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Mapping

import cloudpickle
import numpy as np
import pytest

from fcopt.errors import InfeasibleError
from fcopt.design.continuation import WarmStart
from fcopt.problem import load_problem, with_values
from fcopt.studies.cases import case_key
from fcopt.studies.engine import StudyEngine
from fcopt.studies.envelope import EnvelopePointTask, make_plan, point_case, run_envelope, write_envelope
from fcopt.studies.envelope_robust import RobustOptions, robust_point
from fcopt.studies.tasks import TaskOutput

ROOT = Path(__file__).resolve().parents[1]
P116 = ROOT / "problems" / "prototype-116.toml"

cloudpickle.register_pickle_by_value(sys.modules[__name__])


@dataclass(frozen=True)
class RobustStandIn:
    """T_const = 5 - 0.02 q, T_opt = 7.5 - 0.02 q, robust p5 = 6.5 - 0.02 q (s, q in m3/h). The
    robust stage fails above ``robust_fails_above`` m3/h (the point itself stays ok)."""

    reference_flow_m3_per_h: float = 0.0
    required_time_s: float = 3.0
    constant_only: bool = False
    robust: Any = None
    robust_stage: bool = True
    warm: Mapping[str, Any] = field(default_factory=dict, compare=False)
    robust_fails_above: float = float("inf")
    name: str = "robust-stand-in"

    def spec(self):
        return {"task": self.name, "constant_only": self.constant_only, "robust_stage": self.robust_stage,
                "robust_fails_above": self.robust_fails_above}

    def __call__(self, problem):
        q = problem.flow.flow_m3_per_h
        figures = {"best_constant_measuring_time_s": 5.0 - 0.02 * q, "kinematic_bound_s": 9.0 - 0.02 * q,
                   "measuring_time_s": float("nan") if self.constant_only else 7.5 - 0.02 * q}
        if self.robust_stage and not self.constant_only:
            if q > self.robust_fails_above:
                figures.update(robust_status="failed", robust_message="InfeasibleError: stand-in: no common window")
            else:
                figures.update(robust_status="ok", robust_p5_s=6.5 - 0.02 * q, robust_measuring_time_s=7.9 - 0.02 * q)
        return TaskOutput(figures, None if self.constant_only else {"warm_scalars": np.array([q, 1.0])})


@pytest.fixture(scope="module")
def problem():
    return load_problem(P116)



def _rows(path):
    with open(path, encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def test_the_robust_headline_is_bisected_on_the_p5(tmp_path, problem, cluster):
    """Grid 50..250 m3/h in steps of 50, T_req 3 s: the robust p5 meets it up to (6.5 - 3) / 0.02
    = 175 m3/h; 3 bisection steps leave a bracket 50 / 8 wide around it. The optimal headline's
    bisection runs without the robust stage, the robust one with it."""
    plan = make_plan(problem, "50:250:5", required_time_s=3.0, bisection_steps=3)
    with StudyEngine(tmp_path / "study.sqlite", scheduler=cluster.scheduler_address) as engine:
        res = run_envelope(problem, plan, engine, task=RobustStandIn(robust=RobustOptions()), parallel=1)
    h = next(h for h in res.headlines if h.kind == "robust")
    lo, hi = h.bracket_m3_per_h
    assert lo <= 175.0 < hi and hi - lo == pytest.approx(50.0 / 8, rel=1e-12)
    assert h.max_flow_m3_per_h == lo and h.limit.startswith("spread of the rig")
    kinds = {pt.kind for pt in res.points}
    assert {"bisection-robust", "bisection-optimal", "bisection-constant"} <= kinds
    for pt in res.points:
        has_stage = "robust_status" in pt.case.figures
        assert has_stage == (pt.kind in ("grid", "bisection-robust")), pt.kind
    summary = res.summary()
    assert summary["headline"][0]["max_flow_robust_m3_per_h"] == lo
    assert summary["robust"] == RobustOptions().to_dict()


def test_a_failed_robust_stage_is_stored_and_ends_the_robust_range(tmp_path, problem, cluster):
    """The robust stage fails above 160 m3/h: those points stay ok (their nominal figures count
    for the optimal headline), the robust bracket closes on 160 from below."""
    plan = make_plan(problem, "50:250:5", required_time_s=3.0, bisection_steps=3)
    task = RobustStandIn(robust=RobustOptions(), robust_fails_above=160.0)
    with StudyEngine(tmp_path / "study.sqlite", scheduler=cluster.scheduler_address) as engine:
        res = run_envelope(problem, plan, engine, task=task, parallel=2)
    grid = {pt.flow_m3_per_h: pt for pt in res.points if pt.kind == "grid"}
    assert all(pt.case.status == "ok" for pt in grid.values())
    assert [q for q, pt in grid.items() if pt.case.figure("robust_status") == "failed"] == [200.0, 250.0]
    rob = next(h for h in res.headlines if h.kind == "robust")
    lo, hi = rob.bracket_m3_per_h
    assert lo <= 160.0 < hi and rob.limit.startswith("robust profile failed")
    opt = next(h for h in res.headlines if h.kind == "optimal")
    assert opt.bracket_m3_per_h[0] <= 225.0 < opt.bracket_m3_per_h[1]     # (7.5 - 3) / 0.02
    write_envelope(res, tmp_path)
    rows = _rows(tmp_path / "envelope.csv")
    failed = [r for r in rows if r["robust_status"] == "failed"]
    assert failed and all(r["status"] == "ok" and r["robust_message"].startswith("InfeasibleError") for r in failed)
    index = _rows(tmp_path / "profiles" / "index.csv")
    assert all(r["robust_profile"] == "" for r in index)     # the stand-in writes no profile


def test_a_failing_robust_stage_returns_its_status(problem):
    """The real stage: at 10 u the screened rigs leave the motor law's valid range; the stage
    reports it as its status and message instead of raising."""
    prob = with_values(problem, {"flow.flow_m3_per_h": 170.0}, origin="test")
    u = 1.936
    point = SimpleNamespace(status="ok", warm=WarmStart(170.0, (0.0, 10.0), (u, u), u),
                            profile_position=SimpleNamespace(knots=(0.45, 0.55)),
                            best_constant=SimpleNamespace(voltage_v=u))
    figures, series = robust_point(prob, point, RobustOptions(2, 4, 0, 10.0), {}, 2.5)
    assert figures["robust_status"] == "failed" and figures["robust_message"] and not series
    assert figures["robust_p5_s"] is None and figures["meets_required_robust"] is False
    skipped, _ = robust_point(prob, SimpleNamespace(status="infeasible", warm=None, profile_position=None),
                              RobustOptions(), {}, 2.5)
    assert skipped["robust_status"] == "skipped"


def test_a_point_whose_start_up_reopens_the_valve_goes_to_the_robust_problem(problem, monkeypatch):
    """The multi-scenario problem has the reopening phases: a point whose optimum's start-up
    reopens the valve is no longer skipped; the robust problem's own outcome is the stage's
    (here a stand-in that refuses, so the test needs no solve)."""
    import fcopt.design.robust as robust

    def refuse(*args, **kwargs):
        raise InfeasibleError("x: no starting schedule keeps a common valid window (valve reopenings [2, 3])")

    monkeypatch.setattr(robust, "choose_scenarios", lambda *a, **k: SimpleNamespace(scenarios=()))
    monkeypatch.setattr(robust, "robust_optimum", refuse)
    u = 1.936
    reopening = SimpleNamespace(status="ok", warm=WarmStart(170.0, (0.0, 10.0), (u, u), u, reopenings=2),
                                profile_position=SimpleNamespace(knots=(0.45, 0.55)),
                                best_constant=SimpleNamespace(voltage_v=u))
    out, series = robust_point(problem, reopening, RobustOptions(), {}, 2.5)
    assert out["robust_status"] == "failed" and "[2, 3]" in out["robust_message"] and not series


def test_the_robust_options_enter_the_case_key(problem):
    plan = make_plan(problem, "170,200", required_time_s=2.5)
    case_problem = point_case(plan, "air", 101325.0, 170.0).resolve(problem)
    base = EnvelopePointTask(reference_flow_m3_per_h=170.0, required_time_s=2.5)
    robust = EnvelopePointTask(reference_flow_m3_per_h=170.0, required_time_s=2.5, robust=RobustOptions())
    more_draws = EnvelopePointTask(reference_flow_m3_per_h=170.0, required_time_s=2.5,
                                   robust=RobustOptions(n_draws=31))
    keys = {case_key(case_problem, t.spec()) for t in (base, robust, more_draws)}
    assert len(keys) == 3
    assert "robust" not in base.spec()
    assert RobustOptions.for_problem(problem).spread == problem.robust.scenario_spread


def test_a_tiny_robust_envelope_of_the_prototype(tmp_path, problem):
    """Two flows, K = 1 (the robust problem is then the nominal one), 6 draws. At 170 m3/h the
    robust profile's nominal T agrees with the chain's optimum within the 1 % both are verified
    to; its p5 over the draws is at most its nominal T (the draws spread the rig around a
    profile optimised for the nominal one) and is recomputed from the written profile file on
    freshly built rigs (same grid and integrator: within 1e-6 s). 260 m3/h is infeasible by
    kinematics: its robust stage is skipped."""
    from fcopt.design.runs import RigSimulations
    from fcopt.simulate import read_voltage_profile
    from fcopt.studies.montecarlo import draw_rigs

    rob = RobustOptions(n_scenarios=1, n_draws=6, seed=3, spread=1.0)
    plan = make_plan(problem, "170,260", required_time_s=2.5, bisection_steps=0)
    task = EnvelopePointTask(reference_flow_m3_per_h=170.0, required_time_s=2.5, robust=rob)
    with StudyEngine(tmp_path / "study.sqlite", workers=1) as engine:
        res = run_envelope(problem, plan, engine, task=task, parallel=1)
    by = {pt.flow_m3_per_h: pt for pt in res.points}
    ok, corner = by[170.0].case, by[260.0].case
    assert ok.status == "ok" and ok.figure("robust_status") == "ok", ok.figures
    assert ok.figure("robust_scenarios") == "nominal"
    t_rob, p5 = ok.figure("robust_measuring_time_s"), ok.figure("robust_p5_s")
    assert t_rob == pytest.approx(ok.figure("measuring_time_s"), rel=0.01)
    assert 0.0 <= p5 <= t_rob
    assert ok.figure("nominal_p5_s") >= 0.0 and ok.figure("best_constant_p5_s") >= 0.0
    assert corner.status == "infeasible" and corner.figure("robust_status") == "skipped"
    write_envelope(res, tmp_path)
    index = {float(r["flow_m3_per_h"]): r for r in _rows(tmp_path / "profiles" / "index.csv")}
    assert index[170.0]["robust_profile"] == "profiles/170-1.01325-robust.csv" and index[260.0]["robust_profile"] == ""
    path = tmp_path / index[170.0]["robust_profile"]
    assert "robust control voltage by piston position" in path.read_text()
    profile = read_voltage_profile(path)
    point_problem = point_case(plan, "air", 101325.0, 170.0).resolve(problem)
    times = [RigSimulations(c.resolve(point_problem)).measuring_time(profile)
             for c in draw_rigs(point_problem, rob.n_draws, rob.seed).cases]
    assert float(np.percentile(times, 5)) == pytest.approx(p5, abs=1e-6)
    summary = json.loads((tmp_path / "envelope.json").read_text())
    assert "max_flow_robust_m3_per_h" in summary["headline"][0]
    assert summary["provenance"]["solver"]["robust"] == rob.to_dict()
