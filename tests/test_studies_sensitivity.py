"""`fcopt sensitivity`, the `[uncertainty]` section and a fit's covariance.

The tolerance search and the SALib wiring are checked on analytic measuring times (an engine
that evaluates a formula instead of simulating), where the answer is known exactly; the real
engine is checked against direct simulations of the values it reports.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from fcopt.cli import app
from fcopt.errors import InputError, OptionError, ProblemFileError
from fcopt.problem import StandardUncertainty, UncertaintySection, load_problem
from fcopt.simulate import simulate_problem
from fcopt.studies.engine import CaseResult, StudyEngine, StudyResult
from fcopt.studies.sensitivity import global_design, global_sensitivity, local_sensitivity
from fcopt.studies.uncertainty import fit_uncertainty, uncertain_inputs, with_fit_uncertainty

ROOT = Path(__file__).resolve().parents[1]
P116 = ROOT / "problems" / "prototype-116.toml"
SMALL = ("grid.cells_per_volume=2", "grid.cells_pipe=2")
runner = CliRunner()


@pytest.fixture(scope="module")
def problem():
    return load_problem(P116)


class AnalyticEngine:
    """Stands in for :class:`StudyEngine`: T of a case is ``formula(problem)``; invalid values
    are "invalid" cases as on the engine."""

    def __init__(self, formula):
        self.formula = formula
        self.n_cases = 0

    def run(self, problem, cases, task, *, command="", definition=None):
        out = []
        for case in cases:
            self.n_cases += 1
            try:
                q = case.resolve(problem)
            except ProblemFileError as exc:
                out.append(CaseResult(case, "", "invalid", str(exc), {}, None, "analytic", 1, False))
                continue
            out.append(CaseResult(case, "", "ok", "", {"measuring_time_s": float(self.formula(q))}, 0.0,
                                  "analytic", 1, False))
        return StudyResult(tuple(out), task.spec(), 1, len(cases), 0, 0.0, 0, Path("analytic"))


# ---- the [uncertainty] section ------------------------------------------------------------

def _without_uncertainty(text: str) -> str:
    return text[:text.index("\n[uncertainty]")] + "\n"


def _write(tmp_path, block: str, name="p.toml"):
    path = tmp_path / name
    path.write_text(_without_uncertainty(P116.read_text(encoding="utf-8")) + block, encoding="utf-8")
    return path


def test_the_bundled_problems_carry_reasoned_uncertainties():
    for path in sorted((ROOT / "problems").glob("*.toml")):
        p = load_problem(path)
        keys = set(p.uncertainty.keys)
        for required in ("motor.sync_velocity_m_per_s_v", "motor.magnetizing_current_a", "motor.alpha_n_s_v_per_m_a",
                         "piston.rolling_coefficient", "cable.mass_kg", "leakage.a_m3_per_s_sqrt_pa",
                         "leakage.b_m3_per_s", "check_valve.close_dp_pa", "upstream.filter_zeta",
                         "upstream.meter_zeta", "gas.inlet_pressure_pa", "gas.inlet_temperature_k"):
            assert required in keys, (path.name, required)
        assert all(e.reason for e in p.uncertainty.entries), path.name
        assert any(k.startswith("motor.current") for k in keys)          # the motor current, by its key


def test_uncertainty_entries_absolute_relative_and_correlated(tmp_path):
    path = _write(tmp_path, '[uncertainty]\n"piston.mass_kg" = 0.2\n"cable.mass_kg" = { relative = 0.1 }\n'
                            '"piston.rolling_coefficient" = { standard = 0.004, reason = "r" }\n'
                            '[[uncertainty.correlation]]\nkeys = ["cable.mass_kg", "piston.mass_kg"]\n'
                            'coefficient = 0.5\n')
    p = load_problem(path)
    assert p.uncertainty.keys == ("piston.mass_kg", "cable.mass_kg", "piston.rolling_coefficient")
    u = p.uncertainty.standard_uncertainties(p)
    assert u == {"piston.mass_kg": 0.2, "cable.mass_kg": pytest.approx(0.25), "piston.rolling_coefficient": 0.004}
    r = p.uncertainty.correlation_matrix(["piston.mass_kg", "cable.mass_kg"])
    assert r.tolist() == [[1.0, 0.5], [0.5, 1.0]]
    # a relative uncertainty follows the value; overrides keep the section
    q = p.replace(**{"cable.mass_kg": 3.0})
    assert q.uncertainty.get("cable.mass_kg").value(q) == pytest.approx(0.3)


@pytest.mark.parametrize("block, message", [
    ('"piston.mas_kg" = 0.1', "unknown key [piston] mas_kg (did you mean 'mass_kg'?)"),
    ('"grid.cells_per_volume" = 1', "expected a numeric rig coefficient"),
    ('"gas.medium" = 1', "expected a numeric rig coefficient"),
    ('"limits.dp_max_pa" = 1', "expected a numeric rig coefficient"),
    ('mass = 0.1', "expected a quoted problem key 'section.key'"),
    ('"piston.mass_kg" = { standard = 0.1, relative = 0.1 }', "exactly one of 'standard'"),
    ('"piston.mass_kg" = { relativ = 0.1 }', "unknown field 'relativ' (did you mean 'relative'?)"),
    ('"piston.mass_kg" = -0.1', "expected a finite number > 0"),
    ('"piston.mass_kg" = "big"', "expected a number or a table"),
    ('"motor.friction_force_n" = { relative = 0.1 }', "the key's value is 0"),
    ('"piston.mass_kg" = 0.1\n[[uncertainty.correlation]]\nkeys = ["piston.mass_kg", "cable.mass_kg"]\n'
     'coefficient = 0.5', "'cable.mass_kg' has no standard uncertainty"),
    ('"piston.mass_kg" = 0.1\n"cable.mass_kg" = 0.1\n[[uncertainty.correlation]]\n'
     'keys = ["piston.mass_kg", "cable.mass_kg"]\ncoefficient = 1.5', "expected a number in [-1, 1]"),
    ('"piston.mass_kg" = 0.1\n"cable.mass_kg" = 0.1\n"piston.length_m" = 0.1\n'
     '[[uncertainty.correlation]]\nkeys = ["piston.mass_kg", "cable.mass_kg"]\ncoefficient = 0.9\n'
     '[[uncertainty.correlation]]\nkeys = ["piston.mass_kg", "piston.length_m"]\ncoefficient = 0.9\n'
     '[[uncertainty.correlation]]\nkeys = ["cable.mass_kg", "piston.length_m"]\ncoefficient = -0.9',
     "do not form a valid correlation matrix"),
])
def test_bad_uncertainty_is_a_one_line_problem_file_error(tmp_path, block, message):
    path = _write(tmp_path, "[uncertainty]\n" + block + "\n")
    with pytest.raises(ProblemFileError) as err:
        load_problem(path)
    assert message in str(err.value) and str(path) in str(err.value) and "\n" not in str(err.value)


def test_an_uncertainty_fragment_replaces_the_entries_it_names(tmp_path):
    frag = tmp_path / "u.toml"
    frag.write_text('[uncertainty]\n"leakage.a_m3_per_s_sqrt_pa" = { relative = 0.05 }\n', encoding="utf-8")
    p = load_problem(P116, params_files=[frag])
    assert p.uncertainty.get("leakage.a_m3_per_s_sqrt_pa").relative == 0.05
    # its correlation with b went with the replaced entry; b keeps its own
    assert p.uncertainty.correlation_matrix(["leakage.a_m3_per_s_sqrt_pa", "leakage.b_m3_per_s"])[0, 1] == 0.0
    assert p.uncertainty.get("leakage.b_m3_per_s").relative == 0.3
    assert len(p.uncertainty.keys) == len(load_problem(P116).uncertainty.keys)


def test_draws_have_the_stated_covariance(problem):
    """x = mean + u L z within each correlated group: the sample covariance of 40000 draws is
    diag(u) R diag(u) (correlations within 0.02 = 8 standard errors, sd within 3 %)."""
    keys = ["leakage.a_m3_per_s_sqrt_pa", "leakage.b_m3_per_s", "cable.mass_kg"]
    inputs = uncertain_inputs(problem, keys)
    assert inputs.groups == ((0, 1), (2,))
    assert inputs.group_names == ("leakage.a_m3_per_s_sqrt_pa + leakage.b_m3_per_s", "cable.mass_kg")
    z = np.random.default_rng(5).standard_normal((40000, 3))
    x = inputs.values(z)
    np.testing.assert_allclose(x.std(axis=0, ddof=1), inputs.standard, rtol=0.03)
    np.testing.assert_allclose(np.corrcoef(x.T), [[1, -0.8, 0], [-0.8, 1, 0], [0, 0, 1]], atol=0.02)
    assert np.all(np.abs(x.mean(axis=0) - inputs.nominal) < 4 * inputs.standard / np.sqrt(len(z)))


def test_keys_without_uncertainty_are_refused(problem):
    with pytest.raises(InputError, match="--keys piston.length_m: no standard uncertainty"):
        uncertain_inputs(problem, ["piston.length_m"])


# ---- a fit's covariance --------------------------------------------------------------------

def test_a_fits_covariance_comes_from_its_fit_json(tmp_path, problem):
    logs = tmp_path / "logs"
    fit = tmp_path / "fit"
    assert runner.invoke(app, ["make-log", str(P116), "--kind", "motor", "--with-current", "--out", str(logs),
                               "-q"]).exit_code == 0
    res = runner.invoke(app, ["fit", "motor", str(logs / "motor.csv"), "--problem", str(P116), "--out", str(fit)])
    assert res.exit_code == 0, res.output
    data = json.loads((fit / "fit.json").read_text())
    section = fit_uncertainty(fit / "fitted.toml", problem)
    assert set(section.keys) == set(data["parameters"])
    for key, p in data["parameters"].items():
        assert section.get(key).standard == p["stderr"]
    force = next(f for f in data["fits"] if f["law"] == "motor-force")["result"]["correl"]
    r = section.correlation_matrix(["motor.alpha_n_s_v_per_m_a", "motor.magnetizing_current_a"])
    assert r[0, 1] == force["motor.alpha_n_s_v_per_m_a"]["motor.magnetizing_current_a"]
    merged = with_fit_uncertainty(load_problem(P116, params_files=[fit / "fitted.toml"]), [fit / "fitted.toml"])
    inputs = uncertain_inputs(merged)
    by_key = dict(zip(inputs.keys, inputs.standard, strict=True))
    assert by_key["motor.alpha_n_s_v_per_m_a"] == data["parameters"]["motor.alpha_n_s_v_per_m_a"]["stderr"]
    assert by_key["cable.mass_kg"] == pytest.approx(0.05 * 2.5)         # not fitted: the problem's entry
    assert any({"motor.alpha_n_s_v_per_m_a", "motor.sync_velocity_m_per_s_v"} <= set(g.split(" + "))
               for g in inputs.group_names)
    assert fit_uncertainty(tmp_path / "nowhere" / "fitted.toml", problem) is None


# ---- the tolerance search, on analytic measuring times --------------------------------------

def test_tolerances_of_an_analytic_measuring_time(problem):
    """T = 2 s (1 - 5 r^2) with r the relative change of the cable mass: 10 % of T is lost at
    r = +-sqrt(0.02) both ways; T = 2 s (1 - 2 r) for r > 0 only, in the rolling coefficient:
    lost at r = +0.05, never downwards (the search reaches its limit, -100 %)."""
    m0, c0 = problem.cable.mass_kg, problem.piston.rolling_coefficient

    def formula(q):
        r = (q.cable.mass_kg - m0) / m0
        s = (q.piston.rolling_coefficient - c0) / c0
        return 2.0 * (1 - 5 * r * r) * (1 - 2 * max(s, 0.0))

    engine = AnalyticEngine(formula)
    res = local_sensitivity(problem, engine, keys=["cable.mass_kg", "piston.rolling_coefficient"])
    cable, rolling = res.keys
    for tol in (cable.down, cable.up):
        assert not tol.censored
        assert tol.relative_change == pytest.approx(math.sqrt(0.02), rel=0.02)      # relative_precision
        lo, hi = tol.bracket
        assert formula(problem.replace(**{"cable.mass_kg": m0 + tol.direction * lo})) >= 1.8
        assert formula(problem.replace(**{"cable.mass_kg": m0 + tol.direction * hi})) < 1.8
    assert rolling.up.relative_change == pytest.approx(0.05, rel=0.02)
    assert rolling.down.censored and rolling.down.limit_reason == "limit of the search"
    assert rolling.down.limit_relative == pytest.approx(1.0)
    u = cable.standard_uncertainty
    assert cable.multiples == (-3.0, -2.0, -1.0, 1.0, 2.0, 3.0)
    for m, t in zip(cable.multiples, cable.measuring_times_s, strict=True):
        assert t == pytest.approx(formula(problem.replace(**{"cable.mass_kg": m0 + m * u})), rel=1e-12)
    assert cable.elasticity == pytest.approx(0.0, abs=1e-12)          # symmetric: no first-order effect
    assert [k.key for k in res.by_tolerance()] == ["piston.rolling_coefficient", "cable.mass_kg"]
    assert "| `piston.rolling_coefficient` |" in res.markdown()


def test_a_search_stops_at_the_end_of_the_valid_range(problem):
    """The valve's reseat pressure must stay below its opening pressure (a cross-check): with T
    that never drops and the search allowed to +1000 %, the upward search ends censored there,
    within the bisection's precision."""
    engine = AnalyticEngine(lambda q: 2.0)
    res = local_sensitivity(problem, engine, keys=["check_valve.close_dp_pa"], max_relative_change=10.0)
    up = res.keys[0].up
    room = problem.check_valve.open_dp_pa - problem.check_valve.close_dp_pa
    assert up.censored and up.limit_reason == "end of the key's valid range"
    assert up.limit == pytest.approx(room, rel=0.02) and up.limit < room
    down = res.keys[0].down                      # down to (nearly) 0 Pa, the end of the key's range
    assert down.censored and down.limit_reason == "end of the key's valid range"
    assert down.limit_relative == pytest.approx(1.0, rel=1e-6)


def test_a_profile_that_does_not_measure_is_refused(problem):
    from fcopt.errors import InfeasibleError

    with pytest.raises(InfeasibleError, match="nominal measuring time is 0"):
        local_sensitivity(problem, AnalyticEngine(lambda q: 0.0), keys=["cable.mass_kg"])


# ---- global indices on analytic measuring times ----------------------------------------------

def _linear(problem, a: float, b: float):
    """T = 2 + a z_cable + b z_rolling, z the change in standard uncertainties."""
    unc = problem.uncertainty
    uc, ur = unc.get("cable.mass_kg").value(problem), unc.get("piston.rolling_coefficient").value(problem)
    m0, c0 = problem.cable.mass_kg, problem.piston.rolling_coefficient
    return lambda q: 2.0 + a * (q.cable.mass_kg - m0) / uc + b * (q.piston.rolling_coefficient - c0) / ur


def test_morris_effects_of_a_linear_measuring_time_are_its_slopes(problem):
    engine = AnalyticEngine(_linear(problem, 0.3, -0.1))
    g = global_sensitivity(problem, engine, method="morris", n=6, seed=3,
                           keys=["cable.mass_kg", "piston.rolling_coefficient"])
    assert g.n_cases == 6 * 3
    assert g.indices["cable.mass_kg"]["mu_star_s"] == pytest.approx(0.3, rel=1e-9)
    assert g.indices["piston.rolling_coefficient"]["mu_star_s"] == pytest.approx(0.1, rel=1e-9)
    assert g.indices["piston.rolling_coefficient"]["mu_s"] == pytest.approx(-0.1, rel=1e-9)
    assert g.indices["cable.mass_kg"]["sigma_s"] == pytest.approx(0.0, abs=1e-9)
    assert g.ranking() == ("cable.mass_kg", "piston.rolling_coefficient")


def test_sobol_indices_of_a_linear_measuring_time(problem):
    """Var T = a^2 + b^2 for independent standard normals: S1 = ST = a^2 / (a^2 + b^2)."""
    engine = AnalyticEngine(_linear(problem, 0.3, 0.1))
    g = global_sensitivity(problem, engine, method="sobol", n=512, seed=1,
                           keys=["cable.mass_kg", "piston.rolling_coefficient"])
    assert g.n_cases == 512 * 4
    for key, share in (("cable.mass_kg", 0.9), ("piston.rolling_coefficient", 0.1)):
        idx = g.indices[key]
        # Saltelli's estimators on 512 points: within 3 of SALib's 95 % half-widths (or 0.03)
        assert abs(idx["S1"] - share) < max(3 * idx["S1_conf"], 0.03), (key, idx)
        assert abs(idx["ST"] - share) < max(3 * idx["ST_conf"], 0.03), (key, idx)
    assert g.sd_measuring_time_s == pytest.approx(math.sqrt(0.1), rel=0.1)


def test_correlated_keys_get_one_index_per_group(problem):
    a0 = problem.leakage.a_m3_per_s_sqrt_pa
    engine = AnalyticEngine(lambda q: 2.0 + (q.leakage.a_m3_per_s_sqrt_pa - a0) / a0)
    g = global_sensitivity(problem, engine, method="sobol", n=256, seed=2,
                           keys=["leakage.a_m3_per_s_sqrt_pa", "leakage.b_m3_per_s", "cable.mass_kg"])
    assert g.groups == ("leakage.a_m3_per_s_sqrt_pa + leakage.b_m3_per_s", "cable.mass_kg")
    assert g.n_cases == 256 * 4
    assert g.indices[g.groups[0]]["ST"] > 0.95 and abs(g.indices["cable.mass_kg"]["ST"]) < 0.05


def test_global_designs_are_reproducible_from_the_seed(problem):
    inputs = uncertain_inputs(problem, ["cable.mass_kg", "piston.rolling_coefficient"])
    for method, n in (("sobol", 8), ("morris", 4)):
        _, a = global_design(inputs, method, n, seed=11)
        _, b = global_design(inputs, method, n, seed=11)
        _, c = global_design(inputs, method, n, seed=12)
        assert np.array_equal(a, b) and not np.array_equal(a, c), method
    with pytest.raises(OptionError, match="power of 2"):
        global_design(inputs, "sobol", 10, seed=0)
    one = uncertain_inputs(problem, ["leakage.a_m3_per_s_sqrt_pa", "leakage.b_m3_per_s"])     # correlated
    with pytest.raises(OptionError, match="form a single input"):
        global_design(one, "sobol", 8, seed=0)


# ---- on the engine ---------------------------------------------------------------------------

def test_local_sensitivity_on_the_engine_agrees_with_direct_simulations(tmp_path):
    """The reported T at +-u and the bracket of a tolerance are what direct simulations give."""
    small = load_problem(P116, overrides=SMALL)
    with StudyEngine(tmp_path / "study.sqlite", workers=2) as engine:
        res = local_sensitivity(small, engine, keys=["cable.mass_kg"], multiples=(1.0, 3.0))
    k = res.keys[0]
    t0 = simulate_problem(small).measuring_time_s
    assert res.nominal_measuring_time_s == t0
    for m in (-3.0, -1.0, 1.0, 3.0):
        direct = simulate_problem(small.replace(**{"cable.mass_kg": k.nominal + m * k.standard_uncertainty}))
        assert k.at(m) == direct.measuring_time_s
    checked = 0
    for tol in (k.down, k.up):
        if tol.censored:
            continue
        lo, hi = tol.bracket
        keep = simulate_problem(small.replace(**{"cable.mass_kg": k.nominal + tol.direction * lo}))
        lose = simulate_problem(small.replace(**{"cable.mass_kg": k.nominal + tol.direction * hi}))
        assert keep.measuring_time_s >= 0.9 * t0 > lose.measuring_time_s
        assert hi - lo <= 0.02 * hi
        checked += 1
    assert checked >= 1       # more cable drag shortens the window of the baseline voltage


def test_sensitivity_command_writes_tables_and_plots(tmp_path):
    out = tmp_path / "sens"
    args = ["sensitivity", str(P116), "--set", SMALL[0], "--set", SMALL[1], "--keys", "cable.mass_kg",
            "--keys", "motor.sync_velocity_m_per_s_v", "--multiples", "1", "--global", "morris", "--samples", "2",
            "--workers", "1", "--out", str(out)]
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    for name in ("sensitivity.json", "sensitivity.md", "sensitivity.csv", "cases.csv", "cases.parquet",
                 "tornado.png", "tolerances.png", "global.png", "study.sqlite"):
        assert (out / name).is_file(), name
    data = json.loads((out / "sensitivity.json").read_text())
    assert data["global"]["method"] == "morris" and data["global"]["n_cases"] == 2 * 3
    assert {k["key"] for k in data["local"]["keys"]} == {"cable.mass_kg", "motor.sync_velocity_m_per_s_v"}
    assert "tightest=" in res.output
    again = runner.invoke(app, args)
    assert again.exit_code == 0, again.output
    computed = [int(n) for n in re.findall(r"(\d+)/\d+ computed", again.output)]
    assert computed and max(computed) == 0           # every simulation came from the store


@pytest.mark.parametrize("extra, message", [
    (["--keys", "piston.length_m"], "no standard uncertainty"),
    (["--no-local"], "nothing to do"),
    (["--global", "sobol", "--samples", "12"], "power of 2"),
    (["--multiples", "1,x"], "expected numbers"),
    (["--profile", "missing.csv"], "voltage profile not found"),
])
def test_sensitivity_bad_input_exits_2(tmp_path, extra, message):
    res = runner.invoke(app, ["sensitivity", str(P116), "--set", SMALL[0], *extra, "--out", str(tmp_path / "s")])
    assert res.exit_code == 2, res.output
    assert message in res.output and "Traceback" not in res.output


def test_draws_outside_a_keys_range_are_clipped_and_cross_checks_refused(problem):
    """Morris over +-3 u with leakage b at 30 % and correlated with a reaches b < 0: those draws
    are clipped to 0 (the end of b's range) and counted; a draw that breaks a cross-check
    (I_S above the current at the lowest voltage) is an error before any simulation."""
    from fcopt.studies.sensitivity import global_cases

    inputs = uncertain_inputs(problem, ["leakage.a_m3_per_s_sqrt_pa", "leakage.b_m3_per_s", "cable.mass_kg"])
    design = global_cases(problem, inputs, "morris", 20, seed=0)
    b = np.array([dict(c.overrides)["leakage.b_m3_per_s"] for c in design.cases])
    assert design.clipped.get("leakage.b_m3_per_s", 0) == int(np.sum(b == 0.0)) > 0
    assert b.min() == 0.0
    wider = UncertaintySection((StandardUncertainty("motor.magnetizing_current_a", relative=0.2),))
    wide = dataclasses.replace(problem, uncertainty=problem.uncertainty.merged(wider))
    with pytest.raises(OptionError, match="break a cross-check"):
        global_cases(wide, uncertain_inputs(wide, ["motor.magnetizing_current_a", "cable.mass_kg"]), "morris", 4,
                     seed=0)
