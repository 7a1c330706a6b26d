"""`fcopt calibrate` through typer's CliRunner: results, comparison, and bad input.

Bad input must fail with exit code 2 and one line naming the key or column, before any long
computation and without leaving a results folder.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from fcopt.cli import app

ROOT = Path(__file__).resolve().parents[1]
PROBLEM = str(ROOT / "problems" / "prototype-116.toml")
FAST = ["--set", "grid.cells_per_volume=2", "--set", "grid.cells_pipe=2", "--mc-max-draws", "10000"]

runner = CliRunner()


def _ok(args):
    result = runner.invoke(app, args)
    assert result.exit_code == 0, (result.output, result.stderr)
    return result


def _fails(args, code=2):
    result = runner.invoke(app, args)
    assert result.exit_code == code, (result.exit_code, result.output, result.stderr)
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("error: ")
    assert "Traceback" not in result.output
    return lines[0]


def test_calibrate_writes_the_result_folder(tmp_path):
    out = tmp_path / "cal"
    result = _ok(["calibrate", PROBLEM, *FAST, "--repeat", "5", "--seed", "3", "--out", str(out)])
    assert f"results={out}" in result.output
    assert {"calibration.json", "budget.csv", "pulses.csv", "timeline.png", "contributions.png",
            "meter_curve.png"} <= {p.name for p in out.iterdir()}
    summary = json.loads((out / "calibration.json").read_text())
    for key in ("f", "f_true", "bias", "u_f", "U_f_95", "budget", "window", "pulses", "corrections", "provenance"):
        assert key in summary, key
    assert summary["bias"] == pytest.approx(summary["f"] - summary["f_true"], abs=1e-15)
    assert f"f={summary['f']:.7f}" in result.output
    row = summary["budget"][0]
    assert {"quantity", "value", "u", "sensitivity", "contribution", "share"} <= set(row)
    u_gum = sum(r["contribution"] ** 2 for r in summary["budget"]) ** 0.5
    assert summary["gum"]["u_f"] == pytest.approx(u_gum, rel=1e-12)
    assert summary["monte_carlo"]["draws"] >= 10000
    assert summary["repeatability"]["runs"] == 5
    assert summary["provenance"]["problem_sha256"]
    with open(out / "budget.csv", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["quantity"] for r in rows] == [r["quantity"] for r in summary["budget"]]
    assert float(rows[0]["contribution"]) == pytest.approx(row["contribution"], rel=1e-15)


def test_calibrate_is_reproducible_with_a_seed(tmp_path):
    a = _ok(["calibrate", PROBLEM, *FAST, "--seed", "7", "--out", str(tmp_path / "a"), "-q"])
    b = _ok(["calibrate", PROBLEM, *FAST, "--seed", "7", "--out", str(tmp_path / "b"), "-q"])
    c = _ok(["calibrate", PROBLEM, *FAST, "--seed", "8", "--out", str(tmp_path / "c"), "-q"])
    line = [ln for ln in a.output.splitlines() if ln.startswith("f=")][0].split(" results=")[0]
    assert line in b.output
    assert line not in c.output


def test_compare_prints_one_table_and_writes_each_profile(tmp_path):
    profile = tmp_path / "ramp.csv"
    profile.write_text("s_m,u_v\n0.0,2.2\n1.0,1.9\n3.5,2.0\n", encoding="utf-8")
    out = tmp_path / "cmp"
    result = _ok(["calibrate", PROBLEM, *FAST, "--compare", f"baseline,{profile},baseline", "--out", str(out)])
    assert "profiles compared by the calibration they give" in result.output
    summary = json.loads((out / "comparison.json").read_text())
    assert [p["profile"] for p in summary["profiles"]] == ["baseline", "ramp.csv", "baseline"]
    assert [p["folder"] for p in summary["profiles"]] == ["baseline", "ramp.csv", "baseline-2"]
    # the same profile, instruments and seed give the same calibration
    assert summary["profiles"][0]["f"] == summary["profiles"][2]["f"]
    assert "| baseline |" in (out / "comparison.md").read_text()
    for entry in summary["profiles"]:
        assert entry["u_f"] > 0 and len(entry["largest_contributions"]) == 3
        assert (out / entry["folder"] / "calibration.json").exists()
    assert (out / "comparison.png").exists() and (out / "comparison.csv").exists()


@pytest.mark.parametrize("override, key", [
    ("instruments.position_noise_m=-1e-6", "[instruments] position_noise_m"),
    ("instruments.pressure_u_rel=\"high\"", "[instruments] pressure_u_rel"),
    ("instruments.counter_resolution_s=1.0", "[instruments] counter_resolution_s"),
    ("instruments.no_such_key=1.0", "[instruments] no_such_key"),
    ("turbine.pulses_per_m3=0", "[turbine] pulses_per_m3"),
])
def test_bad_instruments_values_fail_with_the_key(tmp_path, override, key):
    out = tmp_path / "x"
    line = _fails(["calibrate", PROBLEM, "--set", override, "--out", str(out)])
    assert key in line
    assert not out.exists()


def test_bad_instruments_in_a_problem_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(Path(PROBLEM).read_text(encoding="utf-8") + "\n[instruments]\ntemperature_u_k = -0.1\n",
                   encoding="utf-8")
    line = _fails(["calibrate", str(bad), "--out", str(tmp_path / "x")])
    assert "bad.toml" in line and "[instruments] temperature_u_k" in line


@pytest.mark.parametrize("text, fragment", [
    ("t_s,volts\n0,2\n", "missing column 'u_v'"),
    ("s_m,u_v\n0,2\n1,abc\n", "column u_v"),
    ("s_m,u_v\n0,2\n0,2.1\n", "column s_m"),
    ("t_s,u_v\n0,9.5\n", "column u_v"),
])
def test_bad_profile_csv_fails_with_the_column(tmp_path, text, fragment):
    csv_path = tmp_path / "p.csv"
    csv_path.write_text(text, encoding="utf-8")
    for args in (["--voltage", str(csv_path)], ["--compare", f"optimal,{csv_path}"]):
        out = tmp_path / "x"
        line = _fails(["calibrate", PROBLEM, *args, "--out", str(out)])
        assert fragment in line and "p.csv" in line
        assert not out.exists()


@pytest.mark.parametrize("args, fragment", [
    (["--optimal", "--constant-voltage", "2.0"], "--constant-voltage and --optimal"),
    (["--constant-voltage", "9.0"], "inverter range"),
    (["--repeat", "1"], "--repeat 1"),
    (["--compare", "baseline,fastest"], "'fastest'"),
    (["--compare", "baseline", "--repeat", "3"], "--repeat with --compare"),
])
def test_bad_options(tmp_path, args, fragment):
    assert fragment in _fails(["calibrate", PROBLEM, *args, "--out", str(tmp_path / "x")])


def test_fitted_standard_errors_enter_the_budget(tmp_path):
    frag = tmp_path / "fitted.toml"
    frag.write_text("[leakage]\na_m3_per_s_sqrt_pa = 7e-05  # +- 7e-07 m3/(s Pa^0.5) (leakage-sqrt)\n",
                    encoding="utf-8")
    out = tmp_path / "cal"
    _ok(["calibrate", PROBLEM, *FAST, "--params", str(frag), "--out", str(out), "-q"])
    rows = {r["quantity"]: r for r in json.loads((out / "calibration.json").read_text())["budget"]}
    assert rows["leak_a"]["u"] == pytest.approx(7e-7) and rows["leak_a"]["source"] == "fitted.toml"
    assert rows["leak_b"]["source"] == "[instruments] leakage_u_rel"


@pytest.mark.slow
def test_compare_with_the_optimum(tmp_path):
    out = tmp_path / "cmp"
    _ok(["calibrate", PROBLEM, "--compare", "baseline,best-constant,optimal", "--out", str(out), "-q"])
    profiles = json.loads((out / "comparison.json").read_text())["profiles"]
    by_name = {p["profile"]: p for p in profiles}
    assert by_name["optimal"]["measuring_time_s"] > by_name["baseline"]["measuring_time_s"]
