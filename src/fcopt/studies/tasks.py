"""Tasks of a study: what is computed for one case, and the registry of named tasks.

A task is a picklable callable ``task(problem) -> TaskOutput`` with ``name`` and ``spec()``
(a JSON-safe description that enters the case key). Built in:

* :class:`SimulateTask` - simulate a voltage schedule (constant, or a profile by time or by
  piston position) on each case's rig;
* :class:`OptimizeTask` - :func:`fcopt.design.optimize.optimize_problem`, or any function with
  its signature;
* :class:`FunctionTask` - any ``function(problem, **kwargs)`` with a function that turns its
  result into the row's figures.

Named tasks for the command line are kept in an open registry (:func:`register_task`).

Workers keep built plants and simulators in a per-process cache keyed by the plant's build
inputs (:func:`plant_signature`): CasADi builds take longer than a simulation, and a case
reuses a build only when it would have built exactly the same one, so a result never
depends on which worker computed it or in which order.
"""

from __future__ import annotations

import dataclasses
import io
import json
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Protocol

import numpy as np

from fcopt.errors import OptionError
from fcopt.problem import Problem

Figure = float | int | str | bool | None


@dataclass(frozen=True)
class TaskOutput:
    """What a task returns for one case.

    Attributes
    ----------
    figures : scalar results of the case (one row of the study's table).
    series : optional named 1-D arrays (time series, a profile) for plots.
    status : "ok", or "unverified" for a result that exists but failed its verification.
    message : a line explaining the status.
    """

    figures: Mapping[str, Figure]
    series: Mapping[str, np.ndarray] | None = None
    status: str = "ok"
    message: str = ""


class Task(Protocol):
    """The protocol of a study task."""

    name: str

    def spec(self) -> dict:
        """JSON-safe description; part of every case key."""

    def __call__(self, problem: Problem) -> TaskOutput:
        """Compute one case (raise an :class:`fcopt.errors.FcoptError` on failure)."""


# ---- series --------------------------------------------------------------------------------

def pack_series(series: Mapping[str, np.ndarray] | None) -> bytes | None:
    """Arrays -> compressed ``.npz`` bytes (for the store)."""
    if not series:
        return None
    buf = io.BytesIO()
    np.savez_compressed(buf, **{k: np.asarray(v) for k, v in series.items()})
    return buf.getvalue()


def unpack_series(blob: bytes | None) -> dict[str, np.ndarray]:
    """``.npz`` bytes -> arrays."""
    if not blob:
        return {}
    with np.load(io.BytesIO(blob)) as data:
        return {k: data[k] for k in data.files}


def _uniform(t: np.ndarray, y: np.ndarray, step_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Resample on a uniform grid (events record a time twice: keep the value after it)."""
    keep = np.r_[np.diff(t) > 0, True]
    t, y = t[keep], y[keep]
    grid = np.arange(0.0, t[-1] + 0.5 * step_s, step_s)
    grid[-1] = min(grid[-1], t[-1])
    return grid, np.interp(grid, t, y)


def trajectory_series(trajectory, step_s: float) -> dict[str, np.ndarray]:
    """Position, velocity, dp and voltage on a uniform time grid (float32)."""
    t = np.asarray(trajectory.t_s, dtype=float)
    out = {}
    for name in ("s_m", "v_m_per_s", "dp_pa", "u_v"):
        grid, y = _uniform(t, np.asarray(trajectory[name], dtype=float), step_s)
        out[name] = y.astype(np.float32)
    out["t_s"] = grid.astype(np.float32)
    return out


# ---- the per-worker cache of built plants ----------------------------------------------------

#: Sections the plant build does not read (design limits, the baseline, integrator settings).
_NOT_BUILT = ("meta", "inverter", "baseline", "limits", "simulation", "robust", "feedback")

#: Runtime parameters that the build also reads as constants: the scaling of the states, the
#: start of the real-gas density iteration and the ISO 9300 throat are set at the nominal
#: supply state and flow.
BUILD_REFERENCE_KEYS: tuple[str, ...] = ("gas.inlet_pressure_pa", "gas.inlet_temperature_k", "flow.flow_m3_per_h")


def plant_signature(problem: Problem) -> str:
    """Everything the plant build reads that is not a runtime parameter, as a string.

    Two problems with the same signature build the same plant (the same CasADi Functions);
    they differ only in the parameter vector ``p``. ``tests/test_studies_engine.py`` checks
    this against fresh builds for every key.
    """
    from fcopt.plant import PARAMETER_KEYS, PlantConfig

    constants = {}
    for section, table in problem.to_dict().items():
        if section in _NOT_BUILT:
            continue
        for key, value in table.items():
            dotted = f"{section}.{key}"
            if dotted not in PARAMETER_KEYS or dotted in BUILD_REFERENCE_KEYS:
                constants[dotted] = value
    config = dataclasses.asdict(PlantConfig.from_problem(problem))
    return json.dumps({"config": config, "constants": constants}, sort_keys=True)


class RigCache:
    """A :class:`fcopt.simulate.cache.SimulatorCache` per rig (by :func:`plant_signature`),
    least recently used out.

    Parameters
    ----------
    max_plants : rigs kept (a 8-cell plant with its simulators holds a few MB).
    """

    def __init__(self, max_plants: int = 8):
        self.max_plants = max_plants
        self._rigs: OrderedDict[str, Any] = OrderedDict()
        self.builds = 0
        self.hits = 0

    def _rig(self, problem: Problem):
        from fcopt.plant import PlantConfig
        from fcopt.simulate.cache import SimulatorCache

        sig = plant_signature(problem)
        rig = self._rigs.get(sig)
        if rig is None:
            rig = SimulatorCache(problem)
            rig.plant(PlantConfig.from_problem(problem))
            self._rigs[sig] = rig
            self.builds += 1
            while len(self._rigs) > self.max_plants:
                self._rigs.popitem(last=False)
        else:
            self.hits += 1
            self._rigs.move_to_end(sig)
        return rig

    def simulate(self, problem: Problem, schedule):
        """:func:`fcopt.simulate.simulate_problem` with a cached plant and simulator."""
        from fcopt.plant import PlantConfig, steady_initial_state
        from fcopt.simulate import SimulationOptions, simulate_problem

        rig = self._rig(problem)
        plant = rig.plant(PlantConfig.from_problem(problem))
        p = plant.parameters(problem)
        simulator = rig.simulator(plant, schedule, SimulationOptions.from_problem(problem))
        initial = steady_initial_state(plant, p, s0_m=problem.cylinder.start_position_m)
        return simulate_problem(problem, schedule, plant=plant, simulator=simulator, initial=initial, p=p)

    def clear(self) -> None:
        """Forget every build."""
        self._rigs.clear()


#: The cache of this process (each Dask worker is a process with its own).
RIGS = RigCache()


# ---- built-in tasks ----------------------------------------------------------------------------

def schedule_spec(schedule) -> dict:
    """JSON-safe description of a voltage schedule (None: the case's baseline voltage)."""
    if schedule is None:
        return {"kind": "baseline"}
    if hasattr(schedule, "knots"):
        return {"kind": schedule.kind, "by": schedule.by, "knots": list(map(float, schedule.knots)),
                "voltages_v": list(map(float, schedule.voltages_v))}
    return {"kind": schedule.kind, "voltage_v": float(schedule.voltage_v)}


def _max_acceleration(trajectory) -> float:
    t = np.asarray(trajectory.t_s, dtype=float)
    v = np.asarray(trajectory["v_m_per_s"], dtype=float)
    dt = np.diff(t)
    ok = dt > 0
    return float(np.max(np.diff(v)[ok] / dt[ok])) if ok.any() else float("nan")


def simulation_figures(result) -> dict[str, Figure]:
    """The scalar figures of a simulation (one study row)."""
    w = result.window
    tr = result.trajectory
    dp = np.asarray(tr["dp_pa"], dtype=float)
    return {
        "measuring_time_s": w.duration_s,
        "window_start_s": w.start_s,
        "window_end_s": w.end_s,
        "window_start_position_m": w.start_position_m,
        "window_end_position_m": w.end_position_m,
        "window_end_reason": w.end_reason,
        "window_limited_by": w.window_limited_by,
        "max_abs_dp_window_pa": w.max_abs_dp_pa,
        "peak_velocity_m_per_s": result.peak_velocity_m_per_s,
        "end_velocity_m_per_s": result.end_velocity_m_per_s,
        "max_acceleration_m_per_s2": _max_acceleration(tr),
        "gas_velocity_m_per_s": float(tr["gas_velocity_m_per_s"][0]),
        "min_dp_pa": float(dp.min()),
        "max_dp_pa": float(dp.max()),
        "end_dp_pa": float(dp[-1]),
        "initial_dp_pa": result.initial.dp_pa,
        "stop_reason": tr.stop_reason,
        "stop_time_s": tr.stop_time_s,
        "n_steps": int(tr.stats["n_steps"]),
    }


@dataclass(frozen=True)
class SimulateTask:
    """Simulate one voltage schedule on each case's rig.

    Parameters
    ----------
    schedule : :class:`fcopt.simulate.ConstantVoltage` or :class:`fcopt.simulate.VoltageProfile`
        (by time or by piston position); None simulates each case's ``[baseline] voltage_v``
        (so a sweep can vary it).
    series_step_s : spacing of the stored time series (s, v, dp, u); 0 stores none.
    """

    schedule: Any = None
    series_step_s: float = 0.01
    name: str = "simulate"

    def spec(self) -> dict:
        """Task description for the case key."""
        return {"task": self.name, "schedule": schedule_spec(self.schedule), "series_step_s": self.series_step_s}

    def __call__(self, problem: Problem) -> TaskOutput:
        from fcopt.simulate import ConstantVoltage

        schedule = self.schedule or ConstantVoltage(problem.baseline.voltage_v)
        result = RIGS.simulate(problem, schedule)
        series = trajectory_series(result.trajectory, self.series_step_s) if self.series_step_s > 0 else None
        return TaskOutput(simulation_figures(result), series)


def _qualname(function: Callable) -> str:
    return f"{getattr(function, '__module__', '?')}.{getattr(function, '__qualname__', repr(function))}"


def optimize_figures(result) -> dict[str, Figure]:
    """The scalar figures of an :class:`fcopt.design.optimize.DesignResult`."""
    s = result.summary()
    figures: dict[str, Figure] = {k: s.get(k) for k in (
        "measuring_time_s", "verified", "baseline_measuring_time_s", "best_constant_voltage_v",
        "best_constant_measuring_time_s", "kinematic_bound_s", "fraction_of_kinematic_bound",
        "gain_vs_best_constant", "gain_vs_baseline", "max_abs_dp_window_pa")}
    for key in ("status", "iterations", "build_time_s", "solve_time_s", "n_variables", "n_simulations"):
        value = result.solver.get(key)
        if isinstance(value, (int, float, str, bool)):
            figures[f"solver_{key}"] = value
    figures["optimize_wall_time_s"] = result.wall_time_s
    return figures


@dataclass(frozen=True)
class OptimizeTask:
    """Optimise each case: :func:`fcopt.design.optimize.optimize_problem` or a function with
    its signature ``function(problem, *, method, progress, options) -> DesignResult``.

    A result that fails its verification is stored with status "unverified" and its figures.
    The stored series are the optimum's trajectory and its profile by position.
    """

    method: str = "collocation"
    options: Mapping[str, Any] = field(default_factory=dict)
    function: Callable | None = None
    series_step_s: float = 0.01
    name: str = "optimize"

    def spec(self) -> dict:
        """Task description for the case key."""
        fn = "fcopt.design.optimize.optimize_problem" if self.function is None else _qualname(self.function)
        return {"task": self.name, "method": self.method, "options": dict(self.options), "function": fn,
                "series_step_s": self.series_step_s}

    def __call__(self, problem: Problem) -> TaskOutput:
        from fcopt.design.optimize import optimize_problem

        function = self.function or optimize_problem
        result = function(problem, method=self.method, progress=None, options=dict(self.options))
        series = None
        if self.series_step_s > 0:
            series = trajectory_series(result.simulation.trajectory, self.series_step_s)
            series["profile_s_m"] = np.asarray(result.profile_position.knots)
            series["profile_u_v"] = np.asarray(result.profile_position.voltages_v)
        status = "ok" if result.verified else "unverified"
        message = "" if result.verified else result.verification.message
        return TaskOutput(optimize_figures(result), series, status, message)


@dataclass(frozen=True)
class FunctionTask:
    """Any library function as a task: ``figures(function(problem, **kwargs))`` is the row.

    ``function`` and ``figures`` must be importable module-level functions (they are sent
    to the workers by reference); their names enter the case key.
    """

    name: str
    function: Callable
    figures: Callable[[Any], Mapping[str, Figure]]
    kwargs: Mapping[str, Any] = field(default_factory=dict)

    def spec(self) -> dict:
        """Task description for the case key."""
        return {"task": self.name, "function": _qualname(self.function), "figures": _qualname(self.figures),
                "kwargs": json.loads(json.dumps(dict(self.kwargs), default=repr))}

    def __call__(self, problem: Problem) -> TaskOutput:
        return TaskOutput(dict(self.figures(self.function(problem, **dict(self.kwargs)))))


# ---- registry --------------------------------------------------------------------------------

@dataclass(frozen=True)
class RegisteredTask:
    """A named task for the command line: ``factory(**options) -> Task``."""

    name: str
    factory: Callable[..., Any]
    help: str = ""


_REGISTRY: dict[str, RegisteredTask] = {}


def register_task(name: str, factory: Callable[..., Any], *, help: str = "") -> None:
    """Make a task available by name (``fcopt sweep --task NAME``).

    ``factory`` receives the command's task options as keywords (``schedule``, ``method``,
    ``options``, and whatever a later command adds) and ignores those it does not use.
    """
    _REGISTRY[name] = RegisteredTask(name, factory, help)


def task_names() -> tuple[str, ...]:
    """Registered task names."""
    return tuple(_REGISTRY)


def make_task(name: str, **options: Any):
    """Build the registered task ``name`` with command options."""
    if name not in _REGISTRY:
        raise OptionError(f"--task {name!r}: unknown task; expected one of {', '.join(_REGISTRY)}")
    return _REGISTRY[name].factory(**options)


def _simulate_factory(*, schedule=None, **_ignored):
    return SimulateTask(schedule=schedule)


def _optimize_factory(*, method: str = "collocation", options: Mapping[str, Any] | None = None, **_ignored):
    return OptimizeTask(method=method, options=dict(options or {}))


register_task("simulate", _simulate_factory, help="simulate a voltage schedule (default: the baseline voltage)")
register_task("optimize", _optimize_factory, help="optimise and verify the profile (fcopt optimize)")


__all__ = ["BUILD_REFERENCE_KEYS", "FunctionTask", "OptimizeTask", "RIGS", "RegisteredTask", "RigCache",
           "SimulateTask", "Task", "TaskOutput", "make_task", "optimize_figures", "pack_series", "plant_signature",
           "register_task", "schedule_spec", "simulation_figures", "task_names", "trajectory_series",
           "unpack_series"]
