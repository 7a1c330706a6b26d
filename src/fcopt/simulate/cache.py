"""Built plants and simulators, kept for reuse: building costs far more than one run.

A :class:`Simulator` is built for one plant, one set of integrator settings and one schedule
*structure* (its kind and knots); the schedule's voltages are run-time parameters. Every
caller that simulates many schedules or rigs keeps its built objects in one
:class:`SimulatorCache`.
"""

from __future__ import annotations

from fcopt.plant import Plant, PlantConfig, build_plant
from fcopt.problem import Problem
from fcopt.simulate.simulator import SimulationOptions, Simulator


def schedule_structure(schedule) -> tuple:
    """What a built simulator depends on in a schedule: its kind, knots, axis and slew limit."""
    return (type(schedule).__name__, getattr(schedule, "by", None), getattr(schedule, "knots", None),
            getattr(schedule, "slew_rate_v_per_s", None))


class SimulatorCache:
    """Plants by configuration and simulators by (plant, settings, schedule structure), each built once.

    Parameters
    ----------
    problem : the problem every plant is built from (its values set the scaling).
    plants : plants already built, reused for their configuration.
    """

    def __init__(self, problem: Problem, plants: tuple[Plant, ...] = ()):
        self.problem = problem
        self._plants: dict[PlantConfig, Plant] = {p.config: p for p in plants}
        self._simulators: dict = {}

    def plant(self, config: PlantConfig) -> Plant:
        """The plant of ``config``, built once."""
        if config not in self._plants:
            self._plants[config] = build_plant(self.problem, config)
        return self._plants[config]

    def simulator(self, plant: Plant, schedule, options: SimulationOptions) -> Simulator:
        """A built simulator for ``plant``, ``options`` and the structure of ``schedule``."""
        key = (plant.config, options, schedule_structure(schedule))
        if key not in self._simulators:
            self._simulators[key] = Simulator(plant, schedule, options)
        return self._simulators[key]


__all__ = ["SimulatorCache", "schedule_structure"]
