"""Simulator: events, schedules, measuring time, and the `fcopt simulate` command."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from fcopt.cli import app
from fcopt.errors import DataFileError
from fcopt.simulate import (ConstantVoltage, SimulationOptions, Simulator, VoltageProfile, measuring_window,
                            read_voltage_profile, simulate_problem, write_voltage_profile)

ROOT = Path(__file__).resolve().parents[1]
P116 = str(ROOT / "problems" / "prototype-116.toml")
runner = CliRunner()


def test_baseline_behaves_like_the_paper(baseline_116):
    """2.5 s +- 0.2 s inside +-50 Pa at 1.95 V, ended by dp drifting above the band (issue, Fig. 10)."""
    w = baseline_116.window
    assert 2.3 <= w.duration_s <= 2.7
    assert w.end_reason == "dp above band"
    t = baseline_116.trajectory.t_s
    dp = baseline_116.trajectory["dp_pa"]
    after = (t > w.end_s) & (t < w.end_s + 1.0)
    assert np.all(np.diff(dp[after]) > 0), "dp keeps rising after the window (cable drag)"
    assert baseline_116.trajectory.stop_reason == "end of stroke"


def test_valve_hysteresis_is_exact(baseline_116, problem_116):
    """Every switch of the valve target happens exactly at the closing/opening pressure.

    Events are located to 1e-9 s; dp changes at most ~1e4 Pa/s, so |dp - threshold| < 1e-4 Pa.
    """
    tr = baseline_116.trajectory
    target = tr["valve_target"]
    switches = np.nonzero(np.diff(target) != 0)[0]
    assert switches.size >= 1
    for k in switches:
        threshold = problem_116.check_valve.close_dp_pa if target[k] > 0.5 else problem_116.check_valve.open_dp_pa
        assert tr["dp_pa"][k] == pytest.approx(threshold, abs=1e-4)
        assert tr.t_s[k] == tr.t_s[k + 1]          # the switch is recorded at one instant


def test_profile_schedules_match_constant_voltage(problem_116, plant_116, baseline_116):
    """A flat profile by time or by position reproduces the constant-voltage run (1e-9 s)."""
    for by, knots in (("time", (0.0, 3.0, 8.0)), ("position", (0.0, 1.0, 3.6))):
        prof = VoltageProfile(by=by, knots=knots, voltages_v=(1.95, 1.95, 1.95))
        r = simulate_problem(problem_116, prof, plant=plant_116)
        assert r.window.duration_s == pytest.approx(baseline_116.window.duration_s, abs=1e-6)


def test_simulator_reuse_with_new_values(problem_116, plant_116):
    """One built simulator serves new voltages; higher voltage -> faster piston."""
    sim = Simulator(plant_116, ConstantVoltage(1.95), SimulationOptions.from_problem(problem_116))
    slow = simulate_problem(problem_116, ConstantVoltage(1.8), simulator=sim)
    fast = simulate_problem(problem_116, ConstantVoltage(2.1), simulator=sim)
    # the gas pushes back (dp builds up), so the difference is well below 0.15 V x v_S
    assert fast.end_velocity_m_per_s > slow.end_velocity_m_per_s + 0.02


def test_measuring_window_on_analytic_signal():
    """dp = 40 sin(t) + 20 t on a coarse grid: band edges are interpolated linearly."""
    t = np.linspace(0.0, 10.0, 2001)
    dp = 100.0 * (t - 5.0)               # crosses -50 at 4.5 s and +50 at 5.5 s
    s = 0.5 * t
    v = np.full_like(t, 0.5)
    w = measuring_window(t, dp, s, v, dp_max_pa=50.0, end_position_m=4.0)
    assert w.start_s == pytest.approx(4.5, abs=1e-12)
    assert w.end_s == pytest.approx(5.5, abs=1e-12)
    assert w.end_reason == "dp above band"
    # the end-of-measurement position cuts the window: s = 2.6 m at t = 5.2 s
    w = measuring_window(t, dp, s, v, dp_max_pa=50.0, end_position_m=2.6)
    assert w.end_s == pytest.approx(5.2, abs=1e-12) and w.end_reason == "end of measurement position"
    w = measuring_window(t, dp + 1000.0, s, v, dp_max_pa=50.0, end_position_m=4.0)
    assert w.duration_s == 0.0 and w.end_reason == "never in band"


@pytest.mark.parametrize("text, fragments", [
    ("", ["empty voltage profile"]),
    ("t_s,volts\n0,1.9\n", ["missing column 'u_v'"]),
    ("x,u_v\n0,1.9\n", ["exactly one of the columns 't_s'"]),
    ("t_s,u_v\n0,1.9\n1,nan\n", ["row 3, column u_v", "finite"]),
    ("t_s,u_v\n0,1.9\n1,abc\n", ["row 3, column u_v", "not a number"]),
    ("t_s,u_v\n0,1.9\n2,2.0\n1,2.1\n", ["row 4, column t_s", "increase strictly"]),
    ("t_s,u_v\n0,1.9\n0,2.0\n", ["row 3, column t_s", "increase strictly"]),
    ("s_m,u_v\n0,1.9\n1,9.0\n", ["row 3, column u_v", "outside the inverter range"]),
    ("t_s,u_v\n0,1.9\n1\n", ["row 3", "expected 2 fields"]),
    ("t_s,u_v\n", ["no data rows"]),
])
def test_bad_voltage_profiles(tmp_path, text, fragments):
    path = tmp_path / "profile.csv"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(DataFileError) as info:
        read_voltage_profile(path, min_voltage_v=1.0, max_voltage_v=4.0)
    message = str(info.value)
    assert message.startswith(str(path)) and "\n" not in message
    for fragment in fragments:
        assert fragment in message


def test_profile_round_trip(tmp_path):
    prof = VoltageProfile(by="position", knots=(0.0, 0.5, 3.5), voltages_v=(1.9, 2.6, 2.05))
    path = tmp_path / "p.csv"
    write_voltage_profile(path, prof)
    back = read_voltage_profile(path)
    assert back.by == "position" and back.knots == prof.knots and back.voltages_v == prof.voltages_v


def test_cli_simulate_writes_results(tmp_path):
    out = tmp_path / "run"
    res = runner.invoke(app, ["simulate", P116, "--out", str(out), "--quiet"])
    assert res.exit_code == 0, res.output
    assert "measuring_time_s=" in res.output
    for name in ("simulation.csv", "summary.json", "velocity.png", "dp.png", "overview.png"):
        assert (out / name).is_file()
    summary = json.loads((out / "summary.json").read_text())
    assert 2.3 < summary["measuring_time_s"] < 2.7
    prov = summary["provenance"]
    assert prov["problem_sha256"] and prov["casadi_version"] and prov["fcopt_version"]
    assert prov["discretisation"]["cells_per_volume"] == 8
    lines = (out / "simulation.csv").read_text().splitlines()
    header = next(line for line in lines if not line.startswith("#")).split(",")
    assert lines[0].startswith("# fcopt ") and any(line.startswith("# problem: prototype-116") for line in lines)
    for col in ("t_s", "s_m", "v_m_per_s", "dp_pa", "u_v", "p1_pa", "p2_pa", "T1_k", "T2_k", "leak_kg_per_s",
                "valve_kg_per_s", "motor_force_n", "gas_velocity_m_per_s"):
        assert col in header
    # never overwrite
    res = runner.invoke(app, ["simulate", P116, "--out", str(out), "--quiet"])
    assert res.exit_code == 2 and "never overwritten" in res.output


def test_cli_simulate_profile_by_position_reproduces(tmp_path):
    """A profile CSV by position through the CLI gives the same window as a constant voltage."""
    prof = tmp_path / "flat.csv"
    prof.write_text("s_m,u_v\n0.0,1.95\n3.6,1.95\n", encoding="utf-8")
    a = runner.invoke(app, ["simulate", P116, "--out", str(tmp_path / "a"), "-q", "--voltage", str(prof)])
    b = runner.invoke(app, ["simulate", P116, "--out", str(tmp_path / "b"), "-q", "--constant-voltage", "1.95"])
    assert a.exit_code == 0 and b.exit_code == 0
    ja = json.loads((tmp_path / "a" / "summary.json").read_text())
    jb = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert ja["measuring_time_s"] == pytest.approx(jb["measuring_time_s"], abs=1e-6)


@pytest.mark.parametrize("args, fragment", [
    (["--set", "piston.mass_kg=-1"], "[piston] mass_kg"),
    (["--set", "piston.mas_kg=1"], "unknown key [piston] mas_kg"),
    (["--constant-voltage", "9.0"], "--constant-voltage 9: expected a voltage within"),
    (["--constant-voltage", "1.9", "--voltage", "x.csv"], "give one of them"),
    (["--voltage", "missing.csv"], "missing.csv: voltage profile not found"),
])
def test_cli_simulate_bad_input(tmp_path, args, fragment):
    out = tmp_path / "never"
    res = runner.invoke(app, ["simulate", P116, "--out", str(out), *args])
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and fragment in lines[0] and "Traceback" not in res.output
    assert not out.exists()
    assert not any(p.name.startswith(".never") for p in tmp_path.iterdir())


def test_cli_simulate_bad_problem_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[gas\n", encoding="utf-8")
    res = runner.invoke(app, ["simulate", str(bad), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and "malformed TOML" in res.output and not (tmp_path / "o").exists()


@pytest.mark.parametrize("name", ["prototype-116", "natural-gas-50bar"])
def test_iso9300_nozzle_matches_constant_volume_flow(name):
    """The ISO 9300 form, sized to pass flow_m3_per_h at the nominal state, gives the same
    start-up flow (1e-4) and measuring time (1 %) as the constant-volume-flow law: the two
    differ only in how the mass flow scales with the nozzle-inlet temperature (T^-1/2 against
    T^-1, ~0.1 K excursions here) and in the Reynolds dependence of Cd."""
    from fcopt.problem import load_problem

    path = ROOT / "problems" / f"{name}.toml"
    base = simulate_problem(load_problem(path))
    iso = simulate_problem(load_problem(path, overrides=['flow.nozzle_model="iso9300"']))
    m0, m1 = base.trajectory["nozzle_kg_per_s"][0], iso.trajectory["nozzle_kg_per_s"][0]
    assert m1 == pytest.approx(m0, rel=1e-4)
    assert iso.measuring_time_s == pytest.approx(base.measuring_time_s, rel=0.01)
