"""Gains of the dp feedback (:mod:`fcopt.simulate.feedback`), tuned on the robust scenarios."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from fcopt.errors import InfeasibleError, SolverError
from fcopt.problem import Problem
from fcopt.simulate.feedback import FeedbackGains, simulate_feedback

#: Proportional gains tried (V/Pa). A velocity error of 1 % needs about 0.05 V (v_S U is the
#: synchronous velocity); a loop that gives it for 10-25 Pa of dp has kp ~ 2e-3 to 5e-3 V/Pa.
KP_GRID = (0.0, 1e-3, 2.5e-3, 5e-3)
#: Integral time constants tried (s): ki = kp / T_i; the meter flow settles in ~0.3 s after a
#: change of the dp level, a slower integral keeps it steady.
TI_GRID_S = (0.25, 0.5, 1.0)


@dataclass(frozen=True)
class GainTuning:
    """The tuned gains and every pair tried.

    Attributes
    ----------
    gains : the pair with the longest shortest window over the scenarios (ties: mean).
    table : per pair, each scenario's measuring time (coarse grid).
    start_position_m : the loop acts from this position on.
    """

    gains: FeedbackGains
    table: tuple[dict, ...]
    start_position_m: float

    def to_dict(self) -> dict:
        """JSON-safe fields."""
        return {"gains": self.gains.to_dict(), "start_position_m": self.start_position_m, "table": list(self.table)}


def tune_gains(problems: Sequence[Problem], schedule, *, start_position_m: float, seed: int = 0,
               cells_per_volume: int = 2, cells_pipe: int = 2,
               progress: Callable[[str, dict], None] | None = None) -> GainTuning:
    """The PI gains from a grid (:data:`KP_GRID` x :data:`TI_GRID_S`) that keep the longest
    window on the worst of ``problems`` (the scenarios), each simulated with its sensor noise
    on the coarse grid of the optimisation; a run that fails, or a rig without a steady start,
    keeps no window (0 s)."""
    say = progress or (lambda stage, info: None)
    pairs = [(0.0, 0.0)] + [(kp, kp / ti) for kp in KP_GRID if kp > 0 for ti in TI_GRID_S]
    rows = []
    for i, (kp, ki) in enumerate(pairs):
        say("feedback", {"message": f"tuning the dp loop: gains {i + 1}/{len(pairs)}"})
        times = []
        for pk in problems:
            try:
                times.append(simulate_feedback(pk, schedule, FeedbackGains(kp, ki), start_position_m=start_position_m,
                                               seed=seed, cells_per_volume=cells_per_volume,
                                               cells_pipe=cells_pipe).measuring_time_s)
            except (SolverError, InfeasibleError):   # InfeasibleError: the rig has no steady start
                times.append(0.0)
        rows.append({"kp_v_per_pa": kp, "ki_v_per_pa_s": ki, "min_s": float(min(times)),
                     "mean_s": float(np.mean(times)), "scenario_measuring_time_s": times})
    best = max(rows, key=lambda r: (round(r["min_s"], 3), r["mean_s"]))
    return GainTuning(FeedbackGains(best["kp_v_per_pa"], best["ki_v_per_pa_s"]), tuple(rows), float(start_position_m))


__all__ = ["GainTuning", "KP_GRID", "TI_GRID_S", "tune_gains"]
