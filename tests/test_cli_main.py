"""The command line itself: version, help, completion, --json, -q, plain progress, input checks."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

import fcopt
from fcopt.cli import app

ROOT = Path(__file__).resolve().parents[1]
P116 = str(ROOT / "problems" / "prototype-116.toml")
#: A plant that simulates in well under a second (results need not be converged here).
SMALL = ["--set", "grid.cells_per_volume=2", "--set", "grid.cells_pipe=2", "--set", "simulation.duration_s=1"]

runner = CliRunner()


def _fcopt(*args, cwd=None, env=None, timeout=300):
    """Run the installed CLI as a user would, in a subprocess with pipes (not a terminal)."""
    return subprocess.run([sys.executable, "-m", "fcopt", *args], capture_output=True, text=True, cwd=cwd,
                          env={**os.environ, **(env or {})}, timeout=timeout)


def _error_lines(stderr: str) -> list[str]:
    return [ln for ln in stderr.splitlines() if ln.strip() and not ln.startswith("fcopt ")]


def test_version_help_and_module_entry_point():
    res = runner.invoke(app, ["--version"])
    assert res.exit_code == 0 and res.stdout.strip() == f"fcopt {fcopt.__version__}"
    for args in (["-h"], ["--help"], ["simulate", "-h"], ["optimize", "-h"]):
        res = runner.invoke(app, args)
        assert res.exit_code == 0 and "Usage" in res.stdout, args
    assert "--json" in runner.invoke(app, ["optimize", "-h"]).stdout
    proc = _fcopt("--version")
    assert proc.returncode == 0 and proc.stdout.strip() == f"fcopt {fcopt.__version__}"


def test_help_texts_lose_no_characters_to_rich_markup():
    """Typer renders help as rich markup: an unescaped ``[uncertainty]`` would vanish from ``--help``.

    Every help text, rendered, must keep all its characters but the escaping backslashes.
    """
    import typer.main
    from rich.text import Text

    group = typer.main.get_command(app)
    checked = 0
    for name, command in group.commands.items():
        texts = [command.help or ""] + [getattr(p, "help", None) or "" for p in command.params]
        for text in texts:
            plain = Text.from_markup(text).plain
            assert len(plain) == len(text) - text.count("\\["), f"fcopt {name}: markup eats part of {text!r}"
            checked += 1
    assert checked > 50


def test_shell_completion_is_offered():
    res = runner.invoke(app, ["--help"])
    assert "--install-completion" in res.stdout and "--show-completion" in res.stdout
    proc = _fcopt("--show-completion", "bash")
    assert proc.returncode == 0 and "complete" in proc.stdout and "fcopt" in proc.stdout


def test_quiet_line_is_never_wrapped_when_piped(tmp_path):
    out = tmp_path / ("a-long-folder-name-" * 5) / "run"
    proc = _fcopt("simulate", P116, *SMALL, "--out", str(out), "-q", env={"COLUMNS": "40"})
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert lines == [f"measuring_time_s={lines[0].split()[0].split('=')[1]} results={out}"]
    # no terminal: the stages are plain lines on stderr, nothing else is printed with -q
    assert proc.stderr == ""


def test_plain_progress_lines_without_a_terminal(tmp_path):
    proc = _fcopt("simulate", P116, *SMALL, "--out", str(tmp_path / "run"))
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.splitlines()[0].startswith("fcopt simulate: simulating (constant 1.95 V)")
    assert "\x1b" not in proc.stderr          # no live display, no escape codes


def _json(res, folder: Path, summary: str):
    data = json.loads(res.stdout)           # stdout is the JSON object and nothing else
    assert data.pop("results") == str(folder)
    assert data == json.loads((folder / summary).read_text())
    return data


def test_json_on_every_command(tmp_path):
    res = runner.invoke(app, ["simulate", P116, *SMALL, "--out", str(tmp_path / "sim"), "--json"])
    assert res.exit_code == 0, res.output
    assert _json(res, tmp_path / "sim", "summary.json")["command"] == "simulate"
    res = runner.invoke(app, ["make-log", P116, "--kind", "motor", "--out", str(tmp_path / "log"), "--json"])
    assert res.exit_code == 0, res.output
    assert _json(res, tmp_path / "log", "make-log.json")["kind"] == "motor"
    res = runner.invoke(app, ["fit", "motor", str(tmp_path / "log" / "motor.csv"), "--problem", P116,
                              "--out", str(tmp_path / "fit"), "--json"])
    assert res.exit_code == 0, res.output
    assert _json(res, tmp_path / "fit", "fit.json")["kind"] == "motor"
    res = runner.invoke(app, ["verify", P116, *SMALL, "--study", "solver", "--out", str(tmp_path / "verify"),
                              "--json"])
    assert res.exit_code in (0, 3), res.output
    assert _json(res, tmp_path / "verify", "verification.json")["command"] == "verify"
    res = runner.invoke(app, ["optimize", P116, *SMALL[:4], "--method", "shooting", "--shooting-budget", "10",
                              "--out", str(tmp_path / "opt"), "--json"])
    assert res.exit_code in (0, 3), res.output
    data = _json(res, tmp_path / "opt", "summary.json")
    from fcopt.design.baselines import usable_voltage_range
    from fcopt.problem import load_problem

    assert data["command"] == "optimize"
    assert data["best_constant_search"]["range_v"] == list(usable_voltage_range(load_problem(P116)))
    # the reported best constant is the highest of the maxima it lists
    maxima = data["best_constant_search"]["maxima"]
    assert maxima and data["best_constant_measuring_time_s"] == max(m["measuring_time_s"] for m in maxima)


def test_errors_name_the_real_source(tmp_path):
    frag = tmp_path / "fitted.toml"
    frag.write_text("[flow]\nflow_m3_per_h = -5.0\n")
    res = runner.invoke(app, ["simulate", P116, "--params", str(frag), "--out", str(tmp_path / "a")])
    assert res.exit_code == 2
    assert _error_lines(res.stderr) == [f"error: {frag}: [flow] flow_m3_per_h: expected a value > 0 and <= 5000 "
                                        f"m3/h, got -5.0"]
    res = runner.invoke(app, ["simulate", P116, "--set", "flow.flow_m3_per_h=-5", "--out", str(tmp_path / "b")])
    assert res.exit_code == 2 and _error_lines(res.stderr)[0].startswith("error: --set flow.flow_m3_per_h=-5: ")
    res = runner.invoke(app, ["simulate", P116, "--set", "flow.flow_m3_per_h", "--out", str(tmp_path / "c")])
    assert res.exit_code == 2 and "e.g. flow.flow_m3_per_h=90" in res.stderr
    assert not any((tmp_path / n).exists() for n in "abc")


@pytest.mark.parametrize("name", ["../../escaped", "nested/name"])
def test_name_traversal_is_refused(tmp_path, name):
    work = tmp_path / "deep" / "work"
    work.mkdir(parents=True)
    text = Path(P116).read_text().replace('name = "prototype-116"', f'name = "{name}"')
    problem = work / "p.toml"
    problem.write_text(text)
    res = _fcopt("simulate", str(problem), *SMALL, "-q", cwd=work)
    assert res.returncode == 2, res.stderr
    assert "[meta] name: expected a plain file name" in res.stderr
    # nothing written anywhere: not outside results/, not nested in it
    assert sorted(p.name for p in work.iterdir()) == ["p.toml"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["deep"]
    assert sorted(p.name for p in (tmp_path / "deep").iterdir()) == ["work"]


@pytest.mark.parametrize("command", ["simulate", "optimize"])
def test_unwritable_output_fails_before_any_work(tmp_path, command):
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    targets = [blocker / "run"]
    if os.geteuid() != 0:       # root ignores permission bits
        ro = tmp_path / "read-only"
        ro.mkdir()
        ro.chmod(0o555)
        targets.append(ro / "run")
    for target in targets:
        res = runner.invoke(app, [command, P116, "--out", str(target)])
        assert res.exit_code == 2, res.output
        assert _error_lines(res.stderr) == [_error_lines(res.stderr)[0]]
        assert "cannot create the result folder" in res.stderr
        assert "simulating" not in res.stderr         # no stage started
        assert not target.exists()


def _profile(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "profile.csv"
    path.write_text(text)
    return path


def test_voltage_profile_breaking_the_slew_limit_is_flagged(tmp_path):
    step = _profile(tmp_path, "t_s,u_v\n0,1.0\n0.5,1.0\n0.51,4.0\n1,4.0\n")
    res = runner.invoke(app, ["simulate", P116, *SMALL, "--voltage", str(step), "--out", str(tmp_path / "warned")])
    assert res.exit_code == 0, res.output
    assert "warning:" in res.stderr and "slew_rate_v_per_s = 10 V/s" in res.stderr and "300 V/s" in res.stderr
    assert "assumed: the voltage follows the profile as given" in res.stderr
    res = runner.invoke(app, ["simulate", P116, *SMALL, "--voltage", str(step), "--strict",
                              "--out", str(tmp_path / "refused")])
    assert res.exit_code == 2 and "refused with --strict" in res.stderr
    assert not (tmp_path / "refused").exists()


def test_voltage_profile_starting_late_is_flagged(tmp_path):
    late = _profile(tmp_path, "t_s,u_v\n0.5,1.9\n1,2.0\n")
    res = runner.invoke(app, ["simulate", P116, *SMALL, "--voltage", str(late), "--out", str(tmp_path / "w")])
    assert res.exit_code == 0, res.output
    assert "starts at t = 0.5 s" in res.stderr and "its first value 1.9 V from t = 0" in res.stderr
    res = runner.invoke(app, ["simulate", P116, *SMALL, "--voltage", str(late), "--strict", "--out",
                              str(tmp_path / "r")])
    assert res.exit_code == 2 and not (tmp_path / "r").exists()
    # a profile of fcopt's own, starting at t = 0 within the slew limit, passes --strict silently
    ok = _profile(tmp_path, "# fcopt 0.1.0 optimize\nt_s,u_v\n0,1.9\n0.05,2.3\n1,2.3\n")
    res = runner.invoke(app, ["simulate", P116, *SMALL, "--voltage", str(ok), "--strict", "--out",
                              str(tmp_path / "ok")])
    assert res.exit_code == 0 and "warning" not in res.stderr, res.stderr


def test_huge_output_grid_is_refused_or_announced(tmp_path, capsys):
    res = runner.invoke(app, ["simulate", P116, "--set", "simulation.output_step_s=1e-6", "--out",
                              str(tmp_path / "huge")])
    assert res.exit_code == 2 and "output_step_s = 1e-06 s" in res.stderr and "GB" in res.stderr
    assert not (tmp_path / "huge").exists()
    from fcopt.commands._common import check_output_size
    from fcopt.problem import load_problem

    # 8 s at 20 us: 4e5 rows x 29 columns x ~22 bytes = ~255 MB
    check_output_size(load_problem(P116, overrides=["simulation.output_step_s=2e-5"]), columns=29)
    err = capsys.readouterr().err
    assert "warning:" in err and "4e+05 output samples" in err and "MB" in err


def test_long_cell_texts_end_at_a_word_and_say_where_the_rest_is():
    """A table cell keeps a short text whole; a long one ends at a word (not mid-word, as a plain
    slice did: "the profile," for "the profile, not the rig, limits") and names the file with all of it."""
    from fcopt.commands._common import CELL_TEXT_CHARS, shortened

    short = "the profile, not the rig, limits"
    assert shortened(short, "envelope.json") == short
    long = " ".join(f"word{i}" for i in range(200))
    out = shortened(long, "envelope.json")
    assert out.endswith(" … (envelope.json has the whole text)")
    kept = out.removesuffix(" … (envelope.json has the whole text)")
    assert len(kept) <= CELL_TEXT_CHARS and long.startswith(kept) and long[len(kept)] == " "
