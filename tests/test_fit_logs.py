"""Tests of the rig-log reader (fcopt.fit.logs): formats, messages, plausibility of units.

Every bad log must give one DataFileError line that names the file, the column and the row;
the same logs go through the CLI in tests/test_cli_fit.py.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fcopt.errors import DataFileError
from fcopt.fit.logs import LOG_KINDS, column_specs, read_log, write_log

MOTOR_ROWS = "u_v,v_m_per_s,force_n\n1.5,0.2,100.0\n1.5,0.3,80.0\n2.0,0.3,130.0\n2.0,0.5,90.0\n2.5,0.4,150.0\n"


def _write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def test_reads_a_motor_log_with_comments_and_set_lines(tmp_path):
    path = _write(tmp_path, "m.csv", "# Fig. 5 points\n# set: flow.flow_m3_per_h = 65.0\n" + MOTOR_ROWS)
    log = read_log(path, "motor")
    assert log.kind == "motor"
    assert log.n_rows == 5
    assert list(log.columns) == ["u_v", "v_m_per_s", "force_n"]
    np.testing.assert_array_equal(log["force_n"], [100.0, 80.0, 130.0, 90.0, 150.0])
    # rows are file lines: two comments and the header come first
    assert log.rows.tolist() == [4, 5, 6, 7, 8]
    assert log.overrides == ("flow.flow_m3_per_h=65.0",)
    assert not log.has("i_a")
    assert len(log.sha256) == 64
    with pytest.raises(ValueError):
        log["force_n"][0] = 1.0   # read-only arrays


def test_write_log_round_trip(tmp_path):
    cols = {"t_s": [0.0, 0.01, 0.02], "u_v": [1.95] * 3, "s_m": [0.1, 0.1, 0.1001], "dp_pa": [300.0, 299.0, 290.5]}
    path = write_log(tmp_path / "r.csv", cols, overrides=["flow.flow_m3_per_h=116.0"], comments=["made in a test"])
    log = read_log(path, "run")
    assert log.overrides == ("flow.flow_m3_per_h=116.0",)
    for k, v in cols.items():
        np.testing.assert_array_equal(log[k], v)   # repr() keeps every bit


def test_unrelated_extra_columns_are_ignored_and_listed(tmp_path):
    text = "u_v,v_m_per_s,force_n,operator\n1.5,0.2,100.0,7\n2.0,0.3,130.0,7\n"
    log = read_log(_write(tmp_path, "m.csv", text), "motor")
    assert log.ignored_columns == ("operator",)
    assert "operator" not in log.columns


def test_every_kind_declares_units_in_its_column_names():
    for kind in LOG_KINDS:
        required, optional = column_specs(kind)
        for spec in required + optional:
            # the unit suffix of the name matches the declared unit
            suffix = {"V": "_v", "m/s": "_m_per_s", "N": "_n", "A": "_a", "Pa": "_pa", "m3/h": "_m3_per_h",
                      "kg/m3": "_kg_per_m3", "s": "_s", "m": "_m"}[spec.unit]
            assert spec.name.endswith(suffix), spec


BAD = [
    # (name, kind, text, fragments the one-line message must contain)
    ("empty", "motor", "", ["empty log", "u_v,v_m_per_s,force_n"]),
    ("comments only", "motor", "# nothing here\n\n", ["empty log"]),
    ("header only", "motor", "u_v,v_m_per_s,force_n\n", ["no data rows"]),
    ("missing column", "motor", "u_v,v_m_per_s\n1.5,0.2\n", ["missing column 'force_n'"]),
    ("misspelt column", "motor", MOTOR_ROWS.replace("force_n", "forse_n"),
     ["row 1", "unknown column 'forse_n'", "did you mean 'force_n'"]),
    ("misspelt optional", "run", "t_s,u_v,s_m,dp_pa,v_m_per_sec\n0,1.9,0.1,300,0\n0.01,1.9,0.1,299,0\n",
     ["unknown column 'v_m_per_sec'", "did you mean 'v_m_per_s'"]),
    # (leak_m3_per_s is a column of fcopt's own simulation.csv, so it is never taken for a misspelling)
    ("wrong unit in name", "leakage", "dp_pa,leak_m3_per_min\n10,0.0002\n",
     ["unknown column 'leak_m3_per_min'", "did you mean 'leak_m3_per_h'"]),
    ("nan", "motor", MOTOR_ROWS.replace("80.0", "nan"), ["row 3, column force_n", "finite", "'nan'"]),
    ("inf", "motor", MOTOR_ROWS.replace("0.5,90.0", "inf,90.0"), ["row 5, column v_m_per_s", "finite"]),
    ("not a number", "motor", MOTOR_ROWS.replace("130.0", "13O.0"), ["row 4, column force_n", "not a number"]),
    ("empty field", "motor", MOTOR_ROWS.replace("2.5,0.4", ",0.4"), ["row 6, column u_v", "empty field"]),
    ("short row", "motor", MOTOR_ROWS + "2.5,0.6\n", ["row 7", "expected 3 fields", "got 2"]),
    ("semicolons", "motor", MOTOR_ROWS.replace(",", ";"), ["row 1", "';'"]),
    ("duplicate header", "motor", "u_v,u_v,force_n\n1,2,3\n", ["row 1", "'u_v' appears twice"]),
    ("zero voltage", "motor", MOTOR_ROWS.replace("2.0,0.3", "0.0,0.3"), ["row 4, column u_v", "U > 0"]),
    ("time backwards", "run", "t_s,u_v,s_m,dp_pa\n0,1.9,0.1,300\n0.02,1.9,0.1,299\n0.01,1.9,0.1,298\n",
     ["row 4, column t_s", "time goes backwards"]),
    ("duplicated time", "run", "t_s,u_v,s_m,dp_pa\n0,1.9,0.1,300\n0.01,1.9,0.1,299\n0.01,1.9,0.1,298\n",
     ["row 4, column t_s", "duplicated time", "row 3"]),
    ("leak in m3/s", "leakage", "dp_pa,leak_m3_per_h\n10,0.00025\n50,0.0005\n100,0.0007\n",
     ["row 4, column leak_m3_per_h", "implausibly small", "look like m3/s"]),
    ("velocity in mm/s", "motor", "u_v,v_m_per_s,force_n\n1.5,200,100\n1.5,300,80\n",
     ["row 2, column v_m_per_s", "implausibly large", "look like mm/s"]),
    ("dp in kPa", "run", "t_s,u_v,s_m,dp_pa\n0,1.9,0.1,0.318\n0.01,1.9,0.1,0.317\n",
     ["row 2, column dp_pa", "implausibly small", "look like kPa"]),
    ("position in mm", "run", "t_s,u_v,s_m,dp_pa\n0,1.9,100,300\n0.01,1.9,100.5,299\n",
     ["row 2, column s_m", "look like mm"]),
    ("flow in m3/s", "turbine", "flow_true_m3_per_h,density_kg_per_m3,flow_indicated_m3_per_h\n"
     "0.032,1.2,0.0321\n0.05,1.2,0.0501\n", ["column flow_true_m3_per_h", "look like m3/s"]),
    ("no dp nor sensor", "leakage", "leak_m3_per_h\n1.0\n", ["'dp_pa' or 'sensor_v_m_per_s'"]),
    ("bad set line", "motor", "# set: nonsense\n" + MOTOR_ROWS, ["row 1", "section.key = value"]),
]


@pytest.mark.parametrize("name,kind,text,fragments", BAD, ids=[b[0] for b in BAD])
def test_bad_logs_give_one_line_naming_file_column_row(tmp_path, name, kind, text, fragments):
    path = _write(tmp_path, "bad.csv", text)
    with pytest.raises(DataFileError) as info:
        read_log(path, kind)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(str(path))
    for fragment in fragments:
        assert fragment in message, (fragment, message)


def test_missing_file_and_binary_file(tmp_path):
    with pytest.raises(DataFileError, match="log file not found"):
        read_log(tmp_path / "nope.csv", "motor")
    path = tmp_path / "bin.csv"
    path.write_bytes(b"\xff\xfe\x00\x81garbage")
    with pytest.raises(DataFileError, match="not a UTF-8 text file"):
        read_log(path, "motor")


def test_unknown_kind():
    with pytest.raises(DataFileError, match="expected one of motor, leakage, turbine, run"):
        read_log("x.csv", "pump")


def test_run_log_negative_voltage_before_release_is_allowed(tmp_path):
    # the paper's profile drives the piston upstream (U < 0) before the release at t = 0
    text = "t_s,u_v,s_m,dp_pa\n-0.02,-0.5,0.1,300\n0,1.9,0.1,300\n0.01,1.9,0.1,299\n"
    log = read_log(_write(tmp_path, "r.csv", text), "run")
    assert log.n_rows == 3


def test_plausibility_hint_names_the_conversion(tmp_path):
    # 116 m3/h written in m3/s: the hint gives the value the conversion would produce
    text = "flow_true_m3_per_h,density_kg_per_m3,meter_dp_pa\n0.0322,1.2,120\n"
    with pytest.raises(DataFileError) as info:
        read_log(_write(tmp_path, "t.csv", text), "turbine")
    assert "x 3600 gives 115.9 m3/h" in str(info.value)


# --------------------------------------------------------------------------------------
# Extra columns: ignored with a note unless they misspell a column the log lacks
# --------------------------------------------------------------------------------------

LEAK_SENSOR = "sensor_v_m_per_s,leak_m3_per_h{extra}\n0.1,0.5{vals}\n0.5,2.0{vals}\n1.0,4.1{vals}\n"
LEAK_DP = "dp_pa,leak_m3_per_h{extra}\n10,0.5{vals}\n50,2.0{vals}\n100,4.1{vals}\n"
PRESSURES = ",p1_pa,p2_pa,p_pa,dp_sd_pa"
PRESSURE_VALUES = ",1.2e5,1.2e5,1.2e5,0.4"

EXTRA_COLUMNS = [
    # (id, kind, text, columns that must be ignored)
    ("leakage sensor log with pressures", "leakage",
     LEAK_SENSOR.format(extra=PRESSURES, vals=PRESSURE_VALUES), ("p1_pa", "p2_pa", "p_pa", "dp_sd_pa")),
    ("leakage dp log with pressures", "leakage",
     LEAK_DP.format(extra=PRESSURES, vals=PRESSURE_VALUES), ("p1_pa", "p2_pa", "p_pa", "dp_sd_pa")),
    ("run log with p_pa", "run", "t_s,u_v,s_m,dp_pa,p_pa\n0,1.9,0.1,300,1.2e5\n0.01,1.9,0.1,299,1.2e5\n",
     ("p_pa",)),
    ("motor log with i_b_a", "motor", "u_v,v_m_per_s,force_n,i_b_a\n1.5,0.2,100.0,5.1\n2.0,0.3,130.0,5.3\n",
     ("i_b_a",)),
    ("motor log with the simulation's motor_force_n", "motor",
     "u_v,v_m_per_s,force_n,motor_force_n\n1.5,0.2,100.0,100.0\n2.0,0.3,130.0,130.0\n", ("motor_force_n",)),
]


@pytest.mark.parametrize("name,kind,text,extra", EXTRA_COLUMNS, ids=[e[0] for e in EXTRA_COLUMNS])
def test_extra_columns_of_other_quantities_are_ignored_with_a_note(tmp_path, name, kind, text, extra):
    log = read_log(_write(tmp_path, "x.csv", text), kind)
    assert log.ignored_columns == extra
    assert not any(c in log.columns for c in extra)
    assert any(all(c in note for c in extra) and "ignored" in note for note in log.notes), log.notes


MISSPELT = [
    # (id, kind, text, the column the message must suggest)
    ("dp in kPa beside a sensor", "leakage", LEAK_SENSOR.format(extra=",dp_kpa", vals=",0.1"), "dp_pa"),
    ("current in upper case", "motor", "u_v,v_m_per_s,force_n,I_A\n1.5,0.2,100.0,5.1\n", "i_a"),
    ("current in mA", "motor", "u_v,v_m_per_s,force_n,i_ma\n1.5,0.2,100.0,5100\n", "i_a"),
    ("garbled sensor quantity", "leakage", LEAK_DP.format(extra=",sensr_v_m_per_s", vals=",0.1"),
     "sensor_v_m_per_s"),
    ("pressure in bar", "run", "t_s,u_v,s_m,dp_pa,p2_bar\n0,1.9,0.1,300,1.2\n0.01,1.9,0.1,299,1.2\n", "p2_pa"),
]


@pytest.mark.parametrize("name,kind,text,meant", MISSPELT, ids=[m[0] for m in MISSPELT])
def test_misspellings_of_absent_columns_are_errors(tmp_path, name, kind, text, meant):
    with pytest.raises(DataFileError, match=f"did you mean '{meant}'"):
        read_log(_write(tmp_path, "x.csv", text), kind)


def test_fcopt_column_names_are_never_misspellings(tmp_path):
    # p1_pa is as close to dp_pa (difflib 0.8) as forse_n to force_n, but it is fcopt's own
    # column: the message is the missing column, not a misspelling
    text = "leak_m3_per_h,p1_pa,p2_pa\n0.5,1.2e5,1.2e5\n"
    with pytest.raises(DataFileError) as info:
        read_log(_write(tmp_path, "x.csv", text), "leakage")
    assert "'dp_pa' or 'sensor_v_m_per_s'" in str(info.value)
    assert "did you mean" not in str(info.value)
    # a missing required column is not blamed on fcopt's own p1_pa either
    text = "t_s,u_v,s_m,p1_pa\n0,1.9,0.1,1.2e5\n0.01,1.9,0.1,1.2e5\n"
    with pytest.raises(DataFileError) as info:
        read_log(_write(tmp_path, "r.csv", text), "run")
    assert "missing column 'dp_pa'" in str(info.value) and "p1_pa" not in str(info.value)


# --------------------------------------------------------------------------------------
# Spreadsheet exports and other dialects
# --------------------------------------------------------------------------------------


def test_trailing_commas_of_a_spreadsheet_export_are_accepted(tmp_path):
    text = "u_v,v_m_per_s,force_n,,\n1.5,0.2,100.0,,\n1.5,0.3,80.0,,\n,,,,\n2.0,0.3,130.0,,\n"
    log = read_log(_write(tmp_path, "m.csv", text), "motor")
    np.testing.assert_array_equal(log["force_n"], [100.0, 80.0, 130.0])
    assert log.rows.tolist() == [2, 3, 5]
    # a header with one trailing comma, rows with none (some exports do that) read too
    log = read_log(_write(tmp_path, "m2.csv", "u_v,v_m_per_s,force_n,\n1.5,0.2,100.0\n2.0,0.3,130.0\n"), "motor")
    assert log.n_rows == 2
    # an empty last field of a real column is still an error naming it
    with pytest.raises(DataFileError, match="row 3, column force_n: empty field"):
        read_log(_write(tmp_path, "m3.csv", "u_v,v_m_per_s,force_n,\n1.5,0.2,100.0,\n2.0,0.3,,\n"), "motor")


@pytest.mark.parametrize("separator,name", [("\t", "tabs"), (";", "';'"), (" ", "spaces")])
def test_other_separators_get_a_hint(tmp_path, separator, name):
    path = _write(tmp_path, "m.csv", MOTOR_ROWS.replace(",", separator))
    with pytest.raises(DataFileError) as info:
        read_log(path, "motor")
    message = str(info.value)
    assert f"separated by {name}" in message and "row 1" in message and "','" in message


def test_latin1_comment_lines_are_accepted(tmp_path):
    path = tmp_path / "m.csv"
    path.write_bytes("# Prüfstand PTB, Meßreihe 3 (Größe: µm)\n".encode("latin-1") + MOTOR_ROWS.encode("ascii"))
    log = read_log(path, "motor")
    assert log.n_rows == 5
    assert any("Latin-1" in note for note in log.notes)
    # outside comments a byte that is not UTF-8 is still an error naming the row
    path.write_bytes(MOTOR_ROWS.encode("ascii") + "2.5,0.5,1µ0\n".encode("latin-1"))
    with pytest.raises(DataFileError, match="not a UTF-8 text file.*row 7"):
        read_log(path, "motor")


def test_fast_and_row_by_row_reading_agree(tmp_path):
    # a quoted field sends the reader down the row-by-row path; the values must be the same
    rng = np.random.default_rng(3)
    table = np.column_stack([rng.uniform(1, 3, 50), rng.uniform(0, 1, 50), rng.uniform(10, 200, 50)])
    rows = [",".join(repr(float(v)) for v in row) for row in table]
    fast = read_log(_write(tmp_path, "a.csv", "u_v,v_m_per_s,force_n\n" + "\n".join(rows) + "\n"), "motor")
    quoted = rows[:1] + [f'"{rows[1].split(",")[0]}",' + ",".join(rows[1].split(",")[1:])] + rows[2:]
    slow = read_log(_write(tmp_path, "b.csv", "u_v,v_m_per_s,force_n\n" + "\n".join(quoted) + "\n"), "motor")
    for name in fast.columns:
        np.testing.assert_array_equal(fast[name], slow[name])
    assert fast.rows.tolist() == slow.rows.tolist()


# --------------------------------------------------------------------------------------
# Event rows: a time repeated with equal values (fcopt's simulation.csv)
# --------------------------------------------------------------------------------------

RUN_EVENT = "t_s,u_v,s_m,dp_pa\n0,1.9,0.1,300\n0.01,1.9,0.1,299\n0.01,1.9,0.1,299\n0.02,1.9,0.1001,297\n"


def test_a_time_repeated_with_equal_values_is_an_event(tmp_path):
    log = read_log(_write(tmp_path, "r.csv", "# fcopt simulate\n" + RUN_EVENT), "run")
    assert log.n_rows == 3
    assert log.rows.tolist() == [3, 4, 6]          # the first row of the pair is kept
    assert any("left and right limits" in note and "5" in note for note in log.notes), log.notes


def test_a_time_on_three_rows_is_refused(tmp_path):
    text = RUN_EVENT.replace("0.02,", "0.01,")
    with pytest.raises(DataFileError, match="row 5, column t_s: time 0.01 s on three rows"):
        read_log(_write(tmp_path, "r.csv", text), "run")


def test_fcopts_own_simulation_csv_reads_as_a_run_log(tmp_path):
    # simulation.csv repeats the time of each valve event (left and right limits) and may
    # start with '#' lines; read as a run log, one row per time is kept
    from fcopt.problem import load_problem
    from fcopt.simulate import simulate_problem

    problem = load_problem(Path(__file__).resolve().parents[1] / "problems" / "prototype-116.toml",
                           overrides=["grid.cells_per_volume=2"])
    sim = simulate_problem(problem)
    sim.write(tmp_path)
    path = tmp_path / "simulation.csv"
    path.write_text("# fcopt simulate prototype-116\n# set: flow.flow_m3_per_h = 116.0\n" + path.read_text())
    t = sim.trajectory.t_s
    repeated = int(np.sum(np.diff(t) == 0.0))
    assert repeated >= 1                        # the valve closes during the run
    log = read_log(path, "run")
    assert log.n_rows == t.size - repeated
    assert np.all(np.diff(log["t_s"]) > 0.0)
    assert log.overrides == ("flow.flow_m3_per_h=116.0",)
    np.testing.assert_array_equal(log["dp_pa"], sim.trajectory["dp_pa"][np.r_[True, np.diff(t) > 0.0]])
    assert "p1_pa" in log.columns and "motor_force_n" in log.ignored_columns
    assert any("left and right limits" in note for note in log.notes)
