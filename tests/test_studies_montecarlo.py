"""Monte Carlo over the rig (studies/montecarlo.py) and `fcopt optimize --robust` (studies/robust.py)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from fcopt.cli import app
from fcopt.design.runs import RigSimulations
from fcopt.problem import load_problem
from fcopt.simulate import ConstantVoltage
from fcopt.simulate.feedback import FeedbackGains, simulate_feedback
from fcopt.studies.engine import StudyEngine
from fcopt.studies.montecarlo import draw_rigs, feedback_task, monte_carlo

ROOT = Path(__file__).resolve().parents[1]
P116 = ROOT / "problems" / "prototype-116.toml"
#: A small rig: 2 cells per volume and in the pipe (the optimisation's grid; a run takes ~0.05 s).
SMALL = ("grid.cells_per_volume=2", "grid.cells_pipe=2")


@pytest.fixture(scope="module")
def small():
    return load_problem(P116, overrides=SMALL)


def test_draws_are_reproducible_from_the_seed(small):
    a, b, c = draw_rigs(small, 50, 7), draw_rigs(small, 50, 7), draw_rigs(small, 50, 8)
    np.testing.assert_array_equal(a.values, b.values)
    assert [x.overrides for x in a.cases] == [x.overrides for x in b.cases]
    assert not np.allclose(a.values, c.values)


def test_draws_follow_the_uncertainty(small):
    """4000 draws: each key's mean within 5 standard errors of its value, its standard deviation
    within 10 % of its standard uncertainty (a 6-sigma band for 4000 draws is ~7 %), and the
    correlated leakage pair at its coefficient -0.8 within 0.05 (standard error ~0.006). Only
    the keys with 30 % uncertainty reach their range's end (0, at 3.3 u: expected 1.7 draws)."""
    d = draw_rigs(small, 4000, 3)
    u = d.inputs.standard
    assert set(d.clipped) <= {"leakage.b_m3_per_s", "upstream.filter_zeta"}
    assert all(n <= 8 for n in d.clipped.values())
    np.testing.assert_array_less(np.abs(d.values.mean(axis=0) - d.inputs.nominal), 5 * u / np.sqrt(4000))
    np.testing.assert_allclose(d.values.std(axis=0, ddof=1), u, rtol=0.1)
    i, j = d.inputs.keys.index("leakage.a_m3_per_s_sqrt_pa"), d.inputs.keys.index("leakage.b_m3_per_s")
    assert np.corrcoef(d.values[:, i], d.values[:, j])[0, 1] == pytest.approx(-0.8, abs=0.05)


def test_engine_runs_every_schedule_on_every_draw(small, tmp_path):
    """Through the engine the measuring times equal direct simulations of the same rigs."""
    draws = draw_rigs(small, 3, 0)
    u = ConstantVoltage(1.936)
    gains = FeedbackGains(2.5e-3, 5e-3)
    tasks = {"constant": ("constant", u), "loop": ("loop", feedback_task(u, gains, 0.3, 0))}
    with StudyEngine(tmp_path / "study.sqlite", workers=1) as engine:
        mc = monte_carlo(small, engine, tasks, draws)
    for k, case in enumerate(draws.cases):
        rig = case.resolve(small)
        direct = RigSimulations(rig).run(u)
        assert mc.get("constant").measuring_time_s[k] == direct.measuring_time_s
        assert mc.get("constant").limited_by[k] == direct.window.window_limited_by
        assert mc.get("loop").measuring_time_s[k] == simulate_feedback(rig, u, gains, start_position_m=0.3,
                                                                         seed=0).measuring_time_s
    d = mc.get("constant")
    t = d.measuring_time_s
    assert d.p5 == pytest.approx(np.percentile(t, 5)) and d.share_required == np.mean(t >= d.required_s)
    assert set(mc.table()) >= {"draw", "T_constant_s", "T_loop_s", "limited_by_constant", "limited_by_loop",
                               *draws.inputs.keys}
    assert sum(d.short_limited_by.values()) == int(np.sum(t < d.required_s))


def test_short_windows_are_counted_by_what_limits_them():
    """Only the draws below the required time count, the commonest condition first."""
    from fcopt.studies.montecarlo import Distribution

    d = Distribution("x", "x", np.array([0.1, 3.0, 0.5, 1.9, 0.0, 2.0]), 1, 2.0,
                     ("leak budget", "leak budget", "dp above band", "leak budget", "run failed", "dp above band"))
    assert d.short_limited_by == {"leak budget": 2, "dp above band": 1, "run failed": 1}
    assert list(d.short_limited_by)[0] == "leak budget"
    assert d.to_dict()["short_windows_limited_by"] == d.short_limited_by
    assert Distribution("y", "y", np.array([0.0]), 0, 2.0).short_limited_by == {}


def test_targets_decide_on_both_figures():
    from fcopt.studies.robust import Targets

    def t(p5, nominal):
        return Targets("position", p5, 2.0, p5 / 2.0, nominal, 4.0, nominal / 4.0, 1.6, 0.85)

    assert t(3.3, 3.5).met
    assert not t(3.1, 3.5).met          # p5 only 1.55 x the best constant's
    assert not t(3.3, 3.3).met          # nominal T only 82.5 % of the optimum's
    assert t(3.3, 3.5).to_dict()["met"] is True


@pytest.mark.slow
def test_robust_command_reports_a_missed_target(tmp_path):
    """One scenario and three draws on the small rig, with a target no profile can reach: the
    result is written and says so, and the command exits with 4 (about a minute: the nominal
    and the robust solve, the loop's tuning and the Monte Carlo through a local cluster)."""
    out = tmp_path / "run"
    res = CliRunner().invoke(app, ["optimize", str(P116), "--robust", "--scenarios", "1", "--draws", "3",
                                   "--frontier", "none", "--workers", "1", "--quiet", "--out", str(out),
                                   "--ramp-draws", "2", "--loop-draws", "2",
                                   *[a for kv in SMALL for a in ("--set", kv)],
                                   "--set", "robust.target_p5_gain=100"])
    assert res.exit_code == 4, res.output
    assert "misses its targets" in res.output
    summary = json.loads((out / "robust.json").read_text(encoding="utf-8"))
    assert summary["status"] == "targets missed" and summary["verified"] is True
    assert summary["targets"][0]["replay"] == "position" and summary["targets"][0]["met"] is False
    assert summary["montecarlo"]["n_draws"] == 3 and summary["provenance"]["fcopt_version"]
    assert {"profile_robust_time.csv", "profile_robust_position.csv", "montecarlo.csv", "montecarlo.sqlite",
            "montecarlo_ecdf.png", "summary.json", "profile_ramp_position.csv",
            "profiles_position.png"} <= {p.name for p in out.iterdir()}
    loop = summary["feedback"]
    assert loop["n_training_rigs"] == 2 and loop["feedforward"] == "nominal optimum by position"
    assert all(len(row["measuring_time_s"]) == 3 for row in loop["table"])     # the nominal rig and 2 drawn
    ramp = summary["ramp"]
    assert ramp["n_training_rigs"] == 2 and ramp["targets"]["replay"] == "ramp position"
    assert "ramp_position" in {d["label"] for d in summary["montecarlo"]["distributions"]}
    rows = [line for line in (out / "montecarlo.csv").read_text(encoding="utf-8").splitlines()
            if not line.startswith("#")]
    assert len(rows) == 1 + 3
    assert "limited_by_robust_position" in rows[0].split(",")
    for d in summary["montecarlo"]["distributions"]:
        assert sum(d["short_windows_limited_by"].values()) == round(d["n"] * (1 - d["share_at_least_required"]))


def test_the_ramp_is_designed_on_training_rigs_through_the_engine(small, tmp_path):
    """The ramp's training times (through the engine, seed given) are those of direct simulations
    of its profile on the same drawn rigs, and the nominal rig's time is the verified one."""
    from types import SimpleNamespace

    from fcopt.simulate import VoltageProfile
    from fcopt.studies.robust import _ramp

    reference = VoltageProfile(by="position", knots=(0.1, 3.6), voltages_v=(1.936, 1.936))
    sim = RigSimulations(small).run(reference)
    assert sim.window.duration_s > 0
    nominal = SimpleNamespace(profile_position=reference, simulation=sim, measuring_time_s=sim.measuring_time_s)
    with StudyEngine(tmp_path / "study.sqlite", workers=1) as engine:
        design, report = _ramp(small, engine, nominal, 3, 5, 6, "", lambda stage, info: None)
    assert design.evaluations <= 6 + 1 + 6 and design.training_measuring_time_s.size == 3   # budget, reference, last step
    train = draw_rigs(small, 3, 5)
    direct = [RigSimulations(c.resolve(small)).run(design.profile_position).measuring_time_s for c in train.cases]
    np.testing.assert_array_equal(design.training_measuring_time_s, direct)
    assert design.nominal_measuring_time_s == RigSimulations(small).run(design.profile_position).measuring_time_s
    assert report.measuring_time_s == design.nominal_measuring_time_s
    assert design.nominal_floor_s == pytest.approx((small.robust.target_nominal_share + 0.02) * sim.measuring_time_s)


def test_the_loop_is_tuned_on_training_rigs_through_the_engine(small, tmp_path):
    """The loop's tuning table (through the engine: the nominal rig and one rig drawn with
    seed + 1, each with the seed's sensor noise) holds the times of direct closed-loop
    simulations of the same rigs, and the chosen pair is the table's best."""
    from fcopt.design.feedback import simulated_times
    from fcopt.studies.robust import _loop_tuning

    ff = ConstantVoltage(1.936)
    with StudyEngine(tmp_path / "study.sqlite", workers=1) as engine:
        tuning = _loop_tuning(small, engine, ff, 0.45, 1, 7, "", lambda stage, info: None)
    rigs = [small] + [c.resolve(small) for c in draw_rigs(small, 1, 8).cases]
    row = tuning.table[4]
    direct = simulated_times(rigs, ff, start_position_m=0.45, seed=7)(FeedbackGains(row["kp_v_per_pa"],
                                                                                   row["ki_v_per_pa_s"]))
    np.testing.assert_array_equal(row["measuring_time_s"], direct)
    best = max(tuning.table, key=lambda r: (round(r["tail_mean_s"], 3), r["mean_s"]))
    assert (tuning.gains.kp_v_per_pa, tuning.gains.ki_v_per_pa_s) == (best["kp_v_per_pa"], best["ki_v_per_pa_s"])


def test_the_p5_interval_covers_the_true_percentile_as_often_as_it_says():
    """2000 samples of 200 draws from U(0, 1), whose 5th percentile is 0.05: the order-statistic
    interval holds it in at least its coverage less 3 standard errors of the share (3 x 0.005)."""
    from fcopt.studies.montecarlo import Distribution

    rng = np.random.default_rng(3)
    hits, coverage = 0, None
    for _ in range(2000):
        lo, hi, coverage = Distribution("u", "u", rng.random(200), 0, 2.0).percentile_interval()
        hits += lo <= 0.05 <= hi
    assert coverage >= 0.95
    assert hits / 2000 >= coverage - 0.015
    lo, hi, _ = Distribution("t", "t", np.arange(1.0, 201.0), 0, 2.0).percentile_interval()
    assert lo < 10.95 < hi and hi - lo < 15           # around the 10th of 200 order statistics
