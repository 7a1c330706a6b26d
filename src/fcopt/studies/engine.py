"""The studies engine: many cases of one task on a Dask cluster, with a transactional store.

::

    with StudyEngine("out/study.sqlite", workers=2) as engine:
        result = engine.run(problem, cases, SimulateTask(), command="fcopt sweep ...")

* Cases are resolved and keyed on the client; those already in the store are not computed
  again (a case that failed stays failed unless ``retry_failed``).
* The rest go to a Dask ``distributed`` cluster: a ``LocalCluster`` of one single-threaded
  worker process per core (``workers``) started on the loopback interface, or an existing
  cluster (``scheduler="tcp://HOST:PORT"``). The cluster is started only if something is left
  to compute.
* Each finished case is written by the client in its own transaction, so a kill loses at
  most the cases in flight. Short cases travel in small batches (about 0.3 s of work per Dask
  task), and only two batches per worker are in flight at a time. A worker killed mid-case is replaced by its nanny and its case
  rescheduled; a case that keeps killing its workers (more often than Dask's
  ``distributed.scheduler.allowed-failures``, 3) is stored as "crashed" (a batch that does is
  split, and its cases run one by one; a case that failed so beside other tasks runs again
  by itself before it is stored as crashed). A nanny whose worker dies while the nanny is
  still starting it does not restart it (Dask's own race): the engine watches its local
  cluster and replaces workers missing for :data:`WORKER_GRACE_S` (without that, a case that
  kills its workers took both down and the study waited for ever).
* A task's failure is a result: integrator failures ("failed"), infeasible problems
  ("infeasible"), failed verifications ("unverified"), invalid values ("invalid") and any other
  exception ("error", with its type) are stored with their message and the study goes on.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from fcopt.errors import FcoptError, InfeasibleError, InputError, OptionError, SolverError, VerificationError
from fcopt.problem import Problem
from fcopt.studies.cases import Case, case_key, code_fingerprint
from fcopt.studies.store import StoredCase, StudyStore
from fcopt.studies.tasks import pack_series, unpack_series

#: Statuses of a stored case. "ok" and "unverified" carry figures.
STATUSES = ("ok", "unverified", "failed", "infeasible", "invalid", "error", "crashed")
#: Seconds to wait for an existing scheduler (--scheduler) to answer.
CONNECT_TIMEOUT_S = 10
#: Statuses that count as failures in the progress and the summaries.
FAILED = ("failed", "infeasible", "invalid", "error", "crashed")


@dataclass(frozen=True)
class CaseOutcome:
    """What a worker returns for one case."""

    status: str
    message: str
    figures: Mapping[str, Any]
    series: bytes | None
    wall_time_s: float
    worker: str


def execute_case(task, problem: Problem) -> CaseOutcome:
    """Run ``task(problem)`` and turn any failure into a status (runs on a worker)."""
    t0 = time.perf_counter()
    figures: Mapping[str, Any] = {}
    series = None
    try:
        out = task(problem)
        status, message, figures, series = out.status, out.message, dict(out.figures), pack_series(out.series)
    except SolverError as exc:
        status, message = "failed", str(exc)
    except InfeasibleError as exc:
        status, message = "infeasible", str(exc)
    except VerificationError as exc:
        status, message = "unverified", str(exc)
    except InputError as exc:
        status, message = "invalid", str(exc)
    except FcoptError as exc:
        status, message = "error", f"{type(exc).__name__}: {exc}"
    except Exception as exc:    # a study goes on: the case records what went wrong and where
        where = traceback.extract_tb(exc.__traceback__)[-1]
        status = "error"
        message = f"{type(exc).__name__}: {exc} (at {Path(where.filename).name}:{where.lineno})"
    return CaseOutcome(status, message, figures, series, time.perf_counter() - t0, _worker_name())


def execute_batch(task, problems: Sequence[Problem]) -> list[CaseOutcome]:
    """:func:`execute_case` for each of a few short cases (one Dask task, runs on a worker)."""
    return [execute_case(task, problem) for problem in problems]


#: Short cases go to the workers in batches of about this many seconds of work: Dask's own
#: cost per task (scheduling, messages, the nannies' and the scheduler's event loops) was
#: 5-7 ms of the client's CPU per task on the 2-core development machine, on the same cores as
#: the workers, against ~70 ms for a simulation of the prototype.
BATCH_TARGET_S = 0.3
#: Most cases in one batch: a kill loses at most the batches in flight.
MAX_BATCH = 16
#: A worker of the engine's own cluster missing this long is replaced. A nanny restarts a dead
#: worker in a few seconds (~3 s here under load) but not when the worker dies while the nanny
#: is still starting it (a case that kills its worker, rescheduled onto the fresh one): seen as
#: a study waiting for ever on a cluster without workers.
WORKER_GRACE_S = 30.0
#: The engine's own cluster without any worker this long after replacing them: the study stops
#: with an error (its finished cases are stored). An external cluster may scale to zero and is
#: waited for.
NO_WORKERS_TIMEOUT_S = 300.0
#: How often the engine asks the scheduler for its workers while it waits for results.
WATCH_INTERVAL_S = 2.0


class _Batcher:
    """Batch sizes from the cases' measured times; how many batches to keep in flight.

    The first batches are single cases (nothing is known yet); then as many cases as take
    :data:`BATCH_TARGET_S` by the mean time so far, at most :data:`MAX_BATCH`. Two batches per
    worker thread are in flight: one running, one waiting on the scheduler, so a worker never
    waits for the client, and the scheduler never holds the whole study.
    """

    def __init__(self, threads: int):
        self.in_flight = 2 * max(1, threads)
        self._n = 0
        self._sum_s = 0.0

    def record(self, wall_time_s: float) -> None:
        if math.isfinite(wall_time_s):
            self._n += 1
            self._sum_s += wall_time_s

    def size(self) -> int:
        if self._n == 0:
            return 1
        mean = self._sum_s / self._n
        return int(min(MAX_BATCH, max(1, BATCH_TARGET_S // max(mean, 1e-6))))


def _worker_name() -> str:
    try:
        from distributed import get_worker

        return str(get_worker().name)
    except (ImportError, ValueError):
        return f"local-{os.getpid()}"


def _worker_fingerprint() -> str:
    return code_fingerprint()


@dataclass(frozen=True)
class CaseResult:
    """One case of a study with its stored result.

    Attributes
    ----------
    case : the case (overrides and labels).
    key : its key in the store.
    status, message, figures : the stored result.
    wall_time_s, worker, run_id : where and when it was computed.
    reused : True if it was in the store before this run.
    """

    case: Case
    key: str
    status: str
    message: str
    figures: Mapping[str, Any]
    wall_time_s: float | None
    worker: str | None
    run_id: int | None
    reused: bool
    _series: bytes | None = field(default=None, repr=False)

    @property
    def ok(self) -> bool:
        """The case has figures (status "ok", or "unverified" with the result's figures)."""
        return self.status in ("ok", "unverified") and bool(self.figures)

    def figure(self, name: str, default: Any = float("nan")) -> Any:
        """One figure (``default`` when the case has none)."""
        value = self.figures.get(name)
        return default if value is None else value

    def series(self) -> dict:
        """The stored arrays (empty if none)."""
        return unpack_series(self._series)


@dataclass(frozen=True)
class StudyResult:
    """The cases of one engine run, in the order given.

    Attributes
    ----------
    cases : one :class:`CaseResult` per case.
    task : the task's description.
    run_id : this run's id in the store.
    n_computed, n_reused : cases computed now and found in the store.
    wall_time_s : the run, including the cluster's start.
    workers : number of worker threads used (0 if nothing was computed).
    store : the store's path.
    """

    cases: tuple[CaseResult, ...]
    task: Mapping[str, Any]
    run_id: int
    n_computed: int
    n_reused: int
    wall_time_s: float
    workers: int
    store: Path

    @property
    def n_failed(self) -> int:
        """Cases without figures."""
        return sum(c.status in FAILED for c in self.cases)

    def figure(self, name: str):
        """One figure over all cases (numpy array, nan where a case has none)."""
        import numpy as np

        return np.array([c.figure(name) if isinstance(c.figure(name), (int, float)) else float("nan")
                         for c in self.cases], dtype=float)

    def statuses(self) -> dict[str, int]:
        """Count of cases per status."""
        out: dict[str, int] = {}
        for c in self.cases:
            out[c.status] = out.get(c.status, 0) + 1
        return out


@dataclass(frozen=True)
class StudyProgress:
    """A snapshot of a running study (for progress displays).

    Attributes
    ----------
    total : cases of this run.
    reused : found in the store.
    done : finished in this run (failures included).
    failed : of those, without figures.
    running : cases on workers now.
    elapsed_s : since the first submission.
    rate_per_s : finished cases per second in this run.
    eta_s : estimated time to the end (nan before the first case finishes).
    last : label of the last finished case.
    """

    total: int
    reused: int
    done: int
    failed: int
    running: int
    elapsed_s: float
    rate_per_s: float
    eta_s: float
    last: str = ""

    @property
    def remaining(self) -> int:
        """Cases still to compute."""
        return self.total - self.reused - self.done


Progress = Callable[[StudyProgress], None]


def default_workers() -> int:
    """Worker processes of a local cluster: the cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not on Linux
        return max(1, os.cpu_count() or 1)


#: Dask settings of the engine's local cluster, for its scheduler and nannies (in the command's
#: process) and its workers. Without a dashboard, nobody reads the workers' statistical profiler
#: (it takes the worker's event loop 100 times a second) or the system monitor's samples, and
#: the loops' tick (a watchdog for blocked event loops) need not wake them 50 times a second.
#: Together they took 29-67 ms of CPU per second in the command's process of an idle 2-worker
#: cluster, against 9-11 ms/s with these settings (benchmarks/bench_studies.py), on the cores
#: the cases need. The memory monitor
#: (pause, spill, restart of a worker near its limit) checks every second: a case builds a few
#: hundred MB at most.
LOCAL_CLUSTER_CONFIG = {"distributed.worker.profile.enabled": False,
                        "distributed.admin.tick.interval": "1s",
                        "distributed.admin.system-monitor.interval": "5s",
                        "distributed.worker.memory.monitor-interval": "1s"}


def local_cluster_options(n_workers: int) -> dict:
    """Options of the engine's ``LocalCluster``: single-threaded worker processes on loopback.

    No dashboard; the scheduler's small HTTP server (health and metrics routes) takes a free
    port, so that several studies (or another cluster on port 8787) can run side by side. The
    workers ignore Ctrl-C (:mod:`fcopt.studies.worker_setup`): the command stops and closes them.
    The workers get :data:`LOCAL_CLUSTER_CONFIG`; the scheduler and the nannies get it from the
    configuration in force when the cluster starts (:func:`local_cluster_config`).
    """
    import dask
    import distributed  # noqa: F401 - loads Dask's distributed configuration

    # the nannies merge this over the configuration key by key at the top level only: give them
    # the whole ``distributed`` tree with the settings changed
    with local_cluster_config():
        tree = {"distributed": dask.config.get("distributed")}
    return {"n_workers": n_workers, "threads_per_worker": 1, "processes": True, "host": "127.0.0.1",
            "dashboard_address": None, "scheduler_kwargs": {"dashboard_address": "127.0.0.1:0"},
            "config": tree,  # to the nannies, which pass it to their worker processes
            "silence_logs": logging.ERROR, "preload": ["fcopt.studies.worker_setup"]}


def local_cluster_config():
    """:data:`LOCAL_CLUSTER_CONFIG` in force (a context manager): start the cluster inside it."""
    import dask

    return dask.config.set(LOCAL_CLUSTER_CONFIG)


class StudyEngine:
    """Runs cases of a task on a Dask cluster and keeps their results in a store.

    Parameters
    ----------
    store : the :class:`StudyStore` or its path.
    workers : worker processes of the local cluster (default: the cores available).
    scheduler : address of an existing Dask scheduler (``tcp://HOST:PORT``) instead of a local
        cluster; its workers must run the same fcopt (checked by a source fingerprint).
    progress : called with a :class:`StudyProgress` as cases finish.
    retry_failed : compute stored cases without figures again.
    worker_grace_s : a worker of the local cluster missing this long is replaced
        (:data:`WORKER_GRACE_S`).
    """

    def __init__(self, store: StudyStore | str | Path, *, workers: int | None = None, scheduler: str | None = None,
                 progress: Progress | None = None, retry_failed: bool = False,
                 worker_grace_s: float = WORKER_GRACE_S):
        if workers is not None and scheduler is not None:
            raise OptionError("--workers and --scheduler: give one of them (the cluster's workers are its own)")
        if workers is not None and workers < 1:
            raise OptionError(f"--workers {workers}: expected at least 1")
        self.store = store if isinstance(store, StudyStore) else StudyStore(store)
        self._own_store = not isinstance(store, StudyStore)
        self.workers = workers
        self.scheduler = scheduler
        self.progress = progress
        self.retry_failed = retry_failed
        self.worker_grace_s = worker_grace_s
        self._cluster = None
        self._client = None

    # ---- cluster ---------------------------------------------------------------------------
    def client(self):
        """The Dask client (the cluster starts on first use)."""
        if self._client is None:
            from distributed import Client, LocalCluster

            if self.scheduler is not None:
                try:
                    self._client = Client(self.scheduler, timeout=f"{CONNECT_TIMEOUT_S}s")
                except (OSError, TimeoutError) as exc:
                    raise OptionError(f"--scheduler {self.scheduler}: cannot connect ({exc})") from None
            else:
                n = self.workers or default_workers()
                with local_cluster_config():
                    self._cluster = LocalCluster(**local_cluster_options(n))
                self._client = Client(self._cluster)
            self._check_workers()
        return self._client

    def _check_workers(self) -> None:
        client = self._client
        if not client.nthreads():
            client.wait_for_workers(1, timeout=60)
        mine = code_fingerprint()
        theirs = client.run(_worker_fingerprint)
        wrong = sorted(w for w, fp in theirs.items() if fp != mine)
        if wrong and self.scheduler is not None:
            raise OptionError(f"--scheduler {self.scheduler}: worker {wrong[0]} runs a different fcopt (its source "
                              f"fingerprint differs); install this version on the cluster")
        if wrong:
            raise OptionError(f"worker {wrong[0]} of the local cluster runs a different fcopt source than this "
                              f"process: the source changed while the study started; run it again")

    def _watch(self) -> Callable[[], None]:
        """A check to call while waiting for results: replaces lost workers of the local cluster."""
        state = {"checked": -math.inf, "short_since": None, "none_since": None}

        def check() -> None:
            now = time.monotonic()
            if self._cluster is None or now - state["checked"] < WATCH_INTERVAL_S:
                return
            state["checked"] = now
            expected = len(self._cluster.worker_spec) or (self.workers or default_workers())
            live = {str(w["name"]) for w in self._client.scheduler_info(n_workers=-1)["workers"].values()}
            state["none_since"] = (state["none_since"] or now) if not live else None
            if len(live) >= expected:
                state["short_since"] = None
                return
            if state["short_since"] is None:
                state["short_since"] = now
            elif now - state["short_since"] >= self.worker_grace_s:
                self._replace_lost_workers(live, expected)
                state["short_since"] = None
            if state["none_since"] is not None and now - state["none_since"] >= NO_WORKERS_TIMEOUT_S:
                raise SolverError(f"dask: the local cluster has had no worker for {NO_WORKERS_TIMEOUT_S:g} s although "
                                  f"lost workers were replaced; the finished cases are stored: run the command again "
                                  f"to resume")

        return check

    def _replace_lost_workers(self, live: set[str], expected: int) -> None:
        """Start new workers in place of those of the local cluster that are gone."""
        cluster = self._cluster
        for name in [n for n in cluster.worker_spec if str(n) not in live]:
            del cluster.worker_spec[name]      # its nanny is closed by the cluster's next correction
        cluster.scale(expected)

    def n_threads(self) -> int:
        """Worker threads of the cluster (0 before it starts)."""
        return sum(self._client.nthreads().values()) if self._client is not None else 0

    def close(self) -> None:
        """Stop the local cluster (an external one is left running) and close the store."""
        with _quiet_teardown():
            if self._client is not None:
                self._client.close()
                self._client = None
            if self._cluster is not None:
                self._cluster.close()
                self._cluster = None
        if self._own_store:
            self.store.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    # ---- running -------------------------------------------------------------------------------
    def run(self, problem: Problem, cases: Sequence[Case], task, *, command: str = "",
            definition: Mapping[str, Any] | None = None, series: bool = True) -> StudyResult:
        """Compute the cases not yet stored and return every case's result.

        Parameters
        ----------
        problem : the base problem; each case's overrides apply to it.
        cases : the cases, in the order of the result.
        task : a task (:mod:`fcopt.studies.tasks`).
        command : the command line, for the store's record of runs.
        definition : the study's definition (JSON-safe), for the record.
        series : load the cases' stored time series into the result (False for large studies
            that need only the figures; the store keeps them either way).
        """
        from fcopt.results import provenance

        t0 = time.perf_counter()
        spec = task.spec()
        resolved: dict[str, tuple[Case, Problem | None, str]] = {}
        keys: list[str] = []
        for case in cases:
            try:
                case_problem, error = case.resolve(problem, origin=f"case {case.label()}"), ""
                key = case_key(case_problem, spec)
            except InputError as exc:
                case_problem, error = None, str(exc)
                # an invalid case has no resolved values: key it by its overrides
                key = case_key(problem, {"invalid-overrides": [[k, repr(v)] for k, v in case.overrides], **spec})
            keys.append(key)
            resolved.setdefault(key, (case, case_problem, error))
        prov = provenance(problem)
        prov["dask_version"] = _dask_version()
        run_id = self.store.begin_run(command, {"task": spec, "n_cases": len(cases), **dict(definition or {})}, prov)
        stored = self.store.get(resolved, with_series=False)
        redo = set() if not self.retry_failed else {k for k, row in stored.items() if row.status in FAILED}
        reused = {k for k in stored if k not in redo}
        pending = [k for k in resolved if k not in reused]
        invalid = [k for k in pending if resolved[k][1] is None]
        todo = [k for k in pending if resolved[k][1] is not None]
        for k in invalid:
            case = resolved[k][0]
            self.store.write(k, task=task.name, status="invalid", message=resolved[k][2], overrides=dict(case.overrides),
                             figures={}, run_id=run_id)
        n_failed = len(invalid)
        done = len(invalid)
        total = len(resolved)
        threads = 0
        say = self.progress or (lambda snapshot: None)
        say(StudyProgress(total, len(reused), done, n_failed, 0, 0.0, 0.0, float("nan")))
        if todo:
            client = self.client()
            threads = self.n_threads()
            from distributed import as_completed

            t_submit = time.perf_counter()
            batcher = _Batcher(threads)
            queue = list(todo)
            futures: dict = {}
            # cases whose worker died under them while other tasks ran beside them: one of those
            # may have been the culprit, so each runs again alone before it is stored as crashed
            suspects: list[str] = []
            alone: set = set()
            running = as_completed()

            def submit(batch: list[str], *, by_itself: bool = False) -> None:
                fut = client.submit(execute_batch, task, [resolved[k][1] for k in batch],
                                    key=f"fcopt-cases-{batch[0]}-{len(batch)}-{'alone-' * by_itself}{run_id}",
                                    pure=False)
                futures[fut] = batch
                if by_itself:
                    alone.add(fut)
                running.add(fut)

            def refill() -> None:
                while queue and len(futures) < batcher.in_flight:
                    size = batcher.size()
                    submit(queue[:size])
                    del queue[:size]
                if not queue and not futures and suspects:
                    submit([suspects.pop(0)], by_itself=True)

            refill()
            computed = 0
            watch = self._watch()
            for fut in _as_they_finish(running, watch):
                batch = futures.pop(fut)
                ran_alone = fut in alone
                alone.discard(fut)
                outcomes = _fetch(fut, watch)
                if fut.status == "error" and (len(batch) > 1 or not ran_alone):
                    # a case of the batch took its worker down, or a case ran beside the one that
                    # did: run the batch's cases one by one, and a lone case again by itself
                    fut.release()
                    if len(batch) > 1:
                        for k in batch:
                            submit([k])
                    else:
                        suspects.append(batch[0])
                    refill()
                    continue
                if fut.status == "error":
                    exc = fut.exception()
                    outcomes = [CaseOutcome("crashed", f"{type(exc).__name__}: {exc}", {}, None, float("nan"), "")]
                elif fut.status == "cancelled":  # pragma: no cover - only if the cluster goes away
                    raise SolverError(f"dask: case {resolved[batch[0]][0].label()} was cancelled (did the scheduler "
                                      f"stop?)")
                fut.release()
                for k, outcome in zip(batch, outcomes, strict=True):
                    case = resolved[k][0]
                    self.store.write(k, task=task.name, status=outcome.status, message=outcome.message,
                                     overrides=dict(case.overrides), figures=outcome.figures, series=outcome.series,
                                     wall_time_s=outcome.wall_time_s, worker=outcome.worker, run_id=run_id)
                    batcher.record(outcome.wall_time_s)
                    computed += 1
                    done += 1
                    n_failed += outcome.status in FAILED
                refill()
                elapsed = time.perf_counter() - t_submit
                rate = computed / elapsed if elapsed > 0 else 0.0
                remaining = total - len(reused) - done
                say(StudyProgress(total, len(reused), done, n_failed, min(remaining, threads), elapsed, rate,
                                  remaining / rate if rate > 0 else float("nan"), resolved[batch[-1]][0].label()))
        rows = self.store.get(resolved, with_series=series)
        results = []
        for case, k in zip(cases, keys, strict=True):
            row: StoredCase = rows[k]
            results.append(CaseResult(case=case, key=k, status=row.status, message=row.message, figures=row.figures,
                                      wall_time_s=row.wall_time_s, worker=row.worker, run_id=row.run_id,
                                      reused=k in reused, _series=row.series))
        self.store.end_run(run_id, n_cases=len(cases), n_reused=len(reused), n_computed=len(pending))
        return StudyResult(cases=tuple(results), task=spec, run_id=run_id, n_computed=len(pending),
                           n_reused=len(reused), wall_time_s=time.perf_counter() - t0, workers=threads,
                           store=self.store.path)


def _fetch(fut, idle: Callable[[], None], poll_s: float = 1.0):
    """The result of a finished batch, None if it erred or was cancelled.

    A finished result stays on its worker until the client fetches it; if that worker died
    meanwhile (a later case of the same worker killed it), Dask computes the batch again, and
    this waits for that while ``idle()`` watches the workers (a plain ``result()`` waited for
    ever on a cluster whose workers were all gone).
    """
    while fut.status not in ("error", "cancelled"):
        try:
            return fut.result(timeout=poll_s)
        except TimeoutError:
            idle()
        except Exception:
            if fut.status not in ("error", "cancelled"):
                raise
    return None


def _as_they_finish(running, idle: Callable[[], None], poll_s: float = 0.1):
    """The futures of ``running`` (a Dask ``as_completed``, which may grow meanwhile) as they
    finish; ``idle()`` is called every ``poll_s`` while none is ready."""
    while not running.is_empty():
        if running.has_ready():
            yield next(running)
        else:
            idle()
            time.sleep(poll_s)


@contextlib.contextmanager
def _quiet_teardown():
    """Silence Dask's log while the cluster closes.

    A worker that leaves while the client's connection is already closed (as after Ctrl-C,
    when the nannies stop their workers) makes the in-process scheduler log a CRITICAL
    "Closed comm ... while trying to write" with a traceback. It reports nothing the user
    can act on: the study's outcome is already in the store.
    """
    handlers = [h for h in logging.getLogger("distributed").handlers if isinstance(h, logging.StreamHandler)]
    levels = [h.level for h in handlers]
    for h in handlers:
        h.setLevel(logging.CRITICAL + 1)
    try:
        yield
    finally:
        for h, level in zip(handlers, levels, strict=True):
            h.setLevel(level)


def _dask_version() -> str:
    import dask

    return dask.__version__


__all__ = ["CaseOutcome", "CaseResult", "FAILED", "STATUSES", "StudyEngine", "StudyProgress", "StudyResult",
           "LOCAL_CLUSTER_CONFIG", "NO_WORKERS_TIMEOUT_S", "WORKER_GRACE_S", "default_workers", "execute_batch", "execute_case", "local_cluster_config",
           "local_cluster_options"]
