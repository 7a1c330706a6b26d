"""``--method shooting``: the paper's profile shape tuned by a derivative-free search.

Five parameters (:class:`~fcopt.design.shapes.PeakReturnRamp`), each candidate judged by a full
simulation with the exact check-valve hysteresis, maximised by bounded Nelder-Mead from the
paper's hand-tuned shape (peak ~0.85 V above the baseline voltage, return near the baseline,
a gentle ramp). It is what a careful user would do by hand, the robust start of collocation,
and the baseline collocation must beat.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.optimize import minimize

from fcopt.design.runs import RigSimulations
from fcopt.design.shapes import PARAMETERS, PeakReturnRamp


@dataclass(frozen=True)
class ShootingResult:
    """Outcome of the shape search.

    Attributes
    ----------
    profile : the best shape found.
    measuring_time_s : its simulated measuring time.
    start_profile, start_measuring_time_s : where the search began.
    n_simulations : simulations run.
    wall_time_s : search time.
    history : best measuring time after each simulation.
    """

    profile: PeakReturnRamp
    measuring_time_s: float
    start_profile: PeakReturnRamp
    start_measuring_time_s: float
    n_simulations: int
    wall_time_s: float
    history: tuple[float, ...]


def paper_shape(runs: RigSimulations, u_base_v: float | None = None) -> PeakReturnRamp:
    """The paper's hand-tuned shape (Fig. 12) around a base voltage (default: the baseline)."""
    prob = runs.problem
    u0 = prob.baseline.voltage_v if u_base_v is None else u_base_v
    inv = prob.inverter
    return PeakReturnRamp(u_peak_v=min(u0 + 0.85, inv.max_voltage_v), peak_start_s=0.4, peak_end_s=0.85,
                          u_return_v=u0, ramp_v_per_s=0.04, slew_rate_v_per_s=inv.slew_rate_v_per_s)


def _bounds(runs: RigSimulations) -> list[tuple[float, float]]:
    inv = runs.problem.inverter
    return [(inv.min_voltage_v, inv.max_voltage_v), (0.0, 2.0), (0.0, 3.0),
            (inv.min_voltage_v, inv.max_voltage_v), (-0.3, 0.3)]


#: Simulations the shooting search may run by default (about 25 s on the problem's grid).
SHOOTING_BUDGET = 250


def shooting_search(runs: RigSimulations, *, start: PeakReturnRamp | None = None, max_simulations: int = SHOOTING_BUDGET,
                    restarts: int = 2, progress: Callable[[int, float], None] | None = None) -> ShootingResult:
    """Maximise the simulated measuring time over the peak-return-ramp shape.

    Parameters
    ----------
    runs : the rig.
    start : initial shape (default :func:`paper_shape`).
    max_simulations : budget over all restarts.
    restarts : Nelder-Mead restarts from the best point (a fresh simplex escapes the
        plateaus the window length has in some directions).
    progress : called with (simulations so far, best measuring time).
    """
    t0 = time.perf_counter()
    start = start or paper_shape(runs)
    bounds = _bounds(runs)
    lo = np.array([b[0] for b in bounds])
    hi = np.array([b[1] for b in bounds])
    scale = hi - lo
    history: list[float] = []
    best = {"t": -1.0, "q": start.values()}

    def objective(z: np.ndarray) -> float:
        q = lo + np.clip(z, 0.0, 1.0) * scale
        if q[2] < q[1]:                 # the peak must end after it starts
            return 1.0 + (q[1] - q[2])
        t = runs.measuring_time(start.with_values(q))
        if t > best["t"]:
            best["t"], best["q"] = t, q
        history.append(best["t"])
        if progress is not None:
            progress(len(history), best["t"])
        return -t

    z = (start.values() - lo) / scale
    start_time = -objective(z)
    budget = max_simulations - 1
    step = 0.06
    for _ in range(restarts + 1):
        if budget <= 0:
            break
        simplex = [z] + [np.clip(z + step * np.eye(len(z))[i], 0, 1) for i in range(len(z))]
        res = minimize(objective, z, method="Nelder-Mead", bounds=[(0.0, 1.0)] * len(z),
                       options={"maxfev": budget, "initial_simplex": np.array(simplex), "xatol": 1e-4,
                                "fatol": 1e-4})
        budget -= res.nfev
        z = (best["q"] - lo) / scale
        step *= 0.5
    return ShootingResult(profile=start.with_values(best["q"]), measuring_time_s=float(best["t"]),
                          start_profile=start, start_measuring_time_s=float(start_time),
                          n_simulations=len(history), wall_time_s=time.perf_counter() - t0,
                          history=tuple(history))


__all__ = ["ShootingResult", "paper_shape", "shooting_search", "PARAMETERS", "SHOOTING_BUDGET"]
