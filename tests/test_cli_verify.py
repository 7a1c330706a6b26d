"""`fcopt verify`: files, summary, exit codes (0 all checks pass, 3 a check fails, 2 bad input)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from fcopt.cli import app
from fcopt.studies.verification import STUDY_KEYS, VerificationPlan

ROOT = Path(__file__).resolve().parents[1]
P116 = str(ROOT / "problems" / "prototype-116.toml")
runner = CliRunner()

PLOTS = ("velocity_voltage.png", "velocity_rise_time.png", "dp_flow.png", "tolerance_convergence.png",
         "grid_convergence.png", "grid_transient.png", "laws.png", "initial_state.png")


def test_verify_quick_writes_the_report(tmp_path):
    """The quick verification of the prototype passes every check and writes JSON, Markdown, plots."""
    out = tmp_path / "v"
    res = runner.invoke(app, ["verify", P116, "--quick", "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "checks pass" in res.output and "tolerance: rtol 1e-06 vs rtol 1e-09" in res.output
    data = json.loads((out / "verification.json").read_text())
    assert data["passed"] is True and data["quick"] is True and data["failed_checks"] == []
    assert list(data["studies"]) == list(STUDY_KEYS)
    assert len(data["checks"]) >= 15
    assert 32 not in [r["value"] for r in data["studies"]["grid"]["runs"]]       # --quick
    assert data["provenance"]["solver"]["rtol"] == 1e-6
    checks = {c["name"]: c for c in data["checks"]}
    for name in ("voltage: the same start-up", "grid: dp transient on 8 cells",
                 "rise_time: shorter rise, faster start-up", "voltage: end velocity rises with voltage"):
        assert checks[name]["passed"], checks[name]["statement"]
    laws = data["studies"]["laws"]
    assert laws["checks"] == [] and len(laws["runs"]) == 1 + len(VerificationPlan().law_changes)
    md = (out / "verification.md").read_text()
    assert "| rtol 1e-09 |" in md and "## Air flow rate (paper Fig. 8)" in md
    assert "## Law coefficients (what the figures depend on)" in md and "| leakage a, b x2 |" in md
    for name in PLOTS:
        assert (out / name).stat().st_size > 10_000, name      # a drawn figure, not an empty canvas
        assert f"]({name})" in md, name                         # and linked from the report


def test_bad_integrator_settings_fail_with_exit_code_3(tmp_path, monkeypatch):
    """BDF order 5 lets the acoustic modes ring: at rtol 1e-6 the measuring time
    collapses, at 1e-9 it does not, so the tolerance check fails and is named. The plan is cut to
    those two tolerances to keep the test short; the physics is the problem's."""
    small = VerificationPlan(rtols=(1e-6, 1e-9))
    monkeypatch.setattr(VerificationPlan, "for_problem", classmethod(lambda cls, problem, quick=False: small))
    out = tmp_path / "v"
    res = runner.invoke(app, ["verify", P116, "--study", "tolerance", "--set", "simulation.max_order=5",
                              "--out", str(out)])
    assert res.exit_code == 3, res.output
    assert "verification failed: tolerance: rtol 1e-06 vs rtol 1e-09" in res.output
    data = json.loads((out / "verification.json").read_text())      # the report is written anyway
    assert data["passed"] is False
    assert data["failed_checks"] == ["tolerance: rtol 1e-06 vs rtol 1e-09"]
    assert data["checks"][0]["value"] > 0.5                        # not a near miss


@pytest.mark.parametrize("args, fragment", [
    (["--study", "grids"], "--study grids: unknown study"),
    (["--set", "grid.cells=8"], "unknown key"),
])
def test_verify_bad_input_exits_2(tmp_path, args, fragment):
    res = runner.invoke(app, ["verify", P116, "--out", str(tmp_path / "v"), *args])
    assert res.exit_code == 2, res.output
    assert fragment in res.output


def test_verify_refuses_a_non_empty_out_folder(tmp_path):
    (tmp_path / "old.txt").write_text("keep me")
    res = runner.invoke(app, ["verify", P116, "--study", "solver", "--out", str(tmp_path)])
    assert res.exit_code == 2
    assert "not empty" in res.output
    assert (tmp_path / "old.txt").read_text() == "keep me"


def test_verify_missing_problem_file_exits_2(tmp_path):
    res = runner.invoke(app, ["verify", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "v")])
    assert res.exit_code == 2
    assert "not found" in res.output
