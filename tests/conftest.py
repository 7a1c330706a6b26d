"""Shared fixtures: the reference problems, built once per session."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PROBLEMS = ROOT / "problems"


@pytest.fixture(scope="session")
def problem_116():
    """The prototype at 116 m3/h (the reference rig)."""
    from fcopt.problem import load_problem

    return load_problem(PROBLEMS / "prototype-116.toml")


@pytest.fixture(scope="session")
def plant_116(problem_116):
    """The plant of the reference rig, 8 cells per volume."""
    from fcopt.plant import build_plant

    return build_plant(problem_116)


@pytest.fixture(scope="session")
def baseline_116(problem_116, plant_116):
    """The constant-voltage baseline run at 116 m3/h."""
    from fcopt.simulate import simulate_problem

    return simulate_problem(problem_116, plant=plant_116)


@pytest.fixture(scope="session")
def bare_band_116(problem_116, plant_116):
    """The baseline at 116 m3/h judged by the paper's bare dp band (the loosest [limits])."""
    from fcopt.problem import BARE_BAND_LIMITS
    from fcopt.simulate import simulate_problem

    return simulate_problem(problem_116.replace(**BARE_BAND_LIMITS), plant=plant_116)


@pytest.fixture(scope="session")
def collocation_116(problem_116):
    """The verified collocation optimum of the reference problem (built once per worker, ~15 s;
    test_design and the optimum's sensitivity share it)."""
    from fcopt.design.optimize import optimize_problem

    return optimize_problem(problem_116, method="collocation")


@pytest.fixture(scope="module")
def cluster():
    """One Dask LocalCluster on loopback per test module (2 single-threaded workers), as the
    studies engine starts it."""
    from distributed import LocalCluster

    from fcopt.studies.engine import local_cluster_config, local_cluster_options

    with local_cluster_config(), LocalCluster(**local_cluster_options(2)) as c:
        yield c


@pytest.fixture(scope="module")
def ng_20bar():
    """The natural-gas rig at 20 bar and 80 m3/h: its rest dp (65 Pa) is 5 Pa above close_dp,
    and every start-up reopens the check valve."""
    from fcopt.problem import load_problem, with_values

    prob = load_problem(PROBLEMS / "natural-gas-50bar.toml")
    return with_values(prob, {"gas.inlet_pressure_pa": 2.0e6, "flow.flow_m3_per_h": 80.0,
                              "simulation.duration_s": 11.0}, origin="test")


@pytest.fixture(scope="module")
def ng_20bar_runs(ng_20bar):
    """Simulations of :func:`ng_20bar` on the optimisation's grid."""
    from fcopt.design.collocation import CollocationSettings
    from fcopt.design.runs import RigSimulations
    from fcopt.simulate import SimulationOptions

    settings = CollocationSettings()
    return RigSimulations(ng_20bar, cells_per_volume=settings.cells_per_volume, cells_pipe=settings.cells_pipe,
                          options=SimulationOptions.from_problem(ng_20bar))
