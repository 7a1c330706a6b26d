"""One bad row must not give a silently wrong answer.

The case: a synthetic motor log with the logged current (``fcopt.fit.synthetic``, the
model's own laws) in which one force value is multiplied by 100. Least squares gives
alpha = 490 +- 1560 with I_S on its bound; the row must be named, the fragment refused
(exit code 3, the report and plots kept), and a robust loss must recover the truth.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from fcopt.cli import app
from fcopt.fit import synthetic
from fcopt.fit.lawfit import fit_laws, fragment_refusals
from fcopt.fit.laws import LAWS
from fcopt.fit.logs import read_log, write_log
from fcopt.problem import load_problem

ROOT = Path(__file__).resolve().parents[1]
PROBLEM = ROOT / "problems" / "prototype-116.toml"
#: The multiplied force: data point 17, file row 20 (one comment line and the header first).
BAD_INDEX, BAD_ROW = 17, 20

runner = CliRunner()


@pytest.fixture(scope="module")
def problem():
    return load_problem(PROBLEM)


@pytest.fixture(scope="module")
def logs(problem, tmp_path_factory):
    """(clean log, log with one force x 100) as files, and the truth they were made with."""
    root = tmp_path_factory.mktemp("outlier")
    made = synthetic.motor_log(problem, with_current=True, rng=0)
    clean = made.write(root)
    columns = {k: np.array(v) for k, v in made.columns.items()}
    columns["force_n"][BAD_INDEX] *= 100.0
    bad = write_log(root / "bad.csv", columns, comments=made.comments)
    assert read_log(bad, "motor").rows[BAD_INDEX] == BAD_ROW
    return clean, bad, dict(made.truth)


def _within_3_sigma(fit, truth):
    for p in fit.parameters:
        if p.name in truth:
            assert abs(p.value - truth[p.name]) <= 3.0 * p.stderr, (fit.result.loss, p.name, p.value, p.stderr)


def _force_and_others(fits):
    """The force law (the one the bad row enters) and the other motor laws."""
    force = next(f for f in fits if f.name == "motor-force")
    return force, [f for f in fits if f is not force]


def test_least_squares_names_the_row_and_refuses_the_fragment(logs, problem):
    _, bad, _ = logs
    force, others = _force_and_others(fit_laws("motor", [read_log(bad, "motor")], problem))
    assert force.law is LAWS["motor-force"]
    refusals = fragment_refusals(force)
    assert any("motor.alpha_n_s_v_per_m_a" in r and "relative standard error" in r for r in refusals), refusals
    assert len(force.warnings) == 1
    assert f"{bad}: row {BAD_ROW} (force_n" in force.warnings[0] and "--loss soft_l1" in force.warnings[0]
    assert [r["row"] for r in force.outlier_rows()] == [BAD_ROW]
    # a law of the current does not use the force: nothing against it
    for other in others:
        assert fragment_refusals(other) == () and other.warnings == ()


@pytest.mark.parametrize("loss", ["soft_l1", "huber", "cauchy"])
def test_a_robust_loss_recovers_the_truth_and_still_names_the_row(logs, problem, loss):
    clean, bad, truth = logs
    force, others = _force_and_others(fit_laws("motor", [read_log(bad, "motor")], problem, loss=loss))
    for fit in [force, *others]:
        _within_3_sigma(fit, truth)
    assert fragment_refusals(force) == ()
    assert f"row {BAD_ROW}" in force.warnings[0] and f"the {loss} loss downweights" in force.warnings[0]
    # f_scale is estimated from the residuals: the noise level (2 N) times the tuning factor,
    # not moved by the outlier (a factor 100 on ~100 N)
    assert 1.0 < force.result.f_scale < 3.0 * 2.0 * 2.385
    # on the clean log the robust fit agrees with least squares within its standard errors
    plain = _force_and_others(fit_laws("motor", [read_log(clean, "motor")], problem))[0]
    robust = _force_and_others(fit_laws("motor", [read_log(clean, "motor")], problem, loss=loss))[0]
    assert robust.warnings == ()
    for p, q in zip(plain.parameters, robust.parameters, strict=True):
        assert abs(p.value - q.value) <= q.stderr, (p.name, p.value, q.value, q.stderr)


def test_a_given_f_scale_is_used(logs, problem):
    _, bad, truth = logs
    force = _force_and_others(fit_laws("motor", [read_log(bad, "motor")], problem, loss="huber",
                                       f_scale={"force_n": 3.0}))[0]
    assert force.result.f_scale == 3.0
    _within_3_sigma(force, truth)


def _run(args):
    result = runner.invoke(app, args)
    return result.exit_code, result.output, result.stderr


def test_cli_refuses_to_write_the_fragment_and_keeps_the_report(logs, tmp_path):
    _, bad, _ = logs
    out = tmp_path / "o"
    code, _, err = _run(["fit", "motor", str(bad), "--problem", str(PROBLEM), "--out", str(out), "-q"])
    assert code == 3, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert lines[-1].startswith("error: fitted.toml not written: motor-force: motor.alpha_n_s_v_per_m_a")
    assert "--loss soft_l1" in lines[-1] and "--force" in lines[-1] and str(out) in lines[-1]
    assert any(line.startswith("warning: motor-force: 1 outlier") and f"row {BAD_ROW}" in line for line in lines)
    assert "Traceback" not in err
    names = {p.name for p in out.iterdir()}
    assert "fitted.toml" not in names and {"fit.json", "report.txt", "motor-force.png"} <= names
    summary = json.loads((out / "fit.json").read_text())
    assert summary["fitted_toml"]["written"] is False and summary["fitted_toml"]["refused_because"]
    assert summary["fits"][0]["outlier_rows"][0]["row"] == BAD_ROW
    assert f"row {BAD_ROW}" in (out / "report.txt").read_text()


def test_cli_force_writes_it_with_the_reasons(logs, tmp_path):
    _, bad, _ = logs
    out = tmp_path / "f"
    code, _, err = _run(["fit", "motor", str(bad), "--problem", str(PROBLEM), "--out", str(out), "-q", "--force"])
    assert code == 0, err
    text = (out / "fitted.toml").read_text()
    assert "# WRITTEN WITH --force despite: motor-force: motor.alpha_n_s_v_per_m_a" in text
    assert json.loads((out / "fit.json").read_text())["fitted_toml"]["forced"] is True
    assert "written with --force despite" in err


def test_cli_robust_loss_writes_a_fragment_near_the_truth(logs, tmp_path):
    _, bad, truth = logs
    out = tmp_path / "r"
    code, _, err = _run(["fit", "motor", str(bad), "--problem", str(PROBLEM), "--out", str(out), "-q",
                         "--loss", "soft_l1"])
    assert code == 0, err
    assert f"row {BAD_ROW}" in err
    summary = json.loads((out / "fit.json").read_text())
    fragment = tomllib.loads((out / "fitted.toml").read_text())["motor"]
    for key, entry in summary["parameters"].items():
        assert fragment[key.split(".")[1]] == entry["value"]
        if key in truth:
            assert abs(entry["value"] - truth[key]) <= 3.0 * entry["stderr"], key
    assert summary["provenance"]["solver"]["loss"] == ["soft_l1"]


def test_cli_loss_options_are_checked(logs, tmp_path):
    clean, _, _ = logs
    out = str(tmp_path / "x")
    code, _, err = _run(["fit", "motor", str(clean), "--problem", str(PROBLEM), "--out", out, "--f-scale", "2"])
    assert code == 2 and "give --loss" in err
    code, _, err = _run(["fit", "motor", str(clean), "--problem", str(PROBLEM), "--out", out, "--loss", "huber",
                         "--f-scale", "dp_pa=2"])
    assert code == 2 and "not the output of a law" in err
    code, _, err = _run(["fit", "motor", str(clean), "--problem", str(PROBLEM), "--out", out, "--loss", "huber",
                         "--f-scale", "-1"])
    assert code == 2 and "positive residual scale" in err
    assert not (tmp_path / "x").exists()


def test_plots_ring_the_outlier_and_thin_large_logs(logs, problem, tmp_path):
    from fcopt.plots_fit import MAX_PLOT_POINTS, plot_law_fit, plot_law_residuals

    _, bad, _ = logs
    force = _force_and_others(fit_laws("motor", [read_log(bad, "motor")], problem, loss="soft_l1"))[0]
    ax = plot_law_residuals(force)
    assert any(t.get_text().startswith(f"row {BAD_ROW}: ") for t in ax.texts)     # labelled with its value
    lo, hi = ax.get_ylim()
    assert hi < 100.0 < abs(force.data["force_n"][BAD_INDEX] - force.result.best_fit[BAD_INDEX])   # not squashed
    assert any(t.get_text() == f"row {BAD_ROW}" for t in plot_law_fit(force).texts)
    # a leakage log of 3 x MAX_PLOT_POINTS rows: every row fitted, a third drawn
    big = synthetic.leakage_log(problem, dp_pa=np.linspace(2.0, 200.0, 3 * MAX_PLOT_POINTS), rng=2)
    fit = fit_laws("leakage", [read_log(big.write(tmp_path), "leakage")], problem)[0]
    assert fit.result.ndata == 3 * MAX_PLOT_POINTS
    ax = plot_law_fit(fit)
    assert max(len(line.get_xdata()) for line in ax.lines) <= MAX_PLOT_POINTS
    assert f"(1 in 3 of {3 * MAX_PLOT_POINTS} points drawn)" in ax.get_title()
