"""The simulations of the verification studies: built plants and simulators reused, outcomes counted.

Every simulation a study makes goes through one :class:`SimulationRunner`, which builds each
plant structure (grid) and each integrator once, reports progress after every run and turns a
failed run into a :class:`RunOutcome` that says why, so that one failure fails the checks that
need it and the other studies go on.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from fcopt.errors import FcoptError
from fcopt.plant import InitialState, Plant, PlantConfig
from fcopt.problem import Problem
from fcopt.simulate import ConstantVoltage, SimulationOptions, simulate_problem
from fcopt.simulate.cache import SimulatorCache

#: progress(done_runs, total_runs, label), called after every simulation of a study
VerificationProgress = Callable[[int, int, str], None]


@dataclass(frozen=True)
class RunOutcome:
    """One simulation of a study: its result, or why it failed.

    Attributes
    ----------
    label : what was varied, readable ("rtol 1e-06", "16 cells", "1.95 V").
    result : a :class:`fcopt.simulate.SimulationResult` or a
        :class:`~fcopt.studies.verification.replay.ReplayRun`; None if the run failed.
    error : why it failed ("" if it did not): the exception's class and message.
    """

    label: str
    result: object = None
    error: str = ""

    @classmethod
    def failure(cls, label: str, exc: Exception) -> "RunOutcome":
        """The outcome of a run that raised ``exc``."""
        return cls(label=label, error=f"{type(exc).__name__}: {exc}")

    @property
    def ok(self) -> bool:
        """True if the run produced a result."""
        return self.result is not None

    @property
    def trajectory(self):
        """The run's time series (``t_s``, ``[name]``)."""
        if self.result is None:
            raise FcoptError(f"run {self.label!r} failed: {self.error}")
        return self.result.trajectory

    @property
    def window(self):
        """The run's measuring window."""
        if self.result is None:
            raise FcoptError(f"run {self.label!r} failed: {self.error}")
        return self.result.window


class SimulationRunner:
    """Simulations of one problem's rig for the studies, with plants and simulators built once.

    Parameters
    ----------
    problem : the verified problem; every plant is built from it (its values set the scaling),
        with the grid a run asks for.
    plants : plants already built (reused for their configuration).
    progress : called as ``progress(done, total, label)`` after every run.
    total : the number of runs planned (for progress; grows if more are made).
    """

    def __init__(self, problem: Problem, *, plants: tuple[Plant, ...] = (), progress: VerificationProgress | None = None,
                 total: int = 0):
        self.problem = problem
        self.progress = progress
        self.total = total
        self.done = 0
        self._cache = SimulatorCache(problem, plants)

    def tick(self, label: str) -> None:
        """Count one run (made or failed) and report progress."""
        self.done += 1
        if self.progress is not None:
            self.progress(self.done, max(self.total, self.done), label)

    def plant(self, *, cells_per_volume: int | None = None, cells_pipe: int | None = None) -> Plant:
        """The plant of the problem's rig on the given grid (default: the problem's), built once."""
        grid = self.problem.grid
        cfg = PlantConfig.from_problem(self.problem, cells_per_volume=cells_per_volume or grid.cells_per_volume,
                                       cells_pipe=cells_pipe or grid.cells_pipe)
        return self._cache.plant(cfg)

    def simulate(self, label: str, problem: Problem, *, voltage_v: float | None = None,
                 options: SimulationOptions | None = None, initial: InitialState | None = None) -> RunOutcome:
        """Simulate ``problem`` at a constant voltage (default: its baseline) on its own grid.

        ``problem`` is the verified one with some keys changed; its grid selects the plant.
        The initial state is the steady held-piston start unless ``initial`` is given.
        """
        try:
            plant = self.plant(cells_per_volume=problem.grid.cells_per_volume, cells_pipe=problem.grid.cells_pipe)
            options = options or SimulationOptions.from_problem(problem)
            schedule = ConstantVoltage(problem.baseline.voltage_v if voltage_v is None else voltage_v)
            simulator = self._cache.simulator(plant, schedule, options)
            result = simulate_problem(problem, schedule, plant=plant, simulator=simulator, p=plant.parameters(problem),
                                      initial=initial)
            return RunOutcome(label=label, result=result)
        except FcoptError as exc:
            return RunOutcome.failure(label, exc)
        finally:
            self.tick(label)

    def attempt(self, label: str, make: Callable[[], object]) -> RunOutcome:
        """A run made by ``make()`` (e.g. a replay by another integrator), counted like the others."""
        try:
            return RunOutcome(label=label, result=make())
        except FcoptError as exc:
            return RunOutcome.failure(label, exc)
        finally:
            self.tick(label)

    def skipped(self, label: str, reason: str) -> RunOutcome:
        """A run that could not be made because ``reason``, counted like the others."""
        self.tick(label)
        return RunOutcome(label=label, error=reason)


__all__ = ["RunOutcome", "SimulationRunner", "VerificationProgress"]
