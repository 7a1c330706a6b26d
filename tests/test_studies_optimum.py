"""Sensitivity of the optimum: which keys are NLP parameters, and dT*/dp against re-optimisation."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from fcopt.cli import app
from fcopt.design.collocation import CollocationSettings, MeasuringTimeOCP
from fcopt.errors import InputError, ProblemFileError
from fcopt.plant import PARAMETER_KEYS
from fcopt.studies.optimum import AGREEMENT, nlp_parameter_keys, optimum_sensitivity

ROOT = Path(__file__).resolve().parents[1]
P116 = str(ROOT / "problems" / "prototype-116.toml")
runner = CliRunner()


def _changed(problem, key):
    """The problem with ``key`` changed by 1 % (or 0.01 from zero), inside its valid range."""
    v = float(problem.get(key))
    for new in ((1.01 * v, 0.99 * v) if v != 0 else (0.01, -0.01)):
        try:
            return problem.replace(**{key: new})
        except ProblemFileError:
            continue
    raise AssertionError(f"{key}: no valid change")


def _nlp_fingerprint(mt, w, p):
    f = mt.nlp.solver.get_function("nlp_f")(w, p)
    g = mt.nlp.solver.get_function("nlp_g")(w, p)
    return (np.array(f).ravel(), np.array(g).ravel(), mt.nlp._lbx, mt.nlp._ubx, mt.nlp.constraints.lower,
            mt.nlp.constraints.upper)


def test_nlp_parameter_keys_change_only_the_parameter_vector(problem_116):
    """For every key called an NLP parameter, the NLP built for a changed value is the nominal
    NLP: the same objective and constraints at the same (w, p) and the same bounds, except the
    bounds of the variables a bound key declares. The flow, read as a constant too (the
    valve-shut bound), changes more, so the check can fail."""
    keys, excluded = nlp_parameter_keys(problem_116)
    assert set(keys) | set(excluded) == set(PARAMETER_KEYS) and not set(keys) & set(excluded)
    settings = CollocationSettings()
    # a short mesh: the same functions and constants, a smaller NLP to build
    base = MeasuringTimeOCP(problem_116, settings, [2, 2, np.full(4, 0.25)])
    rng = np.random.default_rng(0)
    w = rng.uniform(-0.5, 1.5, base.nlp.n_variables)
    p = base.nlp.parameter_vector(x0=np.zeros(base.plant.nx))
    f0, g0, lbx0, ubx0, lbg0, ubg0 = _nlp_fingerprint(base, w, p)
    v = base.nlp.variables
    for key in [*keys, "flow.flow_m3_per_h"]:
        other = MeasuringTimeOCP(_changed(problem_116, key), settings, base.meshes, plant=base.plant)
        f, g, lbx, ubx, lbg, ubg = _nlp_fingerprint(other, w, p)
        functions = np.array_equal(f, f0, equal_nan=True) and np.array_equal(g, g0, equal_nan=True)
        rows = np.array_equal(lbg, lbg0) and np.array_equal(ubg, ubg0)
        declared = MeasuringTimeOCP.BOUND_KEYS.get(key)
        mask = ((v.name == declared[0]) & (v.component == declared[1]) if declared
                else np.zeros(v.name.size, bool))
        changed = (lbx != lbx0) | (ubx != ubx0)
        if key == "flow.flow_m3_per_h":
            assert not (functions and rows and not changed.any()), key
        else:
            assert functions and rows, key
            assert not np.any(changed & ~mask), key
            assert changed.any() == bool(declared), key


@pytest.fixture(scope="module")
def optimum_116(problem_116, collocation_116):
    """dT*/dp of the reference optimum for five keys, two of them checked by re-optimisation
    (~30 s after the optimum): the largest elasticity, and a key whose derivative comes mostly
    through the initial state (the chain rule through the steady state)."""
    return optimum_sensitivity(problem_116, keys=["check_valve.time_constant_s", "motor.max_force_n",
                                                  "upstream.pipe_diameter_m", "cylinder.stroke_m",
                                                  "check_valve.area_m2"],
                               fd_keys=["check_valve.time_constant_s", "upstream.pipe_diameter_m"],
                               optimum=collocation_116)


def test_optimum_sensitivity_agrees_with_re_optimisation(optimum_116):
    r = optimum_116
    assert r.verified
    # the tight re-solve is the same optimum: within the default tolerance's 2e-4 of T
    assert abs(r.nlp_measuring_time_s - r.nlp_measuring_time_default_tol_s) < 2e-4 * r.nlp_measuring_time_s
    assert r.penalty_s == pytest.approx(r.nlp_objective + r.nlp_measuring_time_s, abs=1e-12)
    assert [k.key for k in r.checked] == ["check_valve.time_constant_s", "upstream.pipe_diameter_m"]
    for k in r.checked:
        c = k.check
        assert c.status == ("Solve_Succeeded", "Solve_Succeeded")
        # the 5 %; measured 0.08 % (T) and 0.002 % (J) for the time constant
        assert c.agrees and c.error_T <= AGREEMENT and c.error_J <= AGREEMENT, (k.key, c)
        assert k.dT_dp == pytest.approx(-k.dJ_dp + k.dW_dp, rel=1e-12)
    big = r.keys[0]
    assert big.key == "check_valve.time_constant_s"
    # the objective's envelope derivative is exact for the NLP: central differences of J* agree
    # to their own resolution (measured 2e-5 relative)
    assert big.check.error_J < 1e-3
    assert big.elasticity == pytest.approx(big.value / r.nlp_measuring_time_s * big.dT_dp, rel=1e-12)
    # the pipe diameter acts mostly through the initial state: without the chain rule through
    # the steady state its derivative would be wrong several times over
    pipe = next(k for k in r.keys if k.key == "upstream.pipe_diameter_m")
    assert abs(pipe.via_initial_state) > 1.0
    assert pipe.check.error_J < AGREEMENT


def test_bound_keys_count_where_their_bounds_are_inactive(optimum_116):
    """The stroke bounds the piston position, never reached (the window ends at the end of
    measurement); the valve's area sets the valve-shut bound, weakly active at the start of
    the window (measured: 3 nodes), so it is not an NLP parameter at this optimum."""
    keys = [k.key for k in optimum_116.keys]
    assert "cylinder.stroke_m" in keys and "check_valve.area_m2" not in keys
    assert "weakly active" in optimum_116.excluded["check_valve.area_m2"]


def test_conditions_are_reported(optimum_116):
    c = optimum_116.conditions
    d = optimum_116.summary()["conditions"]
    assert d["strict_complementarity"] == c.strict_complementarity and d["licq"] == c.licq
    assert c.strict_complementarity == (c.n_weakly_active == 0)
    assert len(c.weakly_active) == min(c.n_weakly_active, 10)
    assert c.licq == (c.rank_deficiency == 0) and 0.0 <= c.sigma_min <= c.sigma_max
    assert 0 < c.n_active <= c.n_inequality and c.n_free_variables > 0
    # the dependent active rows are consistent: the linearised active set holds (measured 4e-13)
    assert c.kkt_residual < 1e-6
    # the primal sensitivity's dJ*/dp agrees with the envelope theorem (measured 0.05 %)
    assert c.envelope_mismatch < 0.01
    md = optimum_116.markdown()
    assert "strict complementarity" in md and "LICQ" in md and "flow.flow_m3_per_h" in md


def test_keys_that_are_not_nlp_parameters_are_refused(problem_116):
    with pytest.raises(InputError, match="not an NLP parameter"):
        optimum_sensitivity(problem_116, keys=["gas.inlet_pressure_pa"])
    with pytest.raises(InputError, match="not a coefficient of the plant model"):
        optimum_sensitivity(problem_116, keys=["limits.dp_max_pa"])
    with pytest.raises(InputError, match="not among the keys"):
        optimum_sensitivity(problem_116, keys=["piston.mass_kg"], fd_keys=["cable.mass_kg"])


@pytest.mark.parametrize("extra, message", [
    (["--keys", "flow.flow_m3_per_h"], "not an NLP parameter"),
    (["--profile", "p.csv"], "drop --profile"),
    (["--global", "morris"], "fixed profile"),
    (["--workers", "2"], "drop --workers"),
])
def test_optimal_bad_input_exits_2(tmp_path, extra, message):
    """Refused before any work: nothing is written."""
    res = runner.invoke(app, ["sensitivity", P116, "--optimal", *extra, "--out", str(tmp_path / "s")])
    assert res.exit_code == 2, res.output
    assert message in res.output and "Traceback" not in res.output
    assert not (tmp_path / "s").exists()


def test_fd_keys_needs_optimal(tmp_path):
    res = runner.invoke(app, ["sensitivity", P116, "--fd-keys", "3", "--out", str(tmp_path / "s")])
    assert res.exit_code == 2 and "only with --optimal" in res.output


@pytest.mark.slow
def test_sensitivity_optimal_command_writes_its_folder(tmp_path):
    out = tmp_path / "opt"
    res = runner.invoke(app, ["sensitivity", P116, "--optimal", "--keys", "check_valve.time_constant_s,cable.mass_kg",
                              "--fd-keys", "1", "--out", str(out), "--json"])
    assert res.exit_code == 0, res.output
    data = json.loads(res.output)
    assert data["mode"] == "optimal" and data["checks_agree"] and data["n_checked"] == 1
    assert data["provenance"]["casadi_version"]
    for name in ("sensitivity.json", "sensitivity.md", "sensitivity.csv", "elasticities.png",
                 "optimum/profile_time.csv", "optimum/summary.json"):
        assert (out / name).is_file(), name
