"""Simulator: events, schedules, measuring time, and the `fcopt simulate` command."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from fcopt.cli import app
from fcopt.errors import DataFileError
from fcopt.simulate import (ConstantVoltage, SimulationOptions, Simulator, VoltageProfile, WindowCriteria,
                            measuring_window,
                            read_voltage_profile, simulate_problem, write_voltage_profile)

ROOT = Path(__file__).resolve().parents[1]
P116 = str(ROOT / "problems" / "prototype-116.toml")
runner = CliRunner()


def test_baseline_behaves_like_the_paper(bare_band_116, baseline_116):
    """2.5 s +- 0.2 s inside +-50 Pa at 1.95 V, ended by dp drifting above the band (Fig. 14)."""
    w = bare_band_116.window
    assert 2.3 <= w.duration_s <= 2.7
    assert w.end_reason == "dp above band"
    t = bare_band_116.trajectory.t_s
    dp = bare_band_116.trajectory["dp_pa"]
    after = (t > w.end_s) & (t < w.end_s + 1.0)
    assert np.all(np.diff(dp[after]) > 0), "dp keeps rising after the window (cable drag)"
    assert bare_band_116.trajectory.stop_reason == "end of stroke"
    # the valid window is part of the bare band and meets every condition of [limits]
    v = baseline_116.window
    lim = baseline_116.problem.limits
    assert 0 < v.duration_s <= w.duration_s
    assert w.start_s - 1e-9 <= v.start_s and v.end_s <= w.end_s + 1e-9
    assert abs(v.leak_fraction_window) <= lim.max_leak_fraction
    assert v.meter_flow_swing_window <= lim.meter_flow_tolerance
    assert v.max_valve_flow_fraction_window <= lim.max_valve_flow_fraction
    assert v.max_abs_dp_pa <= lim.dp_max_pa + 1e-9        # the edges interpolate to the band, to rounding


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


def test_profile_schedules_match_constant_voltage(problem_116, plant_116):
    """A flat profile by time or by position reproduces the constant-voltage run.

    The schedules are the same function, so only the integrator's error separates the runs: at
    rtol 1e-9 the windows agree to 2e-7 s (at the problem's 1e-6, to 6e-5 s).
    """
    tight = problem_116.replace(**{"simulation.rtol": 1e-9, "simulation.atol": 1e-7})
    constant = simulate_problem(tight, ConstantVoltage(1.95), plant=plant_116)
    for by, knots in (("time", (0.0, 3.0, 8.0)), ("position", (0.0, 1.0, 3.6))):
        prof = VoltageProfile(by=by, knots=knots, voltages_v=(1.95, 1.95, 1.95))
        r = simulate_problem(tight, prof, plant=plant_116)
        assert r.window.duration_s == pytest.approx(constant.window.duration_s, abs=1e-6)


def test_simulator_reuse_with_new_values(problem_116, plant_116):
    """One built simulator serves new voltages; a higher voltage gives more thrust at speed.

    At the gas velocity the motor's thrust is eq. 16, alpha (c U - I_S)(v_S - v/U): 2.1 V
    instead of 1.8 V adds the difference of the two, which the gas takes up as a lower dp (less
    the share the leakage carries, well under half here).
    """
    sim = Simulator(plant_116, ConstantVoltage(1.95), SimulationOptions.from_problem(problem_116))
    slow = simulate_problem(problem_116, ConstantVoltage(1.8), simulator=sim)
    fast = simulate_problem(problem_116, ConstantVoltage(2.1), simulator=sim)
    m = problem_116.motor
    v_gas = float(slow.trajectory["gas_velocity_m_per_s"][0])

    def thrust(u):
        current = m.current_base_a + m.current_per_volt_a_per_v * u
        return m.alpha_n_s_v_per_m_a * (current - m.magnetizing_current_a) * (m.sync_velocity_m_per_s_v - v_gas / u)

    area = np.pi / 4 * problem_116.cylinder.diameter_m ** 2
    expected = (thrust(2.1) - thrust(1.8)) / area

    def mean_dp(res):
        t = res.trajectory.t_s
        return float(res.trajectory["dp_pa"][(t > 3.0) & (t < 4.0)].mean())

    assert 0.5 * expected < mean_dp(slow) - mean_dp(fast) < 1.05 * expected
    assert fast.peak_velocity_m_per_s > slow.peak_velocity_m_per_s


def _window(t, dp, s, v, **criteria):
    base = dict(dp_max_pa=50.0, end_position_m=4.0)
    return measuring_window({"t_s": t, "dp_pa": dp, "s_m": s, "v_m_per_s": v, **criteria.pop("series", {})},
                            WindowCriteria(**{**base, **criteria}))


def test_measuring_window_on_analytic_signal():
    """dp = 100 (t - 5) on a coarse grid: band edges are interpolated linearly."""
    t = np.linspace(0.0, 10.0, 2001)
    dp = 100.0 * (t - 5.0)               # crosses -50 at 4.5 s and +50 at 5.5 s
    s = 0.5 * t
    v = np.full_like(t, 0.5)
    w = _window(t, dp, s, v)
    assert w.start_s == pytest.approx(4.5, abs=1e-12)
    assert w.end_s == pytest.approx(5.5, abs=1e-12)
    assert w.end_reason == "dp above band" and w.start_reason == "dp below band"
    # the mean of a linear dp over a symmetric window is 0; its rms is 50/sqrt(3) (the trapezoid
    # rule on dp^2 with 5 ms steps over-estimates the mean square by h^2 dp'^2 / 6 = 4e-2 Pa^2)
    assert w.mean_dp_window_pa == pytest.approx(0.0, abs=1e-9)
    assert w.rms_dp_window_pa == pytest.approx(50.0 / np.sqrt(3.0), rel=1e-4)
    # the end-of-measurement position cuts the window: s = 2.6 m at t = 5.2 s
    w = _window(t, dp, s, v, end_position_m=2.6)
    assert w.end_s == pytest.approx(5.2, abs=1e-12) and w.end_reason == "end of measurement position"
    # a fixed start trigger at s = 2.4 m (t = 4.8 s) opens it
    w = _window(t, dp, s, v, start_position_m=2.4)
    assert w.start_s == pytest.approx(4.8, abs=1e-12) and w.start_reason == "before start position"
    w = _window(t, dp + 1000.0, s, v)
    assert w.duration_s == 0.0 and w.end_reason == "never valid"


def test_measuring_window_valve_closed_and_leak_budget():
    """A closing valve opens the window; a leak budget shortens a window with dp on one side."""
    t = np.linspace(0.0, 10.0, 4001)
    dp = np.full_like(t, 20.0)
    s = 0.5 * t
    v = np.full_like(t, 0.5)
    # valve flow decaying exp(-t / 0.5 s) from the nominal flow: below 1e-4 after 0.5 ln(1e4) s
    valve = np.exp(-t / 0.5)
    w = _window(t, dp, s, v, max_valve_flow_fraction=1e-4, nominal_mass_flow_kg_per_s=1.0,
                series={"valve_kg_per_s": valve})
    assert w.start_s == pytest.approx(0.5 * np.log(1e4), abs=1e-4)
    assert w.start_reason == "check valve open"
    assert w.max_valve_flow_fraction_window <= 1e-4
    # leak 1e-3 m3/s against a sweep of 0.5 m/s on 1 m2: fraction 2e-3 everywhere; a budget of 1e-3
    # is never met, a budget of 5e-3 always
    leak = np.full_like(t, 1e-3)
    w = _window(t, dp, s, v, max_leak_fraction=5e-3, piston_area_m2=1.0, end_position_m=100.0, series={"leak_m3_per_s": leak})
    assert w.duration_s == pytest.approx(10.0) and w.leak_fraction_window == pytest.approx(2e-3, rel=1e-9)
    w = _window(t, dp, s, v, max_leak_fraction=1e-3, piston_area_m2=1.0, end_position_m=100.0, series={"leak_m3_per_s": leak})
    assert w.duration_s == 0.0
    # a leak that changes sign at t = 5 s: the net leak over a window centred on 5 s vanishes,
    # so the budget allows the whole run; windows on one side would be capped at the budget
    leak = 1e-3 * np.sign(t - 5.0)
    w = _window(t, dp, s, v, max_leak_fraction=1e-3, piston_area_m2=1.0, end_position_m=100.0, series={"leak_m3_per_s": leak})
    assert w.duration_s == pytest.approx(10.0) and abs(w.leak_fraction_window) <= 1e-3


def test_measuring_window_meter_swing():
    """The meter flow must stay within the tolerance of its window mean: a ramp of 1 %/s allows
    a window of 2 s around any point (deviation +-1 % at the ends), the longest such window."""
    t = np.linspace(0.0, 10.0, 2001)
    dp = np.zeros_like(t)
    s = 0.3 * t
    v = np.full_like(t, 0.3)
    q = 100.0 * (1.0 + 0.01 * (t - 5.0))
    w = _window(t, dp, s, v, meter_flow_tolerance=0.01, series={"meter_flow_m3_per_h": q})
    # a linear ramp with mean q_m over [a, a + T] deviates by 0.5 T x 1 %/s x 100 / q_m: <= 1 % gives
    # T <= 2 q_m / 100, longest at the top of the ramp, T = 2.2 s (window [7.8, 10], q_m = 108.9)
    assert w.duration_s == pytest.approx(2.0 * (1.0 + 0.01 * (10 - 0.5 * w.duration_s - 5.0)), abs=0.01)
    assert w.meter_flow_swing_window <= 0.01
    assert w.window_limited_by == "meter flow swing"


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


def test_cli_simulate_writes_results(tmp_path, baseline_116):
    out = tmp_path / "run"
    res = runner.invoke(app, ["simulate", P116, "--out", str(out), "--quiet"])
    assert res.exit_code == 0, res.output
    assert "measuring_time_s=" in res.output
    for name in ("simulation.csv", "summary.json", "velocity.png", "dp.png", "overview.png"):
        assert (out / name).is_file()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["measuring_time_s"] == pytest.approx(baseline_116.window.duration_s, rel=1e-9)
    for key in ("leak_fraction_window", "max_valve_flow_fraction_window", "meter_flow_swing_window",
                "mean_dp_window_pa", "rms_dp_window_pa", "start_velocity_ratio", "window_limited_by"):
        assert key in summary and key in summary["window"]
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
    # at rtol 1e-9 only the schedules' equality is tested, not the integrator's error
    tight = ["--set", "simulation.rtol=1e-9", "--set", "simulation.atol=1e-7"]
    a = runner.invoke(app, ["simulate", P116, "--out", str(tmp_path / "a"), "-q", "--voltage", str(prof), *tight])
    b = runner.invoke(app, ["simulate", P116, "--out", str(tmp_path / "b"), "-q", "--constant-voltage", "1.95", *tight])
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
