"""The studies engine: a real Dask LocalCluster on loopback, the SQLite store, failures as
results, kill -9 of a worker and of the command with a resume that recomputes nothing, and the
per-worker cache of built plants (a cached build gives exactly the result of a fresh one)."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import cloudpickle
import numpy as np
import pytest

from fcopt.errors import InfeasibleError, SolverError
from fcopt.plant import PARAMETER_KEYS, build_plant, steady_initial_state
from fcopt.problem import load_problem, with_values
from fcopt.simulate import ConstantVoltage, simulate_problem
from fcopt.studies.cases import Case, case_key
from fcopt.studies.engine import LOCAL_CLUSTER_CONFIG, StudyEngine, execute_case
from fcopt.studies.store import StudyStore
from fcopt.studies.tasks import (_NOT_BUILT, BUILD_REFERENCE_KEYS, RigCache, SimulateTask, TaskOutput,
                                 plant_signature)

ROOT = Path(__file__).resolve().parents[1]
P116 = ROOT / "problems" / "prototype-116.toml"
#: A small rig: 2 cells per volume and in the pipe (a simulation takes ~0.05 s).
SMALL = ("grid.cells_per_volume=2", "grid.cells_pipe=2")

# the test tasks below are sent to the workers by value (the workers cannot import this file)
cloudpickle.register_pickle_by_value(sys.modules[__name__])


@pytest.fixture(scope="module")
def small():
    return load_problem(P116, overrides=SMALL)



@dataclass(frozen=True)
class SlowLoggedTask:
    """Sleeps, appends the case's mass and its process id to a log, returns the mass."""

    log: str
    sleep_s: float = 0.3
    name: str = "slow-logged"

    def spec(self):
        return {"task": self.name, "sleep_s": self.sleep_s}

    def __call__(self, problem):
        time.sleep(self.sleep_s)
        with open(self.log, "a", encoding="utf-8") as fh:
            fh.write(f"{problem.piston.mass_kg!r} {os.getpid()}\n")
        return TaskOutput({"mass_kg": problem.piston.mass_kg})


@dataclass(frozen=True)
class FailingTask:
    """Fails by the case's piston mass: 31 integrator, 32 infeasible, 33 a plain exception."""

    name: str = "failing"

    def spec(self):
        return {"task": self.name}

    def __call__(self, problem):
        m = problem.piston.mass_kg
        if m == 31.0:
            raise SolverError("simulation: CVODES failed (test)")
        if m == 32.0:
            raise InfeasibleError("no profile keeps the band (test)")
        if m == 33.0:
            return {}["missing"]
        return TaskOutput({"mass_kg": m})


@dataclass(frozen=True)
class WorkerKillingTask:
    """Takes its worker process down (``os._exit``) at a piston mass of 31 kg; quick otherwise."""

    name: str = "worker-killing"

    def spec(self):
        return {"task": self.name}

    def __call__(self, problem):
        if problem.piston.mass_kg == 31.0:
            os._exit(1)
        return TaskOutput({"mass_kg": problem.piston.mass_kg})


@dataclass(frozen=True)
class LateKillingTask:
    """At a piston mass of 31 kg (first time only, marked by a file): returns its result, then
    takes its worker down 0.5 s later, while the client has not fetched the result yet. Every
    execution is logged (mass and process id)."""

    log: str
    name: str = "late-killing"

    def spec(self):
        return {"task": self.name}

    def __call__(self, problem):
        m = problem.piston.mass_kg
        with open(self.log, "a", encoding="utf-8") as fh:
            fh.write(f"{m!r} {os.getpid()}\n")
        marker = Path(self.log + ".killed")
        if m == 31.0 and not marker.exists():
            marker.touch()
            threading.Thread(target=lambda: (time.sleep(0.5), os._exit(1)), daemon=True).start()
        time.sleep(0.3 if m == 31.0 else 0.1)
        return TaskOutput({"mass_kg": m})


def _masses(values):
    return [Case.of({"piston.mass_kg": float(m)}) for m in values]


# ---- the cache of built plants --------------------------------------------------------------

def _perturbed(problem, key):
    value = problem.get(key)
    if isinstance(value, int):
        candidates = (value + 1, value - 1)
    else:
        candidates = (value * 1.07, value * 0.93) if value else (0.1, 1.0)
    for candidate in candidates:
        try:
            return with_values(problem, {key: candidate})
        except Exception:
            continue
    pytest.fail(f"no valid perturbation of {key}")


def test_a_cached_plant_is_the_plant_a_fresh_build_gives(small):
    """For every runtime parameter outside the signature, a plant built from the nominal problem
    and one built from the changed problem are the same Functions: evaluated at the changed
    parameters they agree to rounding (1e-12 relative, the same expression graph). Keys the build
    reads as constants are in the signature."""
    nominal = build_plant(small)
    p0 = nominal.parameters(small)
    x0 = steady_initial_state(nominal, p0, s0_m=small.cylinder.start_position_m).x
    rng = np.random.default_rng(0)
    x = x0 + 0.05 * rng.standard_normal(x0.size)
    checked = 0
    for key in PARAMETER_KEYS:
        changed = _perturbed(small, key)
        if key in BUILD_REFERENCE_KEYS:
            assert plant_signature(changed) != plant_signature(small), key
            continue
        assert plant_signature(changed) == plant_signature(small), key
        fresh = build_plant(changed)
        p = fresh.parameters(changed)
        for valve in (0.0, 1.0):
            a = np.array(nominal.f(x, 1.9, p, valve)).ravel()
            b = np.array(fresh.f(x, 1.9, p, valve)).ravel()
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * np.abs(b).max(), err_msg=key)
            a = np.array(nominal.outputs(x, 1.9, p, valve)).ravel()
            b = np.array(fresh.outputs(x, 1.9, p, valve)).ravel()
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-9, err_msg=key)
        checked += 1
    assert checked == len(PARAMETER_KEYS) - len(BUILD_REFERENCE_KEYS)
    # the sections outside the signature (limits, baseline, inverter, integrator settings) do not
    # enter the build: a changed value builds the same Functions
    p0 = nominal.parameters(small)
    for section in _NOT_BUILT:
        for key, value in small.to_dict()[section].items():
            if isinstance(value, str) or isinstance(value, bool):
                continue
            dotted = f"{section}.{key}"
            changed = _perturbed(small, dotted)
            assert plant_signature(changed) == plant_signature(small), dotted
            fresh = build_plant(changed)
            np.testing.assert_allclose(np.array(fresh.f(x, 1.9, p0, 1.0)).ravel(),
                                       np.array(nominal.f(x, 1.9, p0, 1.0)).ravel(), rtol=1e-12, err_msg=dotted)
    # a structural change (the grid) is a new signature
    assert plant_signature(with_values(small, {"grid.cells_per_volume": 3})) != plant_signature(small)


def test_the_rig_cache_reuses_builds_and_gives_fresh_results(small):
    cache = RigCache()
    sched = ConstantVoltage(1.95)
    a = cache.simulate(small.replace(**{"piston.mass_kg": 28.0}), sched)
    b_problem = small.replace(**{"piston.mass_kg": 33.0})
    b = cache.simulate(b_problem, sched)
    assert (cache.builds, cache.hits) == (1, 1)
    fresh = simulate_problem(b_problem, sched)
    assert b.measuring_time_s == fresh.measuring_time_s                 # the same build: the same numbers
    np.testing.assert_array_equal(b.trajectory["dp_pa"], fresh.trajectory["dp_pa"])
    assert a.measuring_time_s != b.measuring_time_s
    cache.simulate(with_values(small, {"grid.cells_per_volume": 3}), sched)
    assert cache.builds == 2


# ---- the engine on a cluster -------------------------------------------------------------

def test_study_on_a_local_cluster_matches_direct_calls_and_resumes(tmp_path, small, cluster):
    """Cases computed on the cluster equal the task called directly; a second run with the same
    store computes nothing and starts no cluster."""
    task = SimulateTask(series_step_s=0.05)
    cases = _masses([27, 30, 33]) + [Case.of({"baseline.voltage_v": 2.0})]
    store = tmp_path / "study.sqlite"
    with StudyEngine(store, scheduler=cluster.scheduler_address) as engine:
        first = engine.run(small, cases, task, command="test")
    assert first.n_computed == 4 and first.n_reused == 0 and first.statuses() == {"ok": 4}
    workers = {c.worker for c in first.cases}
    assert all(w and not w.startswith("local") for w in workers)         # computed on Dask workers
    for case, res in zip(cases, first.cases, strict=True):
        direct = execute_case(task, case.resolve(small))
        assert res.figures == direct.figures
        assert res.key == case_key(case.resolve(small), task.spec())
    assert set(first.cases[0].series()) == {"t_s", "s_m", "v_m_per_s", "dp_pa", "u_v"}
    with StudyEngine(store, scheduler=cluster.scheduler_address) as engine:
        again = engine.run(small, cases, task, command="test")
        assert engine._client is None                                   # nothing to compute: no cluster
    assert again.n_computed == 0 and again.n_reused == 4
    assert [c.figures for c in again.cases] == [c.figures for c in first.cases]
    assert [c.run_id for c in again.cases] == [first.run_id] * 4
    with StudyStore(store, exclusive=False) as s:
        runs = s.runs()
    assert [(r["n_computed"], r["n_reused"]) for r in runs] == [(4, 0), (0, 4)]


def test_failing_cases_are_stored_and_the_rest_go_on(tmp_path, small, cluster):
    cases = _masses([30, 31, 32, 33, 34]) + [Case.of({"piston.mass_kg": -1.0})]
    store = tmp_path / "study.sqlite"
    with StudyEngine(store, scheduler=cluster.scheduler_address) as engine:
        res = engine.run(small, cases, FailingTask())
    status = [c.status for c in res.cases]
    assert status == ["ok", "failed", "infeasible", "error", "ok", "invalid"]
    assert "CVODES failed" in res.cases[1].message
    assert res.cases[3].message.startswith("KeyError: 'missing'") and "test_studies_engine.py" in res.cases[3].message
    assert "[piston] mass_kg" in res.cases[5].message
    assert res.cases[4].figures == {"mass_kg": 34.0}
    assert res.n_failed == 4
    with StudyEngine(store, scheduler=cluster.scheduler_address) as engine:
        kept = engine.run(small, cases, FailingTask())
    assert kept.n_computed == 0                          # a failure is a result: not computed again
    with StudyEngine(store, scheduler=cluster.scheduler_address, retry_failed=True) as engine:
        retried = engine.run(small, cases, FailingTask())
    assert retried.n_computed == 4 and [c.status for c in retried.cases] == status


def test_a_study_runs_once_at_a_time(tmp_path, small):
    from fcopt.errors import InputError

    with StudyEngine(tmp_path / "study.sqlite", workers=1):
        with pytest.raises(InputError, match=f"the study is running in process {os.getpid()}"):
            StudyEngine(tmp_path / "study.sqlite", workers=1)
        with StudyStore(tmp_path / "study.sqlite", exclusive=False) as reader:     # reading is allowed
            assert reader.count() == 0
    with StudyEngine(tmp_path / "study.sqlite", workers=1):                        # released on close
        pass


def _worker_settings(dask_worker):
    import dask

    return ({key: dask.config.get(key) for key in LOCAL_CLUSTER_CONFIG}
            | {"profiling": "profile" in dask_worker.periodic_callbacks})


def test_the_engine_starts_its_own_local_cluster(tmp_path, small):
    """On loopback, with the engine's Dask settings on the workers and the scheduler, and they
    stay local to the cluster (the caller's configuration is left as it was)."""
    import dask
    import distributed  # noqa: F401 - loads Dask's distributed configuration

    before = {key: dask.config.get(key) for key in LOCAL_CLUSTER_CONFIG}
    with StudyEngine(tmp_path / "s.sqlite", workers=2) as engine:
        res = engine.run(small, _masses([29, 31]), SimulateTask(series_step_s=0))
        assert engine.n_threads() == 2
        assert engine._cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        settings = engine.client().run(_worker_settings)
        assert all(s == {**LOCAL_CLUSTER_CONFIG, "profiling": False} for s in settings.values()), settings
        tick_ms = engine._cluster.scheduler.periodic_callbacks["tick"].callback_time
        assert tick_ms == 1000.0
    assert res.statuses() == {"ok": 2}
    assert {key: dask.config.get(key) for key in LOCAL_CLUSTER_CONFIG} == before


def _log_lines(path: Path) -> list[str]:
    return path.read_text(encoding="utf-8").splitlines() if path.exists() else []


def test_kill_9_of_a_worker_mid_study_then_resume_recomputes_nothing(tmp_path, small):
    """A worker killed while it computes is replaced, its case rescheduled; every case finishes;
    a second run computes none (the task's log of executions does not grow)."""
    log = tmp_path / "executions.log"
    task = SlowLoggedTask(str(log))
    cases = _masses(range(20, 34))
    store = tmp_path / "study.sqlite"
    killed = {}

    def kill_one_when_busy(victim):
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and len(_log_lines(log)) < 3:
            time.sleep(0.02)
        killed["pid"] = victim
        os.kill(victim, signal.SIGKILL)

    with StudyEngine(store, workers=2) as engine:
        victim = sorted(engine.client().run(os.getpid).values())[0]
        killer = threading.Thread(target=kill_one_when_busy, args=(victim,))
        killer.start()
        res = engine.run(small, cases, task)
        killer.join()
        assert victim not in engine.client().run(os.getpid).values()     # the nanny started a new worker
    assert killed["pid"] == victim
    assert res.statuses() == {"ok": len(cases)}
    assert sorted(c.figures["mass_kg"] for c in res.cases) == [float(m) for m in range(20, 34)]
    executions = len(_log_lines(log))
    assert executions >= len(cases)             # the killed worker's case ran again (>=: it may have logged)
    with StudyEngine(store, workers=2) as engine:
        again = engine.run(small, cases, task)
    assert again.n_computed == 0 and again.n_reused == len(cases)
    assert len(_log_lines(log)) == executions


def _stored(store: Path) -> dict[str, tuple]:
    with sqlite3.connect(store, timeout=30) as db:
        return {k: (f, r) for k, f, r in db.execute("SELECT case_key, finished_utc, run_id FROM cases")}


def test_kill_9_of_the_command_mid_study_then_resume_recomputes_nothing(tmp_path):
    """SIGKILL of `fcopt sweep` loses at most the cases in flight: the stored cases survive
    unchanged (same time stamp, same run), and the same command with the same --out computes
    exactly the missing ones."""
    import psutil

    out = tmp_path / "sweep"
    n_cases = 40
    cmd = [sys.executable, "-m", "fcopt.cli", "sweep", str(P116), "--vary", f"piston.mass_kg=20:40:{n_cases}",
           "--set", "grid.cells_per_volume=8", "--workers", "2", "--out", str(out), "--quiet"]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    store = out / "study.sqlite"
    children: list = []
    try:
        deadline = time.monotonic() + 120
        count = 0
        while time.monotonic() < deadline and proc.poll() is None:
            if store.exists():
                try:
                    count = len(_stored(store))
                except sqlite3.OperationalError:     # the store is being created
                    count = 0
                if count >= 3:
                    break
            time.sleep(0.02)
        assert proc.poll() is None, proc.stderr.read().decode()
        children = psutil.Process(proc.pid).children(recursive=True)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.stdout.close()
        proc.stderr.close()
    # the cluster's processes notice their parent is gone and exit
    _, alive = psutil.wait_procs(children, timeout=30)
    for p in alive:                                   # pragma: no cover - only if they hang
        p.kill()
    assert not alive, f"worker processes outlived the killed command: {[p.pid for p in alive]}"
    before = _stored(store)
    assert 3 <= len(before) < n_cases
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert f"cases={n_cases} computed={n_cases - len(before)} reused={len(before)} failed=0" in res.stdout
    after = _stored(store)
    assert len(after) == n_cases
    assert all(after[k] == v for k, v in before.items())     # not one stored case written again
    assert (out / "results.csv").read_text().count("\n") == n_cases + 1


def test_ctrl_c_stops_the_study_and_keeps_its_store(tmp_path):
    """SIGINT to the command's process group (Ctrl-C in a terminal reaches the workers too):
    exit code 130, one line, no worker traceback, the finished cases kept for the next run."""
    import psutil

    out = tmp_path / "sweep"
    cmd = [sys.executable, "-m", "fcopt.cli", "sweep", str(P116), "--vary", "piston.mass_kg=20:40:400",
           "--workers", "2", "--out", str(out), "--quiet"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    store = out / "study.sqlite"
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            try:
                if store.exists() and len(_stored(store)) >= 3:
                    break
            except sqlite3.OperationalError:
                pass
            time.sleep(0.02)
        children = psutil.Process(proc.pid).children(recursive=True)
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130
    err = err.decode()
    assert "interrupted" in err and "Traceback" not in err, err
    _, alive = psutil.wait_procs(children, timeout=30)
    assert not alive
    assert 3 <= len(_stored(store)) < 400


def test_cluster_teardown_keeps_dasks_shutdown_noise_off_stderr(capsys):
    """The scheduler's CRITICAL "Closed comm" race at shutdown (seen after Ctrl-C in CI) must not
    reach the user's terminal; the handler's level is restored afterwards."""
    import io
    import logging

    from fcopt.studies.engine import _quiet_teardown

    stream = io.StringIO()
    handler = logging.StreamHandler(stream)
    logger = logging.getLogger("distributed")
    logger.addHandler(handler)
    try:
        with _quiet_teardown():
            logging.getLogger("distributed.scheduler").critical("Closed comm while trying to write")
        assert stream.getvalue() == ""
        assert handler.level == logging.NOTSET
        logging.getLogger("distributed.scheduler").critical("after teardown")
        assert "after teardown" in stream.getvalue()
    finally:
        logger.removeHandler(handler)


def test_batch_sizes_follow_the_measured_case_times():
    """Single cases until a time is known; then about BATCH_TARGET_S of work per batch, at most
    MAX_BATCH cases; cases longer than the target go alone."""
    from fcopt.studies.engine import BATCH_TARGET_S, MAX_BATCH, _Batcher

    b = _Batcher(threads=2)
    assert b.in_flight == 4 and b.size() == 1
    b.record(float("nan"))                               # a crashed case has no time
    assert b.size() == 1
    for _ in range(3):
        b.record(0.07)
    assert b.size() == int(BATCH_TARGET_S // 0.07)
    b.record(1e-5)
    assert b.size() == int(BATCH_TARGET_S // ((3 * 0.07 + 1e-5) / 4))
    fast = _Batcher(threads=1)
    fast.record(1e-6)
    assert fast.size() == MAX_BATCH
    slow = _Batcher(threads=1)
    slow.record(5.0)
    assert slow.size() == 1


def test_a_case_that_kills_its_worker_is_stored_as_crashed_and_its_batch_goes_on(tmp_path, small):
    """The quick cases travel in batches; the batch with the killing case is split, so that only
    that case is stored as crashed and every other case of the batch as ok."""
    cases = _masses([20 + 0.5 * k for k in range(30)])          # 31.0 kg is the 23rd case
    with StudyEngine(tmp_path / "study.sqlite", workers=2) as engine:
        res = engine.run(small, cases, WorkerKillingTask())
    status = {c.case.overrides[0][1]: c.status for c in res.cases}
    assert status.pop(31.0) == "crashed"
    assert set(status.values()) == {"ok"} and len(status) == 29
    crashed = next(c for c in res.cases if c.status == "crashed")
    assert "KilledWorker" in crashed.message


def test_a_finished_result_lost_with_its_worker_before_it_is_fetched_is_recomputed(tmp_path, small):
    """Dask keeps a finished result on the worker that computed it until the client fetches it.
    The progress callback holds the client up (3 s for each of the first three cases) while the
    31 kg case finishes and its worker dies 0.5 s later: that result is lost before the client
    asks for it. The scheduler must compute it again and the study finish with every case ok
    (a hang here would stall an overnight envelope)."""
    log = tmp_path / "executions.log"
    calls = []

    def slow_client(snapshot):
        calls.append(snapshot)
        if 1 < len(calls) <= 4:              # the first call comes before any case is done
            time.sleep(3.0)

    cases = _masses([30.0, 30.5, 31.0, 31.5, 32.0, 32.5])
    with StudyEngine(tmp_path / "study.sqlite", workers=2, progress=slow_client) as engine:
        res = engine.run(small, cases, LateKillingTask(str(log)))
    runs = [float(line.split()[0]) for line in log.read_text(encoding="utf-8").splitlines()]
    assert runs.count(31.0) >= 2, f"the 31 kg result was fetched before its worker died: {runs}"
    assert [c.status for c in res.cases] == ["ok"] * len(cases)
    assert [c.figures["mass_kg"] for c in res.cases] == [30.0, 30.5, 31.0, 31.5, 32.0, 32.5]


def test_workers_that_their_nannies_do_not_restart_are_replaced(tmp_path, small):
    """Dask's nanny does not restart a worker that dies while the nanny is still starting it (a
    case that kills its worker, rescheduled onto the fresh one): with both workers gone the study
    waited for ever. Here the nannies of the cluster restart nothing at all; the engine must
    replace the lost workers itself and finish, the killing case stored as crashed."""
    cases = _masses([29.0, 30.0, 31.0, 32.0, 33.0, 34.0])
    out = {}

    async def no_restart(exitcode):
        return None

    def study():      # in a thread of its own (the store's connection too), so that a hang can fail the test
        with StudyEngine(tmp_path / "study.sqlite", workers=2, worker_grace_s=5.0) as engine:
            engine.client()
            for nanny in list(engine._cluster.workers.values()):
                nanny._on_worker_exit = no_restart
            out["res"] = engine.run(small, cases, WorkerKillingTask())

    runner = threading.Thread(target=study, daemon=True)
    runner.start()
    runner.join(timeout=240.0)
    assert not runner.is_alive(), "the study hung with its workers gone"
    status = {c.case.overrides[0][1]: c.status for c in out["res"].cases}
    assert status.pop(31.0) == "crashed"
    assert set(status.values()) == {"ok"} and len(status) == 5
