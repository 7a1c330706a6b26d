"""Gas media: ideal-gas air and real-gas natural gas, all as CasADi-differentiable expressions.

Every medium gives p, u, h, s, c, mu, cv, cp and the partial derivatives the plant needs as
functions of the cell states (rho [kg/m3], T [K]), plus numeric helpers for the initial
state (density from p, T) and the ISO 9300 critical flow factor C*. See docs/media.md.
"""

from fcopt.media.base import (
    MOLAR_GAS_CONSTANT_J_PER_MOL_K,
    CriticalFlowState,
    GasProperties,
    Medium,
    ValidRange,
)
from fcopt.media.helmholtz import HelmholtzGas
from fcopt.media.ideal_gas import IdealGas, ideal_air
from fcopt.media.registry import MEDIUM_NAMES, get_medium, surrogate_path

__all__ = [
    "MEDIUM_NAMES",
    "MOLAR_GAS_CONSTANT_J_PER_MOL_K",
    "CriticalFlowState",
    "GasProperties",
    "HelmholtzGas",
    "IdealGas",
    "Medium",
    "ValidRange",
    "get_medium",
    "ideal_air",
    "surrogate_path",
]
