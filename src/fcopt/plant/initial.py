"""The consistent initial state: piston held at its start, flow at steady state.

Found by a root finder on the plant's own right-hand side (not by simulating until things
settle): every gas derivative is zero with the piston at s0 and at rest. The check valve's
branch is chosen consistently with its hysteresis:

* if the leakage alone can pass the flow below the opening pressure, the valve stays closed;
* otherwise it has opened, and stays open if the steady pressure drop with the valve open is
  above the closing pressure. If it is not, the valve would chatter at rest: no steady state.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from fcopt.errors import InfeasibleError, SolverError
from fcopt.plant.model import Plant


@dataclass(frozen=True)
class InitialState:
    """A steady state of the held piston.

    Attributes
    ----------
    x : scaled state vector.
    valve_open : 1.0 when the check valve is open, else 0.0.
    dp_pa : differential pressure across the piston.
    residual : largest scaled gas derivative left by the root finder.
    """

    x: np.ndarray
    valve_open: float
    dp_pa: float
    residual: float


def _gas_indices(plant: Plant) -> np.ndarray:
    return np.arange(4, plant.nx)


def _solve(plant: Plant, p: np.ndarray, s0: float, v0: float, valve_open: float, guess: np.ndarray,
           u: float) -> tuple[np.ndarray, float]:
    gas = _gas_indices(plant)
    z = ca.SX.sym("z", gas.size)
    x = ca.SX.zeros(plant.nx)
    x[0] = 0.0
    x[1] = s0
    x[2] = v0
    x[3] = valve_open
    for k, i in enumerate(gas):
        x[int(i)] = z[k]
    xdot = plant.f(x, u, p, valve_open)
    # a piston moving at a prescribed velocity (tests) has a steady state only in a frame
    # moving with it; for the held piston v0 = 0 and the cells are at rest
    g = ca.Function("g", [z], [xdot[gas]])
    rf = ca.rootfinder("steady", "newton", g, {"abstol": 1e-11, "max_iter": 60, "error_on_fail": False})
    z_sol = np.array(rf(guess[gas])).ravel()
    res = float(np.max(np.abs(np.array(g(z_sol)).ravel())))
    x_sol = guess.copy()
    x_sol[0], x_sol[1], x_sol[2], x_sol[3] = 0.0, s0, v0, valve_open
    x_sol[gas] = z_sol
    return x_sol, res


def steady_initial_state(plant: Plant, p: np.ndarray | None = None, *, s0_m: float, u_v: float = 1.0,
                         v0_m_per_s: float = 0.0, tolerance: float = 1e-5) -> InitialState:
    """Steady state of the gas with the piston held at ``s0_m`` (or moving at ``v0_m_per_s``).

    Parameters
    ----------
    plant : the built model.
    p : parameter vector (default: nominal).
    s0_m : start position.
    u_v : voltage (irrelevant while the piston is held: it only enters the piston equation).
    v0_m_per_s : piston velocity; 0 for the held piston. A prescribed-velocity plant (tests)
        has no steady state, since its volumes change; the solve then fails loudly.
    tolerance : largest scaled derivative accepted as steady (1e-5: 1e-3 Pa/s, so the held
        state drifts by 0.01 Pa over a 10 s run). It sits above the rounding floor of the
        scaled right-hand side, which grows as the cells shorten: ~1e-7 at 50 bar on 8 cells,
        1.5e-6 on 16, where Newton's method stalls.
    """
    p = plant.p_nominal if p is None else np.asarray(p, dtype=float)
    guess = np.zeros(plant.nx)
    # uniform supply state, nominal mass flow on every face (scaled: density 0, T 0, mdot 1)
    for i, st in enumerate(plant.states):
        if st.name.startswith("mdot"):
            guess[i] = 1.0 if plant.config.inlet == "supply" else 0.0
    if not plant.config.valve_enabled:
        x, res = _solve(plant, p, s0_m, v0_m_per_s, 0.0, guess, u_v)
        return _checked(plant, p, x, 0.0, res, tolerance)
    # open branch first: from a uniform guess it is close to linear (dp of a few hundred Pa)
    x_open, res_open = _solve(plant, p, s0_m, v0_m_per_s, 1.0, guess, u_v)
    if not np.isfinite(res_open) or res_open > tolerance:
        raise SolverError(f"initial state: steady state with the check valve open not found "
                          f"(residual {res_open:.2e}); check the [flow] and [check_valve] values")
    dp_open = float(plant.dp(x_open, p))
    names = plant.parameter_names
    close_dp = p[names.index("check_valve.close_dp_pa")]
    open_dp = p[names.index("check_valve.open_dp_pa")]
    # closed branch by continuation in the valve's open fraction: dp rises as it closes; stop
    # as soon as dp passes the opening pressure (then the closed state is not consistent)
    x, closed_consistent, res = x_open, True, res_open
    for fraction in (0.5, 0.25, 0.1, 0.03, 0.0):
        x_try, res = _solve(plant, p, s0_m, v0_m_per_s, fraction, x, u_v)
        if not np.isfinite(res) or res > tolerance or float(plant.dp(x_try, p)) > open_dp:
            closed_consistent = False
            break
        x = x_try
    if closed_consistent:
        return _checked(plant, p, x, 0.0, res, tolerance)
    if dp_open < close_dp:
        raise InfeasibleError(f"initial state: the held piston has no steady state: with the valve closed dp "
                              f"exceeds open_dp_pa = {open_dp:g} Pa, with it open dp = {dp_open:.1f} Pa is below "
                              f"close_dp_pa = {close_dp:g} Pa, so the check valve would chatter")
    return _checked(plant, p, x_open, 1.0, res_open, tolerance)


def _checked(plant: Plant, p, x, valve_open, res, tolerance) -> InitialState:
    if not np.isfinite(res) or res > tolerance:
        raise SolverError(f"initial state: root finder left a residual of {res:.2e} (> {tolerance:g})")
    return InitialState(x=x, valve_open=float(valve_open), dp_pa=float(plant.dp(x, p)), residual=res)
