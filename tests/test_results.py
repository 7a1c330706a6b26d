"""Result folders (claimed at start, complete or absent), provenance of merged fragments, CSV headers."""

from __future__ import annotations

import hashlib
import json
import os
import stat
from pathlib import Path

import pytest

from fcopt import results
from fcopt.errors import InputError, ProblemFileError
from fcopt.problem import load_problem
from fcopt.results import CLAIM_MARKER, ResultFolder, write_result_folder
from fcopt.simulate import read_voltage_profile, write_voltage_profile
from fcopt.simulate.profiles import VoltageProfile

ROOT = Path(__file__).resolve().parents[1]
P116 = ROOT / "problems" / "prototype-116.toml"


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


def test_claim_creates_the_folder_at_once_and_commit_replaces_it(tmp_path):
    claim = ResultFolder.claim(problem_name="p", command="simulate", digest="abcd1234", root=tmp_path)
    assert claim.path.parent == tmp_path and claim.path.name.startswith("p-simulate-")
    assert claim.path.name.endswith("-abcd1234")
    # while the run works the folder holds only the marker: never mistaken for a result
    assert _leftovers(claim.path) == [CLAIM_MARKER]
    assert json.loads((claim.path / CLAIM_MARKER).read_text())["pid"] == os.getpid()
    out = claim.commit(lambda tmp: (tmp / "summary.json").write_text("{}"))
    assert out == claim.path and _leftovers(out) == ["summary.json"]
    assert _leftovers(tmp_path) == [out.name]          # no staging folder left


def test_same_second_same_inputs_get_a_suffix(tmp_path, monkeypatch):
    monkeypatch.setattr(results, "utc_stamp", lambda: "20250101T120000Z")
    a = ResultFolder.claim(problem_name="p", command="simulate", digest="d", root=tmp_path)
    b = ResultFolder.claim(problem_name="p", command="simulate", digest="d", root=tmp_path)
    assert a.path.name == "p-simulate-20250101T120000Z-d"
    assert b.path.name == "p-simulate-20250101T120000Z-d-2"


@pytest.mark.parametrize("error", [RuntimeError("writer failed"), KeyboardInterrupt()])
def test_a_failed_or_interrupted_writer_leaves_nothing(tmp_path, error):
    claim = ResultFolder.claim(problem_name="p", command="optimize", root=tmp_path)

    def writer(tmp: Path):
        (tmp / "profile_time.csv").write_text("t_s,u_v\n0,1\n")
        raise error

    with pytest.raises(type(error)):
        claim.commit(writer)
    assert _leftovers(tmp_path) == []


def test_context_manager_releases_on_error_and_keeps_a_given_empty_folder(tmp_path):
    given = tmp_path / "given"
    given.mkdir()
    with pytest.raises(KeyboardInterrupt):
        with ResultFolder.claim(given):
            assert _leftovers(given) == [CLAIM_MARKER]
            raise KeyboardInterrupt
    assert given.is_dir() and _leftovers(given) == []      # as the user made it
    assert _leftovers(tmp_path) == ["given"]


def test_a_claimed_or_non_empty_folder_is_refused(tmp_path):
    claim = ResultFolder.claim(tmp_path / "run")
    with pytest.raises(InputError, match="claimed by another fcopt run"):
        ResultFolder.claim(tmp_path / "run")
    claim.commit(lambda tmp: (tmp / "a.txt").write_text("a"))
    with pytest.raises(InputError, match="never overwritten"):
        ResultFolder.claim(tmp_path / "run")
    # the library entry point claims a fresh folder on its own
    assert write_result_folder(tmp_path / "other", lambda tmp: (tmp / "b.txt").write_text("b")).is_dir()


def test_folders_honour_the_umask(tmp_path):
    old = os.umask(0o002)
    try:
        claim = ResultFolder.claim(problem_name="p", command="simulate", root=tmp_path / "results")
        out = claim.commit(lambda tmp: (tmp / "summary.json").write_text("{}"))
    finally:
        os.umask(old)
    assert stat.S_IMODE(out.stat().st_mode) == 0o775          # group-writable, world-readable: not 0700
    assert stat.S_IMODE((out / "summary.json").stat().st_mode) == 0o664


def test_unwritable_target_is_refused_before_any_work(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    with pytest.raises(InputError, match="cannot create the result folder"):
        ResultFolder.claim(blocker / "run")
    if os.geteuid() != 0:   # root ignores permission bits
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o555)
        try:
            with pytest.raises(InputError, match="cannot"):
                ResultFolder.claim(ro / "run")
        finally:
            ro.chmod(0o755)


def _fragment(tmp_path: Path, text: str, name: str = "fitted.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_params_fragments_are_recorded_with_their_changes(tmp_path):
    nominal = load_problem(P116)
    frag = _fragment(tmp_path, "[motor]\nalpha_n_s_v_per_m_a = 400.5\nfriction_force_n = 2.5\n")
    second = _fragment(tmp_path, "[motor]\nalpha_n_s_v_per_m_a = 401.0\n", "second.toml")
    prob = load_problem(P116, params_files=[frag, second], overrides=["flow.flow_m3_per_h=90"])
    info = results.provenance(prob)
    # the problem file's hash is unchanged, the resolved problem's is not
    assert info["problem_sha256"] == nominal.sha256
    assert info["resolved_problem_sha256"] != nominal.resolved_sha256
    assert info["resolved_problem_sha256"] == load_problem(
        P116, params_files=[frag, second], overrides=["flow.flow_m3_per_h=90"]).resolved_sha256
    first, later = info["params"]
    assert first["path"] == str(frag) and first["sha256"] == hashlib.sha256(frag.read_bytes()).hexdigest()
    assert first["changes"] == [
        {"key": "motor.alpha_n_s_v_per_m_a", "old": nominal.motor.alpha_n_s_v_per_m_a, "new": 400.5},
        {"key": "motor.friction_force_n", "old": nominal.motor.friction_force_n, "new": 2.5}]
    # the second fragment changes the first one's value
    assert later["changes"] == [{"key": "motor.alpha_n_s_v_per_m_a", "old": 400.5, "new": 401.0}]
    assert info["override_changes"] == [{"key": "flow.flow_m3_per_h", "old": nominal.flow.flow_m3_per_h, "new": 90}]
    assert prob.motor.alpha_n_s_v_per_m_a == 401.0
    json.dumps(info)        # JSON-safe


def test_resolved_hash_is_the_values_not_the_route(tmp_path):
    nominal = load_problem(P116)
    same = _fragment(tmp_path, f"[flow]\nflow_m3_per_h = {nominal.flow.flow_m3_per_h!r}\n")
    assert load_problem(P116, params_files=[same]).resolved_sha256 == nominal.resolved_sha256
    assert load_problem(P116, overrides=["flow.flow_m3_per_h=90"]).resolved_sha256 != nominal.resolved_sha256


def test_bad_values_are_blamed_on_their_source(tmp_path):
    frag = _fragment(tmp_path, "[flow]\nflow_m3_per_h = -5.0\n")
    with pytest.raises(ProblemFileError) as info:
        load_problem(P116, params_files=[frag])
    assert str(info.value).startswith(f"{frag}: [flow] flow_m3_per_h: expected a value > 0")
    with pytest.raises(ProblemFileError) as info:
        load_problem(P116, overrides=["flow.flow_m3_per_h=-5"])
    assert str(info.value).startswith("--set flow.flow_m3_per_h=-5: [flow] flow_m3_per_h")
    # a cross-check names the problem file and says which key came from where
    with pytest.raises(ProblemFileError) as info:
        load_problem(P116, overrides=["cylinder.start_position_m=3.55"])
    assert "start_position_m from --set cylinder.start_position_m=3.55" in str(info.value)
    with pytest.raises(ProblemFileError, match=r"e\.g\. flow\.flow_m3_per_h=90"):
        load_problem(P116, overrides=["flow.flow_m3_per_h"])
    # the example in the message is a valid override
    load_problem(P116, overrides=["flow.flow_m3_per_h=90"])


@pytest.mark.parametrize("name", ["../../x", "a/b", "..", ".hidden", "white space", "x" * 101, "tab\there"])
def test_problem_names_must_be_plain_file_names(tmp_path, name):
    text = P116.read_text().replace('name = "prototype-116"', f"name = {json.dumps(name)}")
    assert text != P116.read_text()
    path = tmp_path / "p.toml"
    path.write_text(text)
    with pytest.raises(ProblemFileError, match=r"\[meta\] name: expected a plain file name"):
        load_problem(path)
    with pytest.raises(ProblemFileError, match=r"^--set meta\.name=.*\[meta\] name"):
        load_problem(P116, overrides=[f"meta.name={json.dumps(name)}"])


def test_file_stems_are_made_plain(tmp_path):
    text = P116.read_text().replace('name = "prototype-116"', 'name = ""')
    path = tmp_path / "my rig (copy).toml"
    path.write_text(text)
    assert load_problem(path).name == "my-rig-copy"


def test_csv_headers_say_what_produced_the_file_and_readers_skip_them(tmp_path):
    frag = _fragment(tmp_path, "[motor]\nfriction_force_n = 2.5\n")
    prob = load_problem(P116, params_files=[frag], overrides=["flow.flow_m3_per_h=90"])
    header = results.csv_header(prob, "optimize", run="prototype-116-optimize-x", lines=["extra line"])
    text = "\n".join(header)
    for fragment in ("fcopt ", "optimize", "run prototype-116-optimize-x", "problem: prototype-116",
                     prob.resolved_sha256[:16], "flow: 90 m3/h", f"params: {frag}", "overrides: flow.flow_m3_per_h=90",
                     "extra line"):
        assert fragment in text, fragment
    path = tmp_path / "profile_position.csv"
    write_voltage_profile(path, VoltageProfile("position", (0.1, 1.0, 3.5), (1.9, 2.0, 1.8)), comments=header)
    lines = path.read_text().splitlines()
    assert lines[:len(header)] == [f"# {h}" for h in header] and lines[len(header)] == "s_m,u_v"
    back = read_voltage_profile(path)
    assert back.knots == (0.1, 1.0, 3.5) and back.voltages_v == (1.9, 2.0, 1.8)


def test_outputs_doc_lists_every_csv_column():
    """docs/outputs.md describes each column of simulation.csv with its unit."""
    from fcopt.plant.model import OUTPUTS
    from fcopt.simulate import CSV_COLUMNS

    units = {name: unit for name, unit, _ in OUTPUTS} | {"t_s": "s", "valve_target": "-"}
    doc = (ROOT / "docs" / "outputs.md").read_text()
    missing = [c for c in CSV_COLUMNS if f"| `{c}` | {units[c]} |" not in doc]
    assert not missing, f"docs/outputs.md: describe the columns {missing}"


def _threads_seen(env_extra: dict[str, str]) -> dict:
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS")}
    env.update(env_extra)
    code = "import json, fcopt.results as r; print(json.dumps(r.provenance()['solver_threads']))"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout)


def test_solver_threads_default_to_one_and_are_recorded():
    # unset: fcopt keeps the solver's OpenMP/OpenBLAS to one thread each, and says so
    assert _threads_seen({}) == {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    # a user's choice made before Python starts is kept
    assert _threads_seen({"OMP_NUM_THREADS": "2"}) == {"OMP_NUM_THREADS": "2", "OPENBLAS_NUM_THREADS": "1"}
