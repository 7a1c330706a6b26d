"""`fcopt sweep` and its designs: axes, grids, samples reproducible from the seed, exports,
resuming a study folder, and one-line errors with exit code 2."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from fcopt.cli import app
from fcopt.errors import OptionError, ProblemFileError
from fcopt.problem import load_problem
from fcopt.simulate import simulate_problem
from fcopt.studies.sweep import grid_design, make_design, parse_axis, sample_design

ROOT = Path(__file__).resolve().parents[1]
P116 = str(ROOT / "problems" / "prototype-116.toml")
SMALL = ["--set", "grid.cells_per_volume=2", "--set", "grid.cells_pipe=2"]
runner = CliRunner()


@pytest.fixture(scope="module")
def problem():
    return load_problem(P116)


def test_axes_parse_lists_ranges_integers_and_text(problem):
    a = parse_axis("piston.mass_kg=25,30.5,35", problem)
    assert a.values == (25, 30.5, 35) and a.bounds is None
    b = parse_axis("baseline.voltage_v=1.5:2.5:5", problem)
    assert b.values == pytest.approx((1.5, 1.75, 2.0, 2.25, 2.5))
    c = parse_axis("grid.cells_per_volume=2:8:4", problem)
    assert c.values == (2, 4, 6, 8) and all(isinstance(v, int) for v in c.values)
    d = parse_axis("gas.medium=air,methane", problem)
    assert d.values == ("air", "methane") and not d.numeric
    e = parse_axis("cable.mass_kg=2:3", problem, sampled=True)
    assert e.bounds == (2.0, 3.0) and e.values == ()


@pytest.mark.parametrize("text, sampled, message", [
    ("piston.mass_kg", False, "expected KEY=V1,V2"),
    ("piston.mass_kg=1:2", False, "expected START:STOP:N"),
    ("piston.mass_kg=1:2:2.5", False, "N must be a whole number"),
    ("piston.mass_kg=a,b", False, "is a number"),
    ("piston.mass_kg=1,1", False, "listed twice"),
    ("grid.cells_per_volume=2:5:3", False, "gives non-integers"),
    ("gas.medium=1:2:3", False, "text key"),
    ("piston.mass_kg=1,2", True, "with --sample an axis is a range"),
    ("piston.mass_kg=3:1", True, "START < STOP"),
])
def test_bad_axes_are_option_errors(problem, text, sampled, message):
    with pytest.raises(OptionError, match=message):
        parse_axis(text, problem, sampled=sampled)


def test_unknown_key_names_the_key(problem):
    with pytest.raises(ProblemFileError, match=r"unknown key \[piston\] mas_kg \(did you mean 'mass_kg'\?\)"):
        parse_axis("piston.mas_kg=1,2", problem)


def test_a_grid_is_the_product_of_its_axes_first_slowest(problem):
    d = grid_design([parse_axis("piston.mass_kg=1,2", problem), parse_axis("cable.mass_kg=3,4,5", problem)])
    assert d.shape == (2, 3)
    assert [dict(c.overrides) for c in d.cases][:4] == [
        {"piston.mass_kg": 1, "cable.mass_kg": 3}, {"piston.mass_kg": 1, "cable.mass_kg": 4},
        {"piston.mass_kg": 1, "cable.mass_kg": 5}, {"piston.mass_kg": 2, "cable.mass_kg": 3}]


@pytest.mark.parametrize("design", ["lhs", "sobol"])
def test_samples_are_reproducible_from_the_seed(problem, design):
    vary = ["cable.mass_kg=2:3", "piston.rolling_coefficient=0.01:0.03"]
    a = make_design(vary, problem, sample=16, design=design, seed=7)
    b = make_design(vary, problem, sample=16, design=design, seed=7)
    c = make_design(vary, problem, sample=16, design=design, seed=8)
    assert [x.overrides for x in a.cases] == [x.overrides for x in b.cases]
    assert [x.overrides for x in a.cases] != [x.overrides for x in c.cases]
    pts = np.array([[v for _, v in x.overrides] for x in a.cases])
    assert np.all(pts >= [2.0, 0.01]) and np.all(pts <= [3.0, 0.03])


def test_a_latin_hypercube_fills_every_stratum_once(problem):
    d = sample_design([parse_axis("cable.mass_kg=2:3", problem, sampled=True),
                       parse_axis("piston.mass_kg=20:40", problem, sampled=True)], 10, "lhs", seed=1)
    pts = np.array([[v for _, v in c.overrides] for c in d.cases])
    for j, (lo, hi) in enumerate([(2.0, 3.0), (20.0, 40.0)]):
        strata = np.floor((pts[:, j] - lo) / (hi - lo) * 10).astype(int)
        assert sorted(strata) == list(range(10))


def test_sobol_samples_need_a_power_of_two(problem):
    with pytest.raises(OptionError, match="power of 2"):
        make_design(["cable.mass_kg=2:3"], problem, sample=10, design="sobol", seed=0)


def test_sweep_command_writes_results_and_resumes(tmp_path):
    """A 1-D sweep on the cluster: every case equals a direct simulation, CSV and Parquet hold
    the same rows, plots exist; the same command again computes nothing."""
    import pyarrow.parquet as pq

    out = tmp_path / "sweep"
    args = ["sweep", P116, "--vary", "baseline.voltage_v=1.9,1.95,2.0", *SMALL, "--workers", "1", "--out", str(out)]
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    assert "cases=3 computed=3 reused=0 failed=0" in res.output
    for name in ("study.sqlite", "results.csv", "results.parquet", "summary.json", "summary.md", "sweep.png",
                 "series.png"):
        assert (out / name).is_file(), name
    table = pq.read_table(out / "results.parquet").to_pylist()
    assert [r["baseline.voltage_v"] for r in table] == [1.9, 1.95, 2.0]
    base = load_problem(P116, overrides=["grid.cells_per_volume=2", "grid.cells_pipe=2"])
    for row in table:
        direct = simulate_problem(base.replace(**{"baseline.voltage_v": row["baseline.voltage_v"]}))
        assert row["measuring_time_s"] == direct.measuring_time_s
        assert row["status"] == "ok"
    csv_lines = (out / "results.csv").read_text().splitlines()
    assert len(csv_lines) == 4 and csv_lines[0].startswith("case,case_key,status,message,baseline.voltage_v,")
    summary = json.loads((out / "summary.json").read_text())
    assert summary["n_cases"] == 3 and summary["statuses"] == {"ok": 3}
    assert summary["design"]["axes"][0]["key"] == "baseline.voltage_v"
    assert summary["provenance"]["problem_sha256"] == base.sha256
    again = runner.invoke(app, args)
    assert again.exit_code == 0, again.output
    assert "cases=3 computed=0 reused=3 failed=0" in again.output
    as_json = runner.invoke(app, args + ["--json"])
    data = json.loads(as_json.stdout)
    assert data["results"] == str(out) and data["n_reused"] == 3 and data["statuses"] == {"ok": 3}
    # a grown sweep computes only the new value
    more = runner.invoke(app, args[:3] + ["baseline.voltage_v=1.9,1.95,2.0,2.05"] + args[4:])
    assert "cases=4 computed=1 reused=3" in more.output, more.output


def test_sweep_on_an_existing_cluster(tmp_path, monkeypatch):
    """--scheduler ADDR runs the study on a cluster that outlives the command."""
    from distributed import Client, LocalCluster

    from fcopt.studies import engine
    from fcopt.studies.engine import local_cluster_options

    monkeypatch.setattr(engine, "CONNECT_TIMEOUT_S", 2)        # for the unreachable address below
    with LocalCluster(**local_cluster_options(1)) as cluster:
        res = runner.invoke(app, ["sweep", P116, "--vary", "cable.mass_kg=2.4,2.6", *SMALL, "--scheduler",
                                  cluster.scheduler_address, "--out", str(tmp_path / "s")])
        assert res.exit_code == 0, res.output
        assert "cases=2 computed=2" in res.output and "Dask scheduler tcp://127.0.0.1" in res.output
        with Client(cluster.scheduler_address) as client:
            assert len(client.nthreads()) == 1                   # still running, its worker still there
    bad = runner.invoke(app, ["sweep", P116, "--vary", "cable.mass_kg=2.4", *SMALL, "--scheduler",
                              "tcp://127.0.0.1:9", "--out", str(tmp_path / "t")])
    assert bad.exit_code == 2 and "--scheduler tcp://127.0.0.1:9: cannot connect" in bad.output


def test_sweep_refuses_invalid_grid_values_before_any_work(tmp_path):
    """A grid value that breaks a cross-check (close_dp < open_dp) is the user's error: exit 2
    before any case runs, nothing written."""
    res = runner.invoke(app, ["sweep", P116, "--vary", "check_valve.close_dp_pa=100,500", *SMALL,
                              "--out", str(tmp_path / "s")])
    assert res.exit_code == 2
    assert "close_dp_pa" in res.output and "open_dp_pa" in res.output and "Traceback" not in res.output
    assert not (tmp_path / "s").exists()


@pytest.mark.parametrize("extra, message", [
    (["--vary", "piston.mas_kg=1,2"], "unknown key [piston] mas_kg"),
    (["--vary", "cable.mass_kg=2:3", "--sample", "10", "--design", "sobol"], "power of 2"),
    (["--vary", "cable.mass_kg=2,3", "--task", "calibrate-nothing"], "--task 'calibrate-nothing'"),
    (["--vary", "cable.mass_kg=2,3", "--task", "optimize", "--constant-voltage", "2"], "only for --task simulate"),
    (["--vary", "cable.mass_kg=2,3", "--constant-voltage", "9"], "inverter range"),
    (["--vary", "cable.mass_kg=2,3", "--workers", "1", "--scheduler", "tcp://127.0.0.1:1"], "give one of them"),
])
def test_sweep_bad_input_exits_2_with_one_line(tmp_path, extra, message):
    res = runner.invoke(app, ["sweep", P116, *SMALL, *extra, "--out", str(tmp_path / "s")])
    assert res.exit_code == 2, res.output
    assert message in res.output and "Traceback" not in res.output


def test_sweep_refuses_a_non_empty_folder_that_is_not_a_study(tmp_path):
    (tmp_path / "other.txt").write_text("x")
    res = runner.invoke(app, ["sweep", P116, *SMALL, "--vary", "cable.mass_kg=2,3", "--out", str(tmp_path)])
    assert res.exit_code == 2 and "holds no study.sqlite" in res.output
