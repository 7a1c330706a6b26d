"""Tests of `fcopt fit` and `fcopt make-log` through typer's CliRunner.

Every failure must be one line on stderr naming the file, the column and the row, exit code 2
for bad input, and no results folder left behind.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import pytest
from typer.testing import CliRunner

from fcopt.cli import app
from fcopt.problem import load_problem

ROOT = Path(__file__).resolve().parents[1]
PROBLEM = str(ROOT / "problems" / "prototype-116.toml")
COARSE = "grid.cells_per_volume=2"        # fast plant for the dynamic command (see test_fit_dynamic)

runner = CliRunner()


def _ok(args):
    result = runner.invoke(app, args)
    assert result.exit_code == 0, (result.output, result.stderr)
    return result


def _fails(args, code=2):
    result = runner.invoke(app, args)
    assert result.exit_code == code, (result.exit_code, result.output)
    # progress lines ("fcopt fit: ...", printed when stderr is not a terminal) may precede the error
    lines = [line for line in result.stderr.splitlines() if line.strip() and not line.startswith("fcopt ")]
    assert len(lines) == 1, result.stderr            # one line, no traceback
    assert lines[0].startswith("error: ")
    assert "Traceback" not in result.output
    return lines[0]


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """Synthetic logs of every kind, made by the CLI."""
    root = tmp_path_factory.mktemp("logs")
    for kind in ("motor", "leakage", "turbine"):
        _ok(["make-log", PROBLEM, "--kind", kind, "--seed", "4", "--out", str(root / kind), "-q"])
    _ok(["make-log", PROBLEM, "--kind", "motor", "--with-current", "--out", str(root / "motor-i"), "-q"])
    _ok(["make-log", PROBLEM, "--kind", "run", "--set", COARSE, "--output-step-s", "0.02", "--seed", "9",
         "--out", str(root / "run"), "-q"])
    return root


def test_make_log_writes_csv_and_truth(logs):
    assert sorted(p.name for p in (logs / "leakage").iterdir()) == ["leakage-dp.csv", "leakage-sensor.csv",
                                                                    "make-log.json"]
    info = json.loads((logs / "motor" / "make-log.json").read_text())
    assert info["kind"] == "motor" and info["seed"] == 4
    problem = load_problem(ROOT / "problems" / "prototype-116.toml")
    assert info["logs"][0]["truth"]["motor.sync_velocity_m_per_s_v"] == problem.motor.sync_velocity_m_per_s_v
    assert info["logs"][0]["noise"]["force_n"] == 2.0
    run = (logs / "run" / "run.csv").read_text()
    assert "# set: flow.flow_m3_per_h = 116.0" in run
    assert run.splitlines()[3] == "t_s,u_v,s_m,dp_pa,v_m_per_s"


def test_fit_motor_writes_json_toml_and_plots(logs, tmp_path):
    out = tmp_path / "fit"
    result = _ok(["fit", "motor", str(logs / "motor" / "motor.csv"), "--problem", PROBLEM, "--out", str(out)])
    assert f"results={out}" in result.output
    assert "not separable" in result.output
    summary = json.loads((out / "fit.json").read_text())
    assert set(summary["parameters"]) == {"motor.sync_velocity_m_per_s_v", "motor.friction_force_n",
                                          "motor.current_per_volt_a_per_v", "motor.magnetizing_current_a"}
    for name, entry in summary["parameters"].items():
        assert entry["stderr"] > 0 and entry["value"] is not None, name
    assert summary["held"] == {"motor.alpha_n_s_v_per_m_a": 89.0}
    assert summary["fits"][0]["result"]["success"] is True
    assert summary["provenance"]["problem_sha256"]
    assert {"motor-force-products.png", "motor-force-products-residuals.png", "fitted.toml",
            "report.txt"} <= {p.name for p in out.iterdir()}
    # the fragment merges into any command
    frag = out / "fitted.toml"
    assert load_problem(PROBLEM, params_files=[frag]).motor.sync_velocity_m_per_s_v == \
        summary["parameters"]["motor.sync_velocity_m_per_s_v"]["value"]
    sim = _ok(["simulate", PROBLEM, "--params", str(frag), "--out", str(tmp_path / "sim"), "-q"])
    assert "measuring_time_s=" in sim.output


def test_fit_motor_with_current_and_without_problem(logs, tmp_path):
    _ok(["fit", "motor", str(logs / "motor-i" / "motor.csv"), "--problem", PROBLEM, "--out", str(tmp_path / "a"),
         "-q"])
    keys = tomllib.loads((tmp_path / "a" / "fitted.toml").read_text())["motor"]
    assert set(keys) == {"alpha_n_s_v_per_m_a", "magnetizing_current_a", "sync_velocity_m_per_s_v",
                         "friction_force_n", "current_per_volt_a_per_v"}
    _ok(["fit", "motor", str(logs / "motor" / "motor.csv"), "--out", str(tmp_path / "b"), "-q"])
    summary = json.loads((tmp_path / "b" / "fit.json").read_text())
    assert set(summary["derived"]) == {"motor.alpha_times_current_per_volt", "motor.alpha_times_magnetizing_current"}
    assert summary["problem"] is None


def test_fit_leakage_and_turbine(logs, tmp_path):
    _ok(["fit", "leakage", str(logs / "leakage" / "leakage-dp.csv"), str(logs / "leakage" / "leakage-sensor.csv"),
         "--problem", PROBLEM, "--out", str(tmp_path / "l"), "-q"])
    keys = tomllib.loads((tmp_path / "l" / "fitted.toml").read_text())["leakage"]
    assert set(keys) == {"a_m3_per_s_sqrt_pa", "b_m3_per_s", "sensor_c_m_s", "sensor_d_m2"}
    _ok(["fit", "turbine", str(logs / "turbine" / "turbine.csv"), "--problem", PROBLEM, "--out",
         str(tmp_path / "t"), "-q"])
    summary = json.loads((tmp_path / "t" / "fit.json").read_text())
    assert set(summary["parameters"]) == {"upstream.meter_zeta", "turbine.a", "turbine.b", "turbine.coeff_a"}
    fitted = tomllib.loads((tmp_path / "t" / "fitted.toml").read_text())
    assert set(fitted["turbine"]) == {"a", "b", "coeff_a", "coeff_b"}      # coeff_b held, written as a key
    load_problem(PROBLEM, params_files=[tmp_path / "t" / "fitted.toml"])    # merges into the problem
    _ok(["fit", "leakage", str(logs / "leakage" / "leakage-dp.csv"), "--problem", PROBLEM, "--law", "annular-gap",
         "--out", str(tmp_path / "g"), "-q"])
    assert "gap_m" in tomllib.loads((tmp_path / "g" / "fitted.toml").read_text())["leakage"]


def test_fit_dynamic_one_run(logs, tmp_path):
    out = tmp_path / "dyn"
    result = _ok(["fit", "dynamic", str(logs / "run" / "run.csv"), "--problem", PROBLEM, "--set", COARSE,
                  "--fix", "motor.current_per_volt_a_per_v", "--fix", "motor.magnetizing_current_a",
                  "--sigma", "s_m=1e-4", "--sigma", "dp_pa=1.0", "--sigma", "v_m_per_s=2e-3", "--out", str(out)])
    assert "[[Identification]]" in result.output
    summary = json.loads((out / "fit.json").read_text())
    assert set(summary["parameters"]) == {"motor.sync_velocity_m_per_s_v", "piston.rolling_coefficient",
                                          "cable.mass_kg"}
    problem = load_problem(PROBLEM)
    for key, entry in summary["parameters"].items():
        # seeded noise: the truth within 3 standard errors
        assert abs(entry["value"] - problem.get(key)) <= 3.0 * entry["stderr"], key
    assert "run1.valve_switch1_s" in summary["derived"]
    assert summary["provenance"]["discretisation"]["cells_per_volume"] == 2
    assert {"run-1.png", "run-1-residuals.png"} <= {p.name for p in out.iterdir()}


def test_fit_dynamic_reads_fcopts_own_simulation_csv(tmp_path):
    # simulation.csv repeats the valve event's time (left and right limits); fit dynamic
    # takes it as a run log (up to 1.0 s: the valve closes at ~0.8 s). Up to then the start-up
    # runs at the inverter's thrust limit, so the limit and the rolling resistance are what the
    # log determines (eq. 16's coefficients act only near synchronism, later)
    _ok(["simulate", PROBLEM, "--set", COARSE, "--out", str(tmp_path / "sim"), "-q"])
    out = tmp_path / "dyn"
    _ok(["fit", "dynamic", str(tmp_path / "sim" / "simulation.csv"), "--problem", PROBLEM, "--set", COARSE,
         "--fix", "motor.current_per_volt_a_per_v", "--fix", "motor.magnetizing_current_a", "--fix", "cable.mass_kg",
         "--fix", "motor.sync_velocity_m_per_s_v", "--free", "motor.max_force_n",
         "--sigma", "s_m=1e-4", "--sigma", "dp_pa=1.0", "--sigma", "v_m_per_s=2e-3", "--t-max-s", "1.0",
         "--out", str(out), "-q"])
    summary = json.loads((out / "fit.json").read_text())
    assert any("left and right limits" in note for note in summary["logs"][0]["notes"])
    assert summary["fits"][0]["runs"][0]["valve_switches"]       # the event is inside the fitted window
    fragment = tomllib.loads((out / "fitted.toml").read_text())
    # the held coefficients are written as keys (the fitted ones hold together with them)
    assert fragment["cable"]["mass_kg"] == 2.5 and "sync_velocity_m_per_s_v" in fragment["motor"]


# --------------------------------------------------------------------------------------
# Bad logs through the CLI: exit code 2, one line naming file, column, row; no folder
# --------------------------------------------------------------------------------------

MOTOR = "u_v,v_m_per_s,force_n\n1.5,0.2,100.0\n1.5,0.3,80.0\n2.0,0.3,130.0\n2.0,0.5,90.0\n2.5,0.4,150.0\n"
RUN = "t_s,u_v,s_m,dp_pa\n0.0,1.95,0.1,300\n0.01,1.95,0.1,299\n0.02,1.95,0.1001,297\n"

BAD_LOGS = [
    ("motor", "missing.csv", "u_v,v_m_per_s\n1.5,0.2\n", ["missing column 'force_n'"]),
    ("motor", "misspelt.csv", MOTOR.replace("force_n", "forse_n"), ["row 1", "did you mean 'force_n'"]),
    ("motor", "nan.csv", MOTOR.replace("80.0", "nan"), ["row 3, column force_n", "finite"]),
    ("motor", "inf.csv", MOTOR.replace("130.0", "-inf"), ["row 4, column force_n", "finite"]),
    ("dynamic", "backwards.csv", RUN.replace("0.02,", "0.005,"), ["row 4, column t_s", "time goes backwards"]),
    ("dynamic", "duplicated.csv", RUN.replace("0.02,", "0.01,"), ["row 4, column t_s", "duplicated time"]),
    ("motor", "few.csv", "u_v,v_m_per_s,force_n\n1.5,0.2,100\n2.0,0.3,130\n2.5,0.4,150\n",
     ["3 data rows are fewer than the 4 free parameters"]),
    ("leakage", "m3s.csv", "dp_pa,leak_m3_per_h\n10,0.00025\n50,0.0005\n100,0.0007\n",
     ["row 4, column leak_m3_per_h", "look like m3/s"]),
    ("motor", "mms.csv", MOTOR.replace("0.2,", "200,").replace("0.3,", "300,").replace("0.5,", "500,")
     .replace("0.4,", "400,"), ["row 2, column v_m_per_s", "look like mm/s"]),
    ("motor", "empty.csv", "", ["empty log"]),
    ("turbine", "turbine.csv", "flow_true_m3_per_h,density_kg_per_m3\n100,1.2\n",
     ["'flow_indicated_m3_per_h' or 'meter_dp_pa'"]),
]


@pytest.mark.parametrize("kind,name,text,fragments", BAD_LOGS, ids=[b[1] for b in BAD_LOGS])
def test_bad_logs_exit_2_with_one_line(tmp_path, kind, name, text, fragments):
    path = tmp_path / name
    path.write_text(text)
    out = tmp_path / "out"
    line = _fails(["fit", kind, str(path), "--problem", PROBLEM, "--out", str(out)])
    assert str(path) in line
    for fragment in fragments:
        assert fragment in line, (fragment, line)
    assert not out.exists()
    assert [p.name for p in tmp_path.iterdir()] == [name]     # no temporary folder left either


def test_missing_log_file(tmp_path):
    line = _fails(["fit", "motor", str(tmp_path / "nope.csv"), "--out", str(tmp_path / "out")])
    assert "nope.csv: log file not found" in line
    assert not (tmp_path / "out").exists()


def test_inseparable_parameters_exit_2(logs, tmp_path):
    line = _fails(["fit", "motor", str(logs / "motor" / "motor.csv"), "--problem", PROBLEM,
                   "--free", "motor.alpha_n_s_v_per_m_a", "--out", str(tmp_path / "o")])
    assert "not alpha itself" in line
    line = _fails(["fit", "turbine", str(logs / "turbine" / "turbine.csv"), "--problem", PROBLEM,
                   "--free", "turbine.coeff_b", "--out", str(tmp_path / "o")])
    assert "cannot separate" in line and "turbine.coeff_b" in line
    assert not (tmp_path / "o").exists()


def test_option_errors(logs, tmp_path):
    motor = str(logs / "motor" / "motor.csv")
    assert "--problem" in _fails(["fit", "dynamic", str(logs / "run" / "run.csv"), "--out", str(tmp_path / "o")])
    assert "not a parameter" in _fails(["fit", "motor", motor, "--fix", "motor.bogus", "--out", str(tmp_path / "o")])
    assert "need --problem" in _fails(["fit", "motor", motor, "--set", "motor.friction_force_n=1",
                                       "--out", str(tmp_path / "o")])
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("x")
    assert "not empty" in _fails(["fit", "motor", motor, "--out", str(tmp_path / "full")])
    assert "options of `fcopt fit dynamic`" in _fails(["fit", "motor", motor, "--sigma", "dp_pa=1",
                                                       "--out", str(tmp_path / "o")])
    assert "COLUMN=SD" in _fails(["make-log", PROBLEM, "--kind", "motor", "--noise", "lots",
                                  "--out", str(tmp_path / "o")])
    assert "not written by this log" in _fails(["make-log", PROBLEM, "--kind", "motor", "--noise", "dp_pa=1",
                                                "--out", str(tmp_path / "o")])
    assert "inverter range" in _fails(["make-log", PROBLEM, "--kind", "run", "--constant-voltage", "9",
                                       "--out", str(tmp_path / "o")])
    assert not (tmp_path / "o").exists()


def test_one_key_value_parser_for_every_option():
    from fcopt.errors import InputError, ProblemFileError
    from fcopt.keyvalue import parse_key_value, parse_key_values
    from fcopt.problem import parse_override

    assert parse_key_value(" a.b = 4 ", option="--set") == ("a.b", 4)                 # TOML literal
    assert parse_key_value("gas.medium=methane", option="--set") == ("gas.medium", "methane")   # bare string
    assert parse_key_value("x=1e-3", option="--start", number=True) == ("x", 0.001)
    assert parse_key_value("2", option="--noise", number=True, default_key="scale") == ("scale", 2.0)
    with pytest.raises(InputError, match=r"^--start 'x': expected NAME=VALUE$"):
        parse_key_value("x", option="--start", expected="NAME=VALUE")
    with pytest.raises(InputError, match=r"^--sigma 'dp_pa=lots': 'lots' is not a number"):
        parse_key_value("dp_pa=lots", option="--sigma", number=True)
    with pytest.raises(InputError, match="finite"):
        parse_key_value("dp_pa=nan", option="--sigma", number=True)
    with pytest.raises(InputError, match="key before '=' is empty"):
        parse_key_value("=3", option="--start")
    with pytest.raises(InputError, match="given twice"):
        parse_key_values(["a=1", "a=2"], option="--start", number=True)
    # the problem's --set parser is the same function, with the problem's error class
    assert parse_override("grid.cells_per_volume=4") == ("grid.cells_per_volume", 4)
    with pytest.raises(ProblemFileError, match="expected KEY=VALUE"):
        parse_override("piston.mass_kg")


def test_cli_key_value_options_name_the_option(logs, tmp_path):
    motor = str(logs / "motor" / "motor.csv")
    out = str(tmp_path / "o")
    assert "--start 'alpha'" in _fails(["fit", "motor", motor, "--start", "alpha", "--out", out])
    assert "is not a number" in _fails(["fit", "motor", motor, "--start", "motor.friction_force_n=x", "--out", out])
    assert "expected a value >= 0" in _fails(["make-log", PROBLEM, "--kind", "motor", "--noise", "force_n=-1",
                                              "--out", out])
    assert not (tmp_path / "o").exists()
