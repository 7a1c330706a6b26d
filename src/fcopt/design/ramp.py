"""The leak-balancing ramp: a robust profile by position, designed on drawn rigs by simulation.

Why. Replayed on rigs drawn from ``[uncertainty]``, the nominal optimum of prototype-116 loses
its window on about half of them, and the condition that ends it is the **leak budget**
(``[limits] max_leak_fraction``), not the Δp band: the optimum holds Δp near 0 over its
window, where the leakage law (a sqrt|Δp| + b) is steepest, so a rig whose thrust or rolling
resistance differs a little runs its piston a few mm/s off the gas velocity and the difference
leaks past the piston, always in one direction, until the leaked volume exceeds the budget.
A window over which Δp changes sign leaks both ways and can balance: the best constant voltage
keeps its ~2.4 s on nearly every rig because the cable drag sweeps its Δp through the band.

What. The reference profile by position (the nominal optimum's) plus a voltage correction
that sweeps Δp through zero on every rig: ``start_offset_v`` from the reference's window start
``from_m`` to ``ramp_start_m``, then linear in the position to ``end_offset_v`` at
``ramp_end_m``, held to the end (:class:`LeakBalancingRamp`). More voltage early holds the
piston ahead of the gas (Δp below 0), less voltage late lets it fall behind (Δp above 0): the
direction the cable drag moves Δp. Each rig then finds its own window around its own zero
crossing, and the leak cancels within it.

How. The four numbers are chosen by Nelder-Mead to maximise the mean of the lowest tenth of
the measuring times over training rigs (drawn with another seed than the Monte Carlo that
judges the result), with the nominal rig held above a floor (:func:`design_ramp`). The
measuring times come from a caller's ``evaluate`` (the studies engine in
:mod:`fcopt.studies.robust`); this module knows no rigs, only profiles and their measuring
times. The search is a shooting method on the problem grid: the simulation is the model, no
other copy of it.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from fcopt.simulate import VoltageProfile

Progress = Callable[[str, dict], None]

#: Knots of the corrected profile over the window span (the reference's own knots are kept).
RAMP_KNOTS = 300

#: Width (m) over which the correction steps in at ``from_m``.
STEP_WIDTH_M = 1e-3

#: Starting point of the search, the best measured on prototype-116 (40 training rigs, seed 1):
#: offsets of +2.25 % and -1.94 % of the reference's mean voltage over its window (+44 and
#: -38 mV), the ramp over 28.5 %-82 % of the window's span.
START = (0.0225, -0.0194, 0.285, 0.82)

#: Share of the training rigs whose mean measuring time is maximised (the lowest tenth: the
#: tail a 5th percentile of a larger Monte Carlo sees, with more rigs in it than the p5 of 40).
TAIL_SHARE = 0.10

#: Nelder-Mead's budget of evaluations (each one simulation per training rig and the nominal rig).
MAX_EVALUATIONS = 60

#: Penalty per second of nominal measuring time below the floor (s of tail mean per s).
FLOOR_PENALTY = 5.0


@dataclass(frozen=True)
class LeakBalancingRamp:
    """A voltage correction by position on top of a reference profile (module docstring).

    Attributes
    ----------
    start_offset_v : added from ``from_m`` up to ``ramp_start_m``.
    end_offset_v : added from ``ramp_end_m`` on.
    ramp_start_m, ramp_end_m : the linear part.
    from_m : where the correction starts (before it the reference is untouched: the start-up).
    """

    start_offset_v: float
    end_offset_v: float
    ramp_start_m: float
    ramp_end_m: float
    from_m: float

    def offset_v(self, s_m: np.ndarray) -> np.ndarray:
        """The correction at positions ``s_m``."""
        s = np.asarray(s_m, dtype=float)
        share = np.clip((s - self.ramp_start_m) / max(self.ramp_end_m - self.ramp_start_m, 1e-6), 0.0, 1.0)
        du = self.start_offset_v + (self.end_offset_v - self.start_offset_v) * share
        return np.where(s >= self.from_m, du, 0.0)

    def apply(self, reference: VoltageProfile) -> VoltageProfile:
        """The reference (by position) with the correction, knots fine enough for the ramp."""
        if reference.by != "position":
            raise ValueError("LeakBalancingRamp.apply: the reference must be a profile by position")
        k = np.asarray(reference.knots, dtype=float)
        u = np.asarray(reference.voltages_v, dtype=float)
        # a knot STEP_WIDTH_M before from_m on the reference: the correction steps in over 1 mm,
        # not over the reference's knot spacing
        grid = np.unique(np.r_[k, np.linspace(self.from_m, k[-1], RAMP_KNOTS),
                               [self.from_m - STEP_WIDTH_M, self.ramp_start_m, self.ramp_end_m]])
        grid = grid[(grid >= k[0]) & (grid <= k[-1])]
        return VoltageProfile(by="position", knots=tuple(grid),
                              voltages_v=tuple(np.interp(grid, k, u) + self.offset_v(grid)))

    def to_dict(self) -> dict:
        return {"start_offset_v": self.start_offset_v, "end_offset_v": self.end_offset_v,
                "ramp_start_m": self.ramp_start_m, "ramp_end_m": self.ramp_end_m, "from_m": self.from_m}


@dataclass(frozen=True)
class RampDesign:
    """The designed ramp and how it was won.

    Attributes
    ----------
    ramp : the correction.
    profile_position : the corrected profile (the inverter's input).
    nominal_measuring_time_s : on the nominal rig (problem grid).
    training_measuring_time_s : on each training rig.
    tail_mean_s : mean of the lowest :data:`TAIL_SHARE` of them (what was maximised).
    reference_tail_mean_s, reference_nominal_s : the same for the reference profile.
    nominal_floor_s : the floor the nominal rig was held above.
    evaluations : profiles simulated (each on every training rig and the nominal rig), the
        reference among them; the ramp is all zero where none beat the reference.
    wall_time_s : the search's time.
    """

    ramp: LeakBalancingRamp
    profile_position: VoltageProfile
    nominal_measuring_time_s: float
    training_measuring_time_s: np.ndarray
    tail_mean_s: float
    reference_tail_mean_s: float
    reference_nominal_s: float
    nominal_floor_s: float
    evaluations: int
    wall_time_s: float

    @property
    def training_p5_s(self) -> float:
        return float(np.percentile(self.training_measuring_time_s, 5.0))

    def summary(self) -> dict:
        """JSON-safe fields."""
        return {"ramp": self.ramp.to_dict(), "nominal_measuring_time_s": self.nominal_measuring_time_s,
                "n_training_rigs": int(self.training_measuring_time_s.size), "training_p5_s": self.training_p5_s,
                "tail_share": TAIL_SHARE, "tail_mean_s": self.tail_mean_s,
                "reference_tail_mean_s": self.reference_tail_mean_s, "reference_nominal_s": self.reference_nominal_s,
                "nominal_floor_s": self.nominal_floor_s, "evaluations": self.evaluations,
                "wall_time_s": self.wall_time_s}


def tail_mean(times_s: np.ndarray, share: float = TAIL_SHARE) -> float:
    """Mean of the lowest ``share`` of ``times_s`` (at least one value)."""
    t = np.sort(np.asarray(times_s, dtype=float))
    return float(np.mean(t[:max(1, math.ceil(share * t.size))]))


def design_ramp(reference: VoltageProfile, window_m: tuple[float, float], evaluate: Callable[[VoltageProfile], np.ndarray],
                *, nominal_floor_s: float, max_evaluations: int = MAX_EVALUATIONS,
                progress: Progress | None = None) -> RampDesign:
    """The leak-balancing ramp on ``reference`` that keeps the training rigs' tail longest.

    Parameters
    ----------
    reference : the profile by position to correct (the nominal optimum's).
    window_m : the reference's window on the nominal rig, as piston positions (start, end):
        the correction starts at its start, the ramp's ends are searched as shares of it.
    evaluate : profile -> measuring times, the nominal rig first, then the training rigs.
    nominal_floor_s : the nominal rig's measuring time below which a profile is penalised.
    max_evaluations : Nelder-Mead's budget.
    progress : callback(stage, info).
    """
    from scipy.optimize import minimize

    say = progress or (lambda stage, info: None)
    t0 = time.perf_counter()
    s_on, s_off = (float(v) for v in window_m)
    span = s_off - s_on
    k = np.asarray(reference.knots, dtype=float)
    u = np.asarray(reference.voltages_v, dtype=float)
    s = np.linspace(s_on, s_off, 200)
    u_mean = float(np.mean(np.interp(s, k, u)))

    def ramp_of(x) -> LeakBalancingRamp:
        a, b = sorted((float(np.clip(x[2], 0.0, 1.0)), float(np.clip(x[3], 0.0, 1.0))))
        return LeakBalancingRamp(float(x[0]) * u_mean, float(x[1]) * u_mean, s_on + a * span, s_on + b * span, s_on)

    seen: dict[tuple, tuple[float, np.ndarray]] = {}

    def score(x) -> float:
        key = tuple(np.round(x, 6))
        if key not in seen:
            t = np.asarray(evaluate(ramp_of(x).apply(reference)), dtype=float)
            value = tail_mean(t[1:]) - FLOOR_PENALTY * max(0.0, nominal_floor_s - t[0])
            seen[key] = (value, t)
            say("ramp", {"message": f"leak-balancing ramp: profile {len(seen)}/{max_evaluations}, lowest tenth "
                                    f"{tail_mean(t[1:]):.3f} s, nominal rig {t[0]:.3f} s"})
        return -seen[key][0]

    # the reference itself (no offsets) is a candidate: where no ramp beats it, it is the result
    zero = np.array([0.0, 0.0, START[2], START[3]])
    score(zero)
    ref_t = seen[tuple(np.round(zero, 6))][1]
    x0 = np.asarray(START, dtype=float)
    step = np.diag([0.008, -0.008, 0.13, -0.16])
    minimize(score, x0, method="Nelder-Mead",
             options={"maxfev": max_evaluations, "initial_simplex": np.vstack([x0, x0 + step]),
                      "xatol": 1e-3, "fatol": 1e-3})
    best_key = max(seen, key=lambda q: seen[q][0])
    best_t = seen[best_key][1]
    ramp = ramp_of(np.asarray(best_key))
    return RampDesign(ramp, ramp.apply(reference), float(best_t[0]), best_t[1:], tail_mean(best_t[1:]),
                      tail_mean(ref_t[1:]), float(ref_t[0]), float(nominal_floor_s), len(seen),
                      time.perf_counter() - t0)


__all__ = ["LeakBalancingRamp", "RampDesign", "START", "TAIL_SHARE", "design_ramp", "tail_mean"]
