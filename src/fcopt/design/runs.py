"""Repeated simulations of one rig: the plant, its initial state and built simulators, cached."""

from __future__ import annotations

from dataclasses import replace


from fcopt.errors import SolverError
from fcopt.plant import Plant, PlantConfig, steady_initial_state
from fcopt.problem import Problem
from fcopt.simulate import SimulationOptions, SimulationResult, Simulator, simulate_problem
from fcopt.simulate.cache import SimulatorCache


class RigSimulations:
    """Simulate many schedules on one rig without rebuilding anything.

    Parameters
    ----------
    problem : the problem.
    cells_per_volume, cells_pipe : grid of the simulation model (default: the problem's).
    options : integrator settings (default: the problem's).
    plant : a built plant to simulate with instead of building one (its grid and scaling are
        kept; e.g. an NLP's plant, whose states a collocation guess must be in).
    """

    def __init__(self, problem: Problem, *, cells_per_volume: int | None = None, cells_pipe: int | None = None,
                 options: SimulationOptions | None = None, plant: Plant | None = None):
        self.problem = problem
        if plant is not None:
            cfg = plant.config
        else:
            cfg = PlantConfig.from_problem(problem)
            if cells_per_volume is not None:
                cfg = replace(cfg, cells_per_volume=cells_per_volume)
            if cells_pipe is not None:
                cfg = replace(cfg, cells_pipe=cells_pipe)
        self._cache = SimulatorCache(problem, () if plant is None else (plant,))
        self.plant = self._cache.plant(cfg)
        self.p = self.plant.parameters(problem)
        self.options = options or SimulationOptions.from_problem(problem)
        self.initial = steady_initial_state(self.plant, self.p, s0_m=problem.cylinder.start_position_m)
        self.n_runs = 0

    def retarget(self, problem: Problem) -> None:
        """Simulate another problem of the same structure from now on (built simulators are kept)."""
        self.problem = problem
        self.p = self.plant.parameters(problem)
        self.initial = steady_initial_state(self.plant, self.p, s0_m=problem.cylinder.start_position_m)

    def simulator(self, schedule) -> Simulator:
        """A built simulator for the schedule's structure (built once per structure)."""
        return self._cache.simulator(self.plant, schedule, self.options)

    def run(self, schedule) -> SimulationResult:
        """Simulate one schedule from the steady initial state."""
        self.n_runs += 1
        return simulate_problem(self.problem, schedule, simulator=self.simulator(schedule), initial=self.initial,
                                p=self.p)

    def measuring_time(self, schedule) -> float:
        """Measuring time of one schedule (0 if the integrator fails for it)."""
        try:
            return self.run(schedule).measuring_time_s
        except SolverError:   # a search may propose a schedule the integrator cannot follow
            return 0.0


__all__ = ["RigSimulations"]
