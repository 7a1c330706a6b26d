"""The assembled Flow Comparator plant: states, dynamics f(x, u, p), outputs, initial state."""

from fcopt.plant.initial import InitialState, steady_initial_state
from fcopt.plant.model import OUTPUT_NAMES, OUTPUTS, PARAMETER_KEYS, Plant, PlantConfig, StateInfo, build_plant

__all__ = ["OUTPUT_NAMES", "OUTPUTS", "PARAMETER_KEYS", "Plant", "PlantConfig", "StateInfo", "build_plant",
           "InitialState", "steady_initial_state"]
