"""Problem files: every bundled file loads; every kind of bad input is one clear error."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from fcopt.errors import ProblemFileError
from fcopt.problem import load_problem, parse_override, schema_markdown

ROOT = Path(__file__).resolve().parents[1]
BUNDLED = sorted((ROOT / "problems").glob("*.toml"))


@pytest.mark.parametrize("path", BUNDLED, ids=lambda p: p.name)
def test_bundled_problems_load(path):
    problem = load_problem(path)
    assert problem.name == path.stem
    assert len(problem.sha256) == 64


def test_expected_bundled_problems_exist():
    names = {p.stem for p in BUNDLED}
    assert {"prototype-116", "prototype-065", "natural-gas-50bar"} <= names


def test_docs_match_schema():
    """docs/problem-files.md is generated from the schema; regenerate with python -m fcopt.problem."""
    assert (ROOT / "docs" / "problem-files.md").read_text(encoding="utf-8") == schema_markdown()


def _write(tmp_path, text, name="bad.toml"):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def _reference_text():
    return (ROOT / "problems" / "prototype-116.toml").read_text(encoding="utf-8")


@pytest.mark.parametrize("edit, fragments", [
    (lambda t: t + "\n[motor\n", ["malformed TOML"]),
    (lambda t: t.replace("mass_kg = 30.0", "mass_kg = 30.0\nmas_kg = 1.0"), ["unknown key [piston] mas_kg",
                                                                             "did you mean 'mass_kg'"]),
    (lambda t: t + "\n[pistn]\nmass_kg = 1.0\n", ["unknown section [pistn]", "piston"]),
    (lambda t: t.replace("mass_kg = 30.0", 'mass_kg = "heavy"'), ["[piston] mass_kg", "expected a number"]),
    (lambda t: t.replace("mass_kg = 30.0", "mass_kg = true"), ["[piston] mass_kg", "expected a number"]),
    (lambda t: t.replace("mass_kg = 30.0", "mass_kg = -30.0"), ["[piston] mass_kg", "> 0", "-30"]),
    (lambda t: t.replace("flow_m3_per_h = 116.0", "flow_m3_per_h = 0.0"), ["[flow] flow_m3_per_h", "> 0"]),
    (lambda t: t.replace("start_position_m = 0.1", "start_position_m = 3.55"),
     ["[cylinder] start_position_m", "below end_of_measurement_m"]),
    (lambda t: t.replace("end_of_measurement_m = 3.5", "end_of_measurement_m = 3.7"),
     ["[cylinder] end_of_measurement_m", "stroke_m"]),
    (lambda t: t.replace("close_dp_pa = 60.0", "close_dp_pa = 500.0"), ["[check_valve] close_dp_pa", "open_dp_pa"]),
    (lambda t: t.replace('medium = "air"', 'medium = "argon"'), ["[gas] medium", "air, methane"]),
    (lambda t: t.replace("cells_per_volume = 8", "cells_per_volume = 2.5"), ["[grid] cells_per_volume", "integer"]),
    (lambda t: t.replace("inlet_pressure_pa = 101325.0", "inlet_pressure_pa = nan"), ["inlet_pressure_pa", "finite"]),
    (lambda t: re.sub(r"^inlet_pressure_pa.*\n", "", t, flags=re.M), ["[gas] inlet_pressure_pa",
                                                                      "missing required key"]),
])
def test_bad_problem_files(tmp_path, edit, fragments):
    path = _write(tmp_path, edit(_reference_text()))
    with pytest.raises(ProblemFileError) as info:
        load_problem(path)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(str(path))
    for fragment in fragments:
        assert fragment in message


def test_missing_file(tmp_path):
    with pytest.raises(ProblemFileError, match="not found"):
        load_problem(tmp_path / "nope.toml")


def test_overrides_and_params_fragments(tmp_path):
    ref = ROOT / "problems" / "prototype-116.toml"
    p = load_problem(ref, overrides=["piston.mass_kg=31.5", "gas.medium=air"])
    assert p.piston.mass_kg == 31.5
    assert p.overrides == ("piston.mass_kg=31.5", "gas.medium=air")
    frag = _write(tmp_path, "[motor]\nalpha_n_s_v_per_m_a = 90.5\n", "fitted.toml")
    p = load_problem(ref, params_files=[frag], overrides=["motor.friction_force_n=1.0"])
    assert p.motor.alpha_n_s_v_per_m_a == 90.5 and p.motor.friction_force_n == 1.0
    bad = _write(tmp_path, "[motor]\nalpha = 90.5\n", "fitted-bad.toml")
    with pytest.raises(ProblemFileError, match=r"fitted-bad.toml: unknown key \[motor\] alpha"):
        load_problem(ref, params_files=[bad])
    with pytest.raises(ProblemFileError, match=r"--set piston.mass=1: unknown key \[piston\] mass"):
        load_problem(ref, overrides=["piston.mass=1"])
    with pytest.raises(ProblemFileError, match="expected KEY=VALUE"):
        parse_override("piston.mass_kg")
    assert parse_override("gas.medium=methane") == ("gas.medium", "methane")
    assert parse_override("grid.cells_per_volume=4") == ("grid.cells_per_volume", 4)


def test_replace_validates(problem_116):
    assert problem_116.replace(**{"flow.flow_m3_per_h": 65.0}).flow.flow_m3_per_h == 65.0
    with pytest.raises(ProblemFileError, match="piston.*mass_kg"):
        problem_116.replace(**{"piston.mass_kg": 0.0})
