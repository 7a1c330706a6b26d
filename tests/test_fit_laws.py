"""Tests of the built-in laws (fcopt.fit.laws), the turbine module and fit export.

Twin experiments: logs synthesised from the problem's coefficients (fcopt.fit.synthetic,
which evaluates the same component laws) are fitted back; with noise the truth must lie in
the 3-sigma interval of a stated seed, without noise it must be recovered to rounding, and
over repeated noise draws the 95 % intervals must cover the truth at the binomial rate.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
import scipy.stats

from fcopt.components import turbine
from fcopt.errors import DataFileError, InputError, VerificationError
from fcopt.fit import synthetic
from fcopt.fit.export import check_fragment, fit_summary, fitted_toml, write_fit_folder
from fcopt.fit.lawfit import check_fit, fit_law, fit_laws
from fcopt.fit.laws import LAWS
from fcopt.fit.logs import read_log
from fcopt.problem import load_problem

ROOT = Path(__file__).resolve().parents[1]
PROBLEM = ROOT / "problems" / "prototype-116.toml"


@pytest.fixture(scope="module")
def problem():
    return load_problem(PROBLEM)


def _log(tmp_path, synth, kind):
    return read_log(synth.write(tmp_path), kind)


def _within_3_sigma(fit, truth):
    checked = 0
    for p in fit.parameters + fit.extra:
        if p.name in truth:
            assert math.isfinite(p.stderr) and p.stderr > 0, p
            assert abs(p.value - truth[p.name]) <= 3.0 * p.stderr, (p.name, p.value, truth[p.name], p.stderr)
            checked += 1
    return checked


# --------------------------------------------------------------------------------------
# Turbine module: the solved eq. 18
# --------------------------------------------------------------------------------------

COEF = dict(a=-0.004, b=0.1, coeff_a=0.0201, coeff_b=0.02)


def test_solved_eq18_satisfies_the_implicit_equation():
    v = np.linspace(5.0, 400.0, 40)
    for rho in (1.2, 12.0, 80.0):
        vi_rel = turbine.turbine_indicated_relative_flow(v / 400.0, rho, COEF["a"], COEF["b"], COEF["coeff_a"],
                                                         COEF["coeff_b"], 400.0)
        res = turbine.turbine_relation_residual(vi_rel, v / 400.0, rho, COEF["a"], COEF["b"], COEF["coeff_a"],
                                                COEF["coeff_b"], 400.0)
        # terms are O(1e3) at 400 m3/h and 80 kg/m3: residual at rounding of those terms
        assert np.max(np.abs(res)) < 1e-12 * np.max(COEF["coeff_a"] * rho * v ** 2)


def test_inverse_of_eq18_round_trips_and_ideal_meter_is_exact():
    v = np.linspace(10.0, 400.0, 25)
    vi = turbine.turbine_indicated_flow_m3_per_h(v, 1.2, **COEF, v_max_m3_per_h=400.0)
    back = turbine.turbine_true_flow_from_indicated(vi, 1.2, **COEF, v_max_m3_per_h=400.0)
    np.testing.assert_allclose(back, v, rtol=1e-11)   # quadratic root, cancellation-free branch
    ideal = turbine.turbine_indicated_flow_m3_per_h(v, 1.2, 0.0, 1.0, 0.02, 0.02, 400.0)
    np.testing.assert_allclose(ideal, v, rtol=1e-14)


def test_eq18_is_invariant_under_a_common_factor():
    # the reason one coefficient must be held in a steady calibration
    v = np.linspace(10.0, 400.0, 25)
    lam = 3.7
    a = turbine.turbine_indicated_flow_m3_per_h(v, 1.2, COEF["a"], COEF["b"], COEF["coeff_a"], COEF["coeff_b"], 400.0)
    b = turbine.turbine_indicated_flow_m3_per_h(v, 1.2, lam * COEF["a"], 1.0 - lam * (1.0 - COEF["b"]),
                                                lam * COEF["coeff_a"], lam * COEF["coeff_b"], 400.0)
    np.testing.assert_allclose(a, b, rtol=1e-13)


def test_pressure_loss_is_eq17_on_the_pipe_velocity():
    dp = turbine.turbine_pressure_loss_pa(12.0, 1.2, 116.0, 0.1)
    v = 116.0 / 3600.0 / (math.pi / 4 * 0.01)
    assert dp == pytest.approx(12.0 * 0.5 * 1.2 * v * v, rel=1e-14)


# --------------------------------------------------------------------------------------
# Twin experiments, one seed each
# --------------------------------------------------------------------------------------


def test_motor_without_current_fits_products_and_holds_alpha(tmp_path, problem):
    log = _log(tmp_path, synthetic.motor_log(problem, rng=11), "motor")
    (fit,) = fit_laws("motor", [log], problem)
    assert fit.law.name == "motor-force-products"
    check_fit(fit)
    m = problem.motor
    truth = {"motor.sync_velocity_m_per_s_v": m.sync_velocity_m_per_s_v, "motor.friction_force_n": 0.0,
             "motor.current_per_volt_a_per_v": m.current_per_volt_a_per_v,
             "motor.magnetizing_current_a": m.magnetizing_current_a,
             "motor.alpha_times_current_per_volt": m.alpha_n_s_v_per_m_a * m.current_per_volt_a_per_v,
             "motor.alpha_times_magnetizing_current": m.alpha_n_s_v_per_m_a * m.magnetizing_current_a}
    assert _within_3_sigma(fit, truth) == 6
    assert dict(fit.held) == {"motor.alpha_n_s_v_per_m_a": 89.0}
    assert {p.name for p in fit.parameters} == {"motor.sync_velocity_m_per_s_v", "motor.friction_force_n",
                                               "motor.current_per_volt_a_per_v", "motor.magnetizing_current_a"}
    assert any("not separable" in n for n in fit.notes)
    # the products are what the data determine: c's relative error equals alpha c's
    c = next(p for p in fit.parameters if p.name == "motor.current_per_volt_a_per_v")
    kc = next(p for p in fit.extra if p.name == "motor.alpha_times_current_per_volt")
    assert c.relative_stderr == pytest.approx(kc.relative_stderr, rel=1e-12)


def test_motor_holding_current_per_volt_instead(tmp_path, problem):
    log = _log(tmp_path, synthetic.motor_log(problem, rng=12), "motor")
    (fit,) = fit_laws("motor", [log], problem, fix=["motor.current_per_volt_a_per_v"])
    assert dict(fit.held) == {"motor.current_per_volt_a_per_v": problem.motor.current_per_volt_a_per_v}
    assert _within_3_sigma(fit, {"motor.alpha_n_s_v_per_m_a": 89.0, "motor.magnetizing_current_a": 3.88}) == 2


def test_motor_alpha_cannot_be_freed_without_current(tmp_path, problem):
    log = _log(tmp_path, synthetic.motor_log(problem, rng=1), "motor")
    with pytest.raises(InputError, match="not alpha itself"):
        fit_laws("motor", [log], problem, free=["motor.alpha_n_s_v_per_m_a"])


def test_motor_without_problem_reports_only_identifiable_products(tmp_path, problem):
    log = _log(tmp_path, synthetic.motor_log(problem, rng=13), "motor")
    (fit,) = fit_laws("motor", [log], None)
    assert {p.name for p in fit.parameters} == {"motor.sync_velocity_m_per_s_v", "motor.friction_force_n"}
    assert {p.name for p in fit.extra} == {"motor.alpha_times_current_per_volt",
                                           "motor.alpha_times_magnetizing_current"}
    assert any("cannot be told apart" in n for n in fit.notes)


def test_motor_with_current_fits_alpha_and_the_vf_characteristic(tmp_path, problem):
    log = _log(tmp_path, synthetic.motor_log(problem, with_current=True, rng=14), "motor")
    force, current = fit_laws("motor", [log], problem)
    assert (force.law.name, current.law.name) == ("motor-force", "motor-current")
    m = problem.motor
    assert _within_3_sigma(force, {"motor.alpha_n_s_v_per_m_a": m.alpha_n_s_v_per_m_a,
                                   "motor.magnetizing_current_a": m.magnetizing_current_a,
                                   "motor.sync_velocity_m_per_s_v": m.sync_velocity_m_per_s_v,
                                   "motor.friction_force_n": 0.0}) == 4
    assert _within_3_sigma(current, {"motor.current_per_volt_a_per_v": m.current_per_volt_a_per_v}) == 1


@pytest.mark.parametrize("maker,kind,law", [
    (synthetic.leakage_log, "leakage", "leakage-sqrt"),
    (synthetic.sensor_log, "leakage", "leakage-sensor"),
])
def test_leakage_laws_recover_the_problem(tmp_path, problem, maker, kind, law):
    synth = maker(problem, rng=21)
    (fit,) = fit_laws(kind, [_log(tmp_path, synth, kind)], problem)
    assert fit.law.name == law
    # eq. 5 with the problem's c = 0 sits on its bound (schema: c >= 0); only d is tested there
    truth = {k: v for k, v in synth.truth.items() if k not in fit.result.at_bounds}
    assert _within_3_sigma(fit, truth) == len(truth)


def test_annular_gap_law(tmp_path, problem):
    gap = problem.replace(**{"leakage.model": "annular-gap"})
    synth = synthetic.leakage_log(gap, rng=22)
    (fit,) = fit_laws("leakage", [_log(tmp_path, synth, "leakage")], gap)
    assert fit.law.name == "leakage-gap"
    assert set(fit.held) == {"leakage.gap_eccentricity", "leakage.gap_entry_zeta"}
    assert _within_3_sigma(fit, {"leakage.gap_m": gap.leakage.gap_m}) == 1


def test_turbine_laws_recover_the_meter(tmp_path, problem):
    synth = synthetic.turbine_log(problem, rng=31)
    indication, loss = fit_laws("turbine", [_log(tmp_path, synth, "turbine")], problem)
    assert dict(indication.held) == {"turbine.coeff_b": 0.02}
    # eq. 18's coefficients are [turbine] keys; B is held as the normalisation
    assert {p.name for p in indication.parameters} == {"turbine.a", "turbine.b", "turbine.coeff_a"}
    assert _within_3_sigma(indication, synth.truth) == 3
    assert _within_3_sigma(loss, {"upstream.meter_zeta": problem.upstream.meter_zeta}) == 1


def test_noise_free_logs_are_recovered_to_rounding(tmp_path, problem):
    for synth, kind in ((synthetic.motor_log(problem, noise=0.0), "motor"),
                        (synthetic.motor_log(problem, with_current=True, noise=0.0), "motor"),
                        (synthetic.leakage_log(problem, noise=0.0), "leakage"),
                        (synthetic.turbine_log(problem, noise=0.0), "turbine")):
        folder = tmp_path / synth.name / str(len(synth.columns))
        folder.mkdir(parents=True)
        for fit in fit_laws(kind, [_log(folder, synth, kind)], problem):
            for p in fit.parameters + fit.extra:
                truth = synth.truth.get(p.name)
                if truth is None:
                    continue
                # 1e-7 relative: trf with 1e-15 tolerances plus the Gauss-Newton polish
                # reach ~10 digits on NIST data; a zero-residual fit is easier still
                assert p.value == pytest.approx(truth, rel=1e-7, abs=1e-12), (fit.name, p.name)


def test_fewer_rows_than_parameters(tmp_path, problem):
    path = tmp_path / "m.csv"
    path.write_text("u_v,v_m_per_s,force_n\n1.5,0.2,100\n2.0,0.3,130\n2.5,0.4,150\n")
    with pytest.raises(DataFileError, match=r"m\.csv: 3 data rows are fewer than the 4 free parameters"):
        fit_laws("motor", [read_log(path, "motor")], problem)


def test_rank_deficiency_is_reported_not_hidden(tmp_path, problem):
    # all four coefficients of eq. 18 free: an exact null direction (common factor)
    log = _log(tmp_path, synthetic.turbine_log(problem, rng=3), "turbine")
    fit = fit_law("turbine-indication", [log], problem, free=["turbine.coeff_b"])
    assert fit.result.unidentifiable is not None
    assert "turbine.coeff_a" in fit.result.unidentifiable and "turbine.coeff_b" in fit.result.unidentifiable
    with pytest.raises(InputError, match="cannot separate"):
        check_fit(fit)


def test_unknown_fix_name_is_rejected(tmp_path, problem):
    log = _log(tmp_path, synthetic.leakage_log(problem, rng=1), "leakage")
    with pytest.raises(InputError, match="not a parameter of leakage-sqrt"):
        fit_laws("leakage", [log], problem, fix=["leakage.a_m3_per_s_sqrt"])


# --------------------------------------------------------------------------------------
# Coverage of the 95 % intervals over repeated noise draws
# --------------------------------------------------------------------------------------

N_DRAWS = 200
# Binomial(200, 0.95): the count of covering intervals lies in [lo, hi] with probability
# >= 0.999 per parameter; with 4 parameters the test fails by chance with p < 0.004 (and is
# deterministic for its seed). Exact for a linear model; the motor and meter laws are
# mildly nonlinear, which the test checks as well.
COVER_LO = int(scipy.stats.binom.ppf(0.0005, N_DRAWS, 0.95))
COVER_HI = int(scipy.stats.binom.isf(0.0005, N_DRAWS, 0.95))


def _coverage(make, kind, problem, truth, seed, tmp_path, **fit_kw):
    rng = np.random.default_rng(seed)
    hits = {k: 0 for k in truth}
    for i in range(N_DRAWS):
        synth = make(rng)
        folder = tmp_path / f"d{i}"
        folder.mkdir()
        fits = fit_laws(kind, [_log(folder, synth, kind)], problem, **fit_kw)
        for fit in fits:
            for p in fit.parameters + fit.extra:
                if p.name in hits and p.ci95[0] <= truth[p.name] <= p.ci95[1]:
                    hits[p.name] += 1
    return hits


def test_motor_intervals_cover_the_truth_at_95_percent(tmp_path, problem):
    m = problem.motor
    truth = {"motor.sync_velocity_m_per_s_v": m.sync_velocity_m_per_s_v, "motor.friction_force_n": 0.0,
             "motor.current_per_volt_a_per_v": m.current_per_volt_a_per_v,
             "motor.magnetizing_current_a": m.magnetizing_current_a}
    hits = _coverage(lambda rng: synthetic.motor_log(problem, rng=rng), "motor", problem, truth, 2024, tmp_path)
    for name, n in hits.items():
        assert COVER_LO <= n <= COVER_HI, (name, n, COVER_LO, COVER_HI)


def test_turbine_intervals_cover_the_truth_at_95_percent(tmp_path, problem):
    tb = problem.turbine                      # the synthetic meter is the problem's [turbine]
    truth = {"turbine.a": tb.a, "turbine.b": tb.b, "turbine.coeff_a": tb.coeff_a}
    truth["upstream.meter_zeta"] = problem.upstream.meter_zeta
    hits = _coverage(lambda rng: synthetic.turbine_log(problem, rng=rng), "turbine", problem, truth, 7, tmp_path)
    for name, n in hits.items():
        assert COVER_LO <= n <= COVER_HI, (name, n, COVER_LO, COVER_HI)


# --------------------------------------------------------------------------------------
# Export: fit.json, fitted.toml merged back into a problem
# --------------------------------------------------------------------------------------


def test_fitted_toml_merges_into_the_problem(tmp_path, problem):
    log = _log(tmp_path, synthetic.motor_log(problem, rng=5), "motor")
    fits = fit_laws("motor", [log], problem)
    folder = write_fit_folder(tmp_path / "out", fits, kind="motor", problem=problem)
    frag = folder / "fitted.toml"
    merged = load_problem(PROBLEM, params_files=[frag])
    for p in fits[0].parameters:
        assert merged.get(p.name) == p.value      # repr() round-trips every bit
    raw = tomllib.loads(frag.read_text())
    assert set(raw) == {"motor"}
    summary = fit_summary(fits, kind="motor", problem=problem)
    assert set(summary["parameters"]) == {p.name for p in fits[0].parameters}
    for entry in summary["parameters"].values():
        assert {"value", "stderr"} <= set(entry)
    assert summary["provenance"]["problem_sha256"] == problem.sha256
    assert sorted(x.name for x in folder.iterdir()) == ["fit.json", "fitted.toml", "report.txt"]


def test_the_fragment_holds_the_held_keys_so_another_problem_keeps_the_curve(tmp_path, problem):
    # the turbine fit holds coeff_b (it normalises eq. 18): merged into a problem with
    # another B, the fragment must bring its B along, or the meter curve changes
    log = _log(tmp_path, synthetic.turbine_log(problem, rng=3), "turbine")
    fits = fit_laws("turbine", [log], problem)
    folder = write_fit_folder(tmp_path / "t", fits, kind="turbine", problem=problem)
    text = (folder / "fitted.toml").read_text()
    assert "coeff_b = 0.02  # held by turbine-indication, not fitted" in text
    other = tmp_path / "other-b.toml"
    other.write_text(PROBLEM.read_text() + "\n[turbine]\ncoeff_b = 0.05\n")
    assert load_problem(other).turbine.coeff_b == 0.05
    merged = load_problem(other, params_files=[folder / "fitted.toml"]).turbine
    indication = next(f for f in fits if f.name == "turbine-indication")
    q = np.linspace(20.0, 400.0, 7)
    rho = np.full(q.size, 6.0)
    curve = turbine.turbine_indicated_flow_m3_per_h(q, rho, merged.a, merged.b, merged.coeff_a, merged.coeff_b,
                                                    merged.max_flow_m3_per_h)
    np.testing.assert_allclose(curve, indication.predict({"flow_true_m3_per_h": q, "density_kg_per_m3": rho}),
                               rtol=1e-12)
    # the held alpha of a motor fit without a current log is written the same way
    log = _log(tmp_path, synthetic.motor_log(problem, rng=5), "motor")
    frag = tomllib.loads(fitted_toml(fit_laws("motor", [log], problem), kind="motor", problem=problem))
    assert frag["motor"]["alpha_n_s_v_per_m_a"] == problem.motor.alpha_n_s_v_per_m_a


def test_a_fitted_value_outside_the_schema_is_not_written(tmp_path, problem):
    # leak data that want a negative b: the bound holds b at 0; a fragment with b < 0 must
    # never be written, so check_fragment is tested directly on such a text
    text = "[leakage]\nb_m3_per_s = -1e-5\n"
    with pytest.raises(VerificationError, match="b_m3_per_s"):
        check_fragment(text, problem)
    log = _log(tmp_path, synthetic.leakage_log(problem, rng=2), "leakage")
    fits = fit_laws("leakage", [log], problem)
    check_fragment(fitted_toml(fits, kind="leakage", problem=problem), problem)


def test_fit_plots_are_written(tmp_path, problem):
    from fcopt.plots_fit import plot_law_fit, plot_law_residuals, save_fit_plots

    fits = []
    for synth, kind in ((synthetic.motor_log(problem, with_current=True, rng=1), "motor"),
                        (synthetic.leakage_log(problem, rng=1), "leakage"),
                        (synthetic.turbine_log(problem, rng=1), "turbine")):
        fits += fit_laws(kind, [_log(tmp_path, synth, kind)], problem)
    paths = save_fit_plots(fits, tmp_path)
    assert len(paths) == 2 * len(fits)
    assert all(p.stat().st_size > 5000 for p in paths)      # a real PNG, not an empty canvas
    ax = plot_law_fit(fits[0])
    assert len(ax.lines) == 2 * len(synthetic.DEFAULT_MOTOR_VOLTAGES_V)   # points and line per voltage
    assert plot_law_residuals(fits[0]).get_ylabel() == "residual / N"


def test_all_laws_have_problem_key_units_and_known_kinds():
    for law in LAWS.values():
        assert law.kind in ("motor", "leakage", "turbine")
        for p in law.parameters:
            assert p.unit
            if p.in_problem:
                lo, hi = p.bounds
                assert lo < hi
