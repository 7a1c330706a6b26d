"""IPOPT interface of fcopt.ocp: linear solvers, options, progress callback, JIT cache.

Optimum checks use 1e-6 on a discrete optimum that is exact (see tests/test_ocp.py).
"""

from __future__ import annotations

import math
import os
import signal
import threading
import time
from dataclasses import replace

import numpy as np
import pytest

from fcopt.errors import OptionError
from fcopt.ocp import DEFAULT_IPOPT_OPTIONS, DERIVATIVES, IterationInfo, check_linear_solver
from fcopt.ocp.solver import ipopt_options
from test_ocp import double_integrator, measuring_run
from test_ocp_perf import chain


@pytest.mark.parametrize("name", ["pardiso", "PARDISO"])
def test_pardiso_is_refused_before_ipopt_sees_it(name: str) -> None:
    with pytest.raises(OptionError, match="crashes"):
        check_linear_solver(name)
    with pytest.raises(OptionError, match="pardiso"):
        double_integrator(4).build(linear_solver=name)


@pytest.mark.parametrize("name", ["ma27", "ma57", "ma97"])
def test_hsl_solvers_are_refused(name: str) -> None:
    with pytest.raises(OptionError, match="HSL"):
        double_integrator(4).build(linear_solver=name)


def test_unknown_linear_solver_and_smuggled_option_are_refused() -> None:
    with pytest.raises(OptionError, match="one of"):
        check_linear_solver("superlu")
    with pytest.raises(OptionError, match="linear_solver="):
        double_integrator(4).build(ipopt_options={"ipopt.linear_solver": "pardiso"})


def test_spral_solves() -> None:
    sol = double_integrator(20).build(linear_solver="spral").solve(x0=[-1.0, 0.0])
    assert sol.success and sol.stats.linear_solver == "spral"
    assert sol.durations[0] == pytest.approx(2.0, abs=1e-6)


def test_default_options_per_solver() -> None:
    m = ipopt_options("mumps", None)
    assert m["mumps_permuting_scaling"] == 0 and "spral_scaling" not in m
    s = ipopt_options("spral", {"tol": 1e-6})
    assert s["spral_scaling"] == DEFAULT_IPOPT_OPTIONS["spral_scaling"]
    assert "mumps_permuting_scaling" not in s and s["tol"] == 1e-6


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"ipopt_options": {"not_an_option": 1}}, "No such IPOPT option"),
        ({"ipopt_options": {"tol": "abc"}}, "type mismatch"),
        ({"nlpsol_options": {"bogus": 1}}, "Unknown option: bogus"),
        ({"nlpsol_options": {"expand": True}}, "Transcription arguments"),
        ({"map_parallelization": "gpu"}, "map_parallelization"),
        ({"jit": True, "derivatives": "expand"}, "must be 'mx'"),
    ],
)
def test_bad_options_raise_option_error(kwargs: dict, match: str) -> None:
    with pytest.raises(OptionError, match=match):
        double_integrator(4).build(**kwargs)


def test_ipopt_options_pass_through() -> None:
    sol = double_integrator(20).build(ipopt_options={"max_iter": 2}).solve(x0=[-1.0, 0.0])
    assert sol.stats.status == "Maximum_Iterations_Exceeded"
    assert sol.stats.iterations == 2 and not sol.success


def test_callback_reports_every_iteration() -> None:
    pb = double_integrator(20).build()
    seen: list[IterationInfo] = []
    sol = pb.solve(x0=[-1.0, 0.0], callback=seen.append)
    assert sol.success
    # IPOPT calls back for iterate 0 and after each of its iterations.
    assert [i.iteration for i in seen] == list(range(sol.stats.iterations + 1))
    assert seen[-1].objective == pytest.approx(sol.objective, rel=1e-12)
    assert all(math.isfinite(i.inf_pr) and math.isfinite(i.inf_du) and i.mu > 0 for i in seen)
    assert seen[-1].mu < seen[0].mu
    # Without a callback the hook is idle and the solve is the same.
    again = pb.solve(x0=[-1.0, 0.0])
    assert again.stats.iterations == sol.stats.iterations


def test_callback_carries_the_iterate() -> None:
    pb = double_integrator(20).build()
    seen: list[IterationInfo] = []
    sol = pb.solve(x0=[-1.0, 0.0], callback=seen.append)
    # the last iterate is the solution
    assert np.array_equal(seen[-1].x, sol.x) and np.array_equal(seen[-1].g, sol.g)
    # an earlier one, made a solution, is what IPOPT returns when stopped there (an independent
    # path: the solver's own output at its stop)
    stopped = pb.solve(x0=[-1.0, 0.0], callback=lambda info: info.iteration >= 3)
    early = pb.iterate_solution(seen[3], sol)
    assert np.array_equal(early.x, stopped.x) and np.allclose(early.g, stopped.g, rtol=0, atol=1e-14)
    assert early.objective == pytest.approx(stopped.objective, rel=1e-12)
    assert early.max_violation == pytest.approx(stopped.max_violation, rel=1e-12)
    assert np.allclose(early.phases[0].states, stopped.phases[0].states, rtol=0, atol=1e-14)
    assert not np.array_equal(early.x, sol.x)
    with pytest.raises(Exception, match="no iterate"):
        pb.iterate_solution(replace(seen[3], x=None), sol)


def test_callback_can_stop_and_errors_propagate() -> None:
    pb = double_integrator(20).build()
    sol = pb.solve(x0=[-1.0, 0.0], callback=lambda info: info.iteration >= 3)
    assert sol.stats.status == "User_Requested_Stop" and not sol.success
    assert sol.stats.iterations == 3

    def boom(info: IterationInfo) -> None:
        raise KeyError("from the hook")

    with pytest.raises(KeyError, match="from the hook"):
        pb.solve(x0=[-1.0, 0.0], callback=boom)
    assert pb.solve(x0=[-1.0, 0.0]).success  # the Transcription is still usable


@pytest.mark.parametrize("mode", DERIVATIVES)
def test_callback_stop_in_every_derivative_mode(mode: str) -> None:
    sol = double_integrator(20).build(derivatives=mode).solve(x0=[-1.0, 0.0], callback=lambda i: i.iteration >= 2)
    assert sol.stats.status == "User_Requested_Stop" and sol.stats.iterations == 2


def test_keyboard_interrupt_in_the_callback_is_not_swallowed() -> None:
    pb = double_integrator(20).build()
    seen: list[int] = []

    def hook(info: IterationInfo) -> None:
        seen.append(info.iteration)
        if info.iteration == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        pb.solve(x0=[-1.0, 0.0], callback=hook)
    assert seen == [0, 1, 2]  # IPOPT stopped at once
    assert pb.solve(x0=[-1.0, 0.0]).success


@pytest.fixture
def python_sigint():
    """Python's own SIGINT handler for the test: a process started in the background by a
    non-interactive shell inherits SIGINT ignored, and then Python installs none."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


@pytest.mark.parametrize("live", [True, False])
def test_sigint_during_the_solve_raises_keyboard_interrupt(live: bool, python_sigint) -> None:
    # A real SIGINT while IPOPT runs (not inside the callback): CasADi catches the
    # KeyboardInterrupt in its C++ layer, the solve must still end in KeyboardInterrupt.
    pb = chain(10, 100).build(live=live)  # 38 iterations, ~2 s: the signal lands mid-solve
    seen: list[int] = []

    def hook(info: IterationInfo) -> None:
        seen.append(info.iteration)
        if info.iteration == 1:
            threading.Timer(0.05, os.kill, (os.getpid(), signal.SIGINT)).start()

    if not live:
        threading.Timer(0.3, os.kill, (os.getpid(), signal.SIGINT)).start()
    handler = signal.getsignal(signal.SIGINT)
    t = time.perf_counter()
    with pytest.raises(KeyboardInterrupt):
        pb.solve(x0=np.zeros(20), callback=hook if live else None)
        time.sleep(5.0)  # reached only if the solve ended before the signal: then the test fails below
    assert time.perf_counter() - t < 4.0
    assert pb.solver.stats()["return_status"] != "Solve_Succeeded"  # stopped mid-solve
    if live:
        assert 2 <= len(seen) < 38
    assert signal.getsignal(signal.SIGINT) is handler  # restored


def test_callback_objective_has_the_problem_sign() -> None:
    maxi = replace(measuring_run(), objective=lambda s: s.duration("measure"), maximize=True)
    seen: list[IterationInfo] = []
    sol = maxi.build().solve(callback=seen.append)
    assert sol.success and sol.objective > 0
    assert seen[-1].objective == pytest.approx(sol.objective, rel=1e-12)


def test_callback_needs_live_problem() -> None:
    pb = double_integrator(4).build(live=False)
    assert pb.solve(x0=[-1.0, 0.0]).success
    with pytest.raises(OptionError, match="live=True"):
        pb.solve(x0=[-1.0, 0.0], callback=print)


def test_jit_build_is_cached(tmp_path) -> None:
    a = double_integrator(20).build(jit=True, jit_cache=tmp_path)
    libs = sorted(tmp_path.glob("*.so"))
    assert len(libs) == 1
    stamp = libs[0].stat().st_mtime_ns
    b = double_integrator(20).build(jit=True, jit_cache=tmp_path)
    assert sorted(tmp_path.glob("*.so")) == libs
    assert libs[0].stat().st_mtime_ns == stamp  # reused, not recompiled
    double_integrator(21).build(jit=True, jit_cache=tmp_path)
    assert len(list(tmp_path.glob("*.so"))) == 2  # another mesh is another NLP
    ref = double_integrator(20).build().solve(x0=[-1.0, 0.0])
    for pb in (a, b):
        sol = pb.solve(x0=[-1.0, 0.0])
        assert sol.success
        np.testing.assert_allclose(sol.x, ref.x, rtol=0, atol=1e-8)


def test_expanded_and_unexpanded_graphs_agree() -> None:
    ref = double_integrator(20).build().solve(x0=[-1.0, 0.0])
    exp = double_integrator(20).build(derivatives="expand").solve(x0=[-1.0, 0.0])
    assert ref.success and exp.success
    # Same NLP, evaluated by the MX or the SX virtual machine: IPOPT's path may differ in
    # rounding only, so the optima agree to its tolerance.
    np.testing.assert_allclose(exp.x, ref.x, rtol=0, atol=1e-6)
