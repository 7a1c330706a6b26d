"""Benchmark: the studies engine's throughput from 1 to 2 workers and its overhead per case.

One run measures, on the same cases (simulations of prototype-116 at its baseline voltage
with the cable mass varied, the problem's grid, time series stored as ``fcopt sweep`` does):

* ``direct``: the task called in this process, case after case (:func:`execute_case`, with
  this process's cache of built plants warm) - the baseline;
* the engine with a ``LocalCluster`` of 1 and of 2 workers, each into a fresh store, after a
  warm-up case per worker (the cluster's start, the workers' imports and their plant builds
  are fixed costs, reported apart). Both clusters stay up and their runs alternate (1-2, 2-1,
  1-2, ...), because the shared host's speed drifts within minutes.

``speedup_2_workers`` = the median over the alternating pairs of wall(1 worker) / wall(2 workers);
``overhead_s_per_case`` = (best wall(1 worker) - best wall(direct)) / cases: resolving and keying cases, Dask's scheduling and
transfers, and the store's transaction per case. Targets: speedup >= 1.8 on 2 cores, overhead
<= 50 ms. On a shared machine the speedup is bounded by the cores the workers actually got:
their CPU time over the wall time is printed ("cores obtained") with the load average, and the
speedup divided by the ratio of the CPU obtained (1 for perfect scaling) separates the
engine's scaling from the machine's load.

Run: ``python benchmarks/bench_studies.py [--cases N] [--problem PATH]``.
The last line reads ``bench_studies: cases=<n> speedup_2_workers=<x> overhead_s_per_case=<y>``.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from fcopt.problem import load_problem
from fcopt.studies.cases import Case
from fcopt.studies.engine import StudyEngine, execute_case, local_cluster_config, local_cluster_options
from fcopt.studies.tasks import SimulateTask

ROOT = Path(__file__).resolve().parents[1]
TARGET_SPEEDUP = 1.8
TARGET_OVERHEAD_S = 0.05


def _cases(n: int, offset: float) -> list[Case]:
    # distinct cable masses for every configuration and repetition: no case is found in a store
    return [Case.of({"cable.mass_kg": float(2.0 + offset + k / (40 * n))}) for k in range(n)]


def _worker_cpu_s() -> float:
    import psutil

    t = psutil.Process().cpu_times()
    return t.user + t.system


class _Engine:
    """One study engine on a LocalCluster of ``workers`` workers, warmed up, into a fresh store."""

    def __init__(self, problem, task, workers: int, tmp: Path):
        self.problem, self.task = problem, task
        t0 = time.perf_counter()
        self.engine = StudyEngine(tmp / f"study-{workers}.sqlite", workers=workers)
        self.client = self.engine.client()
        self.engine.run(problem, [Case.of({"cable.mass_kg": 1.9 - 0.01 * k}) for k in range(2 * workers)], task)
        self.startup = time.perf_counter() - t0
        self.runs: list[dict] = []

    def measure(self, n: int, offset: float) -> dict:
        """Wall time of n new cases, with the CPU time the workers got and the task's own time."""
        cpu0 = sum(self.client.run(_worker_cpu_s).values())
        own0 = time.process_time()
        t1 = time.perf_counter()
        result = self.engine.run(self.problem, _cases(n, offset), self.task)
        wall = time.perf_counter() - t1
        own = time.process_time() - own0           # the client's and the in-process scheduler's CPU
        cpu = sum(self.client.run(_worker_cpu_s).values()) - cpu0
        assert result.statuses() == {"ok": n}, result.statuses()
        run = {"wall": wall, "cpu": cpu, "client_cpu": own, "task_s": sum(c.wall_time_s for c in result.cases), "offset": offset,
               "T": [c.figure("measuring_time_s") for c in result.cases]}
        self.runs.append(run)
        return run

    def best(self) -> dict:
        return {**min(self.runs, key=lambda r: r["wall"]), "startup": self.startup}

    def close(self) -> None:
        self.engine.close()


def _plain_process_cases(problem_path: str, n: int, offset: float, start_at: float) -> float:
    """In a plain process (no Dask): build the plant, wait for ``start_at``, time n cases."""
    problem = load_problem(problem_path)
    task = SimulateTask()
    execute_case(task, problem)
    cases = [c.resolve(problem) for c in _cases(n, offset)]
    while time.time() < start_at:
        time.sleep(0.005)
    t0 = time.perf_counter()
    for case in cases:
        execute_case(task, case)
    return time.perf_counter() - t0


def _machine_ceiling(problem_path: str, n: int, repeat: int) -> list[float]:
    """The machine's own scaling, without Dask: n cases in one plain process against n/2 in each
    of two plain processes started at the same instant (best of ``repeat`` each way)."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    ratios = []
    with ProcessPoolExecutor(2, mp_context=mp.get_context("spawn")) as pool:
        for r in range(repeat):
            start = time.time() + 3.0                    # after both processes have built their plants
            one = pool.submit(_plain_process_cases, problem_path, n, 0.7 + 0.025 * r, start).result()
            start = time.time() + 3.0
            halves = [pool.submit(_plain_process_cases, problem_path, n // 2, 0.8 + 0.025 * r + 0.0125 * h, start)
                      for h in range(2)]
            ratios.append(one / max(f.result() for f in halves))
    return ratios


def _idle_cluster_cpu_ms_per_s(engine_settings: bool, seconds: float = 4.0) -> float:
    """CPU per second of this process (scheduler, nannies, client) beside an idle 2-worker
    cluster: with the engine's settings (:data:`LOCAL_CLUSTER_CONFIG`) or with Dask's defaults."""
    import contextlib

    import dask
    from distributed import Client, LocalCluster

    options = local_cluster_options(2)
    if not engine_settings:
        options["config"] = {"distributed": dask.config.get("distributed")}
    with (local_cluster_config() if engine_settings else contextlib.nullcontext()):
        with LocalCluster(**options) as cluster, Client(cluster):
            time.sleep(2.0)                                  # past the start-up
            cpu0 = time.process_time()
            time.sleep(seconds)
            return (time.process_time() - cpu0) / seconds * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=48)
    ap.add_argument("--repeat", type=int, default=6, help="alternating pairs of 1- and 2-worker runs")
    ap.add_argument("--problem", default=str(ROOT / "problems" / "prototype-116.toml"))
    args = ap.parse_args()
    problem = load_problem(args.problem)
    task = SimulateTask()
    n = args.cases
    load_before = os.getloadavg()

    execute_case(task, problem)                              # build this process's plant once
    wall_direct, direct = float("inf"), None
    for r in range(args.repeat):
        t0 = time.perf_counter()
        out = [execute_case(task, c.resolve(problem)) for c in _cases(n, 0.5 + 0.025 * r)]
        wall = time.perf_counter() - t0
        if wall < wall_direct:
            wall_direct, direct = wall, out
    assert all(o.status == "ok" for o in direct)

    # the host's speed drifts (a shared VM: the task's own time moved 87 -> 158 ms within an
    # hour): both clusters stay up and their runs alternate, 1-2, 2-1, 1-2, ..., so that each
    # pair of runs sees the same machine; the speedup is the median of the pairs' ratios
    pairs = []
    with tempfile.TemporaryDirectory() as tmp:
        engines = {w: _Engine(problem, task, w, Path(tmp)) for w in (1, 2)}
        try:
            for r in range(args.repeat):
                order = (1, 2) if r % 2 == 0 else (2, 1)
                walls = {w: engines[w].measure(n, (0.5 if w == 1 else 0.0) + 0.025 * r)["wall"] for w in order}
                pairs.append(walls[1] / walls[2])
            one, two = engines[1].best(), engines[2].best()
        finally:
            for e in engines.values():
                e.close()
    ceiling = _machine_ceiling(args.problem, n, 3)
    idle = {name: _idle_cluster_cpu_ms_per_s(flag) for name, flag in (("defaults", False), ("engine", True))}
    load_after = os.getloadavg()
    speedup = float(np.median(pairs))
    overhead = (one["wall"] - wall_direct) / n
    # the engine computes what the direct calls compute
    for r in (one, two):
        direct_t = [execute_case(task, c.resolve(problem)).figures["measuring_time_s"] for c in _cases(n, r["offset"])]
        assert np.array_equal(direct_t, r["T"])
    print(f"problem: {problem.name}, {n} simulations per run (grid {problem.grid.cells_per_volume} cells), best of "
          f"{args.repeat} runs, {os.cpu_count()} cores")
    print(f"  direct (this process):  {wall_direct:7.2f} s  {wall_direct / n * 1e3:6.1f} ms/case")
    for name, r in (("1 worker: ", one), ("2 workers:", two)):
        print(f"  engine, {name}      {r['wall']:7.2f} s  {r['wall'] / n * 1e3:6.1f} ms/case  "
              f"cores obtained {r['cpu'] / r['wall']:.2f}  client + scheduler CPU {r['client_cpu'] / n * 1e3:.1f} ms/case  task time on workers {r['task_s'] / n * 1e3:.1f} ms/case  "
              f"(start + warm-up {r['startup']:.1f} s)")
    cores = (two["cpu"] / two["wall"]) / (one["cpu"] / one["wall"])
    print(f"  speedup 1 -> 2 workers: {speedup:.2f}x, median of {len(pairs)} alternating pairs "
          f"({', '.join(f'{p:.2f}' for p in pairs)}; best against best {one['wall'] / two['wall']:.2f}x)  "
          f"(target >= {TARGET_SPEEDUP}); the 2 workers obtained {cores:.2f}x the CPU of 1: speedup per CPU obtained "
          f"{one['wall'] / two['wall'] / cores:.2f}")
    print(f"  the machine without Dask: {float(np.median(ceiling)):.2f}x from one plain process to two (median of "
          f"{', '.join(f'{c:.2f}' for c in ceiling)}): the reference for the engine's scaling")
    print(f"  idle 2-worker cluster, CPU of this process: {idle['defaults']:.1f} ms/s with Dask's defaults, "
          f"{idle['engine']:.1f} ms/s with the engine's settings")
    print(f"  engine overhead:        {overhead * 1e3:.1f} ms/case against the direct calls, "
          f"{(one['wall'] - one['task_s']) / n * 1e3:.1f} ms/case against the task's time on the worker "
          f"(target <= {TARGET_OVERHEAD_S * 1e3:.0f} ms)")
    print(f"  load average (1 min) before / after: {load_before[0]:.2f} / {load_after[0]:.2f} on {os.cpu_count()} "
          f"cores")
    print(f"bench_studies: cases={n} speedup_2_workers={speedup:.2f} overhead_s_per_case={overhead:.4f}")


if __name__ == "__main__":
    main()
