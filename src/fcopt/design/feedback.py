"""Gains of the dp feedback (:mod:`fcopt.simulate.feedback`), tuned on training rigs."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from fcopt.design.ramp import tail_mean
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
    gains : the pair whose training rigs keep the longest windows (see :func:`tune_gains`).
    table : per pair, the criterion (``tail_mean_s``), the shortest and the mean window and each
        training rig's measuring time.
    start_position_m : the loop acts from this position on.
    """

    gains: FeedbackGains
    table: tuple[dict, ...]
    start_position_m: float

    def to_dict(self) -> dict:
        """JSON-safe fields."""
        return {"gains": self.gains.to_dict(), "start_position_m": self.start_position_m, "table": list(self.table)}


def gain_pairs() -> list[tuple[float, float]]:
    """(kp, ki) of the grid: no loop first, then :data:`KP_GRID` x :data:`TI_GRID_S`."""
    return [(0.0, 0.0)] + [(kp, kp / ti) for kp in KP_GRID if kp > 0 for ti in TI_GRID_S]


def tune_gains(evaluate: Callable[[FeedbackGains], np.ndarray], *, start_position_m: float,
               progress: Callable[[str, dict], None] | None = None) -> GainTuning:
    """The PI gains from the grid (:func:`gain_pairs`) whose training rigs keep the longest
    windows: the largest mean of the lowest tenth of their measuring times
    (:func:`fcopt.design.ramp.tail_mean`, as the ramp's search), ties by the mean.

    ``evaluate(gains)`` returns the training rigs' measuring times with the loop (0 for a run
    that failed): through the studies engine in ``fcopt optimize --robust``, or
    :func:`simulated_times` in one process.
    """
    say = progress or (lambda stage, info: None)
    pairs = gain_pairs()
    rows = []
    for i, (kp, ki) in enumerate(pairs):
        say("feedback", {"message": f"tuning the dp loop: gains {i + 1}/{len(pairs)}"})
        times = np.asarray(evaluate(FeedbackGains(kp, ki)), dtype=float)
        rows.append({"kp_v_per_pa": kp, "ki_v_per_pa_s": ki, "tail_mean_s": tail_mean(times),
                     "min_s": float(np.min(times)), "mean_s": float(np.mean(times)),
                     "measuring_time_s": times.tolist()})
    best = max(rows, key=lambda r: (round(r["tail_mean_s"], 3), r["mean_s"]))
    return GainTuning(FeedbackGains(best["kp_v_per_pa"], best["ki_v_per_pa_s"]), tuple(rows), float(start_position_m))


def simulated_times(problems: Sequence[Problem], schedule, *, start_position_m: float, seed: int = 0,
                    cells_per_volume: int | None = None,
                    cells_pipe: int | None = None) -> Callable[[FeedbackGains], np.ndarray]:
    """An ``evaluate`` for :func:`tune_gains` that simulates the loop on ``schedule`` on each of
    ``problems`` in this process (each with its sensor noise from ``seed``); a run that fails,
    or a rig without a steady start, keeps no window (0 s)."""
    def evaluate(gains: FeedbackGains) -> np.ndarray:
        times = []
        for pk in problems:
            try:
                times.append(simulate_feedback(pk, schedule, gains, start_position_m=start_position_m, seed=seed,
                                               cells_per_volume=cells_per_volume,
                                               cells_pipe=cells_pipe).measuring_time_s)
            except (SolverError, InfeasibleError):   # InfeasibleError: the rig has no steady start
                times.append(0.0)
        return np.asarray(times, dtype=float)

    return evaluate


__all__ = ["GainTuning", "KP_GRID", "TI_GRID_S", "gain_pairs", "simulated_times", "tune_gains"]
